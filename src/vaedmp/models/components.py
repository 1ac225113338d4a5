"""Building blocks shared by the neural model families (VAE-DMP, AE-DMP, plain VAE).

* :class:`MLP` -- the ReLU trunk (``d -> hidden -> ... -> out``, identity output; sec. III-A).
* :class:`GaussianEncoder` -- q_phi(z | x) = N(mu, diag(sigma^2)) with sigma^2 = (W h(x) + b)^2 (eq. 12).
* :class:`GaussianDecoder` -- p_theta(x | z) = N(mu_dec(z), diag(b_sigma^2)), a learned constant
  variance per output dimension (eq. 16-17).
* :class:`TransitionNet` -- z* = g(z), a small residual MLP or the identity (sec. II-C2).
* :class:`NoiseNet` -- p_gamma(eps_{t+1} | x_{t+1}, z_t) = N(mu_noise, Sigma_noise) (eq. 13).
* :class:`MLPw` -- w(x_{1:n}) = g2(g1(x_1), ..., g1(x_n)) (eq. 22).
* :class:`VelocityEncoder` -- the initial velocity predicted from x_{1:m} (sec. II-C4).
* :class:`LatentDMPSettings` -- the config fields every latent-DMP family shares, validated.
* :class:`LatentDMPModel` -- the part of a :class:`MovementModel` that both latent-DMP families
  share: the latent DMP (``dmp.core``), MLP_w, the initial state and the zero-noise rollouts.

Shapes: B batch, L subsequence steps, T demonstration steps, D joints, Z latent, K basis, h the
width of g1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.base import MovementModel, Rollout

LOG_2PI = math.log(2.0 * math.pi)


# ---------------------------------------------------------------------------- validation helpers
def check_int(key: str, value: object, minimum: int = 1) -> None:
    """Raise ConfigError unless ``value`` is an int >= minimum (bools are not ints here)."""
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(key, value, f"an integer >= {minimum}")


def check_positive(key: str, value: object, *, allow_zero: bool = False) -> None:
    """Raise ConfigError unless ``value`` is a finite number > 0 (>= 0 with allow_zero)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    if ok:
        ok = value >= 0 if allow_zero else value > 0
    if not ok:
        raise ConfigError(
            key, value, "a non-negative number" if allow_zero else "a positive number"
        )


def check_choice(key: str, value: object, choices: tuple[str, ...]) -> None:
    if value not in choices:
        raise ConfigError(key, value, "one of " + ", ".join(repr(c) for c in choices))


def check_bool(key: str, value: object) -> None:
    if not isinstance(value, bool):
        raise ConfigError(key, value, "true or false")


def check_latent_dmp_fields(c: object) -> None:
    """The checks every latent-DMP config shares: sizes (n_dims, n_steps, latent_dim, hidden,
    n_basis) and the DMP fields (alpha, beta, tau, basis, width, goal_scaling, eta, w_scale)."""
    check_int("n_dims", c.n_dims, 1)
    check_int("n_steps", c.n_steps, 3)
    check_int("latent_dim", c.latent_dim, 1)
    check_int("hidden", c.hidden, 1)
    check_int("n_basis", c.n_basis, 1)
    check_positive("alpha", c.alpha)
    if c.beta is not None:
        check_positive("beta", c.beta)
    check_positive("tau", c.tau)
    check_choice("basis", c.basis, ("time", "phase"))
    check_positive("width", c.width)
    check_choice("goal_scaling", c.goal_scaling, ("none", "delta", "normalised"))
    check_positive("eta", c.eta)
    if c.w_scale is not None:
        check_positive("w_scale", c.w_scale)


def check_stable(c: object) -> None:
    """ConfigError on n_steps unless the explicit step of eq. (8) is stable at the config's
    alpha, tau and dt = 1 / (n_steps - 1) (spectral radius below 1)."""
    radius = core.spectral_radius(c.dmp_config(), c.dt)
    if not radius < 1.0:
        raise ConfigError(
            "n_steps",
            c.n_steps,
            f"enough steps for a stable latent DMP at alpha = {c.alpha}, tau = {c.tau} "
            f"(dt = 1/(n_steps - 1) gives spectral radius {radius:.3g} >= 1; use more steps "
            "or a smaller alpha)",
        )


def check_last_dim(x: Tensor, n: int, what: str) -> None:
    """Raise DataError unless x is (..., n): ``what`` names the dimension (e.g. "D joints")."""
    if x.dim() < 1 or x.shape[-1] != n:
        raise DataError(f"expected a tensor (..., {n}) of {what}, got shape {tuple(x.shape)}")


# ---------------------------------------------------------------------------- Gaussian helpers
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
        """log p_theta(x | z) summed over D, from the decoded mean: (..., D), (..., D) -> (...)."""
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
    ``w_scale`` (see :class:`LatentDMPSettings`).
    """

    def __init__(
        self, n_dims: int, n_steps: int, h: int, n_basis: int, n_latent: int, w_scale: float
    ):
        super().__init__()
        self.n_dims, self.n_steps = n_dims, n_steps
        self.n_basis, self.n_latent = n_basis, n_latent
        self.g1 = nn.Linear(n_dims, h)
        self.g2 = nn.Linear(n_steps * h, n_basis * n_latent)
        self.w_scale = float(w_scale)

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
        return self.mlp(x[:, : self.m].flatten(1)) / self.dt  # (B, Z)


# ---------------------------------------------------------------------------- shared config
@dataclass
class LatentDMPSettings:
    """Config fields shared by the latent-DMP families with MLP_w (VAE-DMP, the AE-DMP twin).

    Attributes:
        n_dims: D, the joints of the data (data-linked).
        n_steps: T, the demonstration length MLP_w reads (data-linked); the latent DMP's step is
            dt = 1 / (n_steps - 1), a normalised duration of 1.
        latent_dim: d' = Z.
        hidden: units of the encoder's and decoder's hidden layer (d -> hidden -> d' -> hidden -> d).
        h: output width of g1 in MLP_w (10 for the humanoid, 5 for the robot; eq. 22).
        n_basis: K basis functions (50 in the paper).
        alpha: DMP damping constant relative to dt = 1 / (n_steps - 1). 25 is the usual choice of
            Ijspeert et al. (2013); with beta = alpha / 4 the latent system settles in about a
            third of the normalised duration, so the forcing term, not the attractor, shapes the
            movement, and alpha dt = 25 / 69 keeps the explicit step of eq. (8) stable at T = 70.
        beta: stiffness; None is critical damping beta = alpha / 4 (sec. III-A).
        tau: time constant of training and generation (1 reproduces the demonstration's duration).
        basis: ``"time"`` (eq. 3) or ``"phase"`` (see :class:`vaedmp.dmp.core.DMPConfig`).
        width: basis width as a multiple of the spacing of the centres.
        goal_scaling: ``"none"``, ``"delta"`` (f (g - z0)) or ``"normalised"`` (sec. II-G).
        eta: the small constant of the ``"normalised"`` goal scaling.
        init_velocity: ``"two_states"`` -- (z_2 - z_1) / dt from the first two encoded states, or
            ``"encoder"`` -- a network on x_{1:m} (sec. II-C4).
        init_frames: m for ``init_velocity="encoder"`` (2 <= m <= the subsequence length).
        w_scale: the forcing weights are ``w_scale`` times MLP_w's output; None gives alpha beta,
            so that MLP_w's output is in units of latent position (f = alpha beta Phi w' shifts
            the attractor by Phi w'), which keeps the networks' outputs O(1) while the forcing term
            needs accelerations of order alpha beta.
    """

    n_dims: int
    n_steps: int
    latent_dim: int = 5
    hidden: int = 200
    h: int = 10
    n_basis: int = 50
    alpha: float = 25.0
    beta: float | None = None
    tau: float = 1.0
    basis: str = "time"
    width: float = 1.0
    goal_scaling: str = "none"
    eta: float = 1e-3
    init_velocity: str = "two_states"
    init_frames: int = 2
    w_scale: float | None = None

    def __post_init__(self) -> None:
        check_latent_dmp_fields(self)
        check_int("h", self.h, 1)
        check_choice("init_velocity", self.init_velocity, ("two_states", "encoder"))
        check_int("init_frames", self.init_frames, 2)
        if self.init_frames > self.n_steps:
            raise ConfigError("init_frames", self.init_frames, f"at most n_steps = {self.n_steps}")
        check_stable(self)

    def dmp_config(self) -> core.DMPConfig:
        return core.DMPConfig(
            alpha=float(self.alpha),
            beta=None if self.beta is None else float(self.beta),
            tau=float(self.tau),
            n_basis=self.n_basis,
            basis=self.basis,  # type: ignore[arg-type]
            width=float(self.width),
            goal_scaling=self.goal_scaling,  # type: ignore[arg-type]
            eta=float(self.eta),
        )

    @property
    def dt(self) -> float:
        return 1.0 / (self.n_steps - 1)


# ---------------------------------------------------------------------------- shared model part
class LatentDMPModel(MovementModel):
    """What VAE-DMP and AE-DMP share: the latent DMP, MLP_w, initial state and rollouts.

    Subclasses build ``self.mlp_w`` (via :meth:`_build_dynamics`) and implement
    :meth:`encode` (means after g) and :meth:`decode`. AE-DMP [5] has no MLP_w: it builds
    ``dmp``, ``dt`` and ``velocity_encoder`` itself and overrides :meth:`forcing_weights`.
    """

    config: LatentDMPSettings

    def _build_dynamics(self, config: LatentDMPSettings) -> None:
        self.dmp = config.dmp_config()
        self.dt = config.dt
        w_scale = self.dmp.alpha * self.dmp.beta_ if config.w_scale is None else config.w_scale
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
        return self.config.latent_dim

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
        s = core.canonical_time(n, n, device=t.device, dtype=self._dtype)  # (T,)
        return core.basis_matrix(s[t], self.dmp)  # (..., K)

    @property
    def _dtype(self) -> torch.dtype:
        """The dtype of the model's parameters (the first one; a model need not have MLP_w)."""
        return next(self.parameters()).dtype

    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z) forcing weights w = MLP_w(x_{1:n}) (eq. 22)."""
        self._check_demos(demos)
        return self.mlp_w(demos)

    def batch_weights(self, batch: Batch) -> Tensor:
        """(B, K, Z) forcing weights of a batch's demonstrations, MLP_w run once per distinct
        demonstration (``demo_index``): the B subsequences share a few demonstrations."""
        unique, inverse = torch.unique(batch.demo_index, return_inverse=True)
        if unique.numel() == batch.demo_index.numel():
            return self.forcing_weights(batch.demo)
        first = torch.zeros(unique.numel(), dtype=torch.long, device=inverse.device)
        first.scatter_(0, inverse, torch.arange(inverse.numel(), device=inverse.device))
        return self.forcing_weights(batch.demo[first])[inverse]  # (B, K, Z)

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

    def rollout_latent(
        self,
        z0: Tensor,
        z_dot0: Tensor,
        z_goal: Tensor,
        w: Tensor,
        n_steps: int,
        *,
        tau: float | None = None,
        z_goal_fit: Tensor | None = None,
        z0_fit: Tensor | None = None,
    ) -> Tensor:
        """Zero-noise latent DMP rollout in closed form (eq. 9-11 via ``core.rollout``).

        Args:
            z0, z_dot0: (N, Z) initial state.
            z_goal: (N, Z) goal, or (N, n_steps - 1, Z) one per transition (switching, eq. 23).
            w: (N, K, Z) forcing weights, or (N, n_steps - 1, K, Z) one set per transition.
            n_steps: number of steps of the result (use ``core.n_steps_for_tau`` for tau != 1).
            tau: time constant (None: the config's); the basis is read at s_t = t / ((T - 1) tau).
            z_goal_fit, z0_fit: (N, Z) goal and start the weights were fitted to (goal scaling
                ``"normalised"``; default: z_goal and z0).

        Returns:
            z: (N, n_steps, Z), z[:, 0] = z0.
        """
        if n_steps < 2:
            raise ConfigError("n_steps", n_steps, "at least 2 steps for a rollout")
        cfg = self.dmp if tau is None else replace(self.dmp, tau=float(tau))
        n = n_steps - 1
        s = core.canonical_time(n, self.config.n_steps, cfg.tau, device=z0.device, dtype=z0.dtype)
        phi = core.basis_matrix(s, cfg)  # (T-1, K)
        if w.dim() == 3:
            f = core.forcing(phi, w)  # (N, T-1, Z)
        elif w.dim() == 4 and w.shape[1] == n:
            f = torch.einsum("tk,ntkz->ntz", phi, w)  # (N, T-1, Z)
        else:
            raise DataError(f"w must be (N, K, Z) or (N, {n}, K, Z), got {tuple(w.shape)}")
        if z_goal.dim() == 2:
            scale = core.goal_scale(cfg, z_goal, z0, z_goal_fit, z0_fit)[:, None]  # (N, 1, Z)
        elif z_goal.dim() == 3 and z_goal.shape[1] == n:
            fit_g = (
                z_goal_fit[:, None]
                if z_goal_fit is not None and z_goal_fit.dim() == 2
                else z_goal_fit
            )
            fit_0 = None if z0_fit is None else z0_fit[:, None]
            scale = core.goal_scale(cfg, z_goal, z0[:, None], fit_g, fit_0)  # (N, T-1, Z)
        else:
            raise DataError(f"z_goal must be (N, Z) or (N, {n}, Z), got {tuple(z_goal.shape)}")
        z, _ = core.rollout(cfg, self.dt, z0, z_dot0, z_goal, f * scale)  # (N, T, Z)
        return z

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout: eps = 0, closed form from the encoded start (means), the goal
        (the encoded final frame) and MLP_w's weights of each demonstration."""
        self._check_demos(demos)
        z0, z_dot0 = self.initial_state(demos)  # (N, Z) each
        z_goal = self.encode(demos[:, -1])  # (N, Z)
        w = self.forcing_weights(demos)  # (N, K, Z)
        z = self.rollout_latent(z0, z_dot0, z_goal, w, demos.shape[1])  # (N, T, Z)
        return Rollout(x=self.decode(z), z=z)
