"""Properties of the joint-space DMP baseline (vaedmp.dmp.joint)."""

from __future__ import annotations

import math

import pytest
import torch

from vaedmp.dmp.core import DMPConfig, basis_matrix, canonical_time, goal_scale, rollout
from vaedmp.dmp.joint import fit_weights, forcing_target, rollout_joint
from vaedmp.errors import ConfigError, DataError


def smooth_demos(n=6, t=70, d=7, seed=0, dtype=torch.float64) -> torch.Tensor:
    """(N, T, D) smooth multi-joint trajectories: sums of two sines with random phases."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.0, 1.0, t, dtype=dtype)[None, :, None]
    amp = torch.rand(n, 2, 1, d, generator=g, dtype=dtype) + 0.2
    freq = torch.rand(n, 2, 1, d, generator=g, dtype=dtype) * 2.0 + 0.3
    phase = torch.rand(n, 2, 1, d, generator=g, dtype=dtype) * 2 * math.pi
    return (amp * torch.sin(2 * math.pi * freq * s + phase)).sum(1)


def reaching_demos(n=6, t=70, d=7, seed=0, dtype=torch.float64) -> torch.Tensor:
    """(N, T, D) point-to-point movements from rest to rest: minimum jerk from y0 to g
    (|g - y0| in [0.5, 1.5]) plus a bump that vanishes with its slope at both ends."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.0, 1.0, t, dtype=dtype)[None, :, None]
    y0 = torch.randn(n, 1, d, generator=g, dtype=dtype)
    sign = torch.randint(0, 2, (n, 1, d), generator=g).to(dtype) * 2 - 1
    delta = sign * (0.5 + torch.rand(n, 1, d, generator=g, dtype=dtype))
    bump = torch.randn(n, 1, d, generator=g, dtype=dtype) * 0.5
    freq = torch.rand(n, 1, d, generator=g, dtype=dtype) * 2.0
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    return (
        y0
        + delta * min_jerk
        + bump * torch.sin(math.pi * s) ** 3 * torch.cos(2 * math.pi * freq * s)
    )


def mse(a, b) -> float:
    return float(((a - b) ** 2).mean())


def test_forcing_target_reproduces_demo_exactly():
    y = smooth_demos()
    cfg = DMPConfig()
    dt = 1.0 / 69
    f = forcing_target(y, cfg, dt)
    z, _ = rollout(cfg, dt, y[:, 0], (y[:, 1] - y[:, 0]) / dt, y[:, -1], f)
    assert float((z - y).abs().max()) < 1e-9


@pytest.mark.parametrize("basis", ["time", "phase"])
@pytest.mark.parametrize("goal_scaling", ["none", "delta", "normalised"])
def test_fit_reproduces_smooth_demo(basis, goal_scaling):
    # 'delta' needs joints that move from start to goal: with |g - y0| -> 0 the ridge term
    # wins over the vanishing design matrix (bounded weights, see the test further down)
    y = reaching_demos() if goal_scaling == "delta" else smooth_demos()
    cfg = DMPConfig(n_basis=50, basis=basis, goal_scaling=goal_scaling)
    fit = fit_weights(y, cfg)
    assert fit.w.shape == (6, 50, 7) and fit.n_steps == 70
    z = rollout_joint(fit, cfg)
    assert z.shape == y.shape
    assert mse(z, y) < 1e-4
    assert torch.allclose(z[:, 0], y[:, 0])


def test_fit_reproduces_real_clips():
    deepmimic = pytest.importorskip("vaedmp.data.deepmimic")
    demos = deepmimic.load_deepmimic(n_steps=70)
    y = torch.as_tensor(demos.values)  # radians
    cfg = DMPConfig(n_basis=50)
    z = rollout_joint(fit_weights(y, cfg), cfg)
    per_demo = ((z - y) ** 2).mean(dim=(1, 2))
    assert float(per_demo.max()) < 1e-4  # rad^2, every clip
    assert mse(z, y) < 1e-4


def test_fewer_basis_functions_fit_worse():
    y = smooth_demos(seed=4)
    cfg5, cfg50 = DMPConfig(n_basis=5), DMPConfig(n_basis=50)
    e5 = mse(rollout_joint(fit_weights(y, cfg5), cfg5), y)
    e50 = mse(rollout_joint(fit_weights(y, cfg50), cfg50), y)
    assert e50 < e5 / 10


@pytest.mark.parametrize("goal_scaling", ["none", "delta", "normalised"])
def test_new_goal_is_reached(goal_scaling):
    y = reaching_demos(seed=1)
    cfg = DMPConfig(goal_scaling=goal_scaling)
    fit = fit_weights(y, cfg)
    goal = y[:, -1] + torch.linspace(-0.5, 0.8, 7, dtype=y.dtype)
    z = rollout_joint(fit, cfg, goal=goal, n_steps=100)  # a settling time after s = 1
    span = float((y.max(1).values - y.min(1).values).max())
    assert float((z[:, -1] - goal).abs().max()) < 0.02 * span
    z70 = rollout_joint(fit, cfg, goal=goal)
    assert float((z70[:, -1] - goal).abs().max()) < 0.1 * span


def test_delta_scaling_mirrors_for_mirrored_goal():
    y = reaching_demos(seed=2)
    cfg = DMPConfig(goal_scaling="delta")
    fit = fit_weights(y, cfg)
    z = rollout_joint(fit, cfg)
    mirrored_goal = 2 * fit.y0 - fit.g
    z_m = rollout_joint(fit, cfg, goal=mirrored_goal)
    y0 = fit.y0[:, None]
    assert float(((z_m - y0) + (z - y0)).abs().max()) < 1e-8
    # a scaled goal scales the movement, a shifted start shifts it
    z_s = rollout_joint(fit, cfg, goal=fit.y0 + 0.5 * (fit.g - fit.y0))
    assert float(((z_s - y0) - 0.5 * (z - y0)).abs().max()) < 1e-8
    shift = torch.full_like(fit.y0, 0.3)
    z_t = rollout_joint(fit, cfg, goal=fit.g + shift, start=fit.y0 + shift)
    assert float((z_t - shift[:, None] - z).abs().max()) < 1e-8


def test_none_scaling_does_not_mirror():
    y = smooth_demos(seed=2)
    cfg = DMPConfig(goal_scaling="none")
    fit = fit_weights(y, cfg)
    z = rollout_joint(fit, cfg)
    z_m = rollout_joint(fit, cfg, goal=2 * fit.y0 - fit.g)
    y0 = fit.y0[:, None]
    assert float(((z_m - y0) + (z - y0)).abs().max()) > 0.1


def test_tau_two_doubles_duration():
    y = smooth_demos(seed=3)
    cfg = DMPConfig()
    fit = fit_weights(y, cfg)
    z1 = rollout_joint(fit, cfg)
    z2 = rollout_joint(fit, cfg, tau=2.0)
    assert z2.shape == (6, 139, 7)
    span = float((y.max(1).values - y.min(1).values).max())
    assert float((z2[:, ::2] - z1).abs().max()) < 0.03 * span
    assert float((z2[:, -1] - y[:, -1]).abs().max()) < 0.03 * span
    cfg2 = DMPConfig(tau=2.0)  # cfg.tau is the default time constant of the rollout
    assert torch.allclose(rollout_joint(fit, cfg2), z2)


def test_batched_fit_equals_per_column_fit():
    y = smooth_demos(n=4, d=5, seed=5)
    for goal_scaling in ("none", "delta", "normalised"):
        cfg = DMPConfig(n_basis=20, goal_scaling=goal_scaling)
        fit = fit_weights(y, cfg)
        for n in range(4):
            for d in range(5):
                single = fit_weights(y[n : n + 1, :, d : d + 1], cfg)
                assert torch.allclose(single.w[0, :, 0], fit.w[n, :, d], rtol=1e-9, atol=1e-9)


def test_weights_bounded_when_joint_returns_to_start():
    """DATA-NOTES §4: g_fit == y0_fit. With the scale in the design matrix w stays bounded."""
    t = torch.linspace(0, 1, 70, dtype=torch.float64)
    y = torch.stack([torch.sin(math.pi * t), torch.sin(2 * math.pi * t) * 0.5], -1)[None]
    y[0, -1] = y[0, 0]  # both joints end exactly where they started
    for goal_scaling in ("delta", "normalised"):
        cfg = DMPConfig(goal_scaling=goal_scaling)
        fit = fit_weights(y, cfg)
        assert torch.isfinite(fit.w).all()
        z = rollout_joint(fit, cfg)
        assert torch.isfinite(z).all()
    # with goal scaling 'none' the same movement is reproduced
    cfg = DMPConfig()
    assert mse(rollout_joint(fit_weights(y, cfg), cfg), y) < 1e-4


def test_float32_fit():
    y = smooth_demos().float()
    cfg = DMPConfig()
    fit = fit_weights(y, cfg)
    assert fit.w.dtype == torch.float32
    assert mse(rollout_joint(fit, cfg), y) < 1e-4


def test_bad_input():
    cfg = DMPConfig()
    with pytest.raises(DataError):
        fit_weights(torch.zeros(3, 70), cfg)
    with pytest.raises(DataError):
        fit_weights(torch.full((1, 70, 2), float("nan")), cfg)
    with pytest.raises(ConfigError):
        fit_weights(smooth_demos(), cfg, reg=0.0)
    fit = fit_weights(smooth_demos(), cfg)
    with pytest.raises(DataError):
        rollout_joint(fit, cfg, goal=torch.zeros(2, 7))
    with pytest.raises(ConfigError):
        rollout_joint(fit, cfg, tau=-1.0)


@pytest.mark.parametrize("goal_scaling", ["none", "delta", "normalised"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_cached_linear_fit_equals_direct_ridge_solve(goal_scaling, dtype):
    """The cached composition of target and solve = the ridge normal equations of eq. (5)."""
    y = reaching_demos(n=3, d=4, seed=6, dtype=dtype)
    cfg = DMPConfig(n_basis=30, goal_scaling=goal_scaling)
    reg, dt = 1e-5, 1.0 / 69
    fit = fit_weights(y, cfg, reg=reg)
    y64 = y.to(torch.float64)
    f = forcing_target(y64, cfg, dt)  # (N, T-1, D)
    phi = basis_matrix(canonical_time(69, 70, dtype=torch.float64), cfg)  # (T-1, K)
    scale = goal_scale(cfg, y64[:, -1], y64[:, 0])  # (N, D)
    tol = 1e-8 if dtype == torch.float64 else 1e-4
    for n in range(3):
        for d in range(4):
            a = scale[n, d] * phi  # the design matrix of column (n, d)
            lhs = a.T @ a + reg * torch.eye(30, dtype=torch.float64)
            w = torch.linalg.solve(lhs, a.T @ f[n, :, d])
            err = (fit.w[n, :, d].to(torch.float64) - w).abs().max() / w.abs().max()
            assert float(err) < tol
    assert fit.w.dtype == dtype


def test_fit_operators_are_keyed_purely():
    y = smooth_demos(n=2, d=3, seed=8)
    cfg = DMPConfig(n_basis=20)
    first = fit_weights(y, cfg).w
    fit_weights(y, DMPConfig(n_basis=20, alpha=10.0), dt=0.02, reg=1e-3)  # other keys between
    fit_weights(smooth_demos(n=2, t=50, d=3), cfg)
    with torch.inference_mode():
        fit_weights(y, DMPConfig(n_basis=20, basis="phase"))
    assert torch.equal(fit_weights(y, cfg).w, first)
    assert not torch.equal(fit_weights(y, cfg, reg=1e-2).w, first)  # reg is part of the key


def test_huge_finite_values_are_not_called_nan():
    y = smooth_demos(n=2, d=2) * 1e307  # the sum overflows, the values are finite
    fit = fit_weights(y, DMPConfig())  # no DataError
    assert fit.w.shape == (2, 50, 2)
    y[1, 5, 1] = float("inf")
    with pytest.raises(DataError, match="NaN/inf"):
        fit_weights(y, DMPConfig())
