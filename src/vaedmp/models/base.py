"""The interface every movement model shares, so that training, evaluation, generalisation,
recordings and experiments treat VAE-DMP, AE-DMP, the plain VAE and the joint-space DMP alike.

All tensors are in the *normalised* data space (see ``Demonstrations.normalised``).
Shapes: N demonstrations, B batch, T steps, D joints, Z latent dims, K basis functions.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import asdict, dataclass
from typing import Any, ClassVar

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.errors import VaedmpError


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
    one cannot be instantiated). A model that has no dynamics (the plain VAE) raises
    :class:`VaedmpError` from the DMP methods.
    """

    family: ClassVar[str] = ""
    #: False for models fitted in closed form (the joint-space DMP): no optimiser steps.
    trainable: ClassVar[bool] = True
    #: True where ``generate`` exists (a DMP in latent or joint space).
    has_dynamics: ClassVar[bool] = True

    config: Any

    def config_dict(self) -> dict[str, Any]:
        return asdict(self.config)

    # -- training ------------------------------------------------------------------------
    @abstractmethod
    def loss(self, batch: Batch, c: float = 1.0) -> tuple[Tensor, dict[str, Tensor]]:
        """Scalar loss to minimise and its named terms (logged as ``train/<name>``).

        ``c`` is the annealing weight of eq. (21).
        """
        ...

    def fit_closed_form(self, demos: Tensor) -> None:
        """Fit in one shot (only for ``trainable = False`` models). demos: (N, T, D)."""
        raise VaedmpError(f"{self.family} is trained by gradient steps, not in closed form")

    # -- the two evaluation paths --------------------------------------------------------
    @abstractmethod
    def reconstruct(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, T, D): the paper's training path over whole demonstrations
        (transition with the noise inferred from x_{t+1}, z_t, its mean; no sampling)."""
        ...

    @abstractmethod
    def generate(self, demos: Tensor) -> Rollout:
        """(N, T, D) -> Rollout: eps = 0, the whole movement rolled out from the encoded start,
        goal and forcing weights of each demonstration -- what a robot would execute."""
        ...

    # -- latent space --------------------------------------------------------------------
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
    def latent_dim(self) -> int: ...

    # -- the DMP in latent space (for generalisation: goals, switching, sampling) ---------
    @abstractmethod
    def forcing_weights(self, demos: Tensor) -> Tensor:
        """(N, T, D) -> (N, K, Z) forcing weights w (MLP_w of eq. 22, or fitted weights)."""
        ...

    @abstractmethod
    def initial_state(self, demos: Tensor) -> tuple[Tensor, Tensor]:
        """(N, T, D) -> z0, z_dot0 each (N, Z), from the first two frames (sec. II-C4)."""
        ...

    @abstractmethod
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
        """Latent DMP rollout with zero noise; ``w`` may be (N, K, Z) or per step (N, T-1, K, Z)
        and ``z_goal`` (N, Z) or per step (N, T-1, Z) (movement switching, eq. 23).
        Returns z: (N, n_steps, Z)."""
        ...

    def _no_dynamics(self) -> VaedmpError:
        return VaedmpError(f"the {self.family} model has no dynamics: it cannot generate movements")


def num_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


@torch.no_grad()
def mse_per_demo(pred: Tensor, target: Tensor) -> Tensor:
    """(N, T, D), (N, T, D) -> (N,) mean squared error over steps and joints."""
    return ((pred - target) ** 2).mean(dim=(1, 2))
