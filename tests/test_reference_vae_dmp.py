"""The benchmarks' independent plain-torch VAE-DMP gives the project model's loss and gradients.

``benchmarks/reference_vae_dmp.py`` is the yardstick of the training benchmarks (the project's
step time is measured against it), so it must compute the same thing: the same loss of eq. (21)
on the same batch, weights and noise draws, to float tolerance.
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from reference_vae_dmp import ReferenceVAEDMP

from vaedmp.data.batch import Batch
from vaedmp.models.factory import build_model

D, T, Z, L, B = 8, 20, 3, 6, 12
SIZES = {"hidden": 16, "noise_hidden": 16, "h": 3, "n_basis": 6}


def make_pair(seed: int = 0):
    torch.manual_seed(seed)
    model = build_model("vae_dmp", n_dims=D, n_steps=T, latent_dim=Z, **SIZES)
    with torch.no_grad():  # move off the initialisation (the residual g starts near identity)
        for p in model.parameters():
            p.add_(0.05 * torch.randn_like(p))
    ref = ReferenceVAEDMP(n_dims=D, n_steps=T, latent=Z, hidden=16, h=3, n_basis=6)
    ref.load_project_state(model.state_dict())
    return model, ref


def make_batch(seed: int = 1) -> Batch:
    g = torch.Generator().manual_seed(seed)
    demos = torch.cumsum(0.1 * torch.randn(5, T, D, generator=g), dim=1)  # (N, T, D)
    index = torch.randint(0, 5, (B,), generator=g)
    t0 = torch.randint(0, T - L + 1, (B,), generator=g)
    t = t0[:, None] + torch.arange(L)
    demo = demos[index]
    x = demo[torch.arange(B)[:, None], t]
    return Batch(x, t, demo[:, 0], demo[:, -1], demo, index, index)


@pytest.mark.parametrize("c", [0.01, 0.6, 1.0])
def test_reference_loss_and_gradients_equal_the_project_model(c):
    model, ref = make_pair()
    batch = make_batch()
    noise = model.draw_noise(batch)
    loss, _ = model.loss(batch, c, noise=noise)
    ref_loss = ref.loss(batch.x, batch.t, batch.demo, batch.demo_index, noise["z"], noise["eps"], c)
    torch.testing.assert_close(ref_loss, loss, rtol=1e-5, atol=1e-5)
    loss.backward()
    ref_loss.backward()
    grads = {n: p.grad for n, p in model.named_parameters()}
    torch.testing.assert_close(ref.noise_net.inp.weight.grad, grads["noise_net.trunk.0.weight"])
    torch.testing.assert_close(ref.g2.weight.grad, grads["mlp_w.g2.weight"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ref.w_eps.grad, grads["w_eps"], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(ref.encoder.inp.weight.grad, grads["encoder.trunk.0.weight"])


def test_the_reference_sees_a_change_of_the_noise_and_of_the_weights():
    # the equality above is not an accident of a loss insensitive to its inputs
    model, ref = make_pair()
    batch = make_batch()
    noise = model.draw_noise(batch)
    args = (batch.x, batch.t, batch.demo, batch.demo_index)
    base = ref.loss(*args, noise["z"], noise["eps"], 1.0)
    moved = ref.loss(*args, noise["z"], noise["eps"] + 0.5, 1.0)
    assert not torch.isclose(base, moved, rtol=1e-4)
    other, _ = make_pair(seed=3)
    ref.load_project_state(other.state_dict())
    assert not torch.isclose(base, ref.loss(*args, noise["z"], noise["eps"], 1.0), rtol=1e-4)


def test_loading_weights_of_another_family_names_what_is_missing():
    model = build_model("ae_dmp_twin", n_dims=D, n_steps=T, latent_dim=Z, hidden=16, h=3, n_basis=6)
    ref = ReferenceVAEDMP(n_dims=D, n_steps=T, latent=Z, hidden=16, h=3, n_basis=6)
    with pytest.raises(KeyError, match="encoder"):
        ref.load_project_state(model.state_dict())
