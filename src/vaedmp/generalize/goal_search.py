"""The latent goal of a new goal, found in one of three ways (``GoalOptions.goal_mode``).

- ``"encode"``: z_goal = encode(x_goal), the paper's (sec. II-G);
- ``"invert"``: z_goal = argmin_z ||decode(z) - x_goal||^2 started at encode(x_goal)
  (:func:`invert_decoder`);
- ``"task"``: z_goal = argmin_z ||FK(decode(z)) - p||^2 plus a joint-limit penalty
  (:func:`task_latent_goal`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

from vaedmp.errors import ConfigError
from vaedmp.generalize.options import (
    GoalOptions,
    TaskSpace,
    check_goal_mode,
    check_limit_weight,
    check_search,
)
from vaedmp.generalize.task_space import limit_penalty

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.models.base import MovementModel


@dataclass
class LatentGoal:
    """A latent goal found by :func:`find_latent_goal` (one row per goal).

    Attributes:
        z: (N, Z) the latent goal.
        z_init: (N, Z) where the search started (``z`` itself for ``"encode"``).
        loss_init: (N,) the objective at ``z_init``.
        loss: (N,) the objective at ``z`` (``loss <= loss_init``): ``"invert"``
            ||decode(z) - x_goal||^2 (normalised units), ``"task"`` ||FK(decode(z)) - p||^2 plus
            the limit penalty, ``"encode"`` the decoder residual.
        mode: the goal mode (``"latent"`` for a goal given in latent space, :meth:`given`).
    """

    z: Tensor
    z_init: Tensor
    loss_init: Tensor
    loss: Tensor
    mode: str

    @classmethod
    def given(cls, z: Tensor) -> LatentGoal:
        """A latent goal the caller already has: (N, Z), no search, zero losses."""
        zero = z.new_zeros(z.shape[0])
        return cls(z=z, z_init=z, loss_init=zero, loss=zero, mode="latent")


def optimise_latent(
    model: MovementModel,
    z_init: Tensor,
    objective: Callable[[Tensor], Tensor],
    *,
    steps: int = 300,
    lr: float = 0.05,
    lr_final: float = 0.01,
) -> tuple[Tensor, Tensor, Tensor]:
    """Minimise ``objective(decode(z))`` over z by Adam, each row on its own, keeping the best.

    Adam works element by element and the rows' objectives are summed, so every row follows
    its own optimisation; the learning rate decays geometrically from ``lr`` to
    ``lr * lr_final``. The best iterate of each row is returned, so the objective never ends
    above its start. Deterministic (no sampling); the model's parameters get no gradients.

    Args:
        model: the model whose decoder maps (N, Z) -> (N, D) (normalised space).
        z_init: (N, Z) the starting latent points.
        objective: (N, D) decoded frames -> (N,) losses.
        steps: Adam steps (0: return the start).
        lr: initial learning rate (latent units).
        lr_final: the final learning rate as a fraction of ``lr``.

    Returns:
        z (N, Z) the best point per row, loss_init (N,) and loss (N,) (both detached).
    """
    import torch

    check_search(steps, lr)
    z = z_init.detach().clone().requires_grad_(True)
    best_z, best, loss_init = z.detach().clone(), None, None
    opt = torch.optim.Adam([z], lr=float(lr))
    decay = float(lr_final) ** (1.0 / max(int(steps), 1))
    for i in range(int(steps) + 1):
        with torch.enable_grad():
            loss = objective(model.decode(z))  # (N,) at the current point
        now = loss.detach()
        if best is None:
            loss_init, best = now.clone(), now.clone()
        else:
            better = now < best
            best = torch.where(better, now, best)
            best_z = torch.where(better[:, None], z.detach(), best_z)
        if i == int(steps):  # the last point is evaluated, not stepped from
            break
        with torch.enable_grad():
            (grad,) = torch.autograd.grad(loss.sum(), z)
        z.grad = grad
        opt.step()
        for group in opt.param_groups:
            group["lr"] *= decay
    return best_z, loss_init, best


def invert_decoder(
    model: MovementModel,
    x_goal: Tensor,
    *,
    z_init: Tensor | None = None,
    steps: int = 300,
    lr: float = 0.05,
) -> LatentGoal:
    """z* = argmin_z ||decode(z) - x_goal||^2, started at encode(x_goal) (``goal_mode="invert"``).

    Args:
        model: the model whose decoder is inverted.
        x_goal: (N, D) goals in the normalised data space.
        z_init: (N, Z) start (default encode(x_goal)).
        steps: Adam steps (see :func:`optimise_latent`).
        lr: initial learning rate.

    Returns:
        The latent goal, started at ``z_init``.
    """
    import torch

    with torch.no_grad():
        z0 = model.encode(x_goal) if z_init is None else z_init

    def objective(x: Tensor) -> Tensor:
        return ((x - x_goal) ** 2).sum(-1)

    z, l0, l1 = optimise_latent(model, z0, objective, steps=steps, lr=lr)
    return LatentGoal(z=z, z_init=z0.detach().clone(), loss_init=l0, loss=l1, mode="invert")


def _best_start(
    model: MovementModel,
    z0: Tensor,
    z_candidates: Tensor,
    objective: Callable[[Tensor], Tensor],
) -> Tensor:
    """(N, Z): per row, whichever of its ``z0`` and the (M, Z) candidates scores lowest."""
    import torch

    with torch.no_grad():
        cands = torch.cat([z0[:, None], z_candidates[None].expand(z0.shape[0], -1, -1)], 1)
        n, m, zd = cands.shape  # (N, 1 + M, Z)
        x = model.decode(cands.reshape(n * m, zd)).reshape(n, m, -1)  # (N, 1 + M, D)
        err = objective(x)  # (N, 1 + M)
        return cands[torch.arange(n), err.argmin(1)]


def task_latent_goal(
    model: MovementModel,
    p_goal: Tensor,
    task: TaskSpace,
    *,
    z_init: Tensor,
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> LatentGoal:
    """z* = argmin_z ||fk(decode(z)) - p_goal||^2 + limit_weight * excess^2 (``"task"``).

    Each row starts at whichever of its ``z_init`` and the task's ``z_candidates`` has the
    smallest objective; the excess is the distance outside the task's ``bounds``.

    Args:
        model: the model whose decoder is searched.
        p_goal: (N, P) goals in the task space (the KR5: tool positions, metres).
        task: the forward kinematics, joint bounds and further starts.
        z_init: (N, Z) start of each row.
        limit_weight: weight of the squared excess over the limits (normalised units).
        steps: Adam steps (see :func:`optimise_latent`).
        lr: initial learning rate.

    Returns:
        The latent goal, started at the best start.
    """
    check_limit_weight(limit_weight)

    def objective(x: Tensor) -> Tensor:
        # x (N, D) in the search, (N, 1 + M, D) when the starts are compared
        p = p_goal if x.ndim == p_goal.ndim else p_goal[:, None]
        err = ((task.fk(x) - p) ** 2).sum(-1)
        return err + float(limit_weight) * limit_penalty(x, task.bounds)

    z0 = z_init.detach()
    if task.z_candidates is not None and task.z_candidates.shape[0]:
        z0 = _best_start(model, z0, task.z_candidates, objective)
    z, l0, l1 = optimise_latent(model, z0, objective, steps=steps, lr=lr)
    return LatentGoal(z=z, z_init=z0.clone(), loss_init=l0, loss=l1, mode="task")


def find_latent_goal(
    model: MovementModel,
    goal: Tensor,
    options: GoalOptions | None = None,
    *,
    z_init: Tensor | None = None,
) -> LatentGoal:
    """The latent goal of ``goal`` by ``options.goal_mode`` (see the module docstring).

    Args:
        model: the model whose latent space is searched.
        goal: (N, D) normalised goals (``encode``, ``invert``) or (N, P) task-space goals
            (``task``, which needs ``options.task``).
        options: the goal mode, the search settings and the task space (default
            :class:`~vaedmp.generalize.options.GoalOptions`).
        z_init: ``task``: (N, Z) start (required); ``invert``: start (default the encoding).

    Returns:
        The latent goal and the objective at its start and end.
    """
    import torch

    opt = GoalOptions() if options is None else options
    mode = check_goal_mode(opt.goal_mode)
    if mode == "encode":
        with torch.no_grad():
            z = model.encode(goal)
            res = ((model.decode(z) - goal) ** 2).sum(-1)
        return LatentGoal(z=z, z_init=z, loss_init=res, loss=res, mode=mode)
    if mode == "invert":
        return invert_decoder(model, goal, z_init=z_init, steps=opt.steps, lr=opt.lr)
    if opt.task is None or z_init is None:
        raise ConfigError(
            "task",
            opt.task,
            "a forward kinematics (TaskSpace) and a start z_init for goal_mode 'task'",
        )
    return task_latent_goal(
        model,
        goal,
        opt.task,
        z_init=z_init,
        limit_weight=opt.limit_weight,
        steps=opt.steps,
        lr=opt.lr,
    )
