"""AE-DMP (ref. [5]) as a plain nn.Module: a denoising deep autoencoder with one movement's DMP
in its feature layer, trained as one network; no MLP_w, no noise model."""

from __future__ import annotations

import math

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.ae_dmp import AEDMP, AEDMPConfig
from vaedmp.models.ae_dmp_twin import AEDMPTwin
from vaedmp.models.factory import build_model, config_keys

pytestmark = pytest.mark.usefixtures("one_thread")

T, D, K, Z = 30, 4, 10, 3
SMALL = {"n_dims": D, "n_steps": T, "latent_dim": Z, "hidden": 32, "hidden2": 16, "n_basis": K}


def one_movement() -> torch.Tensor:
    """(4, T, D) zero-mean smooth demonstrations of ONE movement type (small phase and amplitude
    changes between them): what one AE-DMP [5] represents."""
    s = torch.linspace(0, 1, T)
    demos = []
    for j in range(4):
        amp = 1.0 + 0.1 * (j - 1.5)
        dims = [amp * torch.sin(2 * math.pi * s + 0.15 * j + d) * (0.5 + 0.2 * d) for d in range(D)]
        demos.append(torch.stack(dims, -1))
    x = torch.stack(demos)
    return x - x.mean(dim=(0, 1))


def small_model(seed: int = 0, **kw) -> AEDMP:
    torch.manual_seed(seed)
    return AEDMP(AEDMPConfig(**{**SMALL, **kw}))


def with_random_w(m: AEDMP, seed: int = 1) -> AEDMP:
    """The forcing weights start at 0; give them values so that the DMP's forcing term shows."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        m.w.copy_(0.3 * torch.randn(m.w.shape, generator=g))
    return m


def grad_sum(module: torch.nn.Module) -> float:
    grads = [p.grad for p in module.parameters()]
    assert all(g is not None for g in grads)
    return sum(float(g.abs().sum()) for g in grads)


@torch.no_grad()
def test_shapes_terms_and_interface(random_batch):
    m = small_model().eval()
    demos = one_movement()
    loss, terms = m.loss(random_batch(demos, b=16))
    loss2, _ = m.loss(random_batch(demos, b=16), c=0.01)  # c plays no role (no noise to anneal)
    assert loss.shape == () and torch.isfinite(loss)
    assert set(terms) >= {"se_frame", "se_dmp", "sparsity_penalty", "recon_mse"}
    assert torch.isfinite(loss2)
    n = demos.shape[0]
    r = m.generate(demos)
    assert r.x.shape == (n, T, D) and r.z.shape == (n, T, Z)
    assert m.forcing_weights(demos).shape == (n, K, Z)
    torch.testing.assert_close(m.reconstruct(demos), r.x, rtol=0, atol=0)
    assert m.latent_dim == Z and m.family == "ae_dmp"


def test_deep_autoencoder_layers():
    m = small_model()
    widths = [layer.out_features for layer in m.encoder.net if isinstance(layer, torch.nn.Linear)]
    assert widths == [32, 16, Z]
    widths = [layer.out_features for layer in m.decoder.net if isinstance(layer, torch.nn.Linear)]
    assert widths == [16, 32, D]


# ---------------------------------------------------------------------------- denoising
@torch.no_grad()
def test_corruption_only_at_training_time(random_batch):
    demos = one_movement()
    batch = random_batch(demos, b=16, gen=torch.Generator().manual_seed(0))
    m = with_random_w(small_model(corruption=0.2))
    m.train()
    torch.manual_seed(1)
    loss_a, terms_a = m.loss(batch)
    torch.manual_seed(2)
    loss_b, _ = m.loss(batch)
    torch.manual_seed(1)
    loss_a2, _ = m.loss(batch)
    assert float(loss_a) != float(loss_b)  # a fresh corruption on every call
    assert float(loss_a) == float(loss_a2)  # ... drawn from torch's generator
    m.eval()
    loss_e, terms_e = m.loss(batch)
    loss_e2, _ = m.loss(batch)
    assert float(loss_e) == float(loss_e2)
    # the frame path reads the corrupted input in training, the clean one in eval mode ...
    assert abs(float(terms_a["se_frame"]) - float(terms_e["se_frame"])) > 1e-4
    # ... while the DMP path encodes the clean start, second frame and goal in both modes
    torch.testing.assert_close(terms_a["se_dmp"], terms_e["se_dmp"])
    # without corruption the training-mode loss is the eval-mode loss
    clean = with_random_w(small_model(corruption=0.0)).train()
    clean.load_state_dict(m.state_dict())
    torch.testing.assert_close(clean.loss(batch)[0], loss_e)


def test_corrupt_adds_gaussian_noise_and_masks_in_training_only():
    x = torch.randn(64, T, D)
    m = small_model(corruption=0.3)
    m.train()
    torch.manual_seed(0)
    noise = m.corrupt(x) - x
    assert abs(float(noise.std()) - 0.3) < 0.02 and abs(float(noise.mean())) < 0.02
    masked = small_model(corruption=0.0, mask_fraction=0.5).train()
    share = float((masked.corrupt(x) == 0).float().mean())
    assert 0.45 < share < 0.55
    m.eval()
    masked.eval()
    assert m.corrupt(x) is x and masked.corrupt(x) is x


@torch.no_grad()
def test_eval_mode_is_deterministic_and_independent_of_the_corruption():
    demos = one_movement()
    m = with_random_w(small_model(corruption=0.0)).eval()
    noisy = small_model(corruption=0.5, mask_fraction=0.3).eval()
    noisy.load_state_dict(m.state_dict())
    z, r = m.encode(demos), m.generate(demos)
    torch.manual_seed(123)
    z2, r2 = m.encode(demos), m.generate(demos)
    z3, r3 = noisy.encode(demos), noisy.generate(demos)
    for a in (z2, z3):
        torch.testing.assert_close(a, z, rtol=0, atol=0)
    for a in (r2, r3):
        torch.testing.assert_close(a.x, r.x, rtol=0, atol=0)
        torch.testing.assert_close(a.z, r.z, rtol=0, atol=0)
    batch = Batch.whole(demos)
    torch.testing.assert_close(noisy.loss(batch)[0], m.loss(batch)[0], rtol=0, atol=0)


# ---------------------------------------------------------------------------- sparsity
@torch.no_grad()
def test_sparsity_adds_exactly_weight_times_the_mean_absolute_feature(random_batch):
    demos = one_movement()
    batch = random_batch(demos, b=16, gen=torch.Generator().manual_seed(3))
    m0 = with_random_w(small_model(sparsity=0.0)).eval()
    m1 = with_random_w(small_model(sparsity=0.7)).eval()
    loss0, terms0 = m0.loss(batch)
    loss1, terms1 = m1.loss(batch)
    penalty = float(m0.encode(batch.x).abs().mean())
    assert penalty > 0
    assert float(terms1["sparsity_penalty"]) == pytest.approx(penalty, rel=1e-6)
    assert float(loss1 - loss0) == pytest.approx(0.7 * penalty, rel=1e-5)
    torch.testing.assert_close(terms1["se_frame"], terms0["se_frame"])
    torch.testing.assert_close(terms1["se_dmp"], terms0["se_dmp"])


def _train(m: AEDMP, demos: torch.Tensor, steps: int, lr: float = 3e-3, seed: int = 0) -> AEDMP:
    torch.manual_seed(seed)
    opt = torch.optim.Adam(m.parameters(), lr=lr)
    batch = Batch.whole(demos)
    m.train()
    for _ in range(steps):
        loss, _ = m.loss(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return m.eval()


def test_a_large_sparsity_weight_shrinks_the_features():
    demos = one_movement()
    plain = _train(small_model(sparsity=0.0), demos, 40)
    sparse = _train(small_model(sparsity=5.0), demos, 40)
    with torch.no_grad():
        a_plain = float(plain.encode(demos).abs().mean())
        a_sparse = float(sparse.encode(demos).abs().mean())
    assert a_sparse < 0.5 * a_plain


# ---------------------------------------------------------------------------- joint training
def test_dmp_weights_encoder_and_decoder_are_trained_together(random_batch):
    m = small_model()
    loss, _ = m.loss(random_batch(one_movement(), b=16))
    loss.backward()
    assert m.w.grad is not None and float(m.w.grad.abs().sum()) > 0
    assert grad_sum(m.encoder) > 0 and grad_sum(m.decoder) > 0


def test_the_dmp_path_alone_reaches_the_encoder(random_batch):
    """With the frame path off, the encoder still learns: through start, velocity and goal."""
    m = with_random_w(small_model(frame_weight=0.0, sparsity=0.0))
    loss, terms = m.loss(random_batch(one_movement(), b=16))
    torch.testing.assert_close(loss.detach(), terms["se_dmp"])
    loss.backward()
    assert grad_sum(m.encoder) > 0 and grad_sum(m.decoder) > 0
    assert float(m.w.grad.abs().sum()) > 0


def test_the_dmp_path_rolls_out_each_distinct_demonstration_once(random_batch):
    demos = one_movement()
    batch = random_batch(demos, b=24, gen=torch.Generator().manual_seed(5))
    distinct = torch.unique(batch.demo_index)
    assert distinct.numel() < len(batch)
    m = with_random_w(small_model()).eval()
    _, terms = m.loss(batch)
    with torch.no_grad():
        d = demos[distinct]
        se = ((m.generate(d).x[:, 1:] - d[:, 1:]) ** 2).sum(-1).mean()
    torch.testing.assert_close(terms["se_dmp"], se)
    with pytest.raises(DataError, match="whole demonstrations"):
        m.loss(Batch.whole(demos[:, :20]))


# ---------------------------------------------------------------------------- no MLP_w
def test_no_mlp_w_one_set_of_forcing_weights_per_model():
    m = with_random_w(small_model())
    assert not hasattr(m, "mlp_w")
    assert not any("mlp_w" in name for name, _ in m.named_parameters())
    assert "h" not in config_keys("ae_dmp")
    w = m.forcing_weights(one_movement())
    other = m.forcing_weights(torch.randn(7, T, D))
    w_scale = 25.0 * 25.0 / 4.0  # alpha beta at critical damping
    for ws in (w, other):
        for i in range(ws.shape[0]):
            torch.testing.assert_close(ws[i], w_scale * m.w.detach(), rtol=0, atol=0)


def test_generate_reproduces_the_step_by_step_dmp_rollout():
    m = with_random_w(small_model(goal_scaling="delta")).eval()
    demos = one_movement()
    dt = 1.0 / (T - 1)
    with torch.no_grad():
        r = m.generate(demos)
        z = m.encoder(demos)  # the network itself, not encode()
        z0, z1, g = z[:, 0], z[:, 1], z[:, -1]
        cfg = core.DMPConfig(alpha=25.0, n_basis=K, goal_scaling="delta")
        phi = core.basis_matrix(torch.arange(T - 1) / (T - 1), cfg)  # (T-1, K)
        f = torch.einsum("tk,kz->tz", phi, 25.0 * 6.25 * m.w)[None] * (g - z0)[:, None]
        ref, _ = core.rollout(cfg, dt, z0, (z1 - z0) / dt, g, f, reference=True)
        closed, _ = core.rollout(cfg, dt, z0, (z1 - z0) / dt, g, f)
    torch.testing.assert_close(r.z, ref, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(r.z, closed, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(r.x, m.decoder(r.z), rtol=0, atol=0)
    assert float((r.z - z).abs().max()) > 1e-3  # the forcing term is not trivially zero


# ---------------------------------------------------------------------------- config, factory
@pytest.mark.parametrize(
    "key, value",
    [
        ("corruption", -0.1),
        ("mask_fraction", 1.0),
        ("mask_fraction", -0.2),
        ("sparsity", -1.0),
        ("sparsity", "x"),
        ("hidden2", 0),
        ("hidden", 2.5),
        ("frame_weight", -1.0),
        ("dmp_weight", "x"),
        ("latent_dim", 0),
        ("alpha", 0.0),
        ("w_scale", -1.0),
        ("goal_scaling", "big"),
        ("n_steps", 8),  # alpha dt = 25 / 7: the latent DMP's explicit step diverges
    ],
)
def test_bad_config_values_raise_config_error_naming_the_key(key, value):
    with pytest.raises(ConfigError) as info:
        AEDMPConfig(**{**SMALL, key: value})
    assert info.value.key == key


def test_the_factory_builds_both_families():
    m = build_model("ae_dmp", n_dims=D, n_steps=T)
    twin = build_model("ae_dmp_twin", n_dims=D, n_steps=T)
    assert type(m) is AEDMP and m.family == "ae_dmp" and not hasattr(m, "mlp_w")
    assert type(twin) is AEDMPTwin and twin.family == "ae_dmp_twin" and hasattr(twin, "mlp_w")
    assert {"hidden2", "corruption", "sparsity"} <= set(config_keys("ae_dmp"))
    assert "h" in config_keys("ae_dmp_twin") and "corruption" not in config_keys("ae_dmp_twin")
    assert m.config.hidden == 200 and m.config.latent_dim == 5


def test_round_trip_through_build_model():
    m = with_random_w(small_model(corruption=0.2, sparsity=0.1))
    demos = one_movement()
    m2 = build_model("ae_dmp", **m.config_dict())
    m2.load_state_dict(m.state_dict())
    assert m2.config == m.config
    with torch.no_grad():
        torch.testing.assert_close(m2.eval().generate(demos).x, m.eval().generate(demos).x)


# ---------------------------------------------------------------------------- training
def test_short_training_lowers_the_generation_error():
    demos = one_movement()
    m = small_model().eval()
    with torch.no_grad():
        before = float(((m.generate(demos).x - demos) ** 2).mean())
    _train(m, demos, 200)
    with torch.no_grad():
        after = float(((m.generate(demos).x - demos) ** 2).mean())
    assert after < 0.1 * before
    assert after < 0.1 * float(demos.var())
