"""The three rollouts of vaedmp.dmp.core (dense and chunked closed forms, step loop) agree."""

from __future__ import annotations

import pytest
import torch

from vaedmp.dmp import closed_form
from vaedmp.dmp.core import (
    CHUNK_BY_STEPS,
    DENSE_MAX_STEPS,
    DMPConfig,
    rollout,
    rollout_method,
    rollout_positions,
)
from vaedmp.errors import ConfigError


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


def _inputs(n, b=4, z=3, dtype=torch.float64, per_step=False, seed=0, grad=False):
    """z0, z_dot0, goal ((B, Z) or (B, T-1, Z)), f and eps (B, T-1, Z) of a T = n rollout."""
    g = torch.Generator().manual_seed(seed)
    z0 = torch.randn(b, z, generator=g, dtype=dtype)
    zd0 = torch.randn(b, z, generator=g, dtype=dtype)
    shape = (b, n - 1, z) if per_step else (b, z)
    goal = torch.randn(*shape, generator=g, dtype=dtype)
    f = 50.0 * torch.randn(b, n - 1, z, generator=g, dtype=dtype)
    eps = 5.0 * torch.randn(b, n - 1, z, generator=g, dtype=dtype)
    out = (z0, zd0, goal, f, eps)
    return tuple(t.requires_grad_(True) for t in out) if grad else out


CASES = [  # (T, chunk): T < C, T = C, T = C + 1, non-multiples, several chunks
    (2, None),
    (3, 16),
    (15, 16),
    (16, 16),
    (17, 16),
    (33, 16),
    (100, 7),
    (257, None),
    (1000, None),
    (1001, 64),
]


@pytest.mark.parametrize("n,chunk", CASES)
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
@pytest.mark.parametrize("per_step", [False, True])
def test_every_method_equals_the_step_loop(n, chunk, dtype, per_step):
    cfg = DMPConfig(alpha=20.0, tau=1.5)
    dt = 1.0 / 69
    z0, zd0, goal, f, eps = _inputs(n, dtype=dtype, per_step=per_step)
    z_ref, zd_ref = rollout(cfg, dt, z0, zd0, goal, f, eps, method="steps")
    tol = 1e-11 if dtype == torch.float64 else 2e-5
    for method in ("dense", "chunked", "auto"):
        z, zd = rollout(cfg, dt, z0, zd0, goal, f, eps, method=method, chunk=chunk)
        assert z.shape == zd.shape == (4, n, 3) and z.dtype == dtype
        assert _rel(z, z_ref) < tol, method
        assert _rel(zd, zd_ref) < tol, method
        assert torch.equal(z[:, 0], z0)
        assert (
            _rel(rollout_positions(cfg, dt, z0, zd0, goal, f, eps, method=method, chunk=chunk), z)
            < tol
        )


@pytest.mark.parametrize("n_dims", [3, 20])  # folded and time-major dense products
def test_no_noise_and_many_dims(n_dims):
    cfg = DMPConfig()
    z0, zd0, goal, f, _ = _inputs(80, z=n_dims)
    z_ref, zd_ref = rollout(cfg, 1.0 / 79, z0, zd0, goal, f, reference=True)
    for method, chunk in (("dense", None), ("chunked", 9)):
        z, zd = rollout(cfg, 1.0 / 79, z0, zd0, goal, f, method=method, chunk=chunk)
        assert _rel(z, z_ref) < 1e-11 and _rel(zd, zd_ref) < 1e-11


@pytest.mark.parametrize("chunk", [1, 2, 5])
def test_many_chunks_carry_recursively(chunk):
    """More than CARRY_DENSE_MAX chunks: the carry over the chunks is chunked itself."""
    n = 1400
    assert -(-n // chunk) > closed_form.CARRY_DENSE_MAX
    cfg = DMPConfig(alpha=25.0)
    z0, zd0, goal, f, eps = _inputs(n, b=2, z=2, per_step=True)
    z_ref, zd_ref = rollout(cfg, 1.0 / 500, z0, zd0, goal, f, eps, reference=True)
    z, zd = rollout(cfg, 1.0 / 500, z0, zd0, goal, f, eps, method="chunked", chunk=chunk)
    assert _rel(z, z_ref) < 1e-10 and _rel(zd, zd_ref) < 1e-10


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-4)])
def test_long_rollout_equals_step_loop(dtype, tol):
    n = 6000  # a 1 kHz robot trajectory of 6 s, dt of the normalised duration
    cfg = DMPConfig()
    z0, zd0, goal, f, eps = _inputs(n, b=2, z=2, dtype=dtype)
    z_ref, zd_ref = rollout(cfg, 1.0 / (n - 1), z0, zd0, goal, f, eps, reference=True)
    z, zd = rollout(cfg, 1.0 / (n - 1), z0, zd0, goal, f, eps)
    assert rollout_method(n)[0] == "chunked"
    assert _rel(z, z_ref) < tol and _rel(zd, zd_ref) < tol


@pytest.mark.parametrize(
    "method,chunk,n", [("dense", None, 9), ("chunked", 4, 11), ("chunked", 3, 2)]
)
@pytest.mark.parametrize("per_step", [False, True])
def test_gradcheck(method, chunk, n, per_step):
    cfg = DMPConfig(alpha=12.0, tau=1.3)
    inputs = _inputs(n, b=2, z=2, per_step=per_step, grad=True)

    def fn(z0, zd0, goal, f, eps):
        return rollout(cfg, 1.0 / 10, z0, zd0, goal, f, eps, method=method, chunk=chunk)

    assert torch.autograd.gradcheck(fn, inputs)


def test_gradients_equal_the_step_loop_with_recursive_carry():
    cfg = DMPConfig(tau=0.8)
    n = 700
    grads = {}
    for method, chunk in (("steps", None), ("chunked", 2), ("chunked", 32), ("dense", None)):
        inputs = _inputs(n, b=2, z=2, per_step=True, grad=True, seed=4)
        z, zd = rollout(cfg, 1.0 / 300, *inputs, method=method, chunk=chunk)
        (z.square().sum() + zd.sum()).backward()
        grads[(method, chunk)] = [t.grad for t in inputs]
    ref = grads.pop(("steps", None))
    for key, got in grads.items():
        for g_ref, g in zip(ref, got):
            assert _rel(g, g_ref) < 1e-9, key


def test_auto_choice_is_the_documented_one():
    assert DENSE_MAX_STEPS == 100
    assert CHUNK_BY_STEPS == ((300, 16), (None, 32))
    expected = {
        2: ("dense", None),
        100: ("dense", None),
        101: ("chunked", 16),
        300: ("chunked", 16),
        301: ("chunked", 32),
        2000: ("chunked", 32),
        10000: ("chunked", 32),
    }
    for n, choice in expected.items():
        assert rollout_method(n) == choice
    cfg = DMPConfig()
    for n in (60, 150, 500, 2100):
        z0, zd0, goal, f, eps = _inputs(n, b=2, z=2)
        method, chunk = rollout_method(n)
        z_auto, _ = rollout(cfg, 1.0 / 69, z0, zd0, goal, f, eps)
        z_forced, _ = rollout(cfg, 1.0 / 69, z0, zd0, goal, f, eps, method=method, chunk=chunk)
        assert torch.equal(z_auto, z_forced)  # the very same computation
        other = "dense" if method == "chunked" else "chunked"
        z_other, _ = rollout(cfg, 1.0 / 69, z0, zd0, goal, f, eps, method=other)
        assert not torch.equal(z_auto, z_other) and _rel(z_other, z_auto) < 1e-10


def test_caches_are_pure():
    cfg, cfg2 = DMPConfig(), DMPConfig(alpha=9.0, tau=2.0)
    z0, zd0, goal, f, eps = _inputs(400, b=2, z=2)
    first, _ = rollout(cfg, 1.0 / 69, z0, zd0, goal, f, eps, method="chunked", chunk=16)
    with torch.inference_mode():  # a first use under inference mode poisons nothing
        rollout(cfg2, 1.0 / 69, z0, zd0, goal, f, eps, method="chunked", chunk=16)
        rollout(cfg2, 1.0 / 69, z0, zd0, goal, f[:, :100], eps[:, :100], method="dense")
    for n in (50, 400, 120):
        rollout(cfg2, 1.0 / 69, z0, zd0, goal, f[:, : n - 1], eps[:, : n - 1], method="chunked")
    again, _ = rollout(cfg, 1.0 / 69, z0, zd0, goal, f, eps, method="chunked", chunk=16)
    assert torch.equal(first, again)
    inputs = _inputs(101, b=2, z=2, grad=True)
    z, _ = rollout(cfg2, 1.0 / 69, *inputs, method="dense")
    z.sum().backward()
    assert all(t.grad is not None and torch.isfinite(t.grad).all() for t in inputs)
    w_z, _, _ = closed_form.chunk_operators(25.0, 6.25, 1.0, 1.0 / 69, 16, torch.float64, None)
    assert not w_z.requires_grad


def test_bad_method_and_chunk():
    cfg = DMPConfig()
    z0, zd0, goal, f, eps = _inputs(10, b=1, z=1)
    with pytest.raises(ConfigError, match="method"):
        rollout(cfg, 0.1, z0, zd0, goal, f, method="scan")
    for bad in (0, -3, 2.5, True, "8"):
        with pytest.raises(ConfigError, match="chunk"):
            rollout(cfg, 0.1, z0, zd0, goal, f, method="chunked", chunk=bad)
    with pytest.raises(ConfigError, match="method"):
        rollout_positions(cfg, 0.1, z0, zd0, goal, f, method="Dense")
