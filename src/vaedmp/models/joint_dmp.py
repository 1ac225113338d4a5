"""The joint-space DMP baseline as a :class:`MovementModel` (Ijspeert et al. 2013).

No encoder, no networks, no gradient steps: the latent space *is* the joint space (Z = D,
encode/decode are identities), the forcing weights of every demonstration come from the closed-form
ridge fit of :func:`vaedmp.dmp.joint.fit_weights` (eq. 4-5), and every rollout is the closed form
of :mod:`vaedmp.dmp.core` (eq. 9). ``fit_closed_form`` stores the fits of the training
demonstrations as buffers, so a ``state_dict`` round-trips.

Training: ``trainable = False``. The Lightning wrapper calls :meth:`JointDMP.fit_closed_form` on the
training demonstrations instead of running an optimiser; :meth:`JointDMP.loss` returns a zero
loss with no gradient (there is nothing to optimise) and, as its logged term, the reconstruction
MSE of the batch's whole demonstrations.

The DMP's step is dt = 1 / (n_steps - 1) (normalised duration 1).

Shapes: N demonstrations, B batch, T steps, D joints (= Z), K basis functions.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    forcing,
    goal_scale,
    rollout,
    spectral_radius,
)
from vaedmp.dmp.joint import JointDMPFit, demo_dt, fit_weights, rollout_joint
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.base import MovementModel, Rollout

_FIT_BUFFERS = ("w", "y0", "g", "z_dot0", "y0_fit", "g_fit", "demos")


@dataclass
class JointDMPConfig:
    """Configuration of the joint-space DMP.

    Attributes:
        n_dims: D joints.
        n_steps: T steps of the demonstrations (dt = 1 / (T - 1)).
        n_basis: K basis functions per joint (eq. 3).
        alpha: damping constant (eq. 1).
        beta: stiffness; ``None`` gives critical damping alpha / 4.
        reg: ridge coefficient of eq. (5), > 0.
        basis: ``"time"`` (eq. 3) or ``"phase"`` (gated by a canonical system).
        goal_scaling: ``"none"``, ``"delta"`` or ``"normalised"`` (sec. II-G).
        eta: the constant of the ``"normalised"`` goal scaling.
    """

    n_dims: int
    n_steps: int
    n_basis: int = 50
    alpha: float = 25.0
    beta: float | None = None
    reg: float = 1e-6
    basis: str = "time"
    goal_scaling: str = "none"
    eta: float = 1e-3

    def __post_init__(self) -> None:
        if int(self.n_dims) != self.n_dims or self.n_dims < 1:
            raise ConfigError("n_dims", self.n_dims, "a positive integer")
        if int(self.n_steps) != self.n_steps or self.n_steps < 2:
            raise ConfigError("n_steps", self.n_steps, "an integer >= 2")
        if not self.reg > 0:
            raise ConfigError("reg", self.reg, "a positive ridge coefficient")
        cfg = self.dmp_config  # validates alpha, beta, n_basis, basis, goal_scaling, eta
        radius = spectral_radius(cfg, demo_dt(self.n_steps))
        if not radius < 1.0:
            raise ConfigError(
                "n_steps",
                self.n_steps,
                f"enough steps for a stable transition at alpha = {self.alpha} (dt = 1/(T-1) "
                f"gives spectral radius {radius:.3g} >= 1; use more steps or a smaller alpha)",
            )

    @property
    def dmp_config(self) -> DMPConfig:
        """The :class:`DMPConfig` of every joint's DMP."""
        return DMPConfig(
            alpha=self.alpha,
            beta=self.beta,
            n_basis=self.n_basis,
            basis=self.basis,  # type: ignore[arg-type]
            goal_scaling=self.goal_scaling,  # type: ignore[arg-type]
            eta=self.eta,
        )


class JointDMP(MovementModel):
    """One DMP per joint, fitted in closed form; see the module docstring."""

    family = "joint_dmp"
    trainable = False
    has_dynamics = True

    def __init__(self, config: JointDMPConfig) -> None:
        super().__init__()
        if not isinstance(config, JointDMPConfig):
            raise ConfigError("config", type(config).__name__, "a JointDMPConfig")
        self.config = config
        d, k, t = config.n_dims, config.n_basis, config.n_steps
        # fits of the training demonstrations (empty until fit_closed_form)
        self.register_buffer("w", torch.zeros(0, k, d))  # (N, K, D)
        for name in ("y0", "g", "z_dot0", "y0_fit", "g_fit"):
            self.register_buffer(name, torch.zeros(0, d))  # (N, D)
        self.register_buffer("demos", torch.zeros(0, t, d))  # (N, T, D)

    # -- helpers -------------------------------------------------------------------------
    @property
    def dt(self) -> float:
        return demo_dt(self.config.n_steps)

    @property
    def fitted(self) -> bool:
        """True once :meth:`fit_closed_form` has stored training fits."""
        return self.w.shape[0] > 0

    def _check(self, demos: Tensor) -> None:
        c = self.config
        if not isinstance(demos, Tensor) or demos.dim() != 3:
            shape = tuple(demos.shape) if isinstance(demos, Tensor) else type(demos).__name__
            raise DataError(f"demos must be a (N, T, D) tensor, got {shape}")
        if demos.shape[1] != c.n_steps or demos.shape[2] != c.n_dims:
            raise DataError(
                f"demos must have shape (N, T, D) = (N, {c.n_steps}, {c.n_dims}) for this "
                f"model, got {tuple(demos.shape)}"
            )

    def _fit(self, demos: Tensor) -> JointDMPFit:
        """The stored fit when ``demos`` are the training demonstrations, else a fresh fit."""
        self._check(demos)
        stored = self.demos
        same = (
            self.fitted
            and demos.shape == stored.shape
            and demos.dtype == stored.dtype
            and demos.device == stored.device
            and torch.equal(demos, stored)
        )
        if same:
            return JointDMPFit(
                w=self.w,
                y0=self.y0,
                g=self.g,
                z_dot0=self.z_dot0,
                y0_fit=self.y0_fit,
                g_fit=self.g_fit,
                n_steps=self.config.n_steps,
                dt=self.dt,
            )
        return fit_weights(demos, self.config.dmp_config, self.dt, self.config.reg)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args, **kwargs):
        # the number of fitted demonstrations is not known before loading: adopt the stored shapes
        for name in _FIT_BUFFERS:
            key = prefix + name
            if key in state_dict:
                self._buffers[name] = torch.empty_like(state_dict[key], device=self.w.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # -- training ------------------------------------------------------------------------
    def fit_closed_form(self, demos: Tensor) -> None:
        """Fit the training demonstrations (N, T, D) and store the fits as buffers."""
        self._check(demos)
        fit = fit_weights(demos, self.config.dmp_config, self.dt, self.config.reg)
        for name in _FIT_BUFFERS[:-1]:
            self._buffers[name] = getattr(fit, name).detach().clone()
        self._buffers["demos"] = demos.detach().clone()

    def loss(self, batch: Batch, c: float = 1.0) -> tuple[Tensor, dict[str, Tensor]]:
        """A zero loss without gradient (closed-form model) and the batch's reconstruction MSE.

        The Lightning wrapper must call :meth:`fit_closed_form` instead of optimising; the term
        ``recon_mse`` is the MSE of reconstructing the batch's whole demonstrations (normalised
        space), for logging.
        """
        with torch.no_grad():
            recon = self.reconstruct(batch.demo)
            mse = ((recon - batch.demo) ** 2).mean()
        return torch.zeros((), dtype=batch.demo.dtype, device=batch.demo.device), {"recon_mse": mse}

    # -- the two evaluation paths --------------------------------------------------------
    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): the closed-form rollout of each demonstration's fit (there
        is no noise to infer, so this equals :meth:`generate`)."""
        return self.generate(demos).x

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout with x = z (N, T, D): start, goal and weights of each
        demonstration (the stored fit for the training demonstrations, else fitted now)."""
        fit = self._fit(demos)
        z = rollout_joint(fit, self.config.dmp_config, n_steps=self.config.n_steps, tau=1.0)
        return Rollout(x=z, z=z)

    # -- latent space = joint space ------------------------------------------------------
    def encode(self, x: Tensor) -> Tensor:
        """Identity: (..., D) -> (..., Z = D) (a copy)."""
        return x.clone()

    def decode(self, z: Tensor) -> Tensor:
        """Identity: (..., Z) -> (..., D) (a copy)."""
        return z.clone()

    @property
    def latent_dim(self) -> int:
        return self.config.n_dims

    # -- the DMP ---------------------------------------------------------------------------
    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, D) fitted weights (for the goal scaling factor of the fit)."""
        return self._fit(demos).w.clone()

    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> y0, z_dot0 = (y_1 - y_0) / dt, each (N, D)."""
        self._check(demos)
        return demos[:, 0].clone(), (demos[:, 1] - demos[:, 0]) / self.dt

    def rollout_latent(
        self,
        z0: Tensor,
        z_dot0: Tensor,
        z_goal: Tensor,
        w: Tensor,
        n_steps: int,
        *,
        tau: float = 1.0,
        z_goal_fit: Tensor | None = None,
        z0_fit: Tensor | None = None,
    ) -> Tensor:
        """Joint-space DMP rollout with zero noise (eq. 9).

        Args:
            z0: (N, D) start.
            z_dot0: (N, D) initial velocity at tau = 1 (as :meth:`initial_state` gives it); it
                is divided by tau.
            z_goal: (N, D) goal, or (N, n_steps-1, D) per step (movement switching, eq. 23).
            w: (N, K, D) weights, or (N, n_steps-1, K, D) per step (eq. 23).
            n_steps: steps to roll out; the basis runs on s = t / ((T - 1) tau) with the model's
                T, so ``n_steps_for_tau(T, tau)`` covers the whole movement.
            tau: time constant.
            z_goal_fit, z0_fit: (N, D) goal and start of the demonstrations ``w`` were fitted
                to, for the goal scaling (default: ``z_goal`` and ``z0``).

        Returns:
            (N, n_steps, D).
        """
        if not tau > 0:
            raise ConfigError("tau", tau, "a positive number")
        if int(n_steps) != n_steps or n_steps < 1:
            raise ConfigError("n_steps", n_steps, "a positive integer")
        if w.dim() == 4 and w.shape[1] != n_steps - 1:
            raise DataError(
                f"per-step w must have n_steps - 1 = {n_steps - 1} steps, got {w.shape[1]}"
            )
        if z_goal.dim() == 3 and z_goal.shape[1] != n_steps - 1:
            raise DataError(
                f"per-step z_goal must have n_steps - 1 = {n_steps - 1} steps, got {z_goal.shape[1]}"
            )
        cfg = self.config.dmp_config
        cfg_r = replace(cfg, tau=float(tau))
        per_step_goal = z_goal.dim() == 3
        start = z0[:, None] if per_step_goal else z0  # broadcast against (N, T-1, D)
        g_fit = (
            None if z_goal_fit is None else (z_goal_fit[:, None] if per_step_goal else z_goal_fit)
        )
        y_fit = None if z0_fit is None else (z0_fit[:, None] if per_step_goal else z0_fit)
        if per_step_goal:
            # defaults of goal_scale compare each step's goal with itself; keep that per step
            scale = goal_scale(cfg, z_goal, start, g_fit, y_fit)  # (N, T-1, D)
        else:
            scale = goal_scale(cfg, z_goal, start, g_fit, y_fit)[:, None]  # (N, 1, D)
        s_t = canonical_time(
            n_steps - 1, self.config.n_steps, tau, device=z0.device, dtype=z0.dtype
        )
        phi = basis_matrix(s_t, cfg_r)  # (T-1, K)
        f = scale * forcing(phi, w)  # (N, T-1, D)
        z, _ = rollout(cfg_r, self.dt, z0, z_dot0 / tau, z_goal, f)
        return z
