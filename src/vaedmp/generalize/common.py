"""Helpers shared by goal changing, switching and sampling.

The latent state a demonstration gives a rollout, the check that a model has dynamics, the
movement names of a data set and the :class:`GeneratedMovement` every radians wrapper returns.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.errors import DataError, VaedmpError
from vaedmp.generalize.export import limit_violations

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel, Rollout


@dataclass
class GeneratedMovement:
    """Generated trajectories in original units, ready for a controller.

    Attributes:
        times: (T,) seconds from 0.
        x: (M, T, D) joint trajectories in original units (radians).
        z: (M, T, Z) latent trajectories.
        joint_names: D names.
        labels: M descriptions ("walking->jogging@20-38", "goal[0]", "sample[3]").
        limits: (D, 2) joint limits or None.
        meta: JSON-serialisable details (mode, window, goals, ...).
    """

    times: np.ndarray
    x: np.ndarray
    z: np.ndarray
    joint_names: list[str]
    labels: list[str]
    limits: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_rollout(
        cls, demos: Demonstrations, rollout: Rollout, labels: list[str], meta: dict[str, Any]
    ) -> GeneratedMovement:
        """A normalised rollout of ``demos``' model in original units, time stamps from 0."""
        return cls(
            times=times(demos, rollout.x.shape[1]),
            x=demos.to_original(to_numpy(rollout.x)),
            z=to_numpy(rollout.z),
            joint_names=list(demos.joint_names),
            labels=labels,
            limits=demos.joint_limits,
            meta=meta,
        )

    @property
    def violations(self) -> dict[str, Any]:
        """The joint-limit violations of ``x`` (see :func:`limit_violations`)."""
        return limit_violations(self.x, self.limits)


@dataclass
class LatentState:
    """What a demonstration gives a latent rollout, one row per demonstration.

    Attributes:
        z0: (N, Z) initial latent position.
        z_dot0: (N, Z) initial latent velocity.
        w: (N, K, Z) forcing weights.
        z_goal: (N, Z) the latent goal, the encoding of the final frame (eq. 8).
    """

    z0: Tensor
    z_dot0: Tensor
    w: Tensor
    z_goal: Tensor


def latent_goal(model: MovementModel, demos: Tensor) -> Tensor:
    """(N, T, D) -> (N, Z): the latent goal z_goal, the encoding of the final frame x_n (eq. 8)."""
    return model.encode(demos[:, -1])


def latent_state(model: MovementModel, demos: Tensor) -> LatentState:
    """Start, forcing weights and goal of (N, T, D) normalised demonstrations (no gradients)."""
    import torch

    with torch.no_grad():
        z0, z_dot0 = model.initial_state(demos)
        return LatentState(
            z0=z0, z_dot0=z_dot0, w=model.forcing_weights(demos), z_goal=latent_goal(model, demos)
        )


def require_dynamics(model: MovementModel, what: str) -> None:
    """Raise VaedmpError unless ``model`` has dynamics; ``what`` names the refused action."""
    if not model.has_dynamics:
        raise VaedmpError(f"the {model.family} model has no dynamics: it cannot {what}")


def to_numpy(t: Tensor) -> np.ndarray:
    """A tensor as a float64 array on the CPU."""
    return t.detach().cpu().double().numpy()


def times(demos: Demonstrations, n: int) -> np.ndarray:
    """(n,) time stamps in seconds from 0 at the data set's dt."""
    return np.arange(n, dtype=np.float64) * demos.dt


def movement_index(demos: Demonstrations, movement: str | int) -> int:
    """The index of the first demonstration of a movement type (or a demonstration index).

    Raises:
        DataError: naming the valid movement types, for an unknown movement or index.
    """
    if isinstance(movement, (int, np.integer)) and not isinstance(movement, bool):
        movement = int(movement)
    if isinstance(movement, int) or (isinstance(movement, str) and movement.isdigit()):
        k = int(movement)
        if not 0 <= k < demos.n_demos:
            raise DataError(
                f"demonstration index {k} out of range: this data set has {demos.n_demos} "
                f"demonstrations (0..{demos.n_demos - 1}); movement types {demos.classes}",
                demos.name,
            )
        return k
    if movement not in demos.labels:
        raise DataError(
            f"unknown movement {movement!r}; this data set has the movement types {demos.classes}",
            demos.name,
        )
    return demos.labels.index(movement)


def goal_array(
    goal: np.ndarray | list[float], n_values: int, *, name: str, expected: str, finite: str
) -> np.ndarray:
    """Goals as an (M, n_values) float64 array: (n_values,) or (M, n_values), finite.

    Args:
        goal: the goals as given.
        n_values: the number of values per goal.
        name: what the goal is called in the error ("goal", "task goal").
        expected: what a goal should hold, for the error ("D = 6 (q1, ...)").
        finite: what the values are, for the NaN error ("joint values").

    Raises:
        DataError: one line, for a wrong number of values or a NaN or inf.
    """
    g = np.atleast_2d(np.asarray(goal, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != n_values:
        raise DataError(
            f"{name} has {g.shape[-1] if g.ndim else 0} values per goal (shape "
            f"{np.asarray(goal).shape}); expected {expected}",
            "goal",
        )
    if g.shape[0] == 0:
        raise DataError(f"{name} holds no goal (shape {g.shape}); expected {expected}", "goal")
    if not np.all(np.isfinite(g)):
        raise DataError(f"{name} contains NaN or inf; expected finite {finite}", "goal")
    return g
