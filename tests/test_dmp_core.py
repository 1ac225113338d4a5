"""Properties of the pure DMP core (vaedmp.dmp.core)."""

from __future__ import annotations

import math

import pytest
import torch

from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    control_input,
    forcing,
    goal_scale,
    matrix_powers,
    n_steps_for_tau,
    rollout,
    rollout_linear,
    rollout_operator,
    spectral_radius,
    transition_matrix,
)
from vaedmp.errors import ConfigError

DT = 1.0 / 69  # a 70-step demonstration of normalised duration 1


def _rel(a: torch.Tensor, b: torch.Tensor) -> float:
    return float((a - b).abs().max() / b.abs().max().clamp(min=1e-12))


def _case(b=8, z=5, n=70, k=50, dtype=torch.float64, seed=0, noise=False, cfg=None):
    g = torch.Generator().manual_seed(seed)
    cfg = cfg or DMPConfig(n_basis=k)
    z0 = torch.randn(b, z, generator=g, dtype=dtype)
    zd0 = torch.randn(b, z, generator=g, dtype=dtype)
    goal = torch.randn(b, z, generator=g, dtype=dtype)
    w = 50.0 * torch.randn(b, k, z, generator=g, dtype=dtype)
    phi = basis_matrix(canonical_time(n - 1, 70, cfg.tau, dtype=dtype), cfg)
    f = forcing(phi, w)
    eps = 10.0 * torch.randn(b, n - 1, z, generator=g, dtype=dtype) if noise else None
    return cfg, z0, zd0, goal, w, f, eps


@pytest.mark.parametrize("n", [10, 70])
@pytest.mark.parametrize("noise", [False, True])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
@pytest.mark.parametrize("alpha,tau", [(25.0, 1.0), (10.0, 1.0), (25.0, 2.0), (48.0, 0.8)])
def test_closed_form_equals_step_loop(n, noise, dtype, alpha, tau):
    cfg = DMPConfig(alpha=alpha, tau=tau, n_basis=20)
    cfg, z0, zd0, goal, _, f, eps = _case(n=n, k=20, dtype=dtype, noise=noise, cfg=cfg)
    z, zd = rollout(cfg, DT, z0, zd0, goal, f, eps)
    z_ref, zd_ref = rollout(cfg, DT, z0, zd0, goal, f, eps, reference=True)
    assert z.shape == z_ref.shape == (8, n, 5) and z.dtype == dtype
    assert _rel(z, z_ref) < 1e-5
    assert _rel(zd, zd_ref) < 1e-5
    assert torch.equal(z[:, 0], z0) or _rel(z[:, 0], z0) < 1e-6


def test_closed_form_equals_general_linear_solution():
    cfg, z0, zd0, goal, _, f, eps = _case(n=30, noise=True)
    a = transition_matrix(cfg, DT, dtype=torch.float64)
    s = rollout_linear(a, torch.stack([z0, zd0], -1), control_input(cfg, DT, goal, f, eps))
    z, zd = rollout(cfg, DT, z0, zd0, goal, f, eps)
    assert _rel(z, s[..., 0]) < 1e-10 and _rel(zd, s[..., 1]) < 1e-10


def test_per_step_goal_matches_step_loop_and_constant_goal():
    cfg, z0, zd0, goal, _, f, _ = _case(n=40)
    per_step = goal[:, None].expand(-1, 39, -1)
    z_const, _ = rollout(cfg, DT, z0, zd0, goal, f)
    z_step, _ = rollout(cfg, DT, z0, zd0, per_step, f)
    assert _rel(z_step, z_const) < 1e-12
    switching = torch.cat([per_step[:, :20], -per_step[:, 20:]], dim=1)
    z, _ = rollout(cfg, DT, z0, zd0, switching, f)
    z_ref, _ = rollout(cfg, DT, z0, zd0, switching, f, reference=True)
    assert _rel(z, z_ref) < 1e-10
    assert _rel(z, z_const) > 1e-2  # the switch matters


def test_per_step_weights_forcing():
    g = torch.Generator().manual_seed(3)
    phi = torch.rand(9, 4, generator=g)
    w = torch.randn(2, 4, 3, generator=g)
    f_const = forcing(phi, w)
    f_step = forcing(phi, w[:, None].expand(-1, 9, -1, -1))
    assert torch.allclose(f_const, f_step, atol=1e-6)
    assert torch.allclose(forcing(phi[None].expand(2, -1, -1), w), f_const, atol=1e-6)


def test_matrix_powers():
    a = torch.tensor([[0.9, 0.1], [-0.3, 0.7]], dtype=torch.float64)
    p = matrix_powers(a, 13)
    assert p.shape == (13, 2, 2)
    for j in (0, 1, 5, 12):
        assert torch.allclose(p[j], torch.linalg.matrix_power(a, j), atol=1e-12)


def test_operator_cache_is_pure_and_safe():
    cfg = DMPConfig()
    free, forced = rollout_operator(cfg, DT, 12, dtype=torch.float64)
    forced.zero_()  # a returned copy: the cache is untouched
    cfg2, z0, zd0, goal, _, f, _ = _case(n=12)
    z, _ = rollout(cfg2, DT, z0, zd0, goal, f)
    assert _rel(z, rollout(cfg2, DT, z0, zd0, goal, f, reference=True)[0]) < 1e-10
    # a first call under inference mode must not poison later autograd calls
    cfg3 = DMPConfig(alpha=17.0)
    with torch.inference_mode():
        rollout(cfg3, DT, z0, zd0, goal, f)
    z0g = z0.clone().requires_grad_(True)
    rollout(cfg3, DT, z0g, zd0, goal, f)[0].sum().backward()
    assert z0g.grad is not None and torch.isfinite(z0g.grad).all()
    assert free.shape == (2, 2, 12) and forced.shape == (2, 12, 11)


def test_gradients_flow_gradcheck():
    cfg = DMPConfig(n_basis=4, goal_scaling="delta")
    g = torch.Generator().manual_seed(1)
    n = 8
    phi = basis_matrix(canonical_time(n - 1, n, dtype=torch.float64), cfg)
    z0 = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    zd0 = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    goal = torch.randn(2, 3, generator=g, dtype=torch.float64, requires_grad=True)
    w = torch.randn(2, 4, 3, generator=g, dtype=torch.float64, requires_grad=True)

    def fn(w, goal, z0, zd0):
        f = goal_scale(cfg, goal, z0)[:, None] * forcing(phi, w)
        z, zd = rollout(cfg, 1.0 / 20, z0, zd0, goal, f)
        return z, zd

    assert torch.autograd.gradcheck(fn, (w, goal, z0, zd0))
    z, _ = fn(w, goal, z0, zd0)
    z[:, -1].sum().backward()
    for t in (w, goal, z0, zd0):
        assert t.grad is not None and t.grad.abs().sum() > 0


@pytest.mark.parametrize("basis", ["time", "phase"])
def test_basis_rows(basis):
    cfg = DMPConfig(n_basis=12, basis=basis)
    s = canonical_time(70, 70, dtype=torch.float64)
    phi = basis_matrix(s, cfg)
    assert phi.shape == (70, 12) and (phi >= 0).all()
    if basis == "time":
        assert torch.allclose(phi.sum(-1), torch.ones(70, dtype=torch.float64), atol=1e-12)
        # beyond the nominal end the forcing fades out instead of holding the last weight
        late = basis_matrix(torch.tensor([1.0, 1.2, 1.5], dtype=torch.float64), cfg).sum(-1)
        assert late[0] == pytest.approx(1.0) and late[1] < 0.2 and late[2] < 1e-6
    else:
        x = torch.exp(-cfg.alpha_x * s)
        assert torch.allclose(phi.sum(-1), x, atol=1e-12)  # gated by the phase
        assert float(x[-1]) == pytest.approx(0.01, rel=1e-9)


def test_goal_reached_without_forcing():
    cfg = DMPConfig()
    z0 = torch.tensor([[1.0, -2.0, 0.3]], dtype=torch.float64)
    goal = torch.tensor([[-0.5, 0.7, 0.3]], dtype=torch.float64)
    f = torch.zeros(1, 69, 3, dtype=torch.float64)
    z, zd = rollout(cfg, DT, z0, torch.zeros_like(z0), goal, f)
    err = (z[:, -1] - goal).abs().max() / (z0 - goal).abs().max()
    assert err < 1e-3
    assert zd[:, -1].abs().max() < 1e-2


def _final_error(alpha_x: float) -> float:
    cfg = DMPConfig(basis="phase", alpha_x=alpha_x, n_basis=20)
    g = torch.Generator().manual_seed(5)
    n = 70
    w = 200.0 * torch.randn(16, 20, 3, generator=g, dtype=torch.float64)
    phi = basis_matrix(canonical_time(n - 1, n, dtype=torch.float64), cfg)
    z0 = torch.zeros(16, 3, dtype=torch.float64)
    goal = torch.ones(16, 3, dtype=torch.float64)
    z, _ = rollout(cfg, DT, z0, torch.zeros_like(z0), goal, forcing(phi, w))
    return float((z[:, -1] - goal).abs().mean())


def test_phase_gating_reaches_goal_and_alpha_x_one_misses_it():
    gated = _final_error(-math.log(0.01))
    ungated = _final_error(1.0)  # phase still ~0.37 at the nominal end (DATA-NOTES pitfall)
    assert gated < 0.05
    assert ungated > 5 * gated


def test_goal_scale_values():
    g = torch.tensor([[2.0, -1.0, 0.5]])
    y0 = torch.tensor([[1.0, 1.0, 0.5]])
    g_fit = torch.tensor([[3.0, 0.0, 0.5]])
    y_fit = torch.tensor([[1.0, 1.0, 0.5]])
    none = goal_scale(DMPConfig(goal_scaling="none"), g, y0, g_fit, y_fit)
    delta = goal_scale(DMPConfig(goal_scaling="delta"), g, y0, g_fit, y_fit)
    eta = 1e-3
    norm = goal_scale(DMPConfig(goal_scaling="normalised", eta=eta), g, y0, g_fit, y_fit)
    assert torch.equal(none, torch.ones(1, 3))
    assert torch.allclose(delta, g - y0)
    assert torch.allclose(norm, (g - y0) / ((g_fit - y_fit).abs() + eta))
    # at the fitted goal, 'normalised' is sign(g - y0) up to eta
    at_fit = goal_scale(DMPConfig(goal_scaling="normalised"), g_fit, y_fit)
    assert torch.allclose(at_fit, torch.tensor([[2 / 2.001, -1 / 1.001, 0.0]]))


def test_normalised_bounded_where_delta_fit_explodes():
    """DATA-NOTES §4: a joint that barely moves in the demonstration (g_fit ~ y0_fit)."""
    f_target = torch.tensor([[3.0]])  # forcing the demonstration needs
    new_goal, y0 = torch.tensor([[0.5]]), torch.tensor([[0.0]])
    eta = 1e-3
    weights_delta, scales_norm = [], []
    for d_fit in (1e-2, 1e-5, 1e-8, 0.0):
        g_fit, y_fit = torch.tensor([[d_fit]]), torch.tensor([[0.0]])
        s_fit = goal_scale(DMPConfig(goal_scaling="delta"), g_fit, y_fit)
        with torch.no_grad():
            weights_delta.append(float((f_target / s_fit).abs()))  # w = f / (g_fit - y0_fit)
        cfg_n = DMPConfig(goal_scaling="normalised", eta=eta)
        s_new = goal_scale(cfg_n, new_goal, y0, g_fit, y_fit)
        scales_norm.append(float(s_new.abs()))
        assert torch.isfinite(s_new).all()
    assert weights_delta[2] > 1e8 and math.isinf(weights_delta[3])  # explodes
    assert max(scales_norm) <= 0.5 / eta + 1e-6  # bounded by |g - y0| / eta


def test_n_steps_for_tau():
    assert n_steps_for_tau(70, 1.0) == 70
    assert n_steps_for_tau(70, 2.0) == 139
    assert n_steps_for_tau(11, 0.5) == 6
    for n, tau in [(70, 2.0), (76, 3.0), (11, 0.5)]:
        m = n_steps_for_tau(n, tau)
        s = canonical_time(m, n, tau)
        assert float(s[-1]) == pytest.approx(1.0)  # the last step lands on s = 1
    with pytest.raises(ConfigError):
        n_steps_for_tau(70, 0.0)
    with pytest.raises(ConfigError):
        n_steps_for_tau(0, 1.0)


@pytest.mark.parametrize("basis", ["time", "phase"])
def test_tau_two_traces_the_same_path(basis):
    cfg1 = DMPConfig(n_basis=15, basis=basis)
    cfg2 = DMPConfig(n_basis=15, basis=basis, tau=2.0)
    n = 70
    m = n_steps_for_tau(n, 2.0)
    g = torch.Generator().manual_seed(7)
    w = 30.0 * torch.randn(4, 15, 2, generator=g, dtype=torch.float64)
    z0 = torch.zeros(4, 2, dtype=torch.float64)
    zd0 = torch.randn(4, 2, generator=g, dtype=torch.float64)
    goal = torch.randn(4, 2, generator=g, dtype=torch.float64)
    f1 = forcing(basis_matrix(canonical_time(n - 1, n, 1.0, dtype=torch.float64), cfg1), w)
    f2 = forcing(basis_matrix(canonical_time(m - 1, n, 2.0, dtype=torch.float64), cfg2), w)
    z1, _ = rollout(cfg1, DT, z0, zd0, goal, f1)
    z2, _ = rollout(cfg2, DT, z0, zd0 / 2.0, goal, f2)
    assert z2.shape[1] == 2 * (n - 1) + 1
    span = float((z1.max(1).values - z1.min(1).values).max())
    assert float((z2[:, ::2] - z1).abs().max()) < 0.05 * span  # same path, twice as slow
    # and clearly not the same at the same step index
    assert float((z2[:, :n] - z1).abs().max()) > 0.1 * span


def test_stability():
    cfg = DMPConfig()
    assert spectral_radius(cfg, 1.0 / 69) < 1.0
    assert spectral_radius(cfg, 1.0 / 9) > 1.0  # 10 steps over duration 1 at alpha = 25
    assert spectral_radius(DMPConfig(tau=4.0), 1.0 / 9) < 1.0


@pytest.mark.parametrize(
    "kwargs",
    [
        {"alpha": 0.0},
        {"beta": -1.0},
        {"tau": 0.0},
        {"n_basis": 0},
        {"n_basis": 2.5},
        {"basis": "rbf"},
        {"width": 0.0},
        {"goal_scaling": "scale"},
        {"eta": 0.0},
    ],
)
def test_config_validation(kwargs):
    with pytest.raises(ConfigError) as err:
        DMPConfig(**kwargs)
    assert next(iter(kwargs)) in str(err.value)
