"""The joint-space DMP baseline (Ijspeert et al. 2013): one DMP per joint, fitted in closed form.

Everything is batched over demonstrations and joints (no Python loop over either):

* :func:`fit_weights` computes the forcing target of eq. (4) consistently with the discrete
  transition of :mod:`vaedmp.dmp.core` (eq. 8), so that a rollout with the exact target reproduces
  the demonstration exactly, and solves the regularised least squares of eq. (5) for all N x D
  columns with one eigendecomposition of Phi^T Phi. Target and solve are linear in y, so their
  composition is cached per shape (one matrix product a fit for ``goal_scaling="none"``).
* :func:`rollout_joint` rolls the fitted DMPs out in closed form, optionally towards a new goal
  (goal scaling of sec. II-G), from a new start, or stretched in time by tau.

Conventions: a demonstration of T steps spans the canonical time s in [0, 1] at tau = 1, and the
DMP's step is dt = 1 / (T - 1) (normalised duration 1) unless given; the data's real dt only
matters for exported time stamps. The demonstration defines tau = 1: ``cfg.tau`` is the time
constant of the *rollout* (scaled by its ``tau`` argument, as in
:meth:`vaedmp.models.base.DynamicsModel.rollout_latent`) and does not enter the fit.

Shapes: N demonstrations, T steps, D joints, K basis functions.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace

import torch
from torch import Tensor

from vaedmp.dmp.checks import check_positive
from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    goal_scale,
    n_steps_for_tau,
    rollout_positions,
    scaled_forcing,
)
from vaedmp.errors import ConfigError, DataError


@dataclass
class JointDMPFit:
    """The fitted joint-space DMPs of N demonstrations.

    Attributes:
        w: (N, K, D) forcing weights (eq. 5), for the forcing term s * Phi w where s is the goal
            scaling factor of the fit (``goal_scale(cfg, g_fit, y0_fit, g_fit, y0_fit)``).
        y0: (N, D) start, the first frame.
        g: (N, D) goal, the last frame.
        z_dot0: (N, D) initial velocity (y_1 - y_0) / dt (sec. II-C4).
        y0_fit: (N, D) start of the demonstration the weights were fitted to (goal scaling).
        g_fit: (N, D) goal of the demonstration the weights were fitted to (goal scaling).
        n_steps: T of the demonstrations (the canonical time s = t / (T - 1) at tau = 1).
        dt: the DMP's step duration used in the fit.
    """

    w: Tensor
    y0: Tensor
    g: Tensor
    z_dot0: Tensor
    y0_fit: Tensor
    g_fit: Tensor
    n_steps: int
    dt: float


def demo_dt(n_steps: int) -> float:
    """The DMP's step for a demonstration of ``n_steps`` steps: 1 / (T - 1) (duration 1)."""
    return 1.0 / max(int(n_steps) - 1, 1)


def forcing_target(y: Tensor, cfg: DMPConfig, dt: float) -> Tensor:
    """The forcing target of eq. (4), discretised like the transition of eq. (8).

    With v_t = (y_t - y_{t-1}) / dt, v_0 = (y_1 - y_0) / dt and tau = 1 (the demonstration)::

        f_t = tau^2 (v_{t+1} - v_t) / dt - alpha (beta (g - y_t) - tau v_t),  t = 0 .. T-2

    so that rolling out eq. (8) from (y_0, v_0) with exactly this f reproduces y.

    Args:
        y: (N, T, D) demonstrations.
        cfg: the DMP configuration (alpha, beta).
        dt: the DMP's step duration.

    Returns:
        (N, T-1, D) target forcing term for the transitions t -> t+1.
    """
    v = torch.diff(y, dim=1) / dt  # (N, T-1, D) v_1 .. v_{T-1}
    v = torch.cat([v[:, :1], v], dim=1)  # (N, T, D) v_0 .. v_{T-1}
    g = y[:, -1:]  # (N, 1, D)
    acc = (v[:, 1:] - v[:, :-1]) / dt  # (N, T-1, D)
    return acc - cfg.alpha * (cfg.beta_ * (g - y[:, :-1]) - v[:, :-1])


def _check_demos(y: Tensor, what: str = "y") -> None:
    if not isinstance(y, Tensor):
        raise DataError(f"{what} must be a torch.Tensor of shape (N, T, D), got {type(y).__name__}")
    if y.dim() != 3 or y.shape[0] < 1 or y.shape[1] < 2 or y.shape[2] < 1:
        raise DataError(
            f"{what} must have shape (N, T, D) with N >= 1, T >= 2, D >= 1, got {tuple(y.shape)}"
        )
    if not y.is_floating_point():
        raise DataError(f"{what} must be floating point, got {y.dtype}")
    # one reduction pass; only a non-finite sum (NaN/inf, or an overflow) needs the full check
    if not torch.isfinite(y.sum()) and not torch.isfinite(y).all():
        raise DataError(f"{what} contains NaN/inf values; expected finite numbers")


@functools.lru_cache(maxsize=32)
def _fit_operators(cfg: DMPConfig, n_steps: int, dt: float, reg: float, device) -> tuple:
    """The linear maps of :func:`fit_weights` for demonstrations of T steps, float64, cached.

    The forcing target is linear in y (eq. 4, the goal being y's last frame): f = M y with
    M (T-1, T). With Phi (T-1, K) and Phi^T Phi = V diag(lambda) V^T:

    * ridge (K, T) = (Phi^T Phi + reg I)^{-1} Phi^T M, so that w = ridge @ y for
      ``goal_scaling="none"``;
    * proj (K, T) = V^T Phi^T M, lambda (K,) and V (K, K), for the per-column gain otherwise.

    X^T M is formed as the adjoint of :func:`forcing_target` applied to X (a vector-Jacobian
    product, O(T K): M is never built). Read-only; a pure function of its key (the config with
    tau = 1, T, dt, reg, device).
    """
    with torch.inference_mode(False), torch.no_grad():
        s_t = canonical_time(n_steps - 1, n_steps, 1.0, device=device, dtype=torch.float64)
        phi = basis_matrix(s_t, cfg)  # (T-1, K)
        lam, vec = torch.linalg.eigh(phi.T @ phi)  # (K,), (K, K)
        pv = phi @ vec  # (T-1, K): proj = (Phi V)^T M
        left = torch.cat([pv / (lam + reg), pv], dim=1)  # (T-1, 2K)
    with torch.inference_mode(False), torch.enable_grad():
        probe = torch.zeros(1, n_steps, left.shape[1], dtype=torch.float64, device=device)
        probe.requires_grad_(True)
        target = forcing_target(probe, cfg, dt)  # (1, T-1, 2K), linear in the probe
        (adjoint,) = torch.autograd.grad(target, probe, grad_outputs=left[None])  # M^T left
    with torch.no_grad():
        proj_scaled, proj = adjoint[0].T.split(len(lam))  # (K, T) each
        ridge = vec @ proj_scaled  # V diag(1 / (lambda + reg)) V^T Phi^T M
        return ridge, proj.contiguous(), lam, vec


def fit_weights(
    y: Tensor, cfg: DMPConfig, dt: float | None = None, reg: float = 1e-6
) -> JointDMPFit:
    """Fit one DMP per demonstration and joint by regularised least squares (eq. 5).

    For every column (n, d) with goal scaling factor s = s_nd the weights minimise
    ||s Phi w - f_target||^2 + reg ||w||^2, i.e. w = V diag(s / (s^2 lambda + reg)) V^T Phi^T f
    with Phi^T Phi = V diag(lambda) V^T computed once for all N x D columns. Putting s into the
    design matrix keeps w bounded (|w| <= |Phi^T f| / (2 sqrt(lambda reg))) when s -> 0, where
    dividing the target by s would explode (a joint that ends where it started with
    ``goal_scaling="delta"``).

    Args:
        y: (N, T, D) demonstrations (any floating dtype; the result has the same dtype).
        cfg: the DMP configuration (alpha, beta, basis, goal scaling, eta).
        dt: the DMP's step duration; default 1 / (T - 1).
        reg: the ridge coefficient (> 0).

    Returns:
        The :class:`JointDMPFit` with w (N, K, D).
    """
    _check_demos(y)
    if not reg > 0:
        raise ConfigError("reg", reg, "a positive ridge coefficient")
    n_steps = y.shape[1]
    dt = demo_dt(n_steps) if dt is None else float(dt)
    if not dt > 0:
        raise ConfigError("dt", dt, "a positive step duration")
    ridge, proj_op, lam, vec = _fit_operators(replace(cfg, tau=1.0), n_steps, dt, reg, y.device)
    y64 = y.to(torch.float64)
    y0, g = y[:, 0], y[:, -1]  # (N, D)
    if cfg.goal_scaling == "none":  # the gain is the same for every column: one product
        w = ridge @ y64  # (N, K, D)
    else:
        scale = goal_scale(cfg, g, y0, g, y0).to(torch.float64)[:, None, :]  # (N, 1, D)
        gain = scale / (scale**2 * lam[None, :, None] + reg)  # (N, K, D)
        w = vec @ (gain * (proj_op @ y64))  # (N, K, D)
    return JointDMPFit(
        w=w.to(y.dtype),
        y0=y0.clone(),
        g=g.clone(),
        z_dot0=(y[:, 1] - y[:, 0]) / dt,
        y0_fit=y0.clone(),
        g_fit=g.clone(),
        n_steps=n_steps,
        dt=dt,
    )


def rollout_joint(
    fit: JointDMPFit,
    cfg: DMPConfig,
    n_steps: int | None = None,
    goal: Tensor | None = None,
    start: Tensor | None = None,
    tau: float = 1.0,
    dt: float | None = None,
) -> Tensor:
    """Roll the fitted DMPs out in closed form (eq. 9), with zero noise.

    With ``goal_scaling`` other than ``"none"`` a new goal/start scales the forcing term by
    goal_scale(g, y0) against the fit's, and the initial velocity by the same ratio, so that
    ``"delta"`` is exactly invariant: y' - y0' = k (y - y0) with k = (g' - y0') / (g - y0) per
    joint (e.g. a mirrored goal mirrors the movement). Columns whose fit factor is 0 keep their
    velocity. The rollout's time constant is ``cfg.tau * tau``; the initial velocity of the fit
    (the demonstration's, at time constant 1) is divided by it: the same path, traced that many
    times slower.

    Args:
        fit: the result of :func:`fit_weights` with the same ``cfg``.
        cfg: the DMP configuration of the fit.
        n_steps: steps to roll out; default ``n_steps_for_tau(fit.n_steps, cfg.tau * tau)``
            (a time constant of 2 doubles the duration). Beyond s = 1 the forcing term fades out.
        goal: (N, D) new goal; default the demonstrations' goals.
        start: (N, D) new start; default the demonstrations' starts.
        tau: time scaling of ``cfg.tau`` (> 0).
        dt: step duration; default the fit's.

    Returns:
        (N, T', D) positions, first row the start.
    """
    check_positive("tau", tau)
    tau = cfg.tau * float(tau)  # the rollout's time constant
    dt = fit.dt if dt is None else float(dt)
    n = n_steps_for_tau(fit.n_steps, tau) if n_steps is None else int(n_steps)
    if n < 1:
        raise ConfigError("n_steps", n_steps, "a positive integer")
    n_demos, _, n_dims = fit.w.shape
    for name, value in (("goal", goal), ("start", start)):
        if value is not None and tuple(value.shape) != (n_demos, n_dims):
            raise DataError(
                f"{name} must have shape (N, D) = {(n_demos, n_dims)}, got {tuple(value.shape)}"
            )
    goal = fit.g if goal is None else goal.to(fit.w.dtype)
    start = fit.y0 if start is None else start.to(fit.w.dtype)
    cfg_r = replace(cfg, tau=tau)
    s_fit = goal_scale(cfg, fit.g_fit, fit.y0_fit, fit.g_fit, fit.y0_fit)  # (N, D)
    s_new = goal_scale(cfg, goal, start, fit.g_fit, fit.y0_fit)  # (N, D)
    nonzero = s_fit != 0
    ratio = torch.where(nonzero, s_new / torch.where(nonzero, s_fit, 1.0), 1.0)  # (N, D)
    z_dot0 = fit.z_dot0 * ratio / tau
    s_t = canonical_time(n - 1, fit.n_steps, tau, device=fit.w.device, dtype=fit.w.dtype)
    phi = basis_matrix(s_t, cfg_r)  # (T'-1, K)
    f = scaled_forcing(cfg, phi, fit.w, goal, start, fit.g_fit, fit.y0_fit)  # (N, T'-1, D)
    return rollout_positions(cfg_r, dt, start, z_dot0, goal, f)
