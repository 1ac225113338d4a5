"""Sending a demonstrated movement to a new goal (sec. II-G), in normalised tensors and radians.

:class:`GoalOptions` declares every option of goal changing once: :func:`change_goal_detailed`
(the rollout, its latent goal and the settling), :func:`change_goal` (its rollout) and
:func:`generate_goal` (the wrapper in original units) all take it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.errors import ConfigError, DataError
from vaedmp.generalize.common import (
    GeneratedMovement,
    goal_array,
    latent_state,
    movement_index,
    require_dynamics,
)
from vaedmp.generalize.goal_search import LatentGoal, find_latent_goal
from vaedmp.generalize.options import GoalOptions, TaskSpace
from vaedmp.generalize.settle import cut_settled, settle_cap
from vaedmp.generalize.task_space import check_task_goal, normalised_bounds, task_fk

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel, Rollout

#: where the ``task`` search of :func:`generate_goal` starts: the best of the demonstrations'
#: encoded goals, or the encoded goal of the demonstration that is sent to the new goal
TASK_STARTS = ("best", "demo")


@dataclass
class GoalChange:
    """The result of :func:`change_goal_detailed`.

    Attributes:
        rollout: the movement sent to the new goal (normalised space).
        goal: its latent goal and the search that found it.
        settle: how the rollout was settled ({} without ``settle``).
    """

    rollout: Rollout
    goal: LatentGoal
    settle: dict[str, Any] = field(default_factory=dict)


def change_goal_detailed(
    model: MovementModel,
    demos: Tensor,
    goal: Tensor | LatentGoal,
    options: GoalOptions | None = None,
) -> GoalChange:
    """Send each demonstration's movement to a new goal (sec. II-G), with the search reported.

    Start, velocity and forcing weights come from the demonstration; the goal is replaced. The
    model's goal scaling (its DMP config) uses the demonstration's own goal and start as the
    fitted values (z_goal_fit, z0_fit).

    Args:
        model: a trained model with dynamics.
        demos: (N, T, D) normalised demonstrations that give start, weights and the fitted goal.
        goal: (N, D) new goals in the normalised data space, or (N, P) task-space goals for
            ``goal_mode="task"``; a :class:`LatentGoal` (:meth:`LatentGoal.given`) is used as it
            is (``goal_mode`` is then ignored).
        options: the goal options (default :class:`GoalOptions`).

    Returns:
        The rollout (x (N, n, D) and z (N, n, Z), normalised space; n = n_steps, or more with
        ``settle``), its latent goal and the settling.
    """
    import torch

    from vaedmp.models.base import Rollout

    opt = GoalOptions() if options is None else options
    require_dynamics(model, "change goals")
    target = goal.z if isinstance(goal, LatentGoal) else goal
    if target.ndim != 2 or target.shape[0] != demos.shape[0]:
        raise DataError(
            f"change_goal: {demos.shape[0]} demonstration(s) but goals of shape "
            f"{tuple(target.shape)}; expected one goal a demonstration, (N, D) (or (N, P) "
            "task goals)",
            "goal",
        )
    n = demos.shape[1] if opt.n_steps is None else int(opt.n_steps)
    s = latent_state(model, demos)
    if isinstance(goal, LatentGoal):
        lg = goal
    else:
        z_init = s.z_goal if opt.goal_mode == "task" else None
        lg = find_latent_goal(model, goal, opt, z_init=z_init)
    with torch.no_grad():
        n_roll = n + settle_cap(n, opt.settle_max_steps) if opt.settle else n
        z = model.rollout_latent(
            s.z0, s.z_dot0, lg.z, s.w, n_roll, tau=opt.tau, z_goal_fit=s.z_goal, z0_fit=s.z0
        )  # (N, n_roll, Z)
        info: dict[str, Any] = {}
        if opt.settle:
            z, info = cut_settled(
                z, n, model.dt, tol=opt.settle_tol, max_extra_steps=opt.settle_max_steps
            )
        return GoalChange(rollout=Rollout(x=model.decode(z), z=z), goal=lg, settle=info)


def change_goal(
    model: MovementModel,
    demos: Tensor,
    goal: Tensor | LatentGoal,
    options: GoalOptions | None = None,
) -> Rollout:
    """The rollout of :func:`change_goal_detailed`: each movement sent to its new goal."""
    return change_goal_detailed(model, demos, goal, options).rollout


def check_goal(demos: Demonstrations, goal: np.ndarray | list[float]) -> np.ndarray:
    """Validate new goals in original units: (D,) or (N, D), finite, inside the joint limits.

    Returns:
        (M, D) float64 goals.

    Raises:
        DataError: one line naming the first bad value.
    """
    g = goal_array(
        goal,
        demos.n_dims,
        name="goal",
        expected=f"D = {demos.n_dims} ({', '.join(demos.joint_names)})",
        finite="joint values",
    )
    if demos.joint_limits is not None:
        lo, hi = demos.joint_limits[:, 0], demos.joint_limits[:, 1]
        bad = np.argwhere((g < lo) | (g > hi))
        if bad.size:
            r, j = (int(v) for v in bad[0])
            raise DataError(
                f"goal value {g[r, j]:.4f} for joint {demos.joint_names[j]!r} is outside its "
                f"limits [{lo[j]:.4f}, {hi[j]:.4f}] ({len(bad)} value(s) outside)",
                "goal",
            )
    return g


def _goal_residuals(
    model: MovementModel, res: GoalChange, target: Tensor, fk: Callable[[Tensor], Tensor] | None
) -> tuple[list[float], list[float]]:
    """Per goal, the distance of decode(z_goal) to the target at the search's start and end.

    The distance is in normalised joint units, or with ``fk`` in the task space (metres).
    """
    import torch

    def residual(z: Tensor) -> list[float]:
        x = model.decode(z)  # (M, D)
        gap = (x if fk is None else fk(x)) - target
        return gap.norm(dim=-1).double().tolist()

    with torch.no_grad():
        return residual(res.goal.z_init), residual(res.goal.z)


def generate_goal(
    model: MovementModel,
    demos: Demonstrations,
    goal: np.ndarray | list[float],
    options: GoalOptions | None = None,
    *,
    movement: str | int = 0,
    task_start: str = "best",
) -> GeneratedMovement:
    """Send a demonstrated movement to new goal(s) given in original units.

    Args:
        model: a trained model with dynamics.
        demos: the data set the movement and the units come from.
        goal: (D,) or (M, D) joint goals in original units (radians), validated against D and
            the joint limits; for ``goal_mode="task"`` (3,) or (M, 3) task-space goals (the
            KR5: tool positions in metres).
        options: the goal options (default :class:`GoalOptions`); ``n_steps`` defaults to
            round((T - 1) tau) + 1; with ``settle`` the time stamps continue past T; ``task`` is
            built from the source.
        movement: the movement type (its first demonstration) or a demonstration index.
        task_start: ``task``: start the search at the best of all demonstrations' encoded goals
            (``"best"``) or at the movement's own (``"demo"``).

    Returns:
        M trajectories in original units. Their ``meta`` holds the goal mode, the latent goal,
        the residual of decode(z_goal) per goal at the search's start and end
        (``goal_residual_start``, ``goal_residual``: the normalised joint distance to the goal,
        or for ``task`` the tool distance in metres) and the settling (``settle``: {} unless
        ``settle``).
    """
    import torch

    from vaedmp.dmp.core import n_steps_for_tau
    from vaedmp.models.base import model_input

    opt = GoalOptions() if options is None else options
    if task_start not in TASK_STARTS:
        raise ConfigError("task_start", task_start, f"one of {list(TASK_STARTS)}")
    is_task = opt.goal_mode == "task"
    g = check_task_goal(demos, goal) if is_task else check_goal(demos, goal)  # (M, ·)
    k = movement_index(demos, movement)
    m = g.shape[0]
    xn = demos.normalised()
    x_demo = model_input(model, np.repeat(xn[k : k + 1], m, axis=0))  # (M, T, D)
    n = n_steps_for_tau(demos.n_steps, opt.tau) if opt.n_steps is None else opt.n_steps
    task = None
    if is_task:
        with torch.no_grad():
            cands = model.encode(model_input(model, xn[:, -1])) if task_start == "best" else None
        task = TaskSpace(task_fk(demos), normalised_bounds(demos, model), cands)
        target = model_input(model, g)
    else:
        target = model_input(model, demos.to_normalised(g))
    res = change_goal_detailed(model, x_demo, target, replace(opt, n_steps=n, task=task))
    res_start, res_end = _goal_residuals(model, res, target, None if task is None else task.fk)
    return GeneratedMovement.from_rollout(
        demos,
        res.rollout,
        [f"{demos.labels[k]}->goal[{i}]" for i in range(m)],
        {
            "kind": "goal",
            "movement": demos.labels[k],
            "demo": k,
            "goal": g.tolist(),
            "goal_mode": opt.goal_mode,
            "goal_space": "task" if is_task else "joint",
            "z_goal": res.goal.z.double().tolist(),
            "goal_residual": res_end,
            "goal_residual_start": res_start,
            "settle": res.settle,
        },
    )
