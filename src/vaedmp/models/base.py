"""The interface every movement model shares, and the one way to run a model on demonstrations.

Training, evaluation, generalisation, recordings and experiments treat VAE-DMP, AE-DMP, the
plain VAE and the joint-space DMP alike through :class:`MovementModel`; the families with a DMP
are :class:`DynamicsModel` s, whose :meth:`DynamicsModel.rollout_latent` holds the one rollout
contract (what tau does to time and to the initial velocity).

All tensors are in the *normalised* data space (see ``Demonstrations.normalised``).
Shapes: N demonstrations, B batch, T steps, D joints, Z latent dims, K basis functions.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass, replace
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np
import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.dmp.checks import check_int, check_positive
from vaedmp.errors import DataError, VaedmpError
from vaedmp.models.settings import config_keys_of

if TYPE_CHECKING:
    from vaedmp.data.demos import Demonstrations


@dataclass
class Rollout:
    """A generated movement.

    Attributes:
        x: (N, T, D) decoded joint trajectory (normalised space).
        z: (N, T, Z) latent trajectory (for the joint-space DMP, Z = D and z = x).
    """

    x: Tensor
    z: Tensor


class MovementModel(nn.Module, ABC):
    """Base class: a plain nn.Module with a config dataclass in ``self.config``.

    Subclasses set ``family`` and implement every abstract method below (a class that misses
    one cannot be instantiated). Models with a DMP implement :class:`DynamicsModel` as well;
    the plain VAE does not.
    """

    family: ClassVar[str] = ""
    #: False for models fitted in closed form (the joint-space DMP): no optimiser steps.
    trainable: ClassVar[bool] = True
    #: True for the models with a DMP (set by :class:`DynamicsModel`, never by a family).
    has_dynamics: ClassVar[bool] = False
    #: True where the "latent" space is the joint space itself (z = x, the joint-space DMP).
    joint_space: ClassVar[bool] = False
    #: True for closed-form models fitted per movement type (the ProMP): ``fit_closed_form``
    #: then takes the (N,) movement-type names of the demonstrations as ``labels``.
    fit_per_type: ClassVar[bool] = False

    config: Any

    def config_dict(self) -> dict[str, Any]:
        """The config as a flat dict: ``build_model(family, **config_dict())`` rebuilds it."""
        values = asdict(self.config)
        return {key: values[key] for key in config_keys_of(self.config)}

    # -- training ------------------------------------------------------------------------
    @abstractmethod
    def loss(
        self, batch: Batch, c: float | Tensor = 1.0, noise: dict[str, Tensor] | None = None
    ) -> tuple[Tensor, dict[str, Tensor]]:
        """Scalar loss to minimise and its named terms (logged as ``train/<name>``).

        ``c`` is the annealing weight of eq. (21). ``noise`` holds the random draws of the call
        as :meth:`draw_noise` makes them (default: drawn inside from torch's global generator),
        so that a batched ensemble can give every member the draws of its own random state.
        """
        ...

    def draw_noise(self, batch: Batch) -> dict[str, Tensor]:
        """The random draws one :meth:`loss` call on ``batch`` makes, by name (none by default).

        A family whose loss samples overrides this and reads its draws from the ``noise``
        argument of :meth:`loss`; the draws depend on the batch's shapes only, never on values.
        """
        return {}

    def fit_closed_form(self, demos: Tensor) -> None:
        """Fit in one shot (only for ``trainable = False`` models). demos: (N, T, D)."""
        raise VaedmpError(f"{self.family} is trained by gradient steps, not in closed form")

    # -- the reconstruction path and the latent space ---------------------------------------
    @abstractmethod
    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): the paper's training path over whole demonstrations.

        The transition with the noise inferred from x_{t+1}, z_t, its mean; no sampling.
        """
        ...

    @abstractmethod
    def encode(self, x: Tensor) -> Tensor:
        """(..., D) -> (..., Z) latent means (after the transition network g where there is one)."""
        ...

    @abstractmethod
    def decode(self, z: Tensor) -> Tensor:
        """(..., Z) -> (..., D) decoded means."""
        ...

    @property
    @abstractmethod
    def latent_dim(self) -> int:
        """Z, the width of the latent space (D for the joint-space DMP)."""
        ...

    def _no_dynamics(self) -> VaedmpError:
        return VaedmpError(f"the {self.family} model has no dynamics: it cannot generate movements")


class DynamicsModel(MovementModel):
    """A movement model with a DMP (in latent or joint space): generation and generalisation.

    Subclasses set ``self.dmp`` (the model's :class:`~vaedmp.dmp.core.DMPConfig`, whose ``tau``
    is the model's own time constant) and ``self.dt`` (the step, 1 / (T - 1)) and implement
    :meth:`generate`, :meth:`forcing_weights` and :meth:`initial_state`; :meth:`rollout_latent`
    is written once, here, for every family.
    """

    has_dynamics: ClassVar[bool] = True
    #: whether the rollout takes per-step goals and weights (movement switching, eq. 23);
    #: False for the rhythmic families, whose oscillator has one anchor and one set of weights
    switchable: ClassVar[bool] = True

    dmp: core.DMPConfig
    dt: float

    @abstractmethod
    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout: eps = 0, the whole movement rolled out from the encoded start.

        The goal and forcing weights are those of each demonstration: what a robot would
        execute.
        """
        ...

    @abstractmethod
    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z) forcing weights w (MLP_w of eq. 22, or fitted weights)."""
        ...

    @abstractmethod
    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> z0, z_dot0 each (N, Z), from the first frames (sec. II-C4).

        z_dot0 is in the demonstration's time base (the model's own time constant).
        """
        ...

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
        """Zero-noise DMP rollout in the model's latent space (eq. 9-11): the rollout contract.

        What ``tau`` means, for every family: the rollout runs the model's DMP with the time
        constant ``tau`` times the model's own (``dmp.tau``: 1 for every shipped config), at the
        model's step ``dt``. ``tau = 1`` is the movement :meth:`generate` produces; ``tau > 1``
        slows it down: the same path, traced ``tau`` times slower, so that
        ``core.n_steps_for_tau(T, tau)`` steps cover it (tau = 2: 70 steps -> 139). The basis is
        read at the canonical time s_t = t / ((T - 1) tau dmp.tau) with the model's T.
        ``z_dot0`` is given in the demonstration's time base (as :meth:`initial_state` returns
        it); the slowed system starts at z_dot0 / tau.

        Args:
            z0: (N, Z) start.
            z_dot0: (N, Z) initial velocity in the demonstration's time base.
            z_goal: (N, Z) goal, or (N, n_steps - 1, Z) one per transition (switching, eq. 23).
            w: (N, K, Z) forcing weights, or (N, n_steps - 1, K, Z) one set per transition.
            n_steps: number of steps of the result, at least 2.
            tau: time scaling of the movement (> 0; 1 is the demonstration's duration).
            z_goal_fit: (N, Z) goal the weights were fitted to (goal scaling; default z_goal).
            z0_fit: (N, Z) start the weights were fitted to (goal scaling; default z0).

        Returns:
            z: (N, n_steps, Z), z[:, 0] = z0.
        """
        check_positive("tau", tau)
        check_int("n_steps", n_steps, 2)
        n = n_steps - 1
        if not (w.dim() == 3 or (w.dim() == 4 and w.shape[1] == n)):
            raise DataError(f"w must be (N, K, Z) or (N, {n}, K, Z), got {tuple(w.shape)}")
        if not (z_goal.dim() == 2 or (z_goal.dim() == 3 and z_goal.shape[1] == n)):
            raise DataError(f"z_goal must be (N, Z) or (N, {n}, Z), got {tuple(z_goal.shape)}")
        cfg = replace(self.dmp, tau=self.dmp.tau * float(tau))
        s = core.canonical_time(n, self.config.n_steps, cfg.tau, device=z0.device, dtype=z0.dtype)
        phi = core.basis_matrix(s, cfg)  # (T-1, K)
        f = core.scaled_forcing(cfg, phi, w, z_goal, z0, z_goal_fit, z0_fit)  # (N, T-1, Z)
        z = core.rollout_positions(cfg, self.dt, z0, z_dot0 / tau, z_goal, f)  # (N, T, Z)
        return z


def model_input(model: nn.Module, array: Any) -> Tensor:
    """An array (or tensor) as a tensor on the model's floating dtype and device.

    The dtype and device are those of the model's first parameter, else its first floating
    buffer, else float32 on the CPU (a model with no tensors at all).
    """
    for t in (*model.parameters(), *model.buffers()):
        if t.is_floating_point():
            return torch.as_tensor(
                np.asarray(array) if not torch.is_tensor(array) else array,
                dtype=t.dtype,
                device=t.device,
            )
    return torch.as_tensor(np.asarray(array), dtype=torch.float32)


class JointSpaceLatent:
    """The "latent" space of a joint-space family (joint DMP, ProMP, ...) is the joint space.

    Mixed in before :class:`DynamicsModel`: ``encode`` and ``decode`` are copies (z = x), Z = D
    (``config.n_dims``), ``joint_space = True``.
    """

    joint_space: ClassVar[bool] = True
    config: Any

    def encode(self, x: Tensor) -> Tensor:
        """Identity: (..., D) -> (..., Z = D) (a copy)."""
        return x.clone()

    def decode(self, z: Tensor) -> Tensor:
        """Identity: (..., Z) -> (..., D) (a copy)."""
        return z.clone()

    @property
    def latent_dim(self) -> int:
        """Z = D: the latent space is the joint space."""
        return self.config.n_dims

    def _check(self, demos: Tensor) -> None:
        """DataError unless ``demos`` is an (N, T, D) tensor of this model's T and D."""
        c = self.config
        if not isinstance(demos, Tensor) or demos.dim() != 3:
            shape = tuple(demos.shape) if isinstance(demos, Tensor) else type(demos).__name__
            raise DataError(f"demos must be a (N, T, D) tensor, got {shape}")
        if demos.shape[1] != c.n_steps or demos.shape[2] != c.n_dims:
            raise DataError(
                f"demos must have shape (N, T, D) = (N, {c.n_steps}, {c.n_dims}) for this "
                f"model, got {tuple(demos.shape)}"
            )


@dataclass
class Prediction:
    """A model run on whole demonstrations, in original units (radians, metres).

    Attributes:
        recon: (N, T, D) the reconstruction path (:meth:`MovementModel.reconstruct`).
        gen: (N, T, D) the generated movement (:meth:`MovementModel.generate`), None for models
            without dynamics.
        z: (N, T, Z) the latent trajectory of ``gen`` (the frame-wise encoding for models without
            dynamics), None for joint-space models (their z is x).
        z_demo: (N, T, Z) the encoding of the demonstrations, None for joint-space models and
            models without dynamics.
    """

    recon: np.ndarray
    gen: np.ndarray | None
    z: np.ndarray | None
    z_demo: np.ndarray | None

    @property
    def executed(self) -> np.ndarray:
        """What a robot would execute: ``gen`` where the model has dynamics, else ``recon``."""
        return self.recon if self.gen is None else self.gen


def _numpy(t: Tensor) -> np.ndarray:
    return t.detach().cpu().double().numpy()


@torch.no_grad()
def encode_demos(model: MovementModel, demos: Demonstrations) -> np.ndarray | None:
    """(N, T, Z) latent means of the demonstrations, frame by frame; None for joint-space models.

    What :func:`predict` gives as ``z_demo`` (and as ``z`` for models without dynamics), without
    running the reconstruction and generation paths; the model's mode is kept.
    """
    if model.joint_space:
        return None
    was_training = model.training
    model.eval()
    try:
        return _numpy(model.encode(model_input(model, demos.normalised())))
    finally:
        model.train(was_training)


@torch.no_grad()
def predict(model: MovementModel, demos: Demonstrations) -> Prediction:
    """Run ``model`` on ``demos``: normalised in, original units out; the model's mode is kept.

    The one way every layer (evaluation, recordings, generalisation, experiments) runs a model
    on :class:`~vaedmp.data.demos.Demonstrations`.
    """
    was_training = model.training
    model.eval()
    try:
        x = model_input(model, demos.normalised())  # (N, T, D)
        recon = demos.to_original(_numpy(model.reconstruct(x)))
        if isinstance(model, DynamicsModel):
            roll = model.generate(x)
            gen = demos.to_original(_numpy(roll.x))
            z = None if model.joint_space else _numpy(roll.z)
            z_demo = None if model.joint_space else _numpy(model.encode(x))
        else:
            gen, z, z_demo = None, _numpy(model.encode(x)), None
    finally:
        model.train(was_training)
    return Prediction(recon=recon, gen=gen, z=z, z_demo=z_demo)
