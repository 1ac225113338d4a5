"""The paper's equations pinned against hand computations in the test (no function under test is
used to compute its own expected value).

* eq. (13): the noise network reads x_{t+1} and z_t (the state the transition starts from), in
  ``VAEDMP.loss`` and ``VAEDMP.reconstruct``.
* eq. (22): MLP_w's g1 is a softmax per frame over its h outputs, then the linear g2.
* sec. III-A: beta = alpha / 4 by default; eq. (8)-(11): one step, A, b and the closed form.
* start / goal order: z0 from the first frame, z_goal from the last, the forcing term scaled by
  (g - y0) with ``goal_scaling="delta"`` (latent and joint-space DMP).
* eq. (21): c = min(1, 0.01 + t_a / T_a) multiplies the log-likelihoods and log p, not log q.

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis.
"""

from __future__ import annotations

import math

import pytest
import torch

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp.joint import fit_weights, rollout_joint
from vaedmp.models.components import MLPw
from vaedmp.models.joint_dmp import JointDMP, JointDMPConfig
from vaedmp.models.vae_dmp import VAEDMP, VAEDMPConfig
from vaedmp.train.callbacks import anneal_c

T, D, Z, K = 16, 3, 2, 6
ALPHA = 12.0  # not the default 25: beta = alpha / 4 = 3 is then a value of its own
BETA = ALPHA / 4.0
DT = 1.0 / (T - 1)
SMALL = {
    "n_dims": D,
    "n_steps": T,
    "latent_dim": Z,
    "hidden": 16,
    "h": 3,
    "n_basis": K,
    "g_hidden": 8,
    "noise_hidden": 12,
    "alpha": ALPHA,
    "w_eps_init": 1.0,
}
LOG_2PI = math.log(2.0 * math.pi)
F64 = torch.float64


pytestmark = pytest.mark.usefixtures("one_thread")


# ---------------------------------------------------------------------------- hand computations
def hand_step(z, z_dot, goal, f, eps=0.0, *, alpha=ALPHA, beta=BETA, dt=DT, tau=1.0):
    """One step of eq. (8) with tau in the usual place (Ijspeert et al. 2013):
    tau^2 z_ddot = alpha (beta (g - z) - tau z_dot) + f + eps (eq. 8 itself at tau = 1)."""
    z_ddot = (alpha * (beta * (goal - z) - tau * z_dot) + f + eps) / tau**2
    z_dot = z_ddot * dt + z_dot
    return z_dot * dt + z, z_dot


def hand_loop(z0, z_dot0, goal, f, eps=None, **kw):
    """(B, Z) start, (B, T-1, Z) forcing -> (B, T, Z) positions, (B, T, Z) velocities."""
    zs, zds, z, zd = [z0], [z_dot0], z0, z_dot0
    for t in range(f.shape[1]):
        z, zd = hand_step(z, zd, goal, f[:, t], 0.0 if eps is None else eps[:, t], **kw)
        zs.append(z)
        zds.append(zd)
    return torch.stack(zs, 1), torch.stack(zds, 1)


def hand_basis(steps: torch.Tensor, n_ref: int, k: int) -> torch.Tensor:
    """(...) absolute steps in 0 .. n_ref - 1 -> (..., K) normalised Gaussians of eq. (2)-(3)."""
    s = steps.to(F64) / (n_ref - 1)
    centres = torch.linspace(0.0, 1.0, k, dtype=F64)
    sigma = 1.0 / (k - 1)
    psi = torch.exp(-0.5 * ((s[..., None] - centres) / sigma) ** 2)
    return psi / psi.sum(-1, keepdim=True)


def hand_mlp_w(net: MLPw, demos: torch.Tensor, w_scale: float) -> torch.Tensor:
    """Eq. (22) by hand: softmax over the h outputs of g1 per frame, concatenated, then g2."""
    w1, b1 = net.g1.weight, net.g1.bias  # (h, D), (h,)
    w2, b2 = net.g2.weight, net.g2.bias  # (K Z, T h), (K Z,)
    pre = torch.einsum("btd,hd->bth", demos, w1) + b1
    e = torch.exp(pre - pre.max(-1, keepdim=True).values)
    a = e / e.sum(-1, keepdim=True)  # (B, T, h)
    flat = a.reshape(demos.shape[0], -1)  # [g1(x_1), g1(x_2), ...]
    out = torch.einsum("bi,oi->bo", flat, w2) + b2
    return w_scale * out.reshape(demos.shape[0], net.n_basis, net.n_latent)


def hand_loglik(x, mean, log_sigma):
    """log N(x | mean, exp(log_sigma)^2) summed over the last dim."""
    return (-0.5 * ((x - mean) / torch.exp(log_sigma)) ** 2 - log_sigma - 0.5 * LOG_2PI).sum(-1)


def hand_log_q(log_sigma):
    """E_q[log q] of q = N(m, sigma^2) summed over the last dim."""
    return (-log_sigma - 0.5 * LOG_2PI - 0.5).sum(-1)


def hand_log_std_normal(mean, log_sigma):
    """E_q[log N(0, I)] of q = N(mean, sigma^2) summed over the last dim."""
    return (-0.5 * LOG_2PI - 0.5 * (mean**2 + torch.exp(2 * log_sigma))).sum(-1)


# ---------------------------------------------------------------------------- fixtures
def vae_dmp(**kw) -> VAEDMP:
    """A tiny float64 VAE-DMP moved off its initialisation (no symmetric or zero parameters)."""
    torch.manual_seed(0)
    m = VAEDMP(VAEDMPConfig(**{**SMALL, **kw})).double()
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.2 * torch.randn_like(p))
    return m


def random_demos(n: int = 3, seed: int = 1) -> torch.Tensor:
    """(N, T, D) float64 demonstrations whose frames all differ."""
    g = torch.Generator().manual_seed(seed)
    return torch.randn(n, T, D, generator=g, dtype=F64)


def sub_batch(demos: torch.Tensor, l_sub: int = 5) -> Batch:
    """B = 4 subsequences of length l_sub at different offsets of different demonstrations."""
    idx = torch.tensor([0, 1, 2, 1])
    t0 = torch.tensor([0, 3, 7, T - l_sub])
    t = t0[:, None] + torch.arange(l_sub)
    d = demos[idx]
    x = d[torch.arange(len(idx))[:, None], t]
    return Batch(x=x, t=t, x_start=d[:, 0], x_goal=d[:, -1], demo=d, demo_index=idx, label=idx)


def record_noise_net(m: VAEDMP, monkeypatch) -> tuple[list[torch.Tensor], object]:
    """Replace m.noise_net.forward by a recorder of its inputs; returns (inputs, original)."""
    original = m.noise_net.forward
    inputs: list[torch.Tensor] = []

    def recorder(inp):
        inputs.append(inp.detach().clone())
        return original(inp)

    monkeypatch.setattr(m.noise_net, "forward", recorder)
    return inputs, original


def hand_loss(m: VAEDMP, batch: Batch, noise_net, z_noise, eps_noise, c: float):
    """VAEDMP.loss recomputed by hand from the sub-networks and the given standard-normal draws.

    Goal scaling "delta": f = Phi w (z_goal - z_start), z_start/z_goal encoded from the
    demonstration's first/last frame; the chain starts at the sampled z of the subsequence's first
    frame with the velocity from the first two encoded means; eps_hat ~ p(. | x_{t+1}, z_t).
    """
    x = batch.x
    n_trans = x.shape[1] - 1
    mu, log_sigma = m.encoder(x)
    z = m.g(mu + torch.exp(log_sigma) * z_noise)  # (B, L, Z)
    z_start = m.g(m.encoder(batch.x_start)[0])
    z_goal = m.g(m.encoder(batch.x_goal)[0])
    w = hand_mlp_w(m.mlp_w, batch.demo, ALPHA * BETA)  # (B, K, Z)
    phi = hand_basis(batch.t[:, :-1], T, K)  # (B, L-1, K)
    f = torch.einsum("blk,bkz->blz", phi, w) * (z_goal - z_start)[:, None]
    z_t = z[:, 0]
    z_dot = (m.g(mu[:, 1]) - m.g(mu[:, 0])) / DT
    inputs, states, means, log_sigmas = [], [], [], []
    for j in range(n_trans):
        inp = torch.cat([x[:, j + 1], z_t], dim=-1)
        mean, ls = noise_net(inp)
        eps = ALPHA * BETA * (mean + torch.exp(ls) * eps_noise[j]) @ m.w_eps
        z_t, z_dot = hand_step(z_t, z_dot, z_goal, f[:, j], eps)
        inputs.append(inp)
        states.append(z_t)
        means.append(mean)
        log_sigmas.append(ls)
    z_trans = torch.stack(states, 1)
    m_eps, s_eps = torch.stack(means, 1), torch.stack(log_sigmas, 1)
    dec_ls = m.decoder.log_sigma
    terms = {
        "loglik_enc": hand_loglik(x, m.decoder(z), dec_ls).mean(),
        "loglik_trans": hand_loglik(x[:, 1:], m.decoder(z_trans), dec_ls).mean(),
        "log_q_eps": hand_log_q(s_eps).mean(),
        "log_p_eps": hand_log_std_normal(m_eps, s_eps).mean(),
        "log_q_z": hand_log_q(log_sigma).mean(),
        "log_p_z": hand_log_std_normal(mu, log_sigma).mean(),
    }
    k = m.config.encoder_kl
    loss = (
        -c * (terms["loglik_enc"] + terms["loglik_trans"])
        + terms["log_q_eps"]
        - c * terms["log_p_eps"]
        + k * (terms["log_q_z"] - c * terms["log_p_z"])
    )
    return loss, terms, inputs


def loss_with_draws(m: VAEDMP, batch: Batch, c: float, monkeypatch=None, seed: int = 7):
    """m.loss(batch, c) with its standard-normal draws from a fixed seed; returns the draws too.

    The draws come in the order the loss uses them: the encoder samples (B, L, Z), then one
    (B, Z) noise sample per transition.
    """
    gen = torch.Generator().manual_seed(seed)
    shapes = {k: v.shape for k, v in m.draw_noise(batch).items()}
    noise = {
        k: torch.randn(shape, generator=gen, dtype=batch.x.dtype) for k, shape in shapes.items()
    }
    loss, terms = m.loss(batch, c=c, noise=noise)
    return loss, terms, [noise["z"], *noise["eps"].unbind(1)]


class RecordingNoiseSteps:
    """Wraps the loss's NoiseSteps: keeps the frames it was built with and each step's state."""

    def __init__(self, real):
        self.real, self.frames, self.states = real, [], []

    def __call__(self, net, x_next):
        self.frames.append(x_next.detach().clone())
        recorder = self

        class Steps(self.real):
            def __call__(self, j, z):
                recorder.states.append((j, z.detach().clone()))
                return super().__call__(j, z)

        return Steps(net, x_next)


# ---------------------------------------------------------------------------- the loss
def test_loss_noise_net_reads_next_frame_and_current_state_eq13(monkeypatch):
    import vaedmp.models.vae_dmp as vae_dmp_module

    m = vae_dmp(goal_scaling="delta", encoder_kl=0.7)
    batch = sub_batch(random_demos())
    b, l_sub = batch.x.shape[:2]
    recorder = RecordingNoiseSteps(vae_dmp_module.NoiseSteps)
    monkeypatch.setattr(vae_dmp_module, "NoiseSteps", recorder)
    with torch.no_grad():
        loss, terms, draws = loss_with_draws(m, batch, 0.6)
        assert draws[0].shape == (b, l_sub, Z) and len(draws) == l_sub
        ref_loss, ref_terms, ref_inputs = hand_loss(
            m, batch, m.noise_net.forward, draws[0], draws[1:], 0.6
        )
    # the network's frame part: x_(t+1) of every transition, in order
    assert len(recorder.frames) == 1 and torch.equal(recorder.frames[0], batch.x[:, 1:])
    # its state part: z_t of the transition chain, one call per transition in order
    assert [j for j, _ in recorder.states] == list(range(l_sub - 1))
    for (_, got), want in zip(recorder.states, ref_inputs):
        torch.testing.assert_close(got, want[:, D:], rtol=1e-10, atol=1e-12)
    # the j-th state is the transition state, not the encoded one (they agree only at j = 0)
    z_fed = recorder.states[1][1]
    assert (z_fed - m.g(m.encoder(batch.x[:, 1])[0])).abs().max() > 1e-3
    for key, value in ref_terms.items():
        torch.testing.assert_close(terms[key], value, rtol=1e-10, atol=1e-12, msg=key)
    torch.testing.assert_close(loss, ref_loss, rtol=1e-10, atol=1e-12)
    # the split first layer gives what the network gives on concat(x_(t+1), z_t)
    steps = recorder.real(m.noise_net, batch.x[:, 1:])
    for j, want in enumerate(ref_inputs):
        mean, raw = steps(j, want[:, D:])
        want_mean, want_log_sigma = m.noise_net(want)
        torch.testing.assert_close(mean, want_mean, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(steps.log_sigma(raw), want_log_sigma, rtol=1e-10, atol=1e-12)
        torch.testing.assert_close(steps.sigma(raw), want_log_sigma.exp(), rtol=1e-10, atol=1e-12)


def test_loss_depends_on_which_end_is_start_and_which_is_goal(monkeypatch):
    # which is which (z_goal from x_goal, scaled by z_goal - z_start) is pinned by the hand loss
    m = vae_dmp(goal_scaling="delta")
    batch = sub_batch(random_demos())
    swapped = Batch(**{**batch.__dict__, "x_start": batch.x_goal, "x_goal": batch.x_start})
    with torch.no_grad():
        loss, _, _ = loss_with_draws(m, batch, 1.0, monkeypatch)
        loss_sw, _, _ = loss_with_draws(m, swapped, 1.0, monkeypatch)
    assert not torch.isclose(loss, loss_sw, rtol=1e-6, atol=0)


def test_annealing_weights_loglik_and_log_p_but_not_log_q_eq21(monkeypatch):
    # the schedule: c = min(1, 0.01 + t_a / T_a), 1 without annealing
    for t_anneal in (1, 3, 7, 10):
        for t_a in range(2 * t_anneal + 2):
            assert anneal_c(t_a, t_anneal) == pytest.approx(min(1.0, 0.01 + t_a / t_anneal))
    assert anneal_c(0, 0) == 1.0
    m = vae_dmp(encoder_kl=0.7)
    batch = sub_batch(random_demos(seed=2))
    c1, c2 = anneal_c(1, 5), anneal_c(4, 5)  # 0.21, 0.81
    with torch.no_grad():
        l1, t1, _ = loss_with_draws(m, batch, c1, monkeypatch)
        l2, t2, _ = loss_with_draws(m, batch, c2, monkeypatch)
    for key in t1:
        torch.testing.assert_close(t1[key], t2[key], rtol=0, atol=0, msg=key)  # same draws
    k = m.config.encoder_kl
    scaled = t1["loglik_enc"] + t1["loglik_trans"] + t1["log_p_eps"] + k * t1["log_p_z"]
    torch.testing.assert_close(l1 - l2, (c2 - c1) * scaled, rtol=1e-9, atol=1e-10)
    # and the remainder is the unscaled log q part
    torch.testing.assert_close(
        l1 + c1 * scaled, t1["log_q_eps"] + k * t1["log_q_z"], rtol=1e-9, atol=1e-10
    )


# ---------------------------------------------------------------------------- reconstruct
def hand_reconstruct(m: VAEDMP, demos: torch.Tensor, noise_net):
    """The transition path with the noise means, start/goal/velocity by hand, "delta" scaling."""
    mu = m.encoder(demos)[0]
    z_t = m.g(mu[:, 0])
    z_dot = (m.g(mu[:, 1]) - z_t) / DT
    z_goal = m.g(mu[:, -1])
    w = hand_mlp_w(m.mlp_w, demos, ALPHA * BETA)
    phi = hand_basis(torch.arange(T - 1), T, K)
    f = torch.einsum("tk,nkz->ntz", phi, w) * (z_goal - z_t)[:, None]
    states, inputs = [z_t], []
    for j in range(T - 1):
        inp = torch.cat([demos[:, j + 1], z_t], dim=-1)
        mean, _ = noise_net(inp)
        z_t, z_dot = hand_step(z_t, z_dot, z_goal, f[:, j], ALPHA * BETA * mean @ m.w_eps)
        states.append(z_t)
        inputs.append(inp)
    return m.decoder(torch.stack(states, 1)), inputs


def test_reconstruct_noise_net_reads_next_frame_and_current_state_eq13(monkeypatch):
    m = vae_dmp(goal_scaling="delta")
    demos = random_demos()
    inputs, original = record_noise_net(m, monkeypatch)
    with torch.no_grad():
        out = m.reconstruct(demos)
        ref, ref_inputs = hand_reconstruct(m, demos, original)
    assert len(inputs) == T - 1
    for j, (got, want) in enumerate(zip(inputs, ref_inputs)):
        assert torch.equal(got[:, :D], demos[:, j + 1]), f"call {j} does not read x_(t+1)"
        torch.testing.assert_close(got[:, D:], want[:, D:], rtol=1e-10, atol=1e-12)
    torch.testing.assert_close(out, ref, rtol=1e-10, atol=1e-12)


def test_reconstruct_state_t_depends_on_frame_t_and_not_on_later_frames():
    m = vae_dmp()
    with torch.no_grad():
        m.mlp_w.g2.weight.zero_()  # w = the bias: the forcing term no longer reads the frames
    demos = random_demos()
    k = 6  # neither the first two frames (initial state) nor the last (goal)
    moved = demos.clone()
    moved[:, k] += 1.0
    with torch.no_grad():
        base, out = m.reconstruct(demos), m.reconstruct(moved)
    torch.testing.assert_close(out[:, :k], base[:, :k], rtol=0, atol=1e-13)  # causal
    assert (out[:, k] - base[:, k]).abs().min() > 1e-6  # eps_k reads x_k: z_k moves at once


# ---------------------------------------------------------------------------- eq. (22)
def test_mlp_w_is_a_softmax_per_frame_then_linear_eq22():
    torch.manual_seed(3)
    net = MLPw(n_dims=D, n_steps=T, h=4, n_basis=K, n_latent=Z, w_scale=2.5).double()
    demos = 3.0 * random_demos(n=2)  # large inputs: the softmax is far from linear
    with torch.no_grad():
        got = net(demos)
        want = hand_mlp_w(net, demos, 2.5)
    assert got.shape == (2, K, Z)
    torch.testing.assert_close(got, want, rtol=1e-10, atol=1e-12)
    # in the model: w = MLP_w(x_{1:n}) with the default scale alpha beta
    m = vae_dmp()
    with torch.no_grad():
        torch.testing.assert_close(
            m.forcing_weights(demos),
            hand_mlp_w(m.mlp_w, demos, ALPHA * BETA),
            rtol=1e-10,
            atol=1e-10,
        )


# ---------------------------------------------------------------------------- beta, eq. (8)-(11)
def test_beta_defaults_to_alpha_over_4():
    for alpha in (25.0, 12.0, 7.0):
        assert core.DMPConfig(alpha=alpha).beta_ == alpha / 4
        assert core.DMPConfig(alpha=alpha, beta=2.0).beta_ == 2.0
        joint = JointDMPConfig(n_dims=D, n_steps=70, alpha=alpha)
        assert joint.dmp_config().beta_ == alpha / 4
        assert JointDMPConfig(n_dims=D, n_steps=70, alpha=alpha, beta=2.0).dmp_config().beta_ == 2.0
    m = vae_dmp()
    assert m.config.dmp_config().beta_ == BETA and m.dmp.beta_ == BETA
    assert m.mlp_w.w_scale == ALPHA * BETA and m.eps_scale == ALPHA * BETA
    explicit = VAEDMPConfig(**{**SMALL, "beta": 5.0})
    assert explicit.dmp_config().beta_ == 5.0


def test_transition_matrix_and_control_are_eq10_eq11():
    cfg = core.DMPConfig(alpha=ALPHA, n_basis=K)
    dt, a, b = DT, ALPHA, BETA
    a_paper = torch.tensor([[-dt * a * b, -dt * a + 1.0], [-a * b, -a]], dtype=F64) * dt
    a_paper = a_paper + torch.eye(2, dtype=F64)
    torch.testing.assert_close(core.transition_matrix(cfg, dt, dtype=F64), a_paper)
    g = torch.Generator().manual_seed(4)
    goal = torch.randn(3, Z, generator=g, dtype=F64)
    f = torch.randn(3, 5, Z, generator=g, dtype=F64)
    eps = torch.randn(3, 5, Z, generator=g, dtype=F64)
    u = (a * b * goal[:, None] + f + eps) * dt  # (B, T, Z)
    b_paper = torch.stack([u * dt, u], dim=-1)  # [dt, 1]^T u
    torch.testing.assert_close(core.control_input(cfg, dt, goal, f, eps), b_paper)


@pytest.mark.parametrize("tau", [1.0, 1.6])
def test_one_step_and_linear_form_are_eq8(tau):
    cfg = core.DMPConfig(alpha=ALPHA, tau=tau, n_basis=K)
    g = torch.Generator().manual_seed(5)
    z, zd, goal, f, eps = (torch.randn(4, Z, generator=g, dtype=F64) for _ in range(5))
    want_z, want_zd = hand_step(z, zd, goal, f, eps, tau=tau)
    got_z, got_zd = core.transition_step(cfg, DT, z, zd, goal, f, eps)
    torch.testing.assert_close(got_z, want_z, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(got_zd, want_zd, rtol=1e-12, atol=1e-12)
    # s_{t+1} = A s_t + b_t (eq. 9) is the same step
    a = core.transition_matrix(cfg, DT, dtype=F64)
    b = core.control_input(cfg, DT, goal, f[:, None], eps[:, None])[:, 0]  # (B, Z, 2)
    s1 = torch.einsum("ij,bzj->bzi", a, torch.stack([z, zd], -1)) + b
    torch.testing.assert_close(s1[..., 0], want_z, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(s1[..., 1], want_zd, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("tau", [1.0, 1.6])
def test_closed_form_rollout_is_the_hand_loop_of_eq8(tau):
    cfg = core.DMPConfig(alpha=ALPHA, tau=tau, n_basis=K)
    g = torch.Generator().manual_seed(6)
    z0, zd0, goal = (torch.randn(3, Z, generator=g, dtype=F64) for _ in range(3))
    f = 30.0 * torch.randn(3, T - 1, Z, generator=g, dtype=F64)
    eps = 10.0 * torch.randn(3, T - 1, Z, generator=g, dtype=F64)
    want_z, want_zd = hand_loop(z0, zd0, goal, f, eps, tau=tau)
    got_z, got_zd = core.rollout(cfg, DT, z0, zd0, goal, f, eps)
    torch.testing.assert_close(got_z, want_z, rtol=1e-10, atol=1e-10)
    torch.testing.assert_close(got_zd, want_zd, rtol=1e-10, atol=1e-10)
    a = core.transition_matrix(cfg, DT, dtype=F64)
    s = core.rollout_linear(
        a, torch.stack([z0, zd0], -1), core.control_input(cfg, DT, goal, f, eps)
    )
    torch.testing.assert_close(s[..., 0], want_z, rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------- start / goal order
def test_generate_starts_at_first_frame_and_goes_to_last_with_g_minus_z0_scaling():
    m = vae_dmp(goal_scaling="delta")
    demos = random_demos()
    with torch.no_grad():
        r = m.generate(demos)
        mu = m.encoder(demos)[0]
        z0 = m.g(mu[:, 0])
        z_goal = m.g(mu[:, -1])
        z_dot0 = (m.g(mu[:, 1]) - z0) / DT
        w = hand_mlp_w(m.mlp_w, demos, ALPHA * BETA)
        f = torch.einsum("tk,nkz->ntz", hand_basis(torch.arange(T - 1), T, K), w)
        want, _ = hand_loop(z0, z_dot0, z_goal, f * (z_goal - z0)[:, None])
        torch.testing.assert_close(r.z, want, rtol=1e-10, atol=1e-10)
        torch.testing.assert_close(r.x, m.decoder(want), rtol=1e-10, atol=1e-10)
        flipped = demos.clone()
        flipped[:, 0], flipped[:, -1] = demos[:, -1], demos[:, 0]
        assert (m.generate(flipped).z - r.z).abs().max() > 1e-3


def test_goal_scale_delta_sign_in_the_latent_rollout():
    m = vae_dmp(goal_scaling="delta")
    g = torch.Generator().manual_seed(8)
    z0, zd0, goal = (torch.randn(2, Z, generator=g, dtype=F64) for _ in range(3))
    w = torch.randn(2, K, Z, generator=g, dtype=F64)
    phi = hand_basis(torch.arange(T - 1), T, K)
    f = torch.einsum("tk,nkz->ntz", phi, w) * (goal - z0)[:, None]
    with torch.no_grad():
        got = m.rollout_latent(z0, zd0, goal, w, T)
    torch.testing.assert_close(got, hand_loop(z0, zd0, goal, f)[0], rtol=1e-10, atol=1e-10)


# ---------------------------------------------------------------------------- joint-space DMP
TJ, KJ, ALPHA_J = 30, 8, 20.0


def reaching(n: int = 3, seed: int = 0) -> torch.Tensor:
    """(N, TJ, D) movements from a start to a goal at least 0.5 away, with a bump."""
    g = torch.Generator().manual_seed(seed)
    s = torch.linspace(0.0, 1.0, TJ, dtype=F64)[None, :, None]
    y0 = torch.randn(n, 1, D, generator=g, dtype=F64)
    delta = (torch.rand(n, 1, D, generator=g, dtype=F64) + 0.5) * torch.tensor([1.0, -1.0, 1.0])
    bump = torch.randn(n, 1, D, generator=g, dtype=F64)
    return y0 + delta * (10 * s**3 - 15 * s**4 + 6 * s**5) + bump * torch.sin(math.pi * s) ** 2


def hand_joint_fit(y: torch.Tensor, reg: float):
    """Eq. (4)-(5) by hand, "delta" scaling: w = argmin ||(g - y0) Phi w - f||^2 + reg ||w||^2."""
    dt, a, b = 1.0 / (TJ - 1), ALPHA_J, ALPHA_J / 4
    v = torch.diff(y, dim=1) / dt
    v = torch.cat([v[:, :1], v], dim=1)  # v_0 = (y_1 - y_0) / dt
    y0, g = y[:, 0], y[:, -1]
    f_target = (v[:, 1:] - v[:, :-1]) / dt - a * (b * (g[:, None] - y[:, :-1]) - v[:, :-1])
    phi = hand_basis(torch.arange(TJ - 1), TJ, KJ)  # (T-1, K)
    scale = g - y0  # (N, D)
    lhs = scale[..., None, None] ** 2 * (phi.T @ phi) + reg * torch.eye(KJ, dtype=F64)
    rhs = scale[..., None] * torch.einsum("tk,ntd->ndk", phi, f_target)
    w = torch.linalg.solve(lhs, rhs).permute(0, 2, 1)  # (N, K, D)
    return w, phi, (y[:, 1] - y0) / dt


def test_joint_dmp_fit_and_rollout_by_hand_with_g_minus_y0_scaling():
    cfg = JointDMPConfig(n_dims=D, n_steps=TJ, n_basis=KJ, alpha=ALPHA_J, goal_scaling="delta")
    m = JointDMP(cfg)
    y = reaching()
    w, phi, z_dot0 = hand_joint_fit(y, cfg.reg)
    y0, g = y[:, 0], y[:, -1]
    kw = {"alpha": ALPHA_J, "beta": ALPHA_J / 4, "dt": 1.0 / (TJ - 1)}
    forcing = torch.einsum("tk,nkd->ntd", phi, w)
    want, _ = hand_loop(y0, z_dot0, g, forcing * (g - y0)[:, None], **kw)
    torch.testing.assert_close(m.generate(y).x, want, rtol=1e-8, atol=1e-8)
    assert float((want - y).abs().max()) < 0.05  # the fit is good: not a vacuous comparison
    # a new start and goal: f scaled by (g' - y0'), the velocity by (g' - y0') / (g - y0)
    fit = fit_weights(y, cfg.dmp_config(), 1.0 / (TJ - 1), cfg.reg)
    new_g, new_y0 = g + torch.tensor([0.3, -0.2, 0.5]), y0 - 0.4
    ratio = (new_g - new_y0) / (g - y0)
    want_new, _ = hand_loop(
        new_y0, z_dot0 * ratio, new_g, forcing * (new_g - new_y0)[:, None], **kw
    )
    got_new = rollout_joint(fit, cfg.dmp_config(), goal=new_g, start=new_y0, tau=1.0)
    torch.testing.assert_close(got_new, want_new, rtol=1e-8, atol=1e-8)
    # the model's latent rollout scales by (z_goal - z0)
    got_lat = m.rollout_latent(new_y0, z_dot0, new_g, w, TJ)
    want_lat, _ = hand_loop(new_y0, z_dot0, new_g, forcing * (new_g - new_y0)[:, None], **kw)
    torch.testing.assert_close(got_lat, want_lat, rtol=1e-10, atol=1e-10)
