"""Generalising learned movements: goal changing (sec. II-G), switching (eq. 23), latent sampling,
and the export of joint trajectories a controller can play.

Two layers:

- pure functions on a :class:`~vaedmp.models.base.MovementModel` and *normalised* torch tensors
  (:func:`eta_ramp`, :func:`switch_weights`, :func:`switch_movement`, :func:`change_goal`,
  :func:`sample_latent`) -- what tests and experiments use;
- thin wrappers on a :class:`~vaedmp.data.demos.Demonstrations` that validate user input (movement
  names, goal dimension and joint limits, switch windows) and map everything back to radians
  (:func:`generate_goal`, :func:`generate_switch`, :func:`generate_samples`), plus
  :func:`export_trajectories` (npz or csv, written atomically, nothing written on error).

Goal changing finds the latent goal in one of three ways (``goal_mode``, :data:`GOAL_MODES`):

- ``"encode"``: z_goal = encode(x_goal), the paper's (sec. II-G);
- ``"invert"``: z_goal = argmin_z ||decode(z) - x_goal||^2 started at encode(x_goal)
  (:func:`invert_decoder`) -- for goals outside the demonstrations, where the encoder's mapping
  and the decoder's inverse part ways;
- ``"task"``: the goal is a Cartesian tool position and z_goal = argmin_z ||FK(decode(z)) - p||^2
  (+ a joint-limit penalty) (:func:`task_latent_goal`), for sources with forward kinematics
  (:data:`TASK_FK`: the KUKA KR5).

``settle=True`` extends a rollout past T until the latent velocity has died down
(:func:`settle_rollout`), so the movement arrives at its latent goal.

Every validation error is a :class:`~vaedmp.errors.VaedmpError` raised before anything is written.

Shapes: N demonstrations, T steps, D joints, Z latent dims, K basis functions.
"""

from __future__ import annotations

import csv
import io
import json
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from vaedmp.errors import ConfigError, DataError, VaedmpError

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel, Rollout

SwitchMode = Literal["blend", "goal_only"]
SWITCH_MODES = ("blend", "goal_only")
GoalMode = Literal["encode", "invert", "task"]
#: how :func:`change_goal` turns a goal into a latent goal (see the module docstring)
GOAL_MODES = ("encode", "invert", "task")
#: where the ``task`` search starts: the best of the demonstrations' encoded goals, or the
#: encoded goal of the demonstration that is sent to the new goal
TASK_STARTS = ("best", "demo")
#: pose kinds with a differentiable forward kinematics for ``goal_mode="task"``: the task space
#: (what a goal is) per kind
TASK_FK = {"kr5": "tool position (x, y, z) in metres"}
TASK_DIMS = 3
EXPORT_SUFFIXES = (".npz", ".csv")


# ============================================================================ pure functions
def eta_ramp(n_steps: int, start: int, end: int, *, like: Tensor | None = None) -> Tensor:
    """eta^B of eq. (23) for the T - 1 transitions of a T-step rollout: a linear ramp 0 -> 1 over
    the steps [start, end] (steps up to ``start`` come from A alone, steps from ``end`` on from B
    alone); eta^A = 1 - eta^B.

    Args:
        n_steps: T steps of the rollout (the ramp has T - 1 entries, transition t drives t -> t+1).
        start, end: first and last step of the switch, 0 <= start < end <= T - 1.
        like: a tensor whose dtype and device the ramp takes.

    Returns:
        (T-1,) eta^B in [0, 1].
    """
    import torch

    check_switch_window(start, end, n_steps)
    dtype = like.dtype if like is not None else torch.get_default_dtype()
    device = like.device if like is not None else None
    t = torch.arange(n_steps - 1, dtype=dtype, device=device)  # (T-1,)
    # transition t produces step t + 1: steps <= start are pure A, steps >= end pure B
    return ((t + 1 - start) / float(end - start)).clamp(0.0, 1.0)


def switch_weights(
    w_a: Tensor,
    w_b: Tensor,
    g_a: Tensor,
    g_b: Tensor,
    start: int,
    end: int,
    n_steps: int,
    mode: SwitchMode = "blend",
) -> tuple[Tensor, Tensor, Tensor]:
    """Per-step forcing weights and goals for a switch from movement A to movement B (eq. 23).

    w*_t = sum_i eta^i_t w^i / sum_i eta^i_t and z*_goal,t likewise, with eta^A 1 -> 0 and
    eta^B 0 -> 1 over [start, end]. ``mode="goal_only"`` blends the goals but keeps A's weights
    (the paper's comparison: the trajectory after the switch follows B less well).

    Args:
        w_a, w_b: (N, K, Z) forcing weights of A and B.
        g_a, g_b: (N, Z) latent goals of A and B.
        start, end: the switch window in steps, 0 <= start < end <= T - 1.
        n_steps: T steps of the rollout.
        mode: ``"blend"`` or ``"goal_only"``.

    Returns:
        w: (N, T-1, K, Z) per-step weights, z_goal: (N, T-1, Z) per-step goals,
        eta: (T-1, 2) the normalised (eta^A, eta^B) per transition (rows sum to 1).
    """
    import torch

    if mode not in SWITCH_MODES:
        raise ConfigError("mode", mode, f"one of {list(SWITCH_MODES)}")
    if w_a.shape != w_b.shape or g_a.shape != g_b.shape:
        raise DataError(
            f"movements A and B need equal shapes: w {tuple(w_a.shape)} vs {tuple(w_b.shape)}, "
            f"goal {tuple(g_a.shape)} vs {tuple(g_b.shape)}",
            "switch",
        )
    eta_b = eta_ramp(n_steps, start, end, like=g_a)  # (T-1,)
    eta = torch.stack([1.0 - eta_b, eta_b], dim=-1)  # (T-1, 2)
    eta = eta / eta.sum(-1, keepdim=True)  # eq. (23) normalisation (already sums to 1)
    ea, eb = eta[:, 0], eta[:, 1]
    z_goal = ea[None, :, None] * g_a[:, None] + eb[None, :, None] * g_b[:, None]  # (N, T-1, Z)
    if mode == "blend":
        w = ea[None, :, None, None] * w_a[:, None] + eb[None, :, None, None] * w_b[:, None]
    else:
        w = w_a[:, None].expand(-1, n_steps - 1, -1, -1)  # (N, T-1, K, Z)
    return w, z_goal, eta


def latent_goal(model: MovementModel, demos: Tensor) -> Tensor:
    """(N, T, D) -> (N, Z): the latent goal z_goal, the encoding of the final frame x_n (eq. 8)."""
    return model.encode(demos[:, -1])


def switch_movement(
    model: MovementModel,
    demo_a: Tensor,
    demo_b: Tensor,
    start: int,
    end: int,
    *,
    mode: SwitchMode = "blend",
    n_steps: int | None = None,
    tau: float = 1.0,
) -> Rollout:
    """Switch from movement A to movement B between steps ``start`` and ``end`` (sec. II-F).

    The rollout starts from A's initial state; weights and goals follow :func:`switch_weights`.

    Args:
        model: a trained model with dynamics.
        demo_a, demo_b: (N, T, D) normalised demonstrations of A and B (paired row by row).
        start, end: switch window, 0 <= start < end <= n_steps - 1.
        mode: ``"blend"`` (weights and goals) or ``"goal_only"``.
        n_steps: length of the rollout (default T).
        tau: time constant.

    Returns:
        Rollout with x (N, n_steps, D) and z (N, n_steps, Z), normalised space.
    """
    import torch

    from vaedmp.models.base import Rollout

    if not model.has_dynamics:
        raise VaedmpError(f"the {model.family} model has no dynamics: it cannot switch movements")
    n = demo_a.shape[1] if n_steps is None else int(n_steps)
    with torch.no_grad():
        z0, z_dot0 = model.initial_state(demo_a)  # (N, Z) each
        w_a, w_b = model.forcing_weights(demo_a), model.forcing_weights(demo_b)  # (N, K, Z)
        g_a, g_b = latent_goal(model, demo_a), latent_goal(model, demo_b)  # (N, Z)
        w, z_goal, _ = switch_weights(w_a, w_b, g_a, g_b, start, end, n, mode)
        z = model.rollout_latent(z0, z_dot0, z_goal, w, n, tau=tau)  # (N, n, Z)
        return Rollout(x=model.decode(z), z=z)


@dataclass
class LatentGoal:
    """A latent goal found by :func:`find_latent_goal` (one row per goal).

    Attributes:
        z: (N, Z) the latent goal.
        z_init: (N, Z) where the search started (``z`` itself for ``"encode"``).
        loss_init, loss: (N,) the objective at the start and at ``z`` (``loss <= loss_init``):
            ``"invert"`` ||decode(z) - x_goal||^2 (normalised units), ``"task"``
            ||FK(decode(z)) - p||^2 plus the limit penalty, ``"encode"`` the decoder residual.
        mode: the goal mode.
    """

    z: Tensor
    z_init: Tensor
    loss_init: Tensor
    loss: Tensor
    mode: str


@dataclass
class GoalChange:
    """The result of :func:`change_goal_detailed`: the rollout, its latent goal and how the
    rollout was settled (``settle`` = {} without ``settle=True``)."""

    rollout: Rollout
    goal: LatentGoal
    settle: dict[str, Any] = field(default_factory=dict)


def check_goal_mode(mode: str) -> str:
    """A goal mode must be one of :data:`GOAL_MODES` (raises ConfigError listing them)."""
    if mode not in GOAL_MODES:
        raise ConfigError("goal_mode", mode, f"one of {list(GOAL_MODES)}")
    return str(mode)


def _check_search(steps: int, lr: float) -> None:
    if int(steps) != steps or int(steps) < 0:
        raise ConfigError("steps", steps, "a non-negative number of optimiser steps")
    if not lr > 0:
        raise ConfigError("lr", lr, "a positive learning rate")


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

    _check_search(steps, lr)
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
        x_goal: (N, D) goals in the normalised data space.
        z_init: (N, Z) start (default encode(x_goal)).
        steps, lr: Adam settings (see :func:`optimise_latent`).
    """
    import torch

    with torch.no_grad():
        z0 = model.encode(x_goal) if z_init is None else z_init

    def objective(x: Tensor) -> Tensor:
        return ((x - x_goal) ** 2).sum(-1)

    z, l0, l1 = optimise_latent(model, z0, objective, steps=steps, lr=lr)
    return LatentGoal(z=z, z_init=z0.detach().clone(), loss_init=l0, loss=l1, mode="invert")


def limit_penalty(x: Tensor, bounds: tuple[Tensor, Tensor] | None) -> Tensor:
    """(N, D) frames -> (N,) squared distance outside the bounds (lo, hi), each (D,); 0 inside."""
    import torch

    if bounds is None:
        return torch.zeros(x.shape[:-1], dtype=x.dtype, device=x.device)
    lo, hi = bounds
    excess = torch.relu(lo - x) + torch.relu(x - hi)
    return (excess**2).sum(-1)


def task_latent_goal(
    model: MovementModel,
    p_goal: Tensor,
    fk: Callable[[Tensor], Tensor],
    *,
    z_init: Tensor,
    z_candidates: Tensor | None = None,
    bounds: tuple[Tensor, Tensor] | None = None,
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> LatentGoal:
    """z* = argmin_z ||fk(decode(z)) - p_goal||^2 + limit_weight * excess^2 (``"task"``).

    Args:
        p_goal: (N, P) goals in the task space (the KR5: tool positions, metres).
        fk: (N, D) normalised frames -> (N, P) task-space points, differentiable.
        z_init: (N, Z) start of each row.
        z_candidates: (M, Z) other starts; each row starts at whichever of its ``z_init`` and
            the candidates has the smallest objective.
        bounds: (lo, hi) each (D,), the joint limits in the normalised space, or None.
        limit_weight: weight of the squared excess over the limits (normalised units).
        steps, lr: Adam settings (see :func:`optimise_latent`).
    """
    import torch

    if not limit_weight >= 0:
        raise ConfigError("limit_weight", limit_weight, "a non-negative weight")

    def objective(x: Tensor) -> Tensor:
        err = ((fk(x) - p_goal) ** 2).sum(-1)
        return err + float(limit_weight) * limit_penalty(x, bounds)

    z0 = z_init.detach()
    if z_candidates is not None and z_candidates.shape[0]:
        with torch.no_grad():
            cands = torch.cat([z0[:, None], z_candidates[None].expand(z0.shape[0], -1, -1)], 1)
            n, m, zd = cands.shape  # (N, 1 + M, Z)
            x = model.decode(cands.reshape(n * m, zd))  # (N (1 + M), D)
            fk_in = x.reshape(n, m, -1)
            err = ((fk(fk_in) - p_goal[:, None]) ** 2).sum(-1)  # (N, 1 + M)
            if bounds is not None:
                err = err + float(limit_weight) * limit_penalty(fk_in, bounds)
            z0 = cands[torch.arange(n), err.argmin(1)]  # (N, Z)
    z, l0, l1 = optimise_latent(model, z0, objective, steps=steps, lr=lr)
    return LatentGoal(z=z, z_init=z0.clone(), loss_init=l0, loss=l1, mode="task")


def find_latent_goal(
    model: MovementModel,
    goal: Tensor,
    *,
    goal_mode: GoalMode = "encode",
    fk: Callable[[Tensor], Tensor] | None = None,
    z_init: Tensor | None = None,
    z_candidates: Tensor | None = None,
    bounds: tuple[Tensor, Tensor] | None = None,
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> LatentGoal:
    """The latent goal of ``goal`` by ``goal_mode`` (see the module docstring).

    Args:
        goal: (N, D) normalised goals (``encode``, ``invert``) or (N, P) task-space goals
            (``task``).
        fk: ``task`` only: (N, D) normalised frames -> (N, P) task-space points.
        z_init: ``task``: (N, Z) start (required); ``invert``: start (default the encoding).
        z_candidates, bounds, limit_weight: ``task`` only, see :func:`task_latent_goal`.
        steps, lr: Adam settings for ``invert`` and ``task``.
    """
    import torch

    mode = check_goal_mode(goal_mode)
    if mode == "encode":
        with torch.no_grad():
            z = model.encode(goal)
            res = ((model.decode(z) - goal) ** 2).sum(-1)
        return LatentGoal(z=z, z_init=z, loss_init=res, loss=res, mode=mode)
    if mode == "invert":
        return invert_decoder(model, goal, z_init=z_init, steps=steps, lr=lr)
    if fk is None or z_init is None:
        raise ConfigError("fk", fk, "a forward kinematics and a start z_init for goal_mode 'task'")
    return task_latent_goal(
        model,
        goal,
        fk,
        z_init=z_init,
        z_candidates=z_candidates,
        bounds=bounds,
        limit_weight=limit_weight,
        steps=steps,
        lr=lr,
    )


def check_settle(tol: float, max_extra_steps: int | None) -> None:
    """Settling needs a positive tolerance and a non-negative (or None) cap (ConfigError)."""
    if not tol > 0:
        raise ConfigError("settle_tol", tol, "a positive latent speed")
    if max_extra_steps is not None and (
        int(max_extra_steps) != max_extra_steps or int(max_extra_steps) < 0
    ):
        raise ConfigError("settle_max_steps", max_extra_steps, "a non-negative number of steps")


def settle_rollout(
    model: MovementModel,
    z0: Tensor,
    z_dot0: Tensor,
    z_goal: Tensor,
    w: Tensor,
    n_steps: int,
    *,
    tau: float = 1.0,
    z_goal_fit: Tensor | None = None,
    z0_fit: Tensor | None = None,
    tol: float = 1e-2,
    max_extra_steps: int | None = None,
) -> tuple[Tensor, dict[str, Any]]:
    """Roll out past ``n_steps`` until the latent velocity has settled.

    The rollout is computed over ``n_steps + max_extra_steps`` steps (its first ``n_steps`` equal
    the plain rollout: the basis is read at absolute steps and fades out after the nominal end)
    and cut at the first step t >= n_steps - 1 from which on the latent speed
    ||z_t - z_{t-1}|| / dt (the model's dt: latent units per nominal movement duration) stays
    below ``tol`` for every row (within the computed steps). If it never does, the whole
    extended rollout is kept and ``settled`` is False. ``max_extra_steps`` defaults to
    2 (n_steps - 1): the movement lasts at most three times its nominal duration.

    Returns:
        z (N, n_steps + extra, Z) and {"steps", "extra_steps", "settled", "final_speed", "tol",
        "max_extra_steps"}.
    """
    import torch

    check_settle(tol, max_extra_steps)
    n = int(n_steps)
    cap = 2 * (n - 1) if max_extra_steps is None else int(max_extra_steps)
    z = model.rollout_latent(
        z0, z_dot0, z_goal, w, n + cap, tau=tau, z_goal_fit=z_goal_fit, z0_fit=z0_fit
    )  # (N, n + cap, Z)
    speed = (z[:, 1:] - z[:, :-1]).norm(dim=-1).amax(0) / float(model.dt)  # (n + cap - 1,)
    ok = speed < tol  # ok[s - 1]: the step s -> s is slow
    # suffix[s - 1]: every step from s on is slow
    suffix = torch.flip(torch.cumprod(torch.flip(ok, [0]).to(torch.int64), 0), [0]).bool()
    later = suffix[n - 2 :] if n >= 2 else suffix  # steps n - 1 .. n + cap - 1
    hit = torch.nonzero(later).flatten()
    settled = bool(hit.numel())
    end = (n - 1 + int(hit[0])) if settled else n + cap - 1  # the last step kept
    z = z[:, : end + 1]
    info = {
        "steps": int(end + 1),
        "extra_steps": int(end + 1 - n),
        "settled": settled,
        "final_speed": float(speed[end - 1]) if end >= 1 else 0.0,
        "tol": float(tol),
        "max_extra_steps": int(cap),
    }
    return z, info


def change_goal_detailed(
    model: MovementModel,
    demos: Tensor,
    goal: Tensor,
    *,
    latent: bool = False,
    goal_mode: GoalMode = "encode",
    n_steps: int | None = None,
    tau: float = 1.0,
    settle: bool = False,
    settle_tol: float = 1e-2,
    settle_max_steps: int | None = None,
    fk: Callable[[Tensor], Tensor] | None = None,
    z_candidates: Tensor | None = None,
    bounds: tuple[Tensor, Tensor] | None = None,
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> GoalChange:
    """:func:`change_goal` with the latent goal search and the settling reported."""
    import torch

    from vaedmp.models.base import Rollout

    if not model.has_dynamics:
        raise VaedmpError(f"the {model.family} model has no dynamics: it cannot change goals")
    mode = check_goal_mode(goal_mode)
    if settle:
        check_settle(settle_tol, settle_max_steps)
    n = demos.shape[1] if n_steps is None else int(n_steps)
    with torch.no_grad():
        z0, z_dot0 = model.initial_state(demos)  # (N, Z)
        w = model.forcing_weights(demos)  # (N, K, Z)
        z_goal_fit = latent_goal(model, demos)  # (N, Z)
    if latent:
        zero = goal.new_zeros(goal.shape[0])
        lg = LatentGoal(z=goal, z_init=goal, loss_init=zero, loss=zero, mode="latent")
    else:
        lg = find_latent_goal(
            model,
            goal,
            goal_mode=mode,
            fk=fk,
            z_init=z_goal_fit if mode == "task" else None,
            z_candidates=z_candidates,
            bounds=bounds,
            limit_weight=limit_weight,
            steps=steps,
            lr=lr,
        )
    with torch.no_grad():
        kw = {"tau": tau, "z_goal_fit": z_goal_fit, "z0_fit": z0}
        info: dict[str, Any] = {}
        if settle:
            z, info = settle_rollout(
                model,
                z0,
                z_dot0,
                lg.z,
                w,
                n,
                tol=settle_tol,
                max_extra_steps=settle_max_steps,
                **kw,
            )
        else:
            z = model.rollout_latent(z0, z_dot0, lg.z, w, n, **kw)  # (N, n, Z)
        return GoalChange(rollout=Rollout(x=model.decode(z), z=z), goal=lg, settle=info)


def change_goal(
    model: MovementModel,
    demos: Tensor,
    goal: Tensor,
    *,
    latent: bool = False,
    goal_mode: GoalMode = "encode",
    n_steps: int | None = None,
    tau: float = 1.0,
    settle: bool = False,
    settle_tol: float = 1e-2,
    settle_max_steps: int | None = None,
    fk: Callable[[Tensor], Tensor] | None = None,
    z_candidates: Tensor | None = None,
    bounds: tuple[Tensor, Tensor] | None = None,
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> Rollout:
    """Send each demonstration's movement to a new goal (sec. II-G).

    Start, velocity and forcing weights come from the demonstration; the goal is replaced. The
    model's goal scaling (its DMP config) uses the demonstration's own goal and start as the
    fitted values (z_goal_fit, z0_fit).

    Args:
        model: a trained model with dynamics.
        demos: (N, T, D) normalised demonstrations that give start, weights and the fitted goal.
        goal: (N, D) new goals in the normalised data space; (N, Z) latent goals if ``latent``;
            (N, P) task-space goals for ``goal_mode="task"``.
        latent: whether ``goal`` is already a latent goal (``goal_mode`` is then ignored).
        goal_mode: ``"encode"`` (the paper's), ``"invert"`` or ``"task"`` (module docstring).
        n_steps: length of the rollout (default T).
        tau: time constant.
        settle: extend the rollout until the latent speed is below ``settle_tol`` for at most
            ``settle_max_steps`` extra steps (default 2 (n_steps - 1)), see :func:`settle_rollout`.
        fk: ``task``: (N, D) normalised frames -> (N, P) task-space points (differentiable).
        z_candidates: ``task``: (M, Z) further starts besides each demonstration's own encoded
            goal; each row starts at the best of them.
        bounds: ``task``: (lo, hi) (D,) each, joint limits in the normalised space (penalised).
        limit_weight: ``task``: weight of the squared excess over ``bounds``.
        steps, lr: Adam settings of the ``invert`` and ``task`` searches.

    Returns:
        Rollout with x (N, n, D) and z (N, n, Z), normalised space; n = n_steps, or more with
        ``settle``.
    """
    return change_goal_detailed(
        model,
        demos,
        goal,
        latent=latent,
        goal_mode=goal_mode,
        n_steps=n_steps,
        tau=tau,
        settle=settle,
        settle_tol=settle_tol,
        settle_max_steps=settle_max_steps,
        fk=fk,
        z_candidates=z_candidates,
        bounds=bounds,
        limit_weight=limit_weight,
        steps=steps,
        lr=lr,
    ).rollout


def sample_latent(
    model: MovementModel,
    demos: Tensor,
    n: int,
    *,
    sigma: float = 0.1,
    seed: int = 0,
    n_steps: int | None = None,
) -> tuple[Rollout, dict[str, Tensor]]:
    """New movements sampled around the demonstrations in latent space.

    Each sample picks two demonstrations i, j and a mixing weight lam ~ U(0, 1): start state from
    i, weights and goal the convex combination (1 - lam) (w_i, g_i) + lam (w_j, g_j), and the goal
    perturbed by N(0, sigma^2 I) -- a small step inside the N(0, I) prior of the latent space.

    Args:
        model: a trained model with dynamics.
        demos: (N, T, D) normalised demonstrations.
        n: number of samples S.
        sigma: standard deviation of the goal perturbation (latent units).
        seed: seed of the sampler (the model is not touched).
        n_steps: rollout length (default T).

    Returns:
        Rollout (S, n_steps, D / Z) and the sampled {"i", "j", "lam"} (S,) each.
    """
    import torch

    from vaedmp.models.base import Rollout

    if int(n) < 1:
        raise ConfigError("n", n, "a positive number of samples")
    if not sigma >= 0:
        raise ConfigError("sigma", sigma, "a non-negative standard deviation")
    if not model.has_dynamics:
        raise VaedmpError(f"the {model.family} model has no dynamics: it cannot sample movements")
    gen = torch.Generator().manual_seed(int(seed))
    steps = demos.shape[1] if n_steps is None else int(n_steps)
    n_demos = demos.shape[0]
    i = torch.randint(n_demos, (int(n),), generator=gen)
    j = torch.randint(n_demos, (int(n),), generator=gen)
    lam = torch.rand(int(n), generator=gen, dtype=demos.dtype)
    with torch.no_grad():
        z0, z_dot0 = model.initial_state(demos)  # (N, Z)
        w = model.forcing_weights(demos)  # (N, K, Z)
        g = latent_goal(model, demos)  # (N, Z)
        w_s = (1 - lam)[:, None, None] * w[i] + lam[:, None, None] * w[j]  # (S, K, Z)
        g_s = (1 - lam)[:, None] * g[i] + lam[:, None] * g[j]  # (S, Z)
        noise = torch.randn(g_s.shape, generator=gen, dtype=g_s.dtype)
        g_s = g_s + sigma * noise
        z = model.rollout_latent(z0[i], z_dot0[i], g_s, w_s, steps)  # (S, T, Z)
        return Rollout(x=model.decode(z), z=z), {"i": i, "j": j, "lam": lam}


# ============================================================================ validation
def check_switch_window(start: int, end: int, n_steps: int) -> None:
    """A switch window must satisfy 0 <= start < end <= T - 1 (raises DataError)."""
    if not (0 <= int(start) < int(end) <= int(n_steps) - 1):
        raise DataError(
            f"switch window {start}-{end} is outside the trajectory: expected "
            f"0 <= START < END <= {int(n_steps) - 1} (T = {int(n_steps)} steps)",
            "switch",
        )


def movement_index(demos: Demonstrations, movement: str | int) -> int:
    """The index of the first demonstration of a movement type (or a demonstration index).

    Raises DataError naming the valid classes for an unknown movement.
    """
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


def check_goal(demos: Demonstrations, goal: np.ndarray | list[float]) -> np.ndarray:
    """Validate new goals in original units: (D,) or (N, D), finite, inside the joint limits.

    Returns:
        (M, D) float64 goals.
    """
    g = np.atleast_2d(np.asarray(goal, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != demos.n_dims:
        raise DataError(
            f"goal has {g.shape[-1] if g.ndim else 0} values per goal (shape "
            f"{np.asarray(goal).shape}); expected D = {demos.n_dims} "
            f"({', '.join(demos.joint_names)})",
            "goal",
        )
    if not np.all(np.isfinite(g)):
        raise DataError("goal contains NaN or inf; expected finite joint values", "goal")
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


def limit_violations(x: np.ndarray, limits: np.ndarray | None) -> dict[str, Any]:
    """Count joint-limit violations of trajectories in original units.

    Args:
        x: (N, T, D) or (T, D) trajectories.
        limits: (D, 2) lower/upper bounds, or None (no limits: nothing violated).

    Returns:
        {"steps": number of (trajectory, step) pairs with any joint outside, "values": number of
        (trajectory, step, joint) entries outside, "per_joint": (D,) list of counts,
        "max_excess": the largest distance beyond a limit (0 if none)}.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    d = x.shape[-1]
    if limits is None:
        return {"steps": 0, "values": 0, "per_joint": [0] * d, "max_excess": 0.0}
    lo, hi = np.asarray(limits)[:, 0], np.asarray(limits)[:, 1]
    excess = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)  # (N, T, D)
    out = excess > 0
    return {
        "steps": int(out.any(-1).sum()),
        "values": int(out.sum()),
        "per_joint": out.sum((0, 1)).astype(int).tolist(),
        "max_excess": float(excess.max()) if excess.size else 0.0,
    }


# ============================================================================ radians wrappers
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

    @property
    def violations(self) -> dict[str, Any]:
        return limit_violations(self.x, self.limits)


def _tensor(a: np.ndarray, model: MovementModel) -> Tensor:
    import torch

    p = next(iter(model.parameters()), None)
    dtype = p.dtype if p is not None else torch.get_default_dtype()
    return torch.as_tensor(np.asarray(a), dtype=dtype)


def _times(demos: Demonstrations, n: int) -> np.ndarray:
    return np.arange(n, dtype=np.float64) * demos.dt


def has_task_space(demos: Demonstrations) -> bool:
    """Whether the source has a forward kinematics for ``goal_mode="task"`` (:data:`TASK_FK`)."""
    pose = demos.pose
    return isinstance(pose, dict) and pose.get("kind") in TASK_FK


def check_task_goal(demos: Demonstrations, goal: np.ndarray | list[float]) -> np.ndarray:
    """Validate task-space goals: the source has a forward kinematics, (3,) or (M, 3), finite.

    Returns:
        (M, 3) float64 goals.
    """
    if not has_task_space(demos):
        kind = demos.pose.get("kind") if isinstance(demos.pose, dict) else None
        raise DataError(
            f"goal mode 'task' needs a forward kinematics; the source {demos.name!r} has pose "
            f"kind {kind!r} (task space exists for {sorted(TASK_FK)}); use goal mode 'encode' "
            "or 'invert' with a joint-space goal",
            "goal",
        )
    g = np.atleast_2d(np.asarray(goal, dtype=np.float64))
    if g.ndim != 2 or g.shape[1] != TASK_DIMS:
        raise DataError(
            f"task goal has {g.shape[-1] if g.ndim else 0} values per goal (shape "
            f"{np.asarray(goal).shape}); expected {TASK_DIMS}: the "
            f"{TASK_FK[demos.pose['kind']]}",
            "goal",
        )
    if not np.all(np.isfinite(g)):
        raise DataError("task goal contains NaN or inf; expected finite coordinates", "goal")
    return g


def task_fk(demos: Demonstrations) -> Callable[[Tensor], Tensor]:
    """The differentiable task map of the source: normalised frames (..., D) -> (..., 3) tool
    positions in metres (the KR5's :func:`~vaedmp.data.kuka.kr5_fk_torch`)."""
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
    if demos.joint_limits is None:
        return None
    lim = demos.to_normalised(np.asarray(demos.joint_limits, float).T)  # (2, D)
    return _tensor(lim[0], model), _tensor(lim[1], model)


def generate_goal(
    model: MovementModel,
    demos: Demonstrations,
    goal: np.ndarray | list[float],
    *,
    movement: str | int = 0,
    tau: float = 1.0,
    goal_mode: GoalMode = "encode",
    settle: bool = False,
    settle_tol: float = 1e-2,
    settle_max_steps: int | None = None,
    task_start: str = "best",
    limit_weight: float = 1.0,
    steps: int = 300,
    lr: float = 0.05,
) -> GeneratedMovement:
    """Send a demonstrated movement to new goal(s) given in original units.

    Args:
        goal: (D,) or (M, D) joint goals in original units (radians), validated against D and
            the joint limits; for ``goal_mode="task"`` (3,) or (M, 3) task-space goals (the
            KR5: tool positions in metres).
        movement: the movement type (its first demonstration) or a demonstration index.
        tau: time constant (the rollout has round((T - 1) tau) + 1 steps).
        goal_mode: ``"encode"`` (the paper's), ``"invert"`` or ``"task"`` (module docstring).
        settle: extend the rollout until the latent speed is below ``settle_tol`` (at most
            ``settle_max_steps`` extra steps, default 2 (T - 1)); the time stamps continue.
        task_start: ``task``: start the search at the best of all demonstrations' encoded goals
            (``"best"``) or at the movement's own (``"demo"``).
        limit_weight: ``task``: weight of the joint-limit penalty on the latent goal's frame.
        steps, lr: Adam settings of the ``invert`` and ``task`` searches.

    The result's ``meta`` holds the goal mode, the latent goal, the residual of decode(z_goal)
    per goal at the search's start and end (``goal_residual_start``, ``goal_residual``: the
    normalised joint distance to the goal, or for ``task`` the tool distance in metres) and the
    settling (``settle``: {} unless ``settle``).
    """
    import torch

    from vaedmp.dmp.core import n_steps_for_tau

    mode = check_goal_mode(goal_mode)
    if task_start not in TASK_STARTS:
        raise ConfigError("task_start", task_start, f"one of {list(TASK_STARTS)}")
    if settle:
        check_settle(settle_tol, settle_max_steps)
    if mode != "encode":
        _check_search(steps, lr)
    if not limit_weight >= 0:
        raise ConfigError("limit_weight", limit_weight, "a non-negative weight")
    g = check_task_goal(demos, goal) if mode == "task" else check_goal(demos, goal)  # (M, ·)
    k = movement_index(demos, movement)
    m = g.shape[0]
    xn = demos.normalised()
    x_demo = _tensor(np.repeat(xn[k : k + 1], m, axis=0), model)  # (M, T, D)
    n = n_steps_for_tau(demos.n_steps, tau)
    kw: dict[str, Any] = {}
    if mode == "task":
        fk = task_fk(demos)
        with torch.no_grad():
            cands = model.encode(_tensor(xn[:, -1], model)) if task_start == "best" else None
        kw = {
            "fk": fk,
            "z_candidates": cands,
            "bounds": normalised_bounds(demos, model),
            "limit_weight": limit_weight,
        }
        target = _tensor(g, model)
    else:
        target = _tensor(demos.to_normalised(g), model)
    res = change_goal_detailed(
        model,
        x_demo,
        target,
        goal_mode=mode,
        n_steps=n,
        tau=tau,
        settle=settle,
        settle_tol=settle_tol,
        settle_max_steps=settle_max_steps,
        steps=steps,
        lr=lr,
        **kw,
    )
    r = res.rollout
    with torch.no_grad():

        def residual(z: Tensor) -> list[float]:
            x = model.decode(z)  # (M, D)
            gap = kw["fk"](x) - target if mode == "task" else x - target
            return gap.norm(dim=-1).double().tolist()

        res_end, res_start = residual(res.goal.z), residual(res.goal.z_init)
    n_out = r.x.shape[1]
    return GeneratedMovement(
        times=_times(demos, n_out),
        x=demos.to_original(r.x.double().numpy()),
        z=r.z.double().numpy(),
        joint_names=list(demos.joint_names),
        labels=[f"{demos.labels[k]}->goal[{i}]" for i in range(m)],
        limits=demos.joint_limits,
        meta={
            "kind": "goal",
            "movement": demos.labels[k],
            "demo": k,
            "goal": g.tolist(),
            "goal_mode": mode,
            "goal_space": "task" if mode == "task" else "joint",
            "z_goal": res.goal.z.double().tolist(),
            "goal_residual": res_end,
            "goal_residual_start": res_start,
            "settle": res.settle,
        },
    )


def generate_switch(
    model: MovementModel,
    demos: Demonstrations,
    movement_a: str | int,
    movement_b: str | int,
    start: int,
    end: int,
    *,
    mode: SwitchMode = "blend",
) -> GeneratedMovement:
    """Switch from movement A to movement B over steps [start, end] (eq. 23), in radians."""
    if mode not in SWITCH_MODES:
        raise ConfigError("mode", mode, f"one of {list(SWITCH_MODES)}")
    ka, kb = movement_index(demos, movement_a), movement_index(demos, movement_b)
    check_switch_window(start, end, demos.n_steps)
    xn = demos.normalised()
    r = switch_movement(
        model,
        _tensor(xn[ka : ka + 1], model),
        _tensor(xn[kb : kb + 1], model),
        start,
        end,
        mode=mode,
    )
    la, lb = demos.labels[ka], demos.labels[kb]
    return GeneratedMovement(
        times=_times(demos, demos.n_steps),
        x=demos.to_original(r.x.double().numpy()),
        z=r.z.double().numpy(),
        joint_names=list(demos.joint_names),
        labels=[f"{la}->{lb}@{start}-{end}"],
        limits=demos.joint_limits,
        meta={
            "kind": "switch",
            "a": la,
            "b": lb,
            "demo_a": ka,
            "demo_b": kb,
            "start": start,
            "end": end,
            "mode": mode,
        },
    )


def generate_samples(
    model: MovementModel, demos: Demonstrations, n: int, *, sigma: float = 0.1, seed: int = 0
) -> GeneratedMovement:
    """``n`` movements sampled around the demonstrations in latent space (:func:`sample_latent`)."""
    r, picks = sample_latent(model, _tensor(demos.normalised(), model), n, sigma=sigma, seed=seed)
    return GeneratedMovement(
        times=_times(demos, demos.n_steps),
        x=demos.to_original(r.x.double().numpy()),
        z=r.z.double().numpy(),
        joint_names=list(demos.joint_names),
        labels=[
            f"sample[{s}]:{demos.labels[int(a)]}+{demos.labels[int(b)]}"
            for s, (a, b) in enumerate(zip(picks["i"], picks["j"]))
        ],
        limits=demos.joint_limits,
        meta={
            "kind": "sample",
            "sigma": sigma,
            "seed": seed,
            "lam": picks["lam"].tolist(),
            "demo": [int(i) for i in picks["i"]],
        },
    )


# ============================================================================ export
def check_export_path(path: str | Path) -> Path:
    """The output path must end in .npz or .csv and its folder must exist or be creatable."""
    path = Path(path)
    if path.suffix.lower() not in EXPORT_SUFFIXES:
        raise DataError(
            f"unknown output format {path.suffix or '(none)'!r}; expected one of "
            f"{list(EXPORT_SUFFIXES)}",
            path,
        )
    if path.exists() and path.is_dir():
        raise DataError("output path is a directory; expected a file name", path)
    return path


def export_trajectories(
    path: str | Path,
    times: np.ndarray,
    x: np.ndarray,
    joint_names: list[str],
    *,
    labels: list[str] | None = None,
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write joint trajectories with their time stamps, atomically (nothing written on error).

    ``.npz``: arrays ``times`` (T,), ``x`` (M, T, D), ``joint_names`` (D,), ``labels`` (M,) and a
    JSON ``meta`` string. ``.csv``: one row per (trajectory, step) with columns
    ``trajectory,label,step,time,<joint names...>``; values in original units (radians).

    Args:
        path: output file (.npz or .csv).
        times: (T,) seconds.
        x: (M, T, D) or (T, D) trajectories in original units.
        joint_names: D names.
        labels: M trajectory names (default "0", "1", ...).
        meta: JSON-serialisable details stored with the npz.
    """
    from vaedmp.data.demos import atomic_write_bytes

    path = check_export_path(path)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    times = np.asarray(times, dtype=np.float64)
    if x.ndim != 3 or times.shape != (x.shape[1],) or len(joint_names) != x.shape[2]:
        raise DataError(
            f"trajectories must be (M, T, D) with T time stamps and D joint names; got x "
            f"{x.shape}, times {times.shape}, {len(joint_names)} names",
            path,
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(times))):
        raise DataError("trajectories contain NaN or inf; nothing written", path)
    labels = [str(i) for i in range(x.shape[0])] if labels is None else [str(s) for s in labels]
    if len(labels) != x.shape[0]:
        raise DataError(f"{len(labels)} labels for {x.shape[0]} trajectories", path)
    if path.suffix.lower() == ".npz":
        buf = io.BytesIO()
        np.savez(
            buf,
            times=times,
            x=x,
            joint_names=np.array(joint_names, dtype=str),
            labels=np.array(labels, dtype=str),
            meta=np.array(json.dumps(meta or {})),
        )
        data = buf.getvalue()
    else:
        sio = io.StringIO()
        writer = csv.writer(sio, lineterminator="\n")
        writer.writerow(["trajectory", "label", "step", "time", *joint_names])
        for m in range(x.shape[0]):
            for t in range(x.shape[1]):
                writer.writerow(
                    [m, labels[m], t, repr(float(times[t]))] + [repr(float(v)) for v in x[m, t]]
                )
        data = sio.getvalue().encode()
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return path


def read_trajectories(path: str | Path) -> dict[str, Any]:
    """Read back a file written by :func:`export_trajectories`: times, x, joint_names, labels."""
    path = check_export_path(path)
    if not path.is_file():
        raise DataError("no such file", path)
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as z:
            return {
                "times": z["times"],
                "x": z["x"],
                "joint_names": [str(s) for s in z["joint_names"]],
                "labels": [str(s) for s in z["labels"]],
                "meta": json.loads(str(z["meta"])),
            }
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    names = header[4:]
    m = max(int(r[0]) for r in body) + 1
    t = max(int(r[2]) for r in body) + 1
    x = np.zeros((m, t, len(names)))
    times = np.zeros(t)
    labels = [""] * m
    for r in body:
        i, s = int(r[0]), int(r[2])
        labels[i] = r[1]
        times[s] = float(r[3])
        x[i, s] = [float(v) for v in r[4:]]
    return {"times": times, "x": x, "joint_names": names, "labels": labels, "meta": {}}
