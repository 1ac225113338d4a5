"""The task space of a source with forward kinematics (``goal_mode="task"``) and joint bounds.

Today one source has one: the KUKA KR5, whose task space is the tool position in metres.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING

import numpy as np

from vaedmp.errors import DataError
from vaedmp.generalize.common import goal_array

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel

#: pose kinds with a differentiable forward kinematics for ``goal_mode="task"``: the task space
#: (what a goal is) per kind
TASK_FK = {"kr5": "tool position (x, y, z) in metres"}
TASK_DIMS = 3


def has_task_space(demos: Demonstrations) -> bool:
    """Whether the source has a forward kinematics for ``goal_mode="task"`` (:data:`TASK_FK`)."""
    pose = demos.pose
    return isinstance(pose, dict) and pose.get("kind") in TASK_FK


def check_task_goal(demos: Demonstrations, goal: np.ndarray | list[float]) -> np.ndarray:
    """Validate task-space goals: the source has a forward kinematics, (3,) or (M, 3), finite.

    Returns:
        (M, 3) float64 goals.

    Raises:
        DataError: one line naming what is wrong.
    """
    if not has_task_space(demos):
        kind = demos.pose.get("kind") if isinstance(demos.pose, dict) else None
        raise DataError(
            f"goal mode 'task' needs a forward kinematics; the source {demos.name!r} has pose "
            f"kind {kind!r} (task space exists for {sorted(TASK_FK)}); use goal mode 'encode' "
            "or 'invert' with a joint-space goal",
            "goal",
        )
    return goal_array(
        goal,
        TASK_DIMS,
        name="task goal",
        expected=f"{TASK_DIMS}: the {TASK_FK[demos.pose['kind']]}",
        finite="coordinates",
    )


def task_fk(demos: Demonstrations) -> Callable[[Tensor], Tensor]:
    """The differentiable task map of the source.

    Returns:
        A function from normalised frames (..., D) to (..., 3) tool positions in metres (the
        KR5's :func:`~vaedmp.data.kuka.kr5_fk_torch`).
    """
    import torch

    from vaedmp.data.kuka import kr5_fk_torch

    if not has_task_space(demos):
        check_task_goal(demos, np.zeros(TASK_DIMS))  # raises the one-line error
    mean, scale = np.asarray(demos.mean, float), np.asarray(demos.scale, float)

    def fk(x: Tensor) -> Tensor:
        m = torch.as_tensor(mean, dtype=x.dtype, device=x.device)
        s = torch.as_tensor(scale, dtype=x.dtype, device=x.device)
        return kr5_fk_torch(x * s + m)[..., -1, :]

    return fk


def normalised_bounds(demos: Demonstrations, model: MovementModel) -> tuple[Tensor, Tensor] | None:
    """The joint limits (lo, hi), each (D,), in the normalised space, or None without limits."""
    from vaedmp.models.base import model_input

    if demos.joint_limits is None:
        return None
    lim = demos.to_normalised(np.asarray(demos.joint_limits, float).T)  # (2, D)
    return model_input(model, lim[0]), model_input(model, lim[1])


def limit_penalty(x: Tensor, bounds: tuple[Tensor, Tensor] | None) -> Tensor:
    """(N, D) frames -> (N,) squared distance outside the bounds (lo, hi), each (D,); 0 inside."""
    import torch

    if bounds is None:
        return torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device)
    lo, hi = bounds
    excess = torch.relu(lo - x) + torch.relu(x - hi)
    return (excess**2).sum(-1)
