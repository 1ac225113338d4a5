"""VAE-DMP: a DMP in the latent space of a time-dependent VAE (DVBF), sec. II-C..E.

Training path over a subsequence x_{t0} .. x_{t0+L-1} (B, L, D) of a demonstration:

* l = 1 (eq. 14, 16): every frame is encoded, z ~ q_phi(z | x) (eq. 12), z* = g(z), and decoded.
* l > 1 (eq. 15, 18): the latent DMP (eq. 8) starts at the encoded (sampled) first state z*_{t0},
  with the initial velocity from the first two encoded states (sec. II-C4; their means: the
  difference of two samples over dt would be noise of size sigma / dt), the goal z*_goal = g(mu(x_n)),
  the forcing term f_t = Phi(t) w with w = MLP_w(x_{1:n}) (eq. 2, 22) and the noise
  eps_{t+1} = eps_hat w_eps, eps_hat ~ p_gamma(. | x_{t+1}, z_t) (eq. 13); every later state is
  decoded.

Loss (eq. 21, analytic Gaussian terms, sum over dims, mean over batch and steps)::

    loss = -c (loglik_enc + loglik_trans) + E_q[log q(eps)] - c E_q[log p(eps)]
           + encoder_kl (E_q[log q(z)] - c E_q[log p(z)])

with p(eps_hat) = p(z) = N(0, I). The encoder term is not in eq. (21): it makes the latent density
of Fig. 9 a standard normal; it is annealed like the noise term (its log p part scales with c).

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp.checks import check_choice, check_int, check_optional_positive, check_positive
from vaedmp.models.components import (
    GaussianDecoder,
    GaussianEncoder,
    LatentDMPModel,
    NoiseNet,
    NoiseSteps,
    TransitionNet,
    check_last_dim,
    expected_log_q,
    expected_log_std_normal,
    register_scalar,
)
from vaedmp.models.settings import GaussianSettings, MLPwSettings

TransitionKind = Literal["mlp", "identity"]


@dataclass
class VAEDMPConfig(MLPwSettings, GaussianSettings):
    """VAE-DMP hyper-parameters; the defaults are the paper's humanoid set-up (sec. III-A).

    The fields of :class:`~vaedmp.models.settings.MLPwSettings` (the latent DMP and MLP_w) and
    :class:`~vaedmp.models.settings.GaussianSettings` (encoder and decoder), and:

    Attributes:
        transition: ``"mlp"`` -- z* = z + MLP(z) (sec. II-C2) -- or ``"identity"``.
        g_hidden: hidden units of the transition network g.
        noise_hidden: hidden units of the noise network p_gamma (eq. 13).
        w_eps_init: w_eps starts at ``w_eps_init`` * I (Z, Z).
        eps_scale: eps = eps_scale * eps_hat w_eps enters eq. (8) as an acceleration, like f;
            None gives the forcing weights' scale (``w_scale``, by default alpha beta), so that
            eps_hat ~ N(0, I) with w_eps ~ 0.1 I moves the attractor by ~0.1 latent units, as f
            does. With eps_scale = 1 the noise moves z by ~dt^2 per step and the noise path is
            inert (reconstruction = generation).
    """

    transition: TransitionKind = "mlp"
    g_hidden: int = 32
    noise_hidden: int = 200
    w_eps_init: float = 0.1
    eps_scale: float | None = None

    def __post_init__(self) -> None:
        MLPwSettings.__post_init__(self)
        GaussianSettings.__post_init__(self)
        check_choice("transition", self.transition, get_args(TransitionKind))
        check_int("g_hidden", self.g_hidden, 1)
        check_int("noise_hidden", self.noise_hidden, 1)
        check_positive("w_eps_init", self.w_eps_init)
        check_optional_positive("eps_scale", self.eps_scale)


class VAEDMP(LatentDMPModel):
    """VAE-DMP (sec. II-C..E); "VAE-DMP single" is the same class with 120 hidden units."""

    family = "vae_dmp"

    def __init__(self, config: VAEDMPConfig):
        super().__init__()
        self.config = config
        c = config
        z, d = c.latent_dim, c.n_dims
        self.encoder = GaussianEncoder(
            d, c.hidden, z, sigma_init=c.enc_sigma_init, sigma_floor=c.sigma_floor
        )
        self.g = TransitionNet(z, c.transition, c.g_hidden)
        self.decoder = GaussianDecoder(
            z, c.hidden, d, sigma_init=c.dec_sigma_init, learn_sigma=c.learn_dec_sigma
        )
        self.noise_net = NoiseNet(
            d + z, c.noise_hidden, z, sigma_init=1.0, sigma_floor=c.sigma_floor
        )
        self.w_eps = nn.Parameter(c.w_eps_init * torch.eye(z))  # (Z, Z)
        self._build_mlp_w(c)
        eps_scale = self.mlp_w.w_scale if c.eps_scale is None else c.eps_scale
        register_scalar(self, "eps_scale", float(eps_scale))
        register_scalar(self, "encoder_kl", c.encoder_kl)

    def noise(self, eps_hat: Tensor) -> Tensor:
        """(..., Z) eps_hat -> (..., Z) the system noise eps = eps_scale eps_hat w_eps (eq. 8)."""
        return self.eps_scale * eps_hat @ self.w_eps

    # -- latent space --------------------------------------------------------------------------
    def encode(self, x: Tensor) -> Tensor:
        """(..., D) -> (..., Z) latent means z* = g(mu(x))."""
        check_last_dim(x, self.config.n_dims, "D joints")
        return self.g(self.encoder(x)[0])

    # -- training ------------------------------------------------------------------------------
    def _frame_case(self, x: Tensor) -> bool:
        """Subsequences of one frame (l_sub = 1) train the l = 1 path alone (eq. 14)."""
        return x.dim() == 3 and x.shape[1] == 1 and self.config.init_velocity == "two_states"

    def draw_noise(self, batch: Batch) -> dict[str, Tensor]:
        """The standard-normal draws of one loss call, in this order (see :meth:`loss`).

        ``"z"`` (B, L, Z) for the encoder samples z ~ q_phi(z | x) and, unless l_sub = 1,
        ``"eps"`` (B, L-1, Z) for the noise samples eps_hat ~ p_gamma (eq. 13).
        """
        x = batch.x
        b, n, z = x.shape[0], x.shape[1], self.config.latent_dim
        noise = {"z": torch.randn(b, n, z, dtype=x.dtype, device=x.device)}
        if not self._frame_case(x):
            noise["eps"] = torch.randn(b, n - 1, z, dtype=x.dtype, device=x.device)
        return noise

    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Negative annealed lower bound of eq. (21) on a batch of subsequences.

        Args:
            batch: B subsequences (x: (B, L, D), t: (B, L), x_start and x_goal: (B, D), demo:
                (B, T, D)).
            c: the annealing weight c_{t_a} in [0.01, 1].
            noise: the standard-normal draws of :meth:`draw_noise` (default: drawn here from
                torch's global generator); given by the batched ensembles, which draw each
                member's from its own random state.

        Returns:
            loss (scalar) and detached terms: loglik_enc, loglik_trans, log_q_eps, log_p_eps,
            kl_eps, log_q_z, log_p_z, kl_z, recon_mse (transition path), recon_mse_enc.
        """
        x = batch.x  # (B, L, D)
        noise = self.draw_noise(batch) if noise is None else noise
        if self._frame_case(x):
            return self._frame_loss(x, c, noise["z"])  # l_sub = 1: eq. (14) alone
        self._check_subsequence(x)
        cfg, dt = self.dmp, self.dt
        n_trans = x.shape[1] - 1

        # l = 1: encode and decode every frame (eq. 12, 14, 16)
        mu, log_sigma = self.encoder(x)  # (B, L, Z) each
        z = self.g(mu + torch.exp(log_sigma) * noise["z"])  # (B, L, Z) z*
        log_q_z = expected_log_q(log_sigma).sum(-1).mean()
        log_p_z = expected_log_std_normal(mu, log_sigma).sum(-1).mean()

        # l > 1: the latent DMP from the encoded first state (eq. 8, 13, 15)
        z_goal, f = self.batch_forcing(batch)  # (B, Z), (B, L-1, Z)
        z_t = z[:, 0]  # (B, Z)
        z_dot = self._velocity(x, self.g(mu[:, :2]))  # (B, Z), from the means
        noise_step = NoiseSteps(self.noise_net, x[:, 1:])  # p_gamma(. | x_{t+1}, z_t), eq. (13)
        w_eps = self.eps_scale * self.w_eps  # (Z, Z): eps = eps_hat @ w_eps, see noise()
        states, eps_means, eps_raws = [], [], []
        for j in range(n_trans):
            m, raw = noise_step(j, z_t)  # (B, Z) each
            eps_hat = torch.addcmul(m, noise_step.sigma(raw), noise["eps"][:, j])  # eq. (13)
            z_t, z_dot = core.transition_step(cfg, dt, z_t, z_dot, z_goal, f[:, j], eps_hat @ w_eps)
            states.append(z_t)
            eps_means.append(m)
            eps_raws.append(raw)
        z_trans = torch.stack(states, dim=1)  # (B, L-1, Z)
        m_eps = torch.stack(eps_means, dim=1)  # (B, L-1, Z)
        s_eps = noise_step.log_sigma(torch.stack(eps_raws, dim=1))  # (B, L-1, Z)

        # decode both paths at once (eq. 16)
        x_both = self.decoder(torch.cat([z, z_trans], dim=1))  # (B, 2L-1, D)
        x_enc, x_hat = x_both[:, : n_trans + 1], x_both[:, n_trans + 1 :]
        loglik_enc = self.decoder.loglik(x, x_enc).mean()
        loglik_trans = self.decoder.loglik(x[:, 1:], x_hat).mean()
        log_q_eps = expected_log_q(s_eps).sum(-1).mean()
        log_p_eps = expected_log_std_normal(m_eps, s_eps).sum(-1).mean()

        k = self.encoder_kl.to(log_q_z.dtype)  # a 0-dim buffer (register_scalar)
        loss = (
            -c * (loglik_enc + loglik_trans)
            + (log_q_eps - c * log_p_eps)
            + k * (log_q_z - c * log_p_z)
        )
        with torch.no_grad():
            terms = {
                "loglik_enc": loglik_enc.detach(),
                "loglik_trans": loglik_trans.detach(),
                "log_q_eps": log_q_eps.detach(),
                "log_p_eps": log_p_eps.detach(),
                "kl_eps": (log_q_eps - log_p_eps).detach(),
                "log_q_z": log_q_z.detach(),
                "log_p_z": log_p_z.detach(),
                "kl_z": (log_q_z - log_p_z).detach(),
                "recon_mse": ((x_hat - x[:, 1:]) ** 2).mean(),
                "recon_mse_enc": ((x_enc - x) ** 2).mean(),
            }
        return loss, terms

    def _frame_loss(
        self, x: Tensor, c: float | Tensor, z_noise: Tensor
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """The loss of subsequences of one frame (l_sub = 1): the l = 1 path of eq. (14, 16) alone.

        Only that path and the encoder term count; the latent DMP, MLP_w and the noise network
        get no gradient (the l_sub ablation shows what that costs generation).
        """
        check_last_dim(x, self.config.n_dims, "D joints")
        mu, log_sigma = self.encoder(x)  # (B, 1, Z)
        z = self.g(mu + torch.exp(log_sigma) * z_noise)
        x_enc = self.decoder(z)  # (B, 1, D)
        loglik_enc = self.decoder.loglik(x, x_enc).mean()
        log_q_z = expected_log_q(log_sigma).sum(-1).mean()
        log_p_z = expected_log_std_normal(mu, log_sigma).sum(-1).mean()
        k = self.encoder_kl.to(log_q_z.dtype)
        loss = -c * loglik_enc + k * (log_q_z - c * log_p_z)
        zero = torch.zeros((), dtype=x.dtype, device=x.device)
        terms = {
            "loglik_enc": loglik_enc.detach(),
            "loglik_trans": zero,
            "kl_z": (log_q_z - log_p_z).detach(),
            "recon_mse_enc": ((x_enc - x) ** 2).mean().detach(),
        }
        return loss, terms

    # -- evaluation ----------------------------------------------------------------------------
    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): the transition path over the whole demonstration.

        It starts at the encoded start, with the noise network's means (no sampling) as eps.
        """
        cfg, dt = self.dmp, self.dt
        z_t, z_dot, z_goal, w = self.demo_dynamics(demos)  # (N, Z) x 3, (N, K, Z)
        t_len = demos.shape[1]
        phi = self.basis_at(torch.arange(t_len - 1, device=demos.device))  # (T-1, K)
        f = core.scaled_forcing(cfg, phi, w, z_goal, z_t)  # (N, T-1, Z)
        states = [z_t]
        for j in range(t_len - 1):
            m, _ = self.noise_net(torch.cat([demos[:, j + 1], z_t], dim=-1))
            z_t, z_dot = core.transition_step(cfg, dt, z_t, z_dot, z_goal, f[:, j], self.noise(m))
            states.append(z_t)
        return self.decode(torch.stack(states, dim=1))  # (N, T, D)
