"""The one rollout contract of every family with dynamics (``DynamicsModel.rollout_latent``).

tau = 1 is the movement ``generate`` produces; tau > 1 traces the same path tau times slower over
``n_steps_for_tau(T, tau)`` steps; the initial velocity is passed as ``initial_state`` gives it
(the demonstration's time base) and never divided by the caller.
"""

from __future__ import annotations

import inspect

import pytest
import torch

from vaedmp.dmp import core
from vaedmp.models.base import DynamicsModel
from vaedmp.models.factory import build_model

pytestmark = pytest.mark.usefixtures("one_thread")

T, D = 30, 4
FAMILIES = ("vae_dmp", "ae_dmp", "ae_dmp_twin", "joint_dmp")


def dynamics_model(family: str, demos: torch.Tensor, tiny_config) -> DynamicsModel:
    """A small model of ``family`` (the tiny config where the family shares its keys)."""
    torch.manual_seed(0)
    if family == "joint_dmp":
        m = build_model(family, n_dims=D, n_steps=T, n_basis=20)
        m.fit_closed_form(demos)
        return m
    keys = vars(tiny_config(family, n_dims=D, n_steps=T))
    m = build_model(family, **keys)
    if family == "ae_dmp":  # its forcing weights start at 0: give the forcing term a shape
        with torch.no_grad():
            m.w.copy_(0.3 * torch.randn(m.w.shape, generator=torch.Generator().manual_seed(1)))
    return m


@pytest.fixture(params=FAMILIES)
def model_and_demos(request, sinusoids, tiny_config):
    demos = sinusoids(T, D).double() if request.param == "joint_dmp" else sinusoids(T, D)
    return dynamics_model(request.param, demos, tiny_config), demos


def test_every_family_has_the_one_rollout_with_tau_1_by_default(model_and_demos):
    m, _ = model_and_demos
    assert isinstance(m, DynamicsModel) and m.has_dynamics
    assert type(m).rollout_latent is DynamicsModel.rollout_latent
    assert inspect.signature(m.rollout_latent).parameters["tau"].default == 1.0


def test_tau_1_is_generate(model_and_demos):
    m, demos = model_and_demos
    with torch.no_grad():
        z0, zd0 = m.initial_state(demos)
        w = m.forcing_weights(demos)
        z = m.rollout_latent(z0, zd0, m.encode(demos[:, -1]), w, T)
        torch.testing.assert_close(z, m.generate(demos).z, atol=1e-5, rtol=1e-5)


def test_tau_2_traces_the_same_path_twice_as_slowly(model_and_demos):
    """Step 2t at tau = 2 is (to the Euler discretisation) step t at tau = 1, with the initial
    velocity as ``initial_state`` gives it: the contract, not the caller, slows it down."""
    m, demos = model_and_demos
    with torch.no_grad():
        z0, zd0 = m.initial_state(demos)
        g = m.encode(demos[:, -1])
        w = m.forcing_weights(demos)
        base = m.rollout_latent(z0, zd0, g, w, T)
        n2 = core.n_steps_for_tau(T, 2.0)
        slow = m.rollout_latent(z0, zd0, g, w, n2, tau=2.0)
        undivided = m.rollout_latent(z0, 2 * zd0, g, w, n2, tau=2.0)  # z_dot0 not divided
    assert slow.shape == (demos.shape[0], n2, m.latent_dim)
    scale = (base - base[:, :1]).abs().max()
    err = (slow[:, ::2] - base).abs().max()
    assert err < 0.15 * scale
    assert err < (slow[:, :T] - base).abs().max()
    assert err < (undivided[:, ::2] - base).abs().max()
