"""The DMP core: pure, batched, differentiable torch functions (no state, no Lightning).

Notation (the paper's): ``z`` position, ``z_dot`` velocity, ``z_goal`` goal, ``f`` forcing term,
``w`` forcing weights, ``eps`` system noise, ``alpha``/``beta`` damping constants, ``tau`` time
constant, ``dt`` step duration, ``K`` basis functions.

The transition is eq. (8) generalised with the time constant in the usual place (Ijspeert et al.
2013, and eq. 4 of the paper)::

    tau^2 z_ddot_{t+1} = alpha (beta (z_goal - z_t) - tau z_dot_t) + f_t + eps_t
    z_dot_{t+1}        = z_dot_t + dt z_ddot_{t+1}
    z_{t+1}            = z_t + dt z_dot_{t+1}

which is exactly eq. (8) for ``tau = 1`` and the linear system ``s_{t+1} = A s_t + b_t`` of
eq. (9)-(11) with ``s = (z, z_dot)`` per dimension.

Time convention: a rollout of ``T`` steps returns ``z[:, 0] = z0`` and ``T - 1`` transitions;
the forcing and noise tensors therefore have ``T - 1`` steps (step ``t`` drives ``t -> t+1``).
Basis functions are indexed by absolute step (eq. 3) through the canonical time
``s_t = t / ((n_ref - 1) tau)`` in [0, 1] at ``tau = 1``.

The closed-form rollout multiplies the controls by a fixed linear operator (powers of A arranged
as a lower-triangular Toeplitz matrix, eq. 9). The operator depends only on the values
(alpha, beta, tau, dt, T, dtype, device); it is computed once per such key in float64 and cached
(a pure function of its key: the result never depends on earlier calls).

Stability: the semi-implicit Euler transition is stable only for dt alpha / tau below about 1.66
(critical damping); :func:`spectral_radius` tells, e.g. alpha = 25 needs at least 17 steps over
the nominal duration 1.

Shapes: B batch, T steps, Z dims (latent or joint), K basis functions.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Literal

import torch
from torch import Tensor

from vaedmp.errors import ConfigError

BasisKind = Literal["time", "phase"]
GoalScaling = Literal["none", "delta", "normalised"]


@dataclass(frozen=True)
class DMPConfig:
    """Hyper-parameters of one DMP (latent or joint space).

    Attributes:
        alpha: damping constant alpha > 0 (eq. 1).
        beta: stiffness constant; ``None`` gives critical damping beta = alpha / 4.
        tau: time constant (temporal scaling; 1 reproduces the demonstration's duration).
        n_basis: K Gaussian basis functions (eq. 3).
        basis: ``"time"`` -- Gaussians over the canonical time s in [0, 1] (eq. 3), or
            ``"phase"`` -- Gaussians over the phase x = exp(-alpha_x s) of a canonical system,
            with the forcing term gated by x (Ijspeert et al. 2013).
        width: basis width as a multiple of the spacing between neighbouring centres.
        alpha_x: canonical-system decay; the default makes the phase reach 0.01 at s = 1, so the
            forcing term is off at the nominal end (a phase still at 0.37 misses the goal).
        goal_scaling: how the forcing term follows a changed goal (sec. II-G): ``"none"``,
            ``"delta"`` -- f * (g - y0), or ``"normalised"`` -- f * (g - y0) / (|g_fit - y0_fit| + eta).
        eta: the small positive constant of the ``"normalised"`` scaling.
    """

    alpha: float = 25.0
    beta: float | None = None
    tau: float = 1.0
    n_basis: int = 50
    basis: BasisKind = "time"
    width: float = 1.0
    alpha_x: float = -math.log(0.01)
    goal_scaling: GoalScaling = "none"
    eta: float = 1e-3

    def __post_init__(self) -> None:
        if not self.alpha > 0:
            raise ConfigError("alpha", self.alpha, "a positive number")
        if self.beta is not None and not self.beta > 0:
            raise ConfigError("beta", self.beta, "a positive number or null (alpha / 4)")
        if not self.tau > 0:
            raise ConfigError("tau", self.tau, "a positive number")
        if int(self.n_basis) != self.n_basis or self.n_basis < 1:
            raise ConfigError("n_basis", self.n_basis, "a positive integer")
        if self.basis not in ("time", "phase"):
            raise ConfigError("basis", self.basis, "'time' or 'phase'")
        if not self.width > 0:
            raise ConfigError("width", self.width, "a positive number")
        if self.goal_scaling not in ("none", "delta", "normalised"):
            raise ConfigError("goal_scaling", self.goal_scaling, "'none', 'delta' or 'normalised'")
        if not self.eta > 0:
            raise ConfigError("eta", self.eta, "a small positive number")

    @property
    def beta_(self) -> float:
        """beta, with the critical-damping default beta = alpha / 4."""
        return self.alpha / 4.0 if self.beta is None else float(self.beta)


# ---------------------------------------------------------------------------- basis (eq. 2-3)
def canonical_time(n_steps: int, n_ref: int, tau: float = 1.0, *, device=None, dtype=None) -> Tensor:
    """(T,) canonical time s_t = t / ((n_ref - 1) tau) of absolute steps t = 0 .. n_steps - 1."""
    t = torch.arange(n_steps, device=device, dtype=dtype or torch.get_default_dtype())
    return t / (max(n_ref - 1, 1) * tau)


def basis_matrix(s: Tensor, cfg: DMPConfig) -> Tensor:
    """Normalised basis activations Phi so that the forcing term is f = Phi @ w (eq. 2-3).

    Args:
        s: (...,) canonical time in [0, 1] (values beyond 1 are allowed: the basis decays).
        cfg: the DMP configuration (number, kind and width of the basis functions).

    Returns:
        (..., K) rows Psi_i(s) / sum_j Psi_j(s); for ``basis="phase"`` multiplied by the phase x.
    """
    k = cfg.n_basis
    grid = torch.linspace(0.0, 1.0, k, device=s.device, dtype=s.dtype)
    spacing = 1.0 / max(k - 1, 1)
    if cfg.basis == "time":
        sigma = cfg.width * spacing
        log_psi = -0.5 * ((s[..., None] - grid) / sigma) ** 2  # (..., K)
        return torch.softmax(log_psi, dim=-1)  # = Psi / sum(Psi), stable far from all centres
    x = torch.exp(-cfg.alpha_x * s)  # (...,) phase of the canonical system
    centres = torch.exp(-cfg.alpha_x * grid)  # (K,)
    # widths from the spacing of neighbouring centres in phase space
    gaps = torch.cat([centres[:-1] - centres[1:], (centres[-2:-1] - centres[-1:])]) if k > 1 else centres
    sigma = cfg.width * gaps
    log_psi = -0.5 * ((x[..., None] - centres) / sigma) ** 2
    return torch.softmax(log_psi, dim=-1) * x[..., None]


def forcing(phi: Tensor, w: Tensor) -> Tensor:
    """Forcing term f_t = sum_i Phi_i(t) w_i (eq. 2).

    Args:
        phi: (T, K) or (B, T, K) basis activations.
        w: (B, K, Z) weights.

    Returns:
        (B, T, Z).
    """
    if phi.dim() == 2:
        return torch.einsum("tk,bkz->btz", phi, w)
    return torch.einsum("btk,bkz->btz", phi, w)


def goal_scale(
    cfg: DMPConfig,
    z_goal: Tensor,
    z0: Tensor,
    z_goal_fit: Tensor | None = None,
    z0_fit: Tensor | None = None,
) -> Tensor:
    """The factor that multiplies the forcing term (sec. II-G), shape (B, Z).

    ``"none"`` gives ones; ``"delta"`` gives (g - y0); ``"normalised"`` gives
    (g - y0) / (|g_fit - y0_fit| + eta), where the ``_fit`` values are those of the demonstration
    the weights were fitted to (default: the same as ``z_goal`` and ``z0``).
    """
    delta = z_goal - z0
    if cfg.goal_scaling == "none":
        return torch.ones_like(delta)
    if cfg.goal_scaling == "delta":
        return delta
    g_fit = z_goal if z_goal_fit is None else z_goal_fit
    y_fit = z0 if z0_fit is None else z0_fit
    return delta / ((g_fit - y_fit).abs() + cfg.eta)


# ---------------------------------------------------------------------------- transition (eq. 8-11)
def transition_matrix(cfg: DMPConfig, dt: float, *, device=None, dtype=None) -> Tensor:
    """A of eq. (10) for the state (z, z_dot) of one dimension, shape (2, 2)."""
    a, b, tau = cfg.alpha, cfg.beta_, cfg.tau
    return torch.tensor(
        [
            [1.0 - dt * dt * a * b / tau**2, dt - dt * dt * a / tau],
            [-dt * a * b / tau**2, 1.0 - dt * a / tau],
        ],
        device=device,
        dtype=dtype or torch.get_default_dtype(),
    )


def control_input(cfg: DMPConfig, dt: float, z_goal: Tensor, f: Tensor, eps: Tensor | None = None) -> Tensor:
    """b_t of eq. (11): [dt, 1]^T (alpha beta z_goal + f_t + eps_t) dt / tau^2.

    Args:
        z_goal: (B, Z) goal.
        f: (B, T, Z) forcing term (already goal-scaled).
        eps: (B, T, Z) noise or None for zero noise.

    Returns:
        (B, T, Z, 2) control for the state (z, z_dot).
    """
    u = cfg.alpha * cfg.beta_ * z_goal[:, None, :] + f
    if eps is not None:
        u = u + eps
    u = u * (dt / cfg.tau**2)  # (B, T, Z)
    return torch.stack([u * dt, u], dim=-1)  # (B, T, Z, 2)


def matrix_powers(a: Tensor, n: int) -> Tensor:
    """(n, 2, 2) powers A^0 .. A^{n-1}, by doubling (log2(n) batched products, no step loop)."""
    p = torch.eye(a.shape[-1], device=a.device, dtype=a.dtype)[None]  # (1, 2, 2)
    while p.shape[0] < n:
        m = p.shape[0]
        a_m = p[-1] @ a  # A^m
        p = torch.cat([p, a_m[None] @ p], dim=0)  # A^0 .. A^{2m-1}
    return p[:n]


def rollout_linear(a: Tensor, s0: Tensor, b: Tensor) -> Tensor:
    """Closed-form solution of s_{t+1} = A s_t + b_t (eq. 9) for all t at once.

    s_t = A^t s0 + sum_{k<t} A^{t-1-k} b_k, computed as one batched product with the
    lower-triangular block-Toeplitz matrix of powers of A.

    Args:
        a: (2, 2) transition matrix.
        s0: (B, Z, 2) initial state (z, z_dot).
        b: (B, T-1, Z, 2) controls.

    Returns:
        (B, T, Z, 2) states, s[:, 0] = s0.
    """
    n = b.shape[1]
    powers = matrix_powers(a, n + 1)  # (T, 2, 2)
    t = torch.arange(1, n + 1, device=a.device)[:, None]  # target steps 1..T-1
    k = torch.arange(n, device=a.device)[None, :]  # source steps 0..T-2
    lag = t - 1 - k  # (T-1, T-1)
    mask = (lag >= 0).to(a.dtype)
    toeplitz = powers[lag.clamp(min=0)] * mask[..., None, None]  # (T-1, T-1, 2, 2)
    forced = torch.einsum("tkij,bkzj->btzi", toeplitz, b)  # (B, T-1, Z, 2)
    free = torch.einsum("tij,bzj->btzi", powers[1:], s0)  # (B, T-1, Z, 2)
    return torch.cat([s0[:, None], free + forced], dim=1)


def transition_step(
    cfg: DMPConfig, dt: float, z: Tensor, z_dot: Tensor, z_goal: Tensor, f: Tensor, eps: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """One step of eq. (8); every tensor (B, Z). Returns (z_{t+1}, z_dot_{t+1})."""
    acc = cfg.alpha * (cfg.beta_ * (z_goal - z) - cfg.tau * z_dot) + f
    if eps is not None:
        acc = acc + eps
    z_dot = z_dot + dt * acc / cfg.tau**2
    return z + dt * z_dot, z_dot


def rollout(
    cfg: DMPConfig,
    dt: float,
    z0: Tensor,
    z_dot0: Tensor,
    z_goal: Tensor,
    f: Tensor,
    eps: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """Roll the DMP out in closed form when the controls do not depend on the state.

    Args:
        z0, z_dot0, z_goal: (B, Z).
        f: (B, T-1, Z) goal-scaled forcing term for the transitions t -> t+1.
        eps: (B, T-1, Z) noise, or None.

    Returns:
        z, z_dot: (B, T, Z) each, with z[:, 0] = z0.
    """
    a = transition_matrix(cfg, dt, device=z0.device, dtype=z0.dtype)
    b = control_input(cfg, dt, z_goal, f, eps)
    s = rollout_linear(a, torch.stack([z0, z_dot0], dim=-1), b)
    return s[..., 0], s[..., 1]


def rollout_reference(
    cfg: DMPConfig,
    dt: float,
    z0: Tensor,
    z_dot0: Tensor,
    z_goal: Tensor,
    f: Tensor,
    eps: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """The plain step-by-step loop of eq. (8); same contract as :func:`rollout` (for tests)."""
    zs, zds = [z0], [z_dot0]
    z, zd = z0, z_dot0
    for t in range(f.shape[1]):
        z, zd = transition_step(cfg, dt, z, zd, z_goal, f[:, t], None if eps is None else eps[:, t])
        zs.append(z)
        zds.append(zd)
    return torch.stack(zs, 1), torch.stack(zds, 1)


def velocity_from_states(z0: Tensor, z1: Tensor, dt: float) -> Tensor:
    """Initial velocity from the first two states (sec. II-C4): (z1 - z0) / dt."""
    return (z1 - z0) / dt


def n_steps_for_tau(n_steps: int, tau: float) -> int:
    """Number of steps of a rollout stretched by tau: the last step lands on s = 1 exactly."""
    return int(round((n_steps - 1) * tau)) + 1
