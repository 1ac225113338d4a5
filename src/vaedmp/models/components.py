"""The building blocks shared by the neural model families (VAE-DMP, AE-DMP, plain VAE).

* :class:`MLP` -- the ReLU trunk (``d -> hidden -> ... -> out``, identity output; sec. III-A).
* :class:`GaussianEncoder` -- q_phi(z | x) = N(mu, diag(sigma^2)) with sigma^2 = (W h(x) + b)^2 (eq. 12).
* :class:`GaussianDecoder` -- p_theta(x | z) = N(mu_dec(z), diag(b_sigma^2)), a learned constant
  variance per output dimension (eq. 16-17).
* :class:`TransitionNet` -- z* = g(z), a small residual MLP or the identity (sec. II-C2).
* :class:`NoiseNet` -- p_gamma(eps_{t+1} | x_{t+1}, z_t) = N(mu_noise, Sigma_noise) (eq. 13).
* :class:`MLPw` -- w(x_{1:n}) = g2(g1(x_1), ..., g1(x_n)) (eq. 22).
* :class:`VelocityEncoder` -- the initial velocity predicted from x_{1:m} (sec. II-C4).
* :class:`LatentDMPModel` -- the part of a :class:`~vaedmp.models.base.DynamicsModel` that the
  latent-DMP families share: the latent DMP (``dmp.core``), MLP_w, the initial state and the
  zero-noise rollouts. Their config fields are in :mod:`vaedmp.models.settings`.

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis, h the
width of g1.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import DataError
from vaedmp.models.base import DynamicsModel, Rollout
from vaedmp.models.settings import LatentDMPSettings, MLPwSettings

LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------- shape checks
def check_last_dim(x: Tensor, n: int, what: str) -> None:
    """Raise DataError unless x is (..., n): ``what`` names the dimension (e.g. "D joints")."""
    if x.dim() < 1 or x.shape[-1] != n:
        raise DataError(f"expected a tensor (..., {n}) of {what}, got shape {tuple(x.shape)}")


def distinct_demos(batch: Batch) -> tuple[Tensor, Tensor | None]:
    """The distinct demonstrations (U, T, D) of a batch, by ``demo_index``, and where each row is.

    Returns:
        demos: (U, T, D), in the order of the sorted ``demo_index`` values.
        inverse: (B,) the row of each subsequence's demonstration in ``demos``; None where every
            subsequence has a demonstration of its own (``demos`` is then ``batch.demo``).
    """
    unique, inverse = torch.unique(batch.demo_index, return_inverse=True)
    if unique.numel() == batch.demo_index.numel():
        return batch.demo, None
    first = torch.zeros(unique.numel(), dtype=torch.long, device=inverse.device)
    first.scatter_(0, inverse, torch.arange(inverse.numel(), device=inverse.device))
    return batch.demo[first], inverse


# ---------------------------------------------------------------------------- Gaussian helpers
def register_scalar(module: nn.Module, name: str, value: float) -> None:
    """Keep a loss weight or scale of ``module`` as a 0-dim buffer, not a Python float.

    Not saved in the state dict (the config gives it). An ensemble
    (:mod:`vaedmp.train.ensemble`) stacks every buffer along its K axis, so its members may
    differ in such a value (e.g. ``encoder_kl`` or ``w_scale`` in the ablations) and each one
    computes with its own. Kept in float64, exact as the Python float it replaces: times a
    tensor with dimensions it takes that tensor's dtype; with another 0-dim tensor (a mean)
    cast it first (``.to(other.dtype)``), else the result would be float64.
    """
    module.register_buffer(name, torch.tensor(float(value), dtype=torch.float64), persistent=False)


def gaussian_loglik(x: Tensor, mean: Tensor, log_sigma: Tensor) -> Tensor:
    """Elementwise log N(x | mean, exp(log_sigma)^2); broadcasts, shape of ``x``."""
    return -0.5 * ((x - mean) * torch.exp(-log_sigma)) ** 2 - log_sigma - 0.5 * LOG_2PI


def expected_log_q(log_sigma: Tensor) -> Tensor:
    """Elementwise E_q[log q] of q = N(m, sigma^2): -(log sigma + (log 2 pi + 1) / 2)."""
    return -log_sigma - 0.5 * (LOG_2PI + 1.0)


def expected_log_std_normal(mean: Tensor, log_sigma: Tensor) -> Tensor:
    """Elementwise E_q[log N(0, 1)] of q = N(mean, sigma^2): -(log 2 pi + mean^2 + sigma^2) / 2."""
    return -0.5 * (LOG_2PI + mean**2 + torch.exp(2.0 * log_sigma))


# ---------------------------------------------------------------------------- networks
class MLP(nn.Module):
    """ReLU hidden layers and an identity output layer: in -> hidden... -> out."""

    def __init__(self, n_in: int, hidden: tuple[int, ...] | list[int], n_out: int):
        super().__init__()
        layers: list[nn.Module] = []
        width = n_in
        for h in hidden:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        layers.append(nn.Linear(width, n_out))
        self.net = nn.Sequential(*layers)

    @property
    def last(self) -> nn.Linear:
        """The output layer."""
        return self.net[-1]  # type: ignore[return-value]

    def forward(self, x: Tensor) -> Tensor:
        """(..., n_in) -> (..., n_out)."""
        return self.net(x)


class GaussianHead(nn.Module):
    """A ReLU trunk with two linear heads: mean and sigma = sqrt((W h + b)^2 + floor^2) (eq. 12).

    The square of a linear output is the paper's variance; the tiny floor keeps log sigma finite.
    The sigma head's bias starts at ``sigma_init`` so that training starts from a sensible width.
    """

    def __init__(
        self, n_in: int, hidden: int, n_out: int, *, sigma_init: float, sigma_floor: float
    ):
        super().__init__()
        self.trunk = nn.Sequential(nn.Linear(n_in, hidden), nn.ReLU())  # h_phi
        self.mean = nn.Linear(hidden, n_out)  # W_mu, b_mu
        self.sigma = nn.Linear(hidden, n_out)  # W_sigma, b_sigma
        with torch.no_grad():
            self.sigma.weight.mul_(0.1)
            self.sigma.bias.fill_(sigma_init)
        self.sigma_floor = float(sigma_floor)

    def forward(self, x: Tensor) -> tuple[Tensor, Tensor]:
        """(..., n_in) -> mean, log_sigma: (..., n_out) each."""
        h = self.trunk(x)
        raw = self.sigma(h)
        log_sigma = 0.5 * torch.log(raw**2 + self.sigma_floor**2)  # sigma^2 = (W h + b)^2 + floor^2
        return self.mean(h), log_sigma


class NoiseSteps:
    """:class:`NoiseNet` over a sequence whose first input part is known in advance.

    The noise network reads concat(x_{t+1}, z_t) (eq. 13) inside the rollout loop, where z_t is
    known only step by step. Its first layer splits as W_x x_{t+1} + W_z z_t + b: the x part of
    every step is one product before the loop, and each step adds one small product and runs the
    two heads as one fused product. The same numbers as ``NoiseNet.forward`` to rounding.

    Args:
        net: the noise network.
        x_next: (B, S, D) the first input part of every step (x_{t+1}).
    """

    def __init__(self, net: GaussianHead, x_next: Tensor):
        first: nn.Linear = net.trunk[0]  # type: ignore[assignment]
        d = x_next.shape[-1]
        self.pre = torch.nn.functional.linear(x_next, first.weight[:, :d], first.bias)  # (B, S, H)
        self.w_z = first.weight[:, d:].t()  # (Z, H)
        self.w_heads = torch.cat([net.mean.weight, net.sigma.weight], dim=0).t()  # (H, 2 Z)
        self.b_heads = torch.cat([net.mean.bias, net.sigma.bias], dim=0)  # (2 Z,)
        self.n_out = net.mean.out_features
        self.floor = torch.tensor(net.sigma_floor, dtype=self.pre.dtype, device=self.pre.device)

    def __call__(self, j: int, z: Tensor) -> tuple[Tensor, Tensor]:
        """Step j with the second input part z (B, Z) -> mean, raw (B, n_out) each.

        ``raw`` is the sigma head's output W h + b; :meth:`sigma` and :meth:`log_sigma` turn it
        into sigma = sqrt(raw^2 + floor^2) (one operation inside a loop) and log sigma (for all
        steps at once after it).
        """
        h = torch.relu(self.pre[:, j] + z @ self.w_z)  # (B, H)
        out = torch.addmm(self.b_heads, h, self.w_heads)  # (B, 2 n_out)
        return out[:, : self.n_out], out[:, self.n_out :]

    def sigma(self, raw: Tensor) -> Tensor:
        """The width sqrt(raw^2 + floor^2) of the sigma head's output (eq. 13, as GaussianHead)."""
        return torch.hypot(raw, self.floor)

    def log_sigma(self, raw: Tensor) -> Tensor:
        """The log width log(raw^2 + floor^2) / 2, the value ``GaussianHead.forward`` returns."""
        return 0.5 * torch.log(raw**2 + self.floor**2)


class GaussianEncoder(GaussianHead):
    """q_phi(z | x) = N(mu, diag(sigma^2)) (eq. 12): (..., D) -> mu, log_sigma (..., Z)."""


class NoiseNet(GaussianHead):
    """p_gamma(eps_hat_{t+1} | x_{t+1}, z_t) (eq. 13): reads concat(x_{t+1}, z_t).

    forward: (..., D + Z) -> mean, log_sigma (..., Z) of eps_hat; eps = eps_hat @ w_eps.
    """


class GaussianDecoder(nn.Module):
    """p_theta(x | z) = N(mu_dec(z), diag(exp(log_sigma)^2)) (eq. 16-17).

    The mean is an MLP (Z -> hidden -> D, ReLU then identity); the variance is the constant
    b_sigma^2 of eq. (17), held as one log-sigma per output dimension (learned or fixed).
    """

    def __init__(
        self, n_latent: int, hidden: int, n_out: int, *, sigma_init: float, learn_sigma: bool
    ):
        super().__init__()
        self.mean = MLP(n_latent, [hidden], n_out)
        log_sigma = torch.full((n_out,), math.log(sigma_init))
        if learn_sigma:
            self.log_sigma = nn.Parameter(log_sigma)  # (D,)
        else:
            self.register_buffer("log_sigma", log_sigma)

    def forward(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., D) decoded mean."""
        return self.mean(z)

    def loglik(self, x: Tensor, mean: Tensor) -> Tensor:
        """The log-likelihood log p_theta(x | z) summed over D: (..., D), (..., D) mean -> (...)."""
        return gaussian_loglik(x, mean, self.log_sigma).sum(-1)


class TransitionNet(nn.Module):
    """z* = g(z) (sec. II-C2): ``"mlp"`` -- z + MLP(z), starting near the identity; or ``"identity"``."""

    def __init__(self, n_latent: int, kind: str, hidden: int):
        super().__init__()
        self.kind = kind
        if kind == "mlp":
            self.mlp = MLP(n_latent, [hidden], n_latent)
            with torch.no_grad():
                self.mlp.last.weight.mul_(0.01)
                self.mlp.last.bias.zero_()

    def forward(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., Z)."""
        if self.kind == "identity":
            return z
        return z + self.mlp(z)


class MLPw(nn.Module):
    """MLP_w of eq. (22): w(x_{1:n}) = g2(g1(x_1), ..., g1(x_n)).

    g1 = Linear(D, h) with a softmax per frame, applied to every frame; g2 = Linear(n h, K Z) with
    the identity activation, no hidden layers (sec. III-A, Fig. 3). The output is multiplied by
    ``w_scale`` (see :class:`~vaedmp.models.settings.LatentDMPSettings`).
    """

    def __init__(
        self, n_dims: int, n_steps: int, h: int, n_basis: int, n_latent: int, w_scale: float
    ):
        super().__init__()
        self.n_dims, self.n_steps = n_dims, n_steps
        self.n_basis, self.n_latent = n_basis, n_latent
        self.g1 = nn.Linear(n_dims, h)
        self.g2 = nn.Linear(n_steps * h, n_basis * n_latent)
        register_scalar(self, "w_scale", w_scale)

    def forward(self, demos: Tensor) -> Tensor:
        """(B, T, D) whole demonstrations -> (B, K, Z) forcing weights w."""
        if demos.dim() != 3 or tuple(demos.shape[1:]) != (self.n_steps, self.n_dims):
            raise DataError(
                f"MLP_w reads whole demonstrations of shape (N, {self.n_steps}, {self.n_dims}) "
                f"(n_steps, n_dims of the model), got {tuple(demos.shape)}"
            )
        a = torch.softmax(self.g1(demos), dim=-1)  # (B, T, h)
        w = self.g2(a.flatten(1))  # (B, K * Z)
        return self.w_scale * w.view(-1, self.n_basis, self.n_latent)  # (B, K, Z)


class VelocityEncoder(nn.Module):
    """The initial velocity from x_{1:m} (sec. II-C4): (B, m, D) -> (B, Z) = MLP(x_{1:m}) / dt.

    The network predicts the latent displacement of one step, so that its output has the scale of
    the two-state estimate (z_2 - z_1) / dt.
    """

    def __init__(self, n_dims: int, m: int, hidden: int, n_latent: int, dt: float):
        super().__init__()
        self.m, self.dt = m, dt
        self.mlp = MLP(m * n_dims, [hidden], n_latent)

    def forward(self, x: Tensor) -> Tensor:
        """(B, L >= m, D) -> (B, Z) initial velocity from the first m frames."""
        return self.mlp(x[:, : self.m].flatten(1)) / self.dt  # (B, Z)


# ---------------------------------------------------------------------------- shared model part
class LatentDMPModel(DynamicsModel):
    """What VAE-DMP and AE-DMP share: the latent DMP, MLP_w, initial state and rollouts.

    Subclasses build ``self.encoder`` and ``self.decoder`` and the dynamics: MLP_w and the
    velocity network via :meth:`_build_mlp_w` (VAE-DMP, the twin), or, for AE-DMP [5] without
    MLP_w, ``dmp`` and ``dt`` via :meth:`_build_dynamics`, ``velocity_encoder = None`` and an own
    :meth:`forcing_weights`. :meth:`encode` is ``encoder(x)`` unless overridden (VAE-DMP: the
    means after g).
    """

    config: LatentDMPSettings

    def _build_dynamics(self, config: LatentDMPSettings) -> float:
        """Set ``dmp`` and ``dt`` and the basis table; return the forcing weights' scale.

        The scale is ``w_scale``, by default alpha beta. The basis activations of every absolute
        step, Phi (T, K) of eq. (3), are computed once per dtype and device
        (:meth:`phi_table`) instead of in every training step.
        """
        self.dmp = config.dmp_config()
        self.dt = config.dt
        self._phi_tables: dict[tuple[torch.dtype, torch.device], Tensor] = {}
        return self.dmp.alpha * self.dmp.beta_ if config.w_scale is None else float(config.w_scale)

    def _build_mlp_w(self, config: MLPwSettings) -> None:
        """Build the dynamics with MLP_w (eq. 22) and, where configured, the velocity network."""
        w_scale = self._build_dynamics(config)
        self.mlp_w = MLPw(
            config.n_dims, config.n_steps, config.h, config.n_basis, config.latent_dim, w_scale
        )
        self.velocity_encoder = (
            VelocityEncoder(
                config.n_dims, config.init_frames, config.hidden, config.latent_dim, self.dt
            )
            if config.init_velocity == "encoder"
            else None
        )

    @property
    def latent_dim(self) -> int:
        """Z, the config's ``latent_dim``."""
        return self.config.latent_dim

    def encode(self, x: Tensor) -> Tensor:
        """(..., D) -> (..., Z), the deterministic encoder."""
        check_last_dim(x, self.config.n_dims, "D joints")
        return self.encoder(x)

    def decode(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., D) decoded means."""
        check_last_dim(z, self.config.latent_dim, "Z latent dims")
        return self.decoder(z)

    # -- pieces -----------------------------------------------------------------------------
    def _check_demos(self, demos: Tensor) -> None:
        c = self.config
        if demos.dim() != 3 or demos.shape[-1] != c.n_dims:
            raise DataError(f"expected demonstrations (N, T, {c.n_dims}), got {tuple(demos.shape)}")

    def _check_subsequence(self, x: Tensor) -> None:
        c = self.config
        need = c.init_frames if c.init_velocity == "encoder" else 2
        if x.dim() != 3 or x.shape[-1] != c.n_dims or x.shape[1] < need:
            raise DataError(
                f"expected subsequences (B, L >= {need}, {c.n_dims}) for init_velocity="
                f"{c.init_velocity!r}, got {tuple(x.shape)}"
            )

    def basis_at(self, t: Tensor) -> Tensor:
        """(...) int64 absolute steps -> (..., K) basis activations Phi at s_t = t / (T - 1) (eq. 3)."""
        n = self.config.n_steps
        if bool(((t < 0) | (t >= n)).any()):
            raise DataError(f"absolute steps must lie in 0 .. {n - 1} (n_steps - 1)")
        return self.phi_table(t.device)[t]  # (..., K)

    def phi_table(self, device: torch.device | None = None) -> Tensor:
        """(T, K) the basis activations of every absolute step (eq. 3), in the parameters' dtype.

        Computed in float64 once per (dtype, device) and kept (a pure function of the config).
        """
        dtype = next(self.parameters()).dtype
        device = torch.device(device) if device is not None else next(self.parameters()).device
        key = (dtype, device)
        if key not in self._phi_tables:
            n = self.config.n_steps
            s = core.canonical_time(n, n, dtype=torch.float64)  # (T,)
            with torch.no_grad():
                table = core.basis_matrix(s, self.dmp).to(device=device, dtype=dtype)
            self._phi_tables[key] = table
        return self._phi_tables[key]

    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z) forcing weights w = MLP_w(x_{1:n}) (eq. 22)."""
        self._check_demos(demos)
        return self.mlp_w(demos)

    def batch_weights(self, batch: Batch) -> Tensor:
        """(B, K, Z) forcing weights of a batch's demonstrations.

        MLP_w runs once per distinct demonstration (``demo_index``): the B subsequences share a
        few demonstrations. Where the batch carries the data set's ``table``, MLP_w runs on the
        table and its rows are indexed (no data-dependent shapes: the path of batched ensembles).
        """
        if batch.table is not None:
            return self.forcing_weights(batch.table)[batch.demo_index]  # (B, K, Z)
        demos, inverse = distinct_demos(batch)  # (U, T, D), (B,)
        w = self.forcing_weights(demos)  # (U, K, Z)
        return w if inverse is None else w[inverse]  # (B, K, Z)

    def _velocity(self, x: Tensor, z_mean: Tensor) -> Tensor:
        """Initial velocity (B, Z) of a (sub)sequence x (B, L, D) with encoded means (B, L, Z)."""
        if self.velocity_encoder is not None:
            return self.velocity_encoder(x)
        return core.velocity_from_states(z_mean[:, 0], z_mean[:, 1], self.dt)

    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> z0, z_dot0 (N, Z) each: the encoded first frame and the initial velocity."""
        self._check_subsequence(demos)
        z = self.encode(demos[:, :2])  # (N, 2, Z)
        return z[:, 0], self._velocity(demos, z)

    def demo_dynamics(self, demos: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(N, T, D) -> z0, z_dot0, z_goal (N, Z) each and w (N, K, Z) of each demonstration.

        The encoded start (means) and initial velocity, the encoded final frame as the goal and
        the forcing weights: what a rollout of the whole demonstration starts from.
        """
        self._check_demos(demos)
        z0, z_dot0 = self.initial_state(demos)  # (N, Z) each
        z_goal = self.encode(demos[:, -1])  # (N, Z)
        return z0, z_dot0, z_goal, self.forcing_weights(demos)

    def batch_forcing(self, batch: Batch) -> tuple[Tensor, Tensor]:
        """The latent goal (B, Z) and goal-scaled forcing term (B, L-1, Z) of a batch.

        The goal and the start of the goal scaling are the encoded ``x_goal`` and ``x_start``
        of each subsequence's demonstration; the basis is read at the absolute steps ``t``.
        """
        ends = self.encode(torch.stack([batch.x_start, batch.x_goal], dim=1))  # (B, 2, Z)
        z_start, z_goal = ends[:, 0], ends[:, 1]  # (B, Z) each
        phi = self.phi_table(batch.t.device)[batch.t[:, :-1]]  # (B, L-1, K): valid steps
        w = self.batch_weights(batch)  # (B, K, Z)
        return z_goal, core.scaled_forcing(self.dmp, phi, w, z_goal, z_start)

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout: eps = 0, the closed form from :meth:`demo_dynamics`."""
        z0, z_dot0, z_goal, w = self.demo_dynamics(demos)
        z = self.rollout_latent(z0, z_dot0, z_goal, w, demos.shape[1])  # (N, T, Z)
        return Rollout(x=self.decode(z), z=z)
