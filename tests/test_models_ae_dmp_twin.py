"""The AE-DMP twin (VAE-DMP without its noise, an ablation) as a plain nn.Module: the same MLP_w
and latent DMP with a deterministic autoencoder."""

from __future__ import annotations

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import ConfigError
from vaedmp.models.ae_dmp_twin import AEDMPTwin
from vaedmp.models.factory import build_model

pytestmark = pytest.mark.usefixtures("one_thread")

T, D = 30, 4
#: wider networks than tiny.yaml's, for the training test to fit three movement types
TRAINABLE = {"latent_dim": 3, "hidden": 32, "h": 5, "n_basis": 10}


@pytest.fixture
def small_model(tiny_config):
    """``small_model(**keys)``: the twin with the tiny VAE-DMP's sizes on (T, D) data, seed 0."""

    def make(**keys) -> AEDMPTwin:
        torch.manual_seed(0)
        return AEDMPTwin(tiny_config("ae_dmp_twin", n_dims=D, n_steps=T, **keys))

    return make


def test_shapes_and_deterministic_loss(small_model, sinusoids, random_batch):
    m = small_model()
    demos = sinusoids()
    batch = random_batch(demos)
    loss, terms = m.loss(batch)
    loss2, _ = m.loss(batch, c=0.01)  # no noise, no annealing: c plays no role
    torch.testing.assert_close(loss, loss2)
    assert loss.shape == () and torch.isfinite(loss)
    assert set(terms) >= {"se_frame", "se_dmp", "recon_mse"}
    n = demos.shape[0]
    r = m.generate(demos)
    assert r.x.shape == (n, T, D) and r.z.shape == (n, T, m.latent_dim)
    assert m.forcing_weights(demos).shape == (n, m.config.n_basis, m.latent_dim)
    torch.testing.assert_close(m.reconstruct(demos), r.x)


def test_loss_is_the_weighted_sum_of_the_two_paths(small_model, sinusoids, random_batch):
    m = small_model(frame_weight=0.5, dmp_weight=2.0)
    loss, terms = m.loss(random_batch(sinusoids()))
    torch.testing.assert_close(loss.detach(), 0.5 * terms["se_frame"] + 2.0 * terms["se_dmp"])


def test_gradients_reach_encoder_decoder_and_mlp_w(small_model, sinusoids, random_batch):
    m = small_model()
    loss, _ = m.loss(random_batch(sinusoids()))
    loss.backward()
    for name, module in (("encoder", m.encoder), ("decoder", m.decoder), ("mlp_w", m.mlp_w)):
        grads = [p.grad for p in module.parameters()]
        assert all(g is not None for g in grads) and sum(float(g.abs().sum()) for g in grads) > 0, (
            name
        )


def test_generate_equals_step_by_step_rollout(small_model, sinusoids):
    m = small_model(goal_scaling="normalised")
    demos = sinusoids()
    with torch.no_grad():
        r = m.generate(demos)
        z = m.encode(demos)
        z0, g = z[:, 0], z[:, -1]
        scale = core.goal_scale(m.dmp, g, z0)
        phi = core.basis_matrix(torch.arange(T - 1) / (T - 1), m.dmp)
        f = torch.einsum("tk,nkz->ntz", phi, m.forcing_weights(demos)) * scale[:, None]
        ref, _ = core.rollout(m.dmp, m.dt, z0, (z[:, 1] - z0) / m.dt, g, f, reference=True)
    torch.testing.assert_close(r.z, ref, atol=1e-4, rtol=1e-4)


def test_short_training_lowers_the_loss_and_generates_the_demonstrations(
    small_model, sinusoids, random_batch
):
    m = small_model(**TRAINABLE)
    demos = sinusoids()
    gen = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(m.loss(Batch.whole(demos))[0])
    for _ in range(300):
        loss, _ = m.loss(random_batch(demos, gen=gen))
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(m.loss(Batch.whole(demos))[0])
        gen_mse = float(((m.generate(demos).x - demos) ** 2).mean())
    assert after < 0.2 * before
    assert gen_mse < 0.1 * float(demos.var())


def test_family_is_the_twin_not_ref_5(small_model):
    m = small_model()
    assert m.family == "ae_dmp_twin" and hasattr(m, "mlp_w")
    assert type(build_model("ae_dmp_twin", n_dims=D, n_steps=T)) is AEDMPTwin


def test_round_trip_through_build_model(small_model, sinusoids):
    m = small_model(init_velocity="encoder", init_frames=3)
    demos = sinusoids()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.01 * torch.randn_like(p))
    m2 = build_model("ae_dmp_twin", **m.config_dict())
    m2.load_state_dict(m.state_dict())
    with torch.no_grad():
        torch.testing.assert_close(m2.generate(demos).x, m.generate(demos).x, rtol=0, atol=0)


@pytest.mark.parametrize(
    "key, value",
    [
        ("frame_weight", -1.0),
        ("dmp_weight", "x"),
        ("latent_dim", 0),
        ("alpha", 0.0),
        ("init_frames", T + 1),
    ],
)
def test_bad_config_values_raise_config_error_naming_the_key(key, value, tiny_config):
    with pytest.raises(ConfigError) as info:
        tiny_config("ae_dmp_twin", **{"n_dims": D, "n_steps": T, key: value})
    assert info.value.key == key
