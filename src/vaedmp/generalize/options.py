"""The options of goal changing, declared once, and their validation.

:class:`GoalOptions` is taken by :func:`~vaedmp.generalize.goal_search.find_latent_goal`,
:func:`~vaedmp.generalize.goal_change.change_goal_detailed`,
:func:`~vaedmp.generalize.goal_change.change_goal` and
:func:`~vaedmp.generalize.goal_change.generate_goal`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from vaedmp.errors import ConfigError
from vaedmp.generalize.settle import check_settle

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

GoalMode = Literal["encode", "invert", "task"]
#: how a goal becomes a latent goal (see :mod:`vaedmp.generalize.goal_search`)
GOAL_MODES = ("encode", "invert", "task")


def check_goal_mode(mode: str) -> str:
    """A goal mode must be one of :data:`GOAL_MODES` (raises ConfigError listing them)."""
    if mode not in GOAL_MODES:
        raise ConfigError("goal_mode", mode, f"one of {list(GOAL_MODES)}")
    return str(mode)


def check_search(steps: int, lr: float) -> None:
    """The Adam settings of a latent search: steps >= 0 whole, lr > 0 (ConfigError)."""
    if int(steps) != steps or int(steps) < 0:
        raise ConfigError("steps", steps, "a non-negative number of optimiser steps")
    if not lr > 0:
        raise ConfigError("lr", lr, "a positive learning rate")


def check_limit_weight(limit_weight: float) -> None:
    """The weight of the joint-limit penalty must be non-negative (ConfigError)."""
    if not limit_weight >= 0:
        raise ConfigError("limit_weight", limit_weight, "a non-negative weight")


@dataclass(frozen=True, eq=False)
class TaskSpace:
    """The task space of ``goal_mode="task"``: where a goal is a point, not a joint frame.

    Attributes:
        fk: (N, D) normalised frames -> (N, P) task-space points (differentiable).
        bounds: (lo, hi) each (D,), joint limits in the normalised space (penalised), or None.
        z_candidates: (M, Z) further starts besides each row's own; each row starts at the best
            of them.
    """

    fk: Callable[[Tensor], Tensor]
    bounds: tuple[Tensor, Tensor] | None = None
    z_candidates: Tensor | None = None


@dataclass(frozen=True, eq=False)
class GoalOptions:
    """How a movement is sent to a new goal; validated when made (ConfigError).

    Attributes:
        goal_mode: ``"encode"`` (the paper's), ``"invert"`` or ``"task"`` (package docstring).
        tau: time constant of the rollout.
        n_steps: length of the rollout; None: T for ``change_goal``, round((T - 1) tau) + 1
            for ``generate_goal``.
        settle: extend the rollout until the latent speed is below ``settle_tol`` for at most
            ``settle_max_steps`` extra steps (default 2 (n_steps - 1)), see
            :func:`~vaedmp.generalize.settle.cut_settled`.
        settle_tol: the latent speed that counts as settled.
        settle_max_steps: the cap on the extra steps (None: the default).
        limit_weight: ``task``: weight of the squared excess over the joint limits.
        steps: Adam steps of the ``invert`` and ``task`` searches.
        lr: initial learning rate of the ``invert`` and ``task`` searches.
        task: ``task``: the task space (``generate_goal`` builds it from the source).
    """

    goal_mode: GoalMode = "encode"
    tau: float = 1.0
    n_steps: int | None = None
    settle: bool = False
    settle_tol: float = 1e-2
    settle_max_steps: int | None = None
    limit_weight: float = 1.0
    steps: int = 300
    lr: float = 0.05
    task: TaskSpace | None = None

    def __post_init__(self) -> None:
        check_goal_mode(self.goal_mode)
        if self.settle:
            check_settle(self.settle_tol, self.settle_max_steps)
        if self.goal_mode != "encode":
            check_search(self.steps, self.lr)
        check_limit_weight(self.limit_weight)
