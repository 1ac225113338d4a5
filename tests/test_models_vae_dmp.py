"""VAE-DMP as a plain nn.Module: shapes, loss (eq. 19-21), gradients, rollouts, round-trips."""

from __future__ import annotations

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.factory import build_model
from vaedmp.models.vae_dmp import VAEDMP, VAEDMPConfig

pytestmark = pytest.mark.usefixtures("one_thread")

T, D = 30, 4
#: wider networks than tiny.yaml's, for the training test to fit three movement types
TRAINABLE = {
    "latent_dim": 3,
    "hidden": 32,
    "h": 5,
    "n_basis": 10,
    "g_hidden": 16,
    "noise_hidden": 32,
}


@pytest.fixture
def small_model(tiny_config):
    """``small_model(**keys)``: the tiny VAE-DMP of ``configs/tiny.yaml`` on (T, D) data, seed 0."""

    def make(**keys) -> VAEDMP:
        torch.manual_seed(0)
        return VAEDMP(tiny_config(n_dims=D, n_steps=T, **keys))

    return make


def test_defaults_are_the_papers_humanoid_setup():
    c = VAEDMPConfig(n_dims=50, n_steps=70)
    assert (c.latent_dim, c.hidden, c.h, c.n_basis) == (5, 200, 10, 50)
    assert c.dmp_config().beta_ == pytest.approx(c.alpha / 4)  # critical damping
    assert c.dt == pytest.approx(1 / 69)
    m = VAEDMP(c)
    assert m.mlp_w.g1.in_features == 50 and m.mlp_w.g1.out_features == 10
    assert m.mlp_w.g2.in_features == 70 * 10 and m.mlp_w.g2.out_features == 50 * 5
    assert m.encoder.trunk[0].out_features == 200 and m.decoder.mean.net[0].out_features == 200


def test_shapes_of_every_output(small_model, sinusoids, random_batch):
    m = small_model()
    demos = sinusoids()
    n, z = demos.shape[0], m.latent_dim
    loss, terms = m.loss(random_batch(demos), c=0.5)
    assert loss.shape == ()
    for key in ("loglik_enc", "loglik_trans", "kl_eps", "kl_z", "recon_mse"):
        assert terms[key].shape == () and not terms[key].requires_grad
    assert m.encode(demos).shape == (n, T, z)
    assert m.decode(torch.zeros(7, z)).shape == (7, D)
    assert m.forcing_weights(demos).shape == (n, m.config.n_basis, z)
    z0, zd0 = m.initial_state(demos)
    assert z0.shape == zd0.shape == (n, z)
    r = m.generate(demos)
    assert r.x.shape == (n, T, D) and r.z.shape == (n, T, z)
    assert m.reconstruct(demos).shape == (n, T, D)


def test_loss_is_finite_and_gradients_reach_every_parameter_group(
    small_model, sinusoids, random_batch
):
    m = small_model()
    loss, terms = m.loss(random_batch(sinusoids()), c=0.3)
    assert torch.isfinite(loss) and all(torch.isfinite(v) for v in terms.values())
    loss.backward()
    groups = {
        "encoder": m.encoder,
        "decoder": m.decoder,
        "g": m.g,
        "noise_net": m.noise_net,
        "mlp_w": m.mlp_w,
    }
    for name, module in groups.items():
        grads = [p.grad for p in module.parameters()]
        assert grads and all(g is not None for g in grads), name
        assert sum(float(g.abs().sum()) for g in grads) > 0, name
    assert m.w_eps.grad is not None and float(m.w_eps.grad.abs().sum()) > 0
    assert m.decoder.log_sigma.grad is not None


def test_velocity_encoder_option_trains_and_fixed_decoder_sigma(
    small_model, sinusoids, random_batch
):
    m = small_model(init_velocity="encoder", init_frames=3, learn_dec_sigma=False)
    loss, _ = m.loss(random_batch(sinusoids()), c=1.0)
    loss.backward()
    assert all(p.grad is not None for p in m.velocity_encoder.parameters())
    assert "decoder.log_sigma" not in dict(m.named_parameters())
    assert "decoder.log_sigma" in m.state_dict()  # fixed, but saved with the model
    with pytest.raises(DataError, match="L >= 3"):
        m.loss(random_batch(sinusoids(), l_sub=2))


def test_generate_equals_step_by_step_rollout_with_the_same_start_goal_weights(
    small_model, sinusoids
):
    m = small_model(goal_scaling="delta")
    demos = sinusoids()
    with torch.no_grad():
        r = m.generate(demos)
        z = m.encode(demos)  # (N, T, Z)
        z0, z_goal = z[:, 0], z[:, -1]
        z_dot = (z[:, 1] - z[:, 0]) / m.dt
        w = m.forcing_weights(demos)
        phi = core.basis_matrix(torch.arange(T - 1) / (T - 1), m.dmp)  # (T-1, K)
        f = torch.einsum("tk,nkz->ntz", phi, w) * (z_goal - z0)[:, None]
        states, z_t = [z0], z0
        for t in range(T - 1):
            z_t, z_dot = core.transition_step(m.dmp, m.dt, z_t, z_dot, z_goal, f[:, t])
            states.append(z_t)
        manual = torch.stack(states, 1)
    torch.testing.assert_close(r.z, manual, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(r.x, m.decode(manual), atol=1e-4, rtol=1e-4)


def test_reconstruct_uses_the_noise_means(small_model, sinusoids):
    m = small_model()
    demos = sinusoids()
    with torch.no_grad():
        m.w_eps.zero_()  # no noise: the transition path is the zero-noise rollout
        torch.testing.assert_close(m.reconstruct(demos), m.generate(demos).x, atol=1e-4, rtol=1e-4)
        # a noise network whose mean is a constant b: eps = b w_eps at every step
        m.noise_net.mean.weight.zero_()
        m.noise_net.mean.bias.copy_(torch.randn(m.latent_dim) * 20)
        m.w_eps.copy_(torch.eye(m.latent_dim) + 0.3 * torch.randn(m.latent_dim, m.latent_dim))
        eps = m.noise(m.noise_net.mean.bias).expand(demos.shape[0], T - 1, -1)
        z0, zd0 = m.initial_state(demos)
        g = m.encode(demos[:, -1])
        phi = m.basis_at(torch.arange(T - 1))
        f = core.forcing(phi, m.forcing_weights(demos))
        z, _ = core.rollout(m.dmp, m.dt, z0, zd0, g, f, eps)
        torch.testing.assert_close(m.reconstruct(demos), m.decode(z), atol=1e-4, rtol=1e-4)
        assert (m.reconstruct(demos) - m.generate(demos).x).abs().max() > 1e-2


def _loss_at(m: VAEDMP, batch: Batch, c: float):
    torch.manual_seed(123)  # the same samples of z and eps for every c
    return m.loss(batch, c=c)


def test_annealing_scales_likelihood_and_log_p_but_not_log_q(small_model, sinusoids, random_batch):
    m = small_model()
    batch = random_batch(sinusoids())
    with torch.no_grad():
        l_lo, t_lo = _loss_at(m, batch, 0.01)
        l_hi, t_hi = _loss_at(m, batch, 1.0)
        l_mid, _ = _loss_at(m, batch, 0.5)
    for key in ("log_q_eps", "log_q_z", "loglik_enc", "loglik_trans", "log_p_eps", "log_p_z"):
        torch.testing.assert_close(t_lo[key], t_hi[key])  # the terms themselves do not depend on c
    k = m.config.encoder_kl
    scaled = t_hi["loglik_enc"] + t_hi["loglik_trans"] + t_hi["log_p_eps"] + k * t_hi["log_p_z"]
    unscaled = t_hi["log_q_eps"] + k * t_hi["log_q_z"]
    for c, loss in (
        (0.01, l_lo),
        (0.5, l_mid),
        (1.0, l_hi),
    ):  # eq. (21): loss = -c * scaled + unscaled
        torch.testing.assert_close(loss, -c * scaled + unscaled, atol=1e-4, rtol=1e-5)
    assert not torch.isclose(l_lo, l_hi)
    # at c = 1 the loss is the negative bound: -loglik + KL(eps) + KL(z)
    kl = t_hi["kl_eps"] + k * t_hi["kl_z"]
    torch.testing.assert_close(
        l_hi, -(t_hi["loglik_enc"] + t_hi["loglik_trans"]) + kl, atol=1e-4, rtol=1e-5
    )
    assert t_hi["kl_eps"] >= 0 and t_hi["kl_z"] >= 0


def test_kl_terms_match_torch_distributions(small_model, sinusoids, random_batch):
    m = small_model()
    batch = random_batch(sinusoids())
    with torch.no_grad():
        _, terms = _loss_at(m, batch, 1.0)
        mu, log_sigma = m.encoder(batch.x)
        q = torch.distributions.Normal(mu, log_sigma.exp())
        p = torch.distributions.Normal(torch.zeros_like(mu), torch.ones_like(mu))
        ref = torch.distributions.kl_divergence(q, p).sum(-1).mean()
    torch.testing.assert_close(terms["kl_z"], ref, atol=1e-4, rtol=1e-4)


def test_short_training_lowers_the_loss_and_generates_the_demonstrations(
    small_model, sinusoids, random_batch
):
    m = small_model(**TRAINABLE)
    demos = sinusoids()
    gen = torch.Generator().manual_seed(0)
    torch.manual_seed(0)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    eval_batch = random_batch(demos, b=128, gen=torch.Generator().manual_seed(1))
    with torch.no_grad():
        before, _ = _loss_at(m, eval_batch, 1.0)
        gen_before = float(((m.generate(demos).x - demos) ** 2).mean())
    steps = 300
    for i in range(steps):
        c = min(1.0, 0.01 + i / (steps / 2))  # eq. (21)'s annealing
        loss, _ = m.loss(random_batch(demos, gen=gen), c=c)
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        after, _ = _loss_at(m, eval_batch, 1.0)
        gen_mse = float(((m.generate(demos).x - demos) ** 2).mean())
        rec_mse = float(((m.reconstruct(demos) - demos) ** 2).mean())
    var = float(demos.var())
    assert after < before - 5.0
    assert gen_mse < 0.15 * var and gen_mse < 0.3 * gen_before
    assert rec_mse < 0.15 * var


def test_per_step_weights_and_goals_equal_constant_rollout_when_constant(small_model, sinusoids):
    for scaling in ("none", "delta", "normalised"):
        m = small_model(goal_scaling=scaling)
        demos = sinusoids()
        with torch.no_grad():
            z0, zd0 = m.initial_state(demos)
            z_goal = m.encode(demos[:, -1])
            w = m.forcing_weights(demos)
            const = m.rollout_latent(z0, zd0, z_goal, w, T)
            w_t = w[:, None].expand(-1, T - 1, -1, -1)  # (N, T-1, K, Z)
            g_t = z_goal[:, None].expand(-1, T - 1, -1)  # (N, T-1, Z)
            torch.testing.assert_close(m.rollout_latent(z0, zd0, z_goal, w_t, T), const)
            torch.testing.assert_close(
                m.rollout_latent(z0, zd0, g_t, w_t, T), const, atol=1e-4, rtol=1e-4
            )
            torch.testing.assert_close(
                m.rollout_latent(z0, zd0, g_t, w, T), const, atol=1e-4, rtol=1e-4
            )
            assert torch.allclose(m.generate(demos).z, const)


def test_switching_mid_rollout_is_causal_and_reaches_the_new_goal(small_model, sinusoids):
    m = small_model()
    demos = sinusoids()
    with torch.no_grad():
        z0, zd0 = m.initial_state(demos[:1])
        z = m.encode(demos)
        w = m.forcing_weights(demos)
        w_a, w_b = w[:1], w[4:5]
        g_a, g_b = z[:1, -1], z[4:5, -1]
        n = 3 * T  # long enough for the attractor to settle on the goal after the basis decays
        eta = (torch.arange(n - 1) >= T // 2).float()[None, :, None]  # (1, n-1, 1): A -> B at T/2
        w_t = (1 - eta[..., None]) * w_a[:, None] + eta[..., None] * w_b[:, None]  # eq. (23)
        g_t = (1 - eta) * g_a[:, None] + eta * g_b[:, None]
        switched = m.rollout_latent(z0, zd0, g_t, w_t, n)
        only_a = m.rollout_latent(z0, zd0, g_a, w_a, n)
    k = T // 2
    torch.testing.assert_close(switched[:, : k + 1], only_a[:, : k + 1], atol=1e-4, rtol=1e-4)
    assert (switched[:, k + 2] - only_a[:, k + 2]).abs().max() > 1e-6
    torch.testing.assert_close(switched[:, -1], g_b, atol=1e-2, rtol=1e-2)


def test_goal_change_with_delta_scaling_moves_the_end_point(small_model, sinusoids):
    m = small_model(goal_scaling="delta")
    demos = sinusoids()
    with torch.no_grad():
        z0, zd0 = m.initial_state(demos)
        g = m.encode(demos[:, -1])
        w = m.forcing_weights(demos)
        n = 3 * T
        for new_goal in (g, g + 0.5):
            z = m.rollout_latent(z0, zd0, new_goal, w, n)
            torch.testing.assert_close(z[:, -1], new_goal, atol=1e-2, rtol=1e-2)


def test_state_dict_and_config_round_trip_through_build_model(small_model, sinusoids, random_batch):
    m = small_model(goal_scaling="normalised", transition="mlp")
    demos = sinusoids()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.01 * torch.randn_like(p))  # move off the init
    m2 = build_model(m.family, **m.config_dict())
    m2.load_state_dict(m.state_dict())
    batch = random_batch(demos)
    with torch.no_grad():
        torch.testing.assert_close(m2.generate(demos).x, m.generate(demos).x, rtol=0, atol=0)
        torch.testing.assert_close(m2.reconstruct(demos), m.reconstruct(demos), rtol=0, atol=0)
        torch.testing.assert_close(
            _loss_at(m2, batch, 0.4)[0], _loss_at(m, batch, 0.4)[0], rtol=0, atol=0
        )
    assert m2.config == m.config


def test_identity_transition_has_no_parameters(small_model):
    m = small_model(transition="identity")
    assert not list(m.g.parameters())
    x = torch.randn(5, D)
    torch.testing.assert_close(m.encode(x), m.encoder(x)[0])


@pytest.mark.parametrize(
    "key, value",
    [
        ("n_dims", 0),
        ("n_steps", 2),
        ("latent_dim", 0),
        ("hidden", 1.5),
        ("h", -1),
        ("n_basis", 0),
        ("alpha", -1.0),
        ("beta", 0.0),
        ("tau", 0),
        ("basis", "fourier"),
        ("goal_scaling", "scale"),
        ("eta", 0.0),
        ("init_velocity", "guess"),
        ("init_frames", 1),
        ("w_scale", -2.0),
        ("transition", "lstm"),
        ("noise_hidden", 0),
        ("w_eps_init", 0.0),
        ("eps_scale", -1.0),
        ("encoder_kl", -0.1),
        ("learn_dec_sigma", "yes"),
        ("dec_sigma_init", 0.0),
        ("sigma_floor", float("nan")),
    ],
)
def test_bad_config_values_raise_config_error_naming_the_key(key, value, tiny_config):
    with pytest.raises(ConfigError) as info:
        tiny_config(**{"n_dims": D, "n_steps": T, key: value})
    assert info.value.key == key and key in str(info.value)


def test_demonstrations_of_the_wrong_length_raise_data_error(small_model):
    m = small_model()
    with pytest.raises(DataError, match=f"N, {T}, {D}"):
        m.generate(torch.zeros(2, T + 3, D))
    with pytest.raises(DataError, match="absolute steps"):
        m.basis_at(torch.tensor([T]))
    with pytest.raises(DataError, match="D joints"):
        m.encode(torch.zeros(2, D + 1))
    with pytest.raises(DataError, match="Z latent"):
        m.decode(torch.zeros(2, m.latent_dim + 1))


def test_too_few_steps_for_a_stable_latent_dmp_is_a_config_error(tiny_config):
    with pytest.raises(ConfigError) as info:
        tiny_config(n_dims=D, n_steps=8)  # alpha dt = 25 / 7: the explicit step diverges
    assert info.value.key == "n_steps" and "spectral radius" in str(info.value)
    tiny_config(n_dims=D, n_steps=8, alpha=2.0)  # a smaller alpha is stable


def test_batch_weights_run_mlp_w_once_per_demonstration_with_the_same_result(
    small_model, sinusoids, random_batch
):
    m = small_model()
    batch = random_batch(sinusoids(), b=40)
    assert batch.demo_index.unique().numel() < 40  # duplicates: the deduplicated path runs
    calls = []
    handle = m.mlp_w.register_forward_hook(lambda mod, inp, out: calls.append(inp[0].shape[0]))
    w = m.batch_weights(batch)
    handle.remove()
    assert calls == [batch.demo_index.unique().numel()]
    torch.testing.assert_close(w, m.forcing_weights(batch.demo))


def test_float64_model_gives_the_float32_results(small_model, sinusoids, random_batch):
    m = small_model()
    demos = sinusoids()
    with torch.no_grad():
        r32 = m.generate(demos).x
        rec32 = m.reconstruct(demos)
        m64 = m.double()
        r64 = m64.generate(demos.double()).x
        rec64 = m64.reconstruct(demos.double())
        loss, _ = m64.loss(random_batch(demos.double()))
    assert r64.dtype == torch.float64 and torch.isfinite(loss)
    torch.testing.assert_close(r64.float(), r32, atol=1e-4, rtol=1e-4)
    torch.testing.assert_close(rec64.float(), rec32, atol=1e-4, rtol=1e-4)


def test_one_frame_subsequences_train_only_the_frame_path(small_model, sinusoids, random_batch):
    """l_sub = 1 (the ablation): eq. (14) alone; the latent DMP parts get no gradient."""
    m = small_model()
    batch = random_batch(sinusoids(), b=16, l_sub=1, gen=torch.Generator().manual_seed(0))
    loss, terms = m.loss(batch, 1.0)
    assert torch.isfinite(loss)
    assert float(terms["loglik_trans"]) == 0.0
    loss.backward()
    assert (
        m.encoder.mean.weight.grad is not None and m.decoder.mean.last.weight.grad.abs().sum() > 0
    )
    for part in (m.mlp_w, m.noise_net):
        assert all(p.grad is None for p in part.parameters())
    assert m.w_eps.grad is None
    # the same frames in a 2-step subsequence do train the DMP path
    m.zero_grad()
    m.loss(random_batch(sinusoids(), b=16, l_sub=2, gen=torch.Generator().manual_seed(0)))[
        0
    ].backward()
    assert m.mlp_w.g2.weight.grad.abs().sum() > 0
