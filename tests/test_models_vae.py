"""The plain frame-wise VAE (Fig. 6 comparison): no time, no dynamics."""

from __future__ import annotations

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.models.base import DynamicsModel
from vaedmp.models.factory import build_model
from vaedmp.models.vae import VAE, VAEConfig

T, D = 20, 4


pytestmark = pytest.mark.usefixtures("one_thread")


def demos() -> torch.Tensor:
    """(4, T, D) frames on a 1-D curve embedded in D dims (a 2-D latent space suffices)."""
    s = torch.linspace(0, 1, T)
    x = torch.stack(
        [torch.stack([torch.sin(3 * s + k + d) for d in range(D)], -1) for k in range(4)]
    )
    return x - x.mean(dim=(0, 1))


def small_model(**kw) -> VAE:
    torch.manual_seed(0)
    return VAE(VAEConfig(**{**{"n_dims": D, "n_steps": T, "latent_dim": 2, "hidden": 32}, **kw}))


def test_shapes_and_reconstruct_is_decode_of_encode():
    m = small_model()
    x = demos()
    assert m.encode(x).shape == (4, T, 2)
    assert m.decode(torch.zeros(3, 2)).shape == (3, D)
    torch.testing.assert_close(m.reconstruct(x), m.decode(m.encode(x)))
    loss, terms = m.loss(Batch.whole(x))
    assert loss.shape == () and torch.isfinite(loss)
    assert {"loglik_enc", "kl_z", "recon_mse"} <= set(terms)


def test_has_no_dynamics():
    """The VAE is no DynamicsModel: it has none of the DMP methods, and says so."""
    m = small_model()
    assert m.has_dynamics is False and not isinstance(m, DynamicsModel)
    for name in ("generate", "forcing_weights", "initial_state", "rollout_latent"):
        assert not hasattr(m, name)
    with pytest.raises(VaedmpError, match="no dynamics"):
        raise m._no_dynamics()


def test_gradients_and_annealing():
    m = small_model()
    b = Batch.whole(demos())
    torch.manual_seed(1)
    l_hi, t = m.loss(b, c=1.0)
    torch.manual_seed(1)
    l_lo, _ = m.loss(b, c=0.01)
    k = m.config.encoder_kl
    torch.testing.assert_close(
        l_hi.detach(), -t["loglik_enc"] + k * t["kl_z"], atol=1e-4, rtol=1e-5
    )
    torch.testing.assert_close(
        l_lo.detach(),
        -0.01 * (t["loglik_enc"] + k * t["log_p_z"]) + k * t["log_q_z"],
        atol=1e-4,
        rtol=1e-5,
    )
    l_hi.backward()
    assert all(p.grad is not None for p in m.parameters())


def test_training_lowers_the_loss_and_the_reconstruction_error():
    m = small_model()
    x = demos()
    b = Batch.whole(x)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    with torch.no_grad():
        before = float(((m.reconstruct(x) - x) ** 2).mean())
        torch.manual_seed(2)
        loss_before = float(m.loss(b)[0])
    for _ in range(300):
        loss, _ = m.loss(b)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after = float(((m.reconstruct(x) - x) ** 2).mean())
        torch.manual_seed(2)
        loss_after = float(m.loss(b)[0])
    assert loss_after < loss_before - 1.0
    assert after < 0.3 * before and after < 0.2 * float(x.var())


def test_round_trip_through_build_model():
    m = small_model(learn_dec_sigma=False)
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.01 * torch.randn_like(p))
    m2 = build_model("vae", **m.config_dict())
    m2.load_state_dict(m.state_dict())
    x = demos()
    torch.testing.assert_close(m2.reconstruct(x), m.reconstruct(x), rtol=0, atol=0)


@pytest.mark.parametrize(
    "key, value", [("latent_dim", 0), ("hidden", "200"), ("encoder_kl", -1), ("learn_dec_sigma", 1)]
)
def test_bad_config_values_raise_config_error_naming_the_key(key, value):
    with pytest.raises(ConfigError) as info:
        VAEConfig(**{**{"n_dims": D, "n_steps": T}, key: value})
    assert info.value.key == key
