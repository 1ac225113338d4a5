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

The closed-form rollouts multiply the controls by fixed linear operators (powers of A arranged
as lower-triangular Toeplitz matrices, eq. 9): one (T+2, 2T) product for short rollouts, chunks
of C steps with the chunk starts carried exactly for long ones (linear in T; see
:func:`rollout` and :mod:`vaedmp.dmp.closed_form`). The operators depend only on the values
(alpha, beta, tau, dt, sizes, dtype, device); each is computed once per such key in float64 and
cached (a pure function of its key: the result never depends on earlier calls).

Stability: the semi-implicit Euler transition is stable only for dt alpha / tau below about 1.66
(critical damping); :func:`spectral_radius` tells, e.g. alpha = 25 needs at least 17 steps over
the nominal duration 1.

Shapes: B batch, T steps, Z dims (latent or joint), K basis functions.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Literal, get_args

import torch
from torch import Tensor

from vaedmp.dmp import closed_form
from vaedmp.dmp.checks import check_choice, check_int, check_optional_positive, check_positive
from vaedmp.dmp.closed_form import free_forced, matrix_powers, transition_values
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
        check_positive("alpha", self.alpha)
        check_optional_positive("beta", self.beta)
        check_positive("tau", self.tau)
        check_int("n_basis", self.n_basis, 1)
        check_choice("basis", self.basis, get_args(BasisKind))
        check_positive("width", self.width)
        check_choice("goal_scaling", self.goal_scaling, get_args(GoalScaling))
        check_positive("eta", self.eta)

    @property
    def beta_(self) -> float:
        """beta, with the critical-damping default beta = alpha / 4."""
        return self.alpha / 4.0 if self.beta is None else float(self.beta)


def with_alpha(cfg: DMPConfig, alpha: Tensor) -> DMPConfig:
    """A copy of ``cfg`` whose alpha (and beta = alpha / 4 where beta is not set) is a tensor.

    The batched ensembles use it to give each member its own alpha inside one ``vmap``: alpha is
    then a 0-dim tensor per member. Not checked again (each member's own config was). Only
    :func:`transition_step` (the step of eq. 8 the VAE-DMP loss runs) computes with it; the
    closed forms cache their operators by the value of alpha and need a number.
    """
    out = copy.copy(cfg)
    object.__setattr__(out, "alpha", alpha)
    return out


# ---------------------------------------------------------------------------- basis (eq. 2-3)
def canonical_time(
    n_steps: int, n_ref: int, tau: float = 1.0, *, device=None, dtype=None
) -> Tensor:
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
        For ``basis="time"`` the rows sum to 1 on [0, 1]; outside it they are multiplied by
        exp(-0.5 (d / sigma)^2), d the distance to [0, 1], so that the forcing term fades out
        over about one basis width after the nominal end (the normalised rows alone would hold
        the last weight forever and the goal would be missed).
    """
    k = cfg.n_basis
    grid = torch.linspace(0.0, 1.0, k, device=s.device, dtype=s.dtype)
    spacing = 1.0 / max(k - 1, 1)
    if cfg.basis == "time":
        sigma = cfg.width * spacing
        log_psi = -0.5 * ((s[..., None] - grid) / sigma) ** 2  # (..., K)
        rows = torch.softmax(log_psi, dim=-1)  # = Psi / sum(Psi), stable far from all centres
        outside = (s - s.clamp(0.0, 1.0)) / sigma  # (...,) 0 on [0, 1]
        return rows * torch.exp(-0.5 * outside**2)[..., None]
    x = torch.exp(-cfg.alpha_x * s)  # (...,) phase of the canonical system
    centres = torch.exp(-cfg.alpha_x * grid)  # (K,)
    # widths from the spacing of neighbouring centres in phase space
    gaps = (
        torch.cat([centres[:-1] - centres[1:], (centres[-2:-1] - centres[-1:])])
        if k > 1
        else centres
    )
    sigma = cfg.width * gaps
    log_psi = -0.5 * ((x[..., None] - centres) / sigma) ** 2
    return torch.softmax(log_psi, dim=-1) * x[..., None]


def forcing(phi: Tensor, w: Tensor) -> Tensor:
    """Forcing term f_t = sum_i Phi_i(t) w_i (eq. 2).

    Args:
        phi: (T, K) or (B, T, K) basis activations.
        w: (B, K, Z) weights, or (B, T, K, Z) weights per step (movement switching, eq. 23).

    Returns:
        (B, T, Z).
    """
    if w.dim() == 4:
        if phi.dim() == 2:
            return torch.einsum("tk,btkz->btz", phi, w)
        return torch.einsum("btk,btkz->btz", phi, w)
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

    ``"normalised"`` is bounded by |g - y0| / eta whatever the demonstration, also where
    g_fit == y0_fit; weights fitted by dividing the target by ``"delta"`` explode there
    (:mod:`vaedmp.dmp.joint` puts the factor into the design matrix instead). All arguments
    broadcast (e.g. z_goal (B, T, Z) per step against z0 (B, 1, Z)).
    """
    delta = z_goal - z0
    if cfg.goal_scaling == "none":
        return torch.ones_like(delta)
    if cfg.goal_scaling == "delta":
        return delta
    g_fit = z_goal if z_goal_fit is None else z_goal_fit
    y_fit = z0 if z0_fit is None else z0_fit
    return delta / ((g_fit - y_fit).abs() + cfg.eta)


def scaled_forcing(
    cfg: DMPConfig,
    phi: Tensor,
    w: Tensor,
    z_goal: Tensor,
    z0: Tensor,
    z_goal_fit: Tensor | None = None,
    z0_fit: Tensor | None = None,
) -> Tensor:
    """The goal-scaled forcing term ``goal_scale * Phi w`` that drives eq. (8), shape (B, T, Z).

    The one place where the forcing term (eq. 2) meets the goal scaling (sec. II-G), for the
    latent and the joint-space models alike.

    Args:
        cfg: the DMP configuration (its goal scaling and eta).
        phi: (T, K) or (B, T, K) basis activations.
        w: (B, K, Z) weights, or (B, T, K, Z) one set per step (movement switching, eq. 23).
        z_goal: (B, Z) goal, or (B, T, Z) one per step.
        z0: (B, Z) start.
        z_goal_fit: (B, Z) goal the weights were fitted to, or (B, T, Z) one per step; default
            ``z_goal``.
        z0_fit: (B, Z) start the weights were fitted to; default ``z0``.

    Returns:
        (B, T, Z) forcing term for the transitions t -> t+1.
    """
    f = forcing(phi, w)  # (B, T, Z)
    if cfg.goal_scaling == "none":  # the factor is 1
        return f
    if z_goal.dim() == 2:
        return f * goal_scale(cfg, z_goal, z0, z_goal_fit, z0_fit)[:, None]  # (B, 1, Z)
    per_step_fit = z_goal_fit is not None and z_goal_fit.dim() == 3
    g_fit = z_goal_fit if z_goal_fit is None or per_step_fit else z_goal_fit[:, None]
    y_fit = None if z0_fit is None else z0_fit[:, None]
    return f * goal_scale(cfg, z_goal, z0[:, None], g_fit, y_fit)  # (B, T, Z)


# ---------------------------------------------------------------------------- transition (eq. 8-11)
def transition_matrix(cfg: DMPConfig, dt: float, *, device=None, dtype=None) -> Tensor:
    """A of eq. (10) for the state (z, z_dot) of one dimension, shape (2, 2)."""
    a = transition_values(float(cfg.alpha), cfg.beta_, float(cfg.tau), float(dt))
    return a.to(device=device, dtype=dtype or torch.get_default_dtype())


def _drive(cfg: DMPConfig, z_goal: Tensor, f: Tensor, eps: Tensor | None) -> Tensor:
    """u_t = alpha beta z_goal + f_t + eps_t, (B, T, Z); z_goal (B, Z) or per step (B, T, Z)."""
    goal = z_goal[:, None, :] if z_goal.dim() == 2 else z_goal
    u = cfg.alpha * cfg.beta_ * goal + f
    return u if eps is None else u + eps


def control_input(
    cfg: DMPConfig, dt: float, z_goal: Tensor, f: Tensor, eps: Tensor | None = None
) -> Tensor:
    """b_t of eq. (11): [dt, 1]^T (alpha beta z_goal + f_t + eps_t) dt / tau^2.

    Args:
        cfg: alpha, beta and tau are used.
        dt: step duration.
        z_goal: (B, Z) goal, or (B, T, Z) a goal per step (movement switching, eq. 23).
        f: (B, T, Z) forcing term (already goal-scaled).
        eps: (B, T, Z) noise or None for zero noise.

    Returns:
        (B, T, Z, 2) control for the state (z, z_dot).
    """
    u = _drive(cfg, z_goal, f, eps) * (dt / cfg.tau**2)  # (B, T, Z)
    return torch.stack([u * dt, u], dim=-1)  # (B, T, Z, 2)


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


def spectral_radius(cfg: DMPConfig, dt: float) -> float:
    """Largest |eigenvalue| of A (eq. 10): the discrete transition is stable iff it is < 1."""
    a = transition_matrix(cfg, dt, dtype=torch.float64)
    return float(torch.linalg.eigvals(a).abs().max())


def rollout_operator(
    cfg: DMPConfig, dt: float, n_steps: int, *, device=None, dtype=None
) -> tuple[Tensor, Tensor]:
    """The linear operator of the closed-form rollout (eq. 9), s_t = A^t s_0 + sum_k A^{t-1-k} c u_k.

    Args:
        cfg: alpha, beta and tau are used.
        dt: step duration.
        n_steps: T, the number of states (T - 1 transitions).
        device: the device of the result (default the CPU).
        dtype: the dtype of the result (default torch's default dtype).

    Returns:
        free: (2, 2, T) with free[i, j, t] = (A^t)_ij.
        forced: (2, T, T-1) with forced[i, t, k] = (A^{t-1-k} c)_i for k < t, else 0, where
            c = [dt, 1]^T dt / tau^2, so that z = forced[0] @ u + free[0, 0] z0 + free[0, 1] z_dot0.
        Fresh copies: modifying them does not touch the cache.
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ConfigError("n_steps", n_steps, "a positive integer")
    free, forced = free_forced(
        float(cfg.alpha),
        float(cfg.beta_),
        float(cfg.tau),
        float(dt),
        int(n_steps),
        dtype or torch.get_default_dtype(),
        torch.device(device) if device is not None else torch.device("cpu"),
    )
    return free.clone(), forced.clone()


def transition_step(
    cfg: DMPConfig,
    dt: float,
    z: Tensor,
    z_dot: Tensor,
    z_goal: Tensor,
    f: Tensor,
    eps: Tensor | None = None,
) -> tuple[Tensor, Tensor]:
    """One step of eq. (8); every tensor (B, Z). Returns (z_{t+1}, z_dot_{t+1}).

    tau^2 z_ddot = alpha beta (z_goal - z) - alpha tau z_dot + f + eps, written as fused
    multiply-adds: six tensor operations instead of twelve (the training loops of VAE-DMP run it
    once per subsequence step, forwards and backwards; per-operation overhead dominates there).
    With ``cfg`` from :func:`with_alpha` (alpha a 0-dim tensor) it computes the same with tensor
    products.
    """
    a, tau = cfg.alpha, cfg.tau
    if isinstance(a, Tensor):  # one alpha per ensemble member (with_alpha): 0-dim tensor factors
        ab, atau = (a * cfg.beta_).to(f.dtype), (a * -tau).to(f.dtype)
        acc = torch.addcmul(f, ab, z_goal - z)  # f + alpha beta (g - z)
        acc = torch.addcmul(acc, atau, z_dot)  # - alpha tau z_dot
    else:
        acc = torch.add(f, z_goal - z, alpha=a * cfg.beta_)  # f + alpha beta (g - z)
        acc = torch.add(acc, z_dot, alpha=-a * tau)  # - alpha tau z_dot
    if eps is not None:
        acc = acc + eps
    z_dot = torch.add(z_dot, acc, alpha=dt / tau**2)
    return torch.add(z, z_dot, alpha=dt), z_dot


RolloutMethod = Literal["auto", "dense", "chunked", "steps"]

# the automatic choice of :func:`rollout` (measured with benchmarks/bench_rollout.py, 1 thread)
DENSE_MAX_STEPS = 100
CHUNK_BY_STEPS = ((300, 16), (None, 32))


def rollout_method(n_steps: int) -> tuple[str, int | None]:
    """The automatic choice of :func:`rollout` for T = ``n_steps``: (method, chunk length C).

    ``("dense", None)`` for T <= DENSE_MAX_STEPS, else ``("chunked", C)`` with C the first entry
    of CHUNK_BY_STEPS whose bound is >= T (C = 16 up to 300 steps, 32 beyond).
    """
    if n_steps <= DENSE_MAX_STEPS:
        return "dense", None
    return "chunked", next(c for bound, c in CHUNK_BY_STEPS if bound is None or n_steps <= bound)


def rollout(
    cfg: DMPConfig,
    dt: float,
    z0: Tensor,
    z_dot0: Tensor,
    z_goal: Tensor,
    f: Tensor,
    eps: Tensor | None = None,
    *,
    reference: bool = False,
    method: RolloutMethod = "auto",
    chunk: int | None = None,
) -> tuple[Tensor, Tensor]:
    """Roll the DMP out when the controls do not depend on the state (eq. 9).

    Three ways to the same result (equal up to rounding), differentiable in every tensor
    argument (see :mod:`vaedmp.dmp.closed_form`):

    * ``"dense"`` -- one product with the cached (T+2, 2T) operator: O(T^2), the fastest for
      short rollouts;
    * ``"chunked"`` -- chunks of C states, one product with the cached (C, C+2) chunk operator
      (and one (C, C) for z_dot), the chunk starts carried exactly by a closed form over the
      chunks: O(T C), linear in T;
    * ``"steps"`` -- the plain loop of eq. (8) (:func:`transition_step`), the reference.

    ``"auto"`` takes :func:`rollout_method`: dense up to T = 100, chunked above (C = 16 up to
    T = 300, 32 beyond), the crossover measured fwd+bwd at B = 64, Z = 5 on one thread
    (``benchmarks/bench_rollout.py --chunks``: at T = 70 the dense product is about twice as
    fast as any chunking, the two meet near T = 100, at T = 300 the chunked one is 2-4x faster
    and at T = 1000 about 10x; C = 16 or 32 beat 8, 64 and 128 from T = 150 to 10000).
    ``reference=True`` is ``method="steps"``.

    Args:
        cfg: alpha, beta and tau are used.
        dt: step duration.
        z0: (B, Z) initial position.
        z_dot0: (B, Z) initial velocity.
        z_goal: (B, Z), or (B, T-1, Z) a goal per transition (movement switching, eq. 23).
        f: (B, T-1, Z) goal-scaled forcing term for the transitions t -> t+1.
        eps: (B, T-1, Z) noise, or None.
        reference: use the step loop of :func:`transition_step`.
        method: ``"auto"``, ``"dense"``, ``"chunked"`` or ``"steps"``.
        chunk: C for ``"chunked"`` (default the automatic choice for T, at least C = 16).

    Returns:
        z, z_dot: (B, T, Z) each, with z[:, 0] = z0.
    """
    z, z_dot = _dispatch(cfg, dt, z0, z_dot0, z_goal, f, eps, method, chunk, True, reference)
    assert z_dot is not None
    return z, z_dot


def rollout_positions(
    cfg: DMPConfig,
    dt: float,
    z0: Tensor,
    z_dot0: Tensor,
    z_goal: Tensor,
    f: Tensor,
    eps: Tensor | None = None,
    *,
    method: RolloutMethod = "auto",
    chunk: int | None = None,
) -> Tensor:
    """Positions z (B, T, Z) of :func:`rollout` (same arguments), without computing z_dot.

    The closed forms then use only the position columns of their operators (half the work of
    the dense product).
    """
    return _dispatch(cfg, dt, z0, z_dot0, z_goal, f, eps, method, chunk, False, False)[0]


def _dispatch(cfg, dt, z0, z_dot0, z_goal, f, eps, method, chunk, velocity, reference):
    """The method choice of :func:`rollout` and :func:`rollout_positions`."""
    check_choice("method", method, get_args(RolloutMethod))
    if chunk is not None and (not isinstance(chunk, int) or isinstance(chunk, bool) or chunk < 1):
        raise ConfigError("chunk", chunk, "a positive integer (the chunk length C)")
    if reference or method == "steps":
        return _rollout_steps(cfg, dt, z0, z_dot0, z_goal, f, eps)
    if method == "auto":
        method, auto_chunk = rollout_method(f.shape[1] + 1)
        chunk = chunk or auto_chunk
    key = (float(cfg.alpha), float(cfg.beta_), float(cfg.tau), float(dt))
    u = f if eps is None else f + eps  # (B, T-1, Z)
    if method == "dense" and z_goal.dim() == 2:
        return closed_form.rollout_dense(*key, z0, z_dot0, z_goal, u, velocity)
    u = u + cfg.alpha * cfg.beta_ * (z_goal[:, None] if z_goal.dim() == 2 else z_goal)
    if method == "dense":  # a goal per step enters through the drive, not the goal column
        return closed_form.rollout_dense(*key, z0, z_dot0, torch.zeros_like(z0), u, velocity)
    chunk = int(chunk or rollout_method(max(f.shape[1] + 1, DENSE_MAX_STEPS + 1))[1])
    return closed_form.rollout_chunked(*key, z0, z_dot0, u, chunk, velocity)


def _rollout_steps(cfg, dt, z0, z_dot0, z_goal, f, eps) -> tuple[Tensor, Tensor]:
    """The plain loop of eq. (8) behind ``rollout(..., reference=True)``."""
    zs, zds = [z0], [z_dot0]
    z, zd = z0, z_dot0
    for t in range(f.shape[1]):
        goal = z_goal if z_goal.dim() == 2 else z_goal[:, t]
        z, zd = transition_step(cfg, dt, z, zd, goal, f[:, t], None if eps is None else eps[:, t])
        zs.append(z)
        zds.append(zd)
    return torch.stack(zs, 1), torch.stack(zds, 1)


def velocity_from_states(z0: Tensor, z1: Tensor, dt: float) -> Tensor:
    """Initial velocity from the first two states (sec. II-C4): (z1 - z0) / dt."""
    return (z1 - z0) / dt


def n_steps_for_tau(n_steps: int, tau: float) -> int:
    """Number of steps of a rollout stretched by tau at the same dt.

    (n_steps - 1) tau rounded, plus one: for integer (n_steps - 1) tau the last step lands on the
    canonical time s = 1 exactly (tau = 2 doubles the duration: 70 steps -> 139).
    """
    if int(n_steps) != n_steps or n_steps < 1:
        raise ConfigError("n_steps", n_steps, "a positive integer")
    if not tau > 0:
        raise ConfigError("tau", tau, "a positive number")
    return int(round((n_steps - 1) * tau)) + 1
