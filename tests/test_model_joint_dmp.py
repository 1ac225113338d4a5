"""The joint-space DMP as a MovementModel (no Lightning)."""

from __future__ import annotations

import io
import math

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    rollout,
    rollout_method,
    scaled_forcing,
)
from vaedmp.dmp.joint import fit_weights, rollout_joint
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.base import Rollout
from vaedmp.models.joint_dmp import JointDMP, JointDMPConfig

T, D = 70, 6


def demos(n=5, seed=0, dtype=torch.float32) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.0, 1.0, T, dtype=torch.float64)[None, :, None]
    y0 = torch.randn(n, 1, D, generator=g, dtype=torch.float64)
    delta = torch.rand(n, 1, D, generator=g, dtype=torch.float64) + 0.5
    bump = torch.randn(n, 1, D, generator=g, dtype=torch.float64) * 0.4
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    y = y0 + delta * min_jerk + bump * torch.sin(math.pi * s) ** 2 * torch.sin(3 * s)
    return y.to(dtype)


def model(**kwargs) -> JointDMP:
    return JointDMP(JointDMPConfig(n_dims=D, n_steps=T, **kwargs))


def test_interface_flags():
    m = model()
    assert m.family == "joint_dmp" and not m.trainable and m.has_dynamics
    assert m.latent_dim == D and not m.fitted


def test_fit_reconstruct_generate():
    y = demos()
    m = model()
    m.fit_closed_form(y)
    assert m.fitted and m.w.shape == (5, 50, D)
    r = m.generate(y)
    assert isinstance(r, Rollout) and r.x.shape == y.shape and torch.equal(r.x, r.z)
    assert torch.equal(m.reconstruct(y), r.x)
    assert float(((r.x - y) ** 2).mean()) < 1e-4


def test_new_demos_are_fitted_on_the_fly():
    m = model(goal_scaling="delta")
    m.fit_closed_form(demos(seed=0))
    new = demos(n=3, seed=9)
    cfg = m.config.dmp_config()
    expected = rollout_joint(fit_weights(new, cfg, 1.0 / (T - 1), 1e-6), cfg)
    assert torch.allclose(m.generate(new).x, expected, atol=1e-6)
    assert m.w.shape[0] == 5  # the stored training fits are untouched


def test_state_dict_round_trip():
    y = demos(dtype=torch.float64)
    m = model(goal_scaling="normalised", basis="phase")
    m.fit_closed_form(y)
    state = m.state_dict()
    fresh = model(goal_scaling="normalised", basis="phase")
    fresh.load_state_dict(state)
    assert fresh.fitted and fresh.w.dtype == torch.float64
    for name in ("w", "y0", "g", "z_dot0", "y0_fit", "g_fit", "demos"):
        assert torch.equal(getattr(fresh, name), getattr(m, name))
    assert torch.equal(fresh.generate(y).x, m.generate(y).x)
    # through a file as a checkpoint would go (weights_only)
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    again = model(goal_scaling="normalised", basis="phase")
    again.load_state_dict(torch.load(buf, weights_only=True))
    assert torch.equal(again.forcing_weights(y), m.forcing_weights(y))


def test_encode_decode_identity():
    m = model()
    x = demos(n=2)
    assert torch.equal(m.encode(x), x) and torch.equal(m.decode(x), x)
    assert m.encode(x) is not x


def test_latent_rollout_matches_generate():
    y = demos()
    m = model(goal_scaling="delta")
    m.fit_closed_form(y)
    z0, zd0 = m.initial_state(y)
    w = m.forcing_weights(y)
    assert w.shape == (5, 50, D)
    z = m.rollout_latent(z0, zd0, y[:, -1], w, T)
    assert torch.allclose(z, m.generate(y).x, atol=1e-5)
    # per-step weights and goals that never change give the same rollout
    z_step = m.rollout_latent(
        z0, zd0, y[:, -1, None].expand(-1, T - 1, -1), w[:, None].expand(-1, T - 1, -1, -1), T
    )
    assert torch.allclose(z_step, z, atol=1e-5)


def test_movement_switching():
    """eq. 23: blend weights and goal from movement A to movement B over steps 20..38."""
    y = demos(n=2, dtype=torch.float64)
    y[1] = y[1] + 2.0  # B well away from A
    m = model()
    m.fit_closed_form(y)
    w = m.forcing_weights(y)  # (2, K, D)
    t = torch.arange(T - 1, dtype=torch.float64)
    eta_b = ((t - 20) / 18).clamp(0, 1)[None, :, None, None]  # (1, T-1, 1, 1)
    w_switch = (1 - eta_b) * w[:1, None] + eta_b * w[1:, None]  # (1, T-1, K, D)
    goal_switch = (1 - eta_b[..., 0]) * y[:1, -1:] + eta_b[..., 0] * y[1:, -1:]  # (1, T-1, D)
    z0, zd0 = m.initial_state(y[:1])
    z = m.rollout_latent(z0, zd0, goal_switch, w_switch, T)
    assert z.shape == (1, T, D)
    # follows A before the switch, ends at B's goal
    assert torch.allclose(z[0, :20], m.generate(y).x[0, :20], atol=1e-8)
    assert float((z[0, -1] - y[1, -1]).abs().max()) < 0.15
    assert float((z[0, -1] - y[0, -1]).abs().min()) > 1.0


def test_loss_is_zero_without_grad():
    y = demos()
    m = model()
    m.fit_closed_form(y)
    loss, terms = m.loss(Batch.whole(y))
    assert float(loss) == 0.0 and not loss.requires_grad
    assert float(terms["recon_mse"]) < 1e-4


@pytest.mark.parametrize(
    "kwargs,key",
    [
        ({"n_dims": 0, "n_steps": 70}, "n_dims"),
        ({"n_dims": 3, "n_steps": 1}, "n_steps"),
        ({"n_dims": 3, "n_steps": 10}, "n_steps"),  # unstable at alpha = 25
        ({"n_dims": 3, "n_steps": 70, "reg": 0.0}, "reg"),
        ({"n_dims": 3, "n_steps": 70, "basis": "rbf"}, "basis"),
        ({"n_dims": 3, "n_steps": 70, "goal_scaling": "x"}, "goal_scaling"),
        ({"n_dims": 3, "n_steps": 70, "alpha": -1.0}, "alpha"),
        ({"n_dims": 3, "n_steps": 70, "n_basis": 0}, "n_basis"),
    ],
)
def test_config_validation(kwargs, key):
    with pytest.raises(ConfigError) as err:
        JointDMPConfig(**kwargs)
    assert err.value.key == key


def test_short_movement_with_small_alpha_is_allowed():
    cfg = JointDMPConfig(n_dims=2, n_steps=10, alpha=8.0)
    assert cfg.dmp_config() == DMPConfig(alpha=8.0)


def test_bad_demos_shape():
    m = model()
    with pytest.raises(DataError):
        m.fit_closed_form(torch.zeros(2, T, D + 1))
    with pytest.raises(DataError):
        m.generate(torch.zeros(2, T + 1, D))


@pytest.mark.parametrize("n_steps", [70, 1200])  # dense, and chunked (a 1 kHz recording)
def test_generate_equals_the_step_loop(n_steps):
    """The model's closed-form rollout is the plain loop of eq. (8) driven by its fit."""
    s = torch.linspace(0.0, 1.0, n_steps, dtype=torch.float64)[None, :, None]
    y = torch.sin(2.0 * s + torch.arange(3, dtype=torch.float64)) + s**2  # (1, T, 3)
    m = JointDMP(JointDMPConfig(n_dims=3, n_steps=n_steps, goal_scaling="delta"))
    m.fit_closed_form(y)
    assert rollout_method(n_steps)[0] == ("dense" if n_steps <= 100 else "chunked")
    z0, zd0 = m.initial_state(y)
    phi = basis_matrix(canonical_time(n_steps - 1, n_steps, dtype=torch.float64), m.dmp)
    f = scaled_forcing(m.dmp, phi, m.forcing_weights(y), y[:, -1], z0)
    z_ref, _ = rollout(m.dmp, m.dt, z0, zd0, y[:, -1], f, method="steps")
    z = m.generate(y).x
    assert float((z - z_ref).abs().max()) < 1e-9
    assert float(((z - y) ** 2).mean()) < 1e-4
