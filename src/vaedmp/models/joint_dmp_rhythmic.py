"""The joint-space rhythmic DMP as a :class:`MovementModel`: one periodic DMP per joint.

Like the discrete joint-space DMP (:mod:`vaedmp.models.joint_dmp`) there is no encoder and no
gradient step (``trainable = False``, Z = D): :meth:`JointRhythmicDMP.fit_closed_form` fits the
forcing weights of every training demonstration by ridge regression over one period
(:func:`vaedmp.dmp.rhythmic.fit`) and keeps them as buffers, so a ``state_dict`` round-trips.

A demonstration of T frames is one closed cycle: frame T-1 repeats frame 0 (a looping clip), so
the period is P = T - 1 steps of dt = 1 / (T - 1), the discrete DMP's step. The anchor (the
oscillation's centre) is the mean of the period. :meth:`generate` rolls one period out (T
frames, ending where it started); :meth:`rollout_rhythmic` any number of steps with frequency and
amplitude factors. ``rollout_latent`` keeps the rollout contract: ``tau`` > 1 slows the
oscillation down (the period becomes tau P steps); its ``z_goal`` is the anchor.

Shapes: N demonstrations, T steps, D joints (= Z), K basis functions.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import Tensor

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp import rhythmic as R
from vaedmp.dmp.checks import check_int, check_optional_positive, check_positive
from vaedmp.errors import ConfigError, DataError
from vaedmp.models.base import DynamicsModel, JointSpaceLatent, Rollout

_FIT_BUFFERS = ("w", "anchor", "y0", "v0", "demos")


@dataclass
class JointRhythmicDMPConfig:
    """Configuration of the joint-space rhythmic DMP (a periodic DMP per joint, closed form).

    Attributes:
        n_dims: D, the joints of the data (data-linked).
        n_steps: T, the frames of one closed cycle (data-linked): the period is T - 1 steps.
        n_basis: K von Mises basis functions over the phase (at least 2).
        alpha: damping constant relative to dt = 1 / (n_steps - 1).
        beta: stiffness; None is critical damping beta = alpha / 4.
        width: basis width as a multiple of the spacing 2 pi / K of the centres.
        reg: ridge coefficient of the fit, > 0.
    """

    n_dims: int
    n_steps: int
    n_basis: int = 50
    alpha: float = 25.0
    beta: float | None = None
    width: float = 1.0
    reg: float = 1e-6

    def __post_init__(self) -> None:
        check_int("n_dims", self.n_dims, 1)
        check_int("n_steps", self.n_steps, 3)
        check_optional_positive("beta", self.beta)
        check_positive("reg", self.reg)
        cfg = self.rhythmic_config()  # validates alpha, n_basis, width
        if not R.stable(cfg, self.dt):
            raise ConfigError(
                "n_steps", self.n_steps, f"enough steps for a stable DMP at alpha = {self.alpha}"
            )

    @property
    def dt(self) -> float:
        """The step, 1 / (n_steps - 1): one period lasts 1."""
        return 1.0 / (self.n_steps - 1)

    def rhythmic_config(self) -> R.RhythmicConfig:
        """The :class:`~vaedmp.dmp.rhythmic.RhythmicConfig` of these fields."""
        return R.RhythmicConfig(
            alpha=self.alpha, beta=self.beta, n_basis=self.n_basis, width=self.width
        )


class JointRhythmicDMP(JointSpaceLatent, DynamicsModel):
    """One rhythmic DMP per joint, fitted in closed form; see the module docstring."""

    family = "joint_dmp_rhythmic"
    trainable = False
    switchable = False

    def __init__(self, config: JointRhythmicDMPConfig) -> None:
        super().__init__()
        if not isinstance(config, JointRhythmicDMPConfig):
            raise ConfigError("config", type(config).__name__, "a JointRhythmicDMPConfig")
        self.config = config
        self.rhythm = config.rhythmic_config()
        self.dmp = core.DMPConfig(alpha=config.alpha, beta=config.beta, n_basis=config.n_basis)
        self.dt = config.dt
        d, k, t = config.n_dims, config.n_basis, config.n_steps
        self.register_buffer("w", torch.zeros(0, k, d))  # (N, K, D)
        for name in ("anchor", "y0", "v0"):
            self.register_buffer(name, torch.zeros(0, d))  # (N, D)
        self.register_buffer("demos", torch.zeros(0, t, d))  # (N, T, D)

    @property
    def period(self) -> int:
        """P = n_steps - 1 steps of one period."""
        return self.config.n_steps - 1

    def _check(self, demos: Tensor) -> None:
        c = self.config
        if (
            not isinstance(demos, Tensor)
            or demos.dim() != 3
            or demos.shape[1:]
            != (
                c.n_steps,
                c.n_dims,
            )
        ):
            shape = tuple(demos.shape) if isinstance(demos, Tensor) else type(demos).__name__
            raise DataError(
                f"demos must be (N, {c.n_steps}, {c.n_dims}) for this model, got {shape}"
            )

    def _fit(self, demos: Tensor) -> R.RhythmicFit:
        """The stored fit for the training demonstrations, else a fresh fit."""
        self._check(demos)
        if (
            self.w.shape[0] > 0
            and demos.shape == self.demos.shape
            and torch.equal(demos, self.demos)
        ):
            return R.RhythmicFit(self.w, self.anchor, self.y0, self.v0, self.period, self.dt)
        return R.fit(R.one_period(demos), self.rhythm, self.dt, self.config.reg)

    def _load_from_state_dict(self, state_dict: dict[str, Any], prefix: str, *args, **kwargs):
        for name in _FIT_BUFFERS:  # adopt the stored number of demonstrations
            if prefix + name in state_dict:
                self._buffers[name] = torch.empty_like(
                    state_dict[prefix + name], device=self.w.device
                )
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    def fit_closed_form(self, demos: Tensor) -> None:
        """Fit the training demonstrations (N, T, D) and store the fits as buffers."""
        self._check(demos)
        f = R.fit(R.one_period(demos), self.rhythm, self.dt, self.config.reg)
        for name in _FIT_BUFFERS[:-1]:
            self._buffers[name] = getattr(f, name).detach().clone()
        self._buffers["demos"] = demos.detach().clone()

    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """A zero loss without gradient (closed form) and the batch's reconstruction MSE."""
        with torch.no_grad():
            mse = ((self.reconstruct(batch.demo) - batch.demo) ** 2).mean()
        return torch.zeros((), dtype=batch.demo.dtype, device=batch.demo.device), {"recon_mse": mse}

    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): one period rolled out from each fit (= :meth:`generate`)."""
        return self.generate(demos).x

    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout of one period (T frames) from each demonstration's fit."""
        return self.rollout_rhythmic(demos, self.config.n_steps)

    def rollout_rhythmic(
        self,
        demos: Tensor,
        n_steps: int,
        *,
        frequency: float | Tensor = 1.0,
        amplitude: float | Tensor = 1.0,
    ) -> Rollout:
        """(N, T, D) -> Rollout of ``n_steps`` steps at the given frequency and amplitude factors.

        The factors are numbers, (n_steps - 1,) or (N, n_steps - 1) per transition (see
        :func:`vaedmp.dmp.rhythmic.rollout`).
        """
        z = R.rollout(
            self._fit(demos), self.rhythm, n_steps, frequency=frequency, amplitude=amplitude
        )
        return Rollout(x=z, z=z)

    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, D) fitted weights."""
        return self._fit(demos).w.clone()

    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> y0 and the periodic initial velocity (y_0 - y_{T-2}) / dt, (N, D) each."""
        f = self._fit(demos)
        return f.y0.clone(), f.v0.clone()

    def anchors(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, D) the anchors, the mean of each period."""
        return self._fit(demos).anchor.clone()

    def rollout_latent(
        self, z0, z_dot0, z_goal, w, n_steps, *, tau=1.0, z_goal_fit=None, z0_fit=None
    ):
        """The rollout contract with ``z_goal`` the anchor (N, Z) and w (N, K, Z); see the base.

        ``tau`` > 1 slows the oscillation (frequency factor 1 / tau); ``z_dot0`` is divided by
        tau. Per-step goals or weights (switching) are not defined for a rhythmic DMP.
        """
        return rhythmic_rollout_latent(self, z0, z_dot0, z_goal, w, n_steps, tau)


def rhythmic_rollout_latent(
    model: Any, z0: Tensor, z_dot0: Tensor, anchor: Tensor, w: Tensor, n_steps: int, tau: float
) -> Tensor:
    """The rollout contract of the rhythmic families: (N, n_steps, Z) from the start z0.

    ``model`` has ``rhythm`` (RhythmicConfig), ``dt`` and ``config.n_steps`` (T, the period
    being T - 1 steps).
    """
    check_positive("tau", tau)
    check_int("n_steps", n_steps, 2)
    if w.dim() != 3 or anchor.dim() != 2:
        raise DataError(
            f"a rhythmic DMP takes w (N, K, Z) and an anchor (N, Z), got {tuple(w.shape)} and "
            f"{tuple(anchor.shape)}"
        )
    return R.rollout_weights(
        w, anchor, z0, z_dot0, model.rhythm, n_steps, model.config.n_steps - 1, model.dt,
        frequency=1.0 / float(tau), start=z0, v_start=z_dot0 / float(tau),
    )  # fmt: skip
