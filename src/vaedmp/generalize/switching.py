"""Switching from movement A to movement B (sec. II-F): the blend of eq. (23) and its rollout."""

from __future__ import annotations

from typing import TYPE_CHECKING, Literal

from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.generalize.common import (
    GeneratedMovement,
    latent_state,
    movement_index,
    require_dynamics,
)

if TYPE_CHECKING:  # torch stays out of the CLI's fast path
    from torch import Tensor

    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel, Rollout

SwitchMode = Literal["blend", "goal_only"]
SWITCH_MODES = ("blend", "goal_only")


def check_switch_mode(mode: str) -> None:
    """A switch mode must be one of :data:`SWITCH_MODES` (raises ConfigError listing them)."""
    if mode not in SWITCH_MODES:
        raise ConfigError("mode", mode, f"one of {list(SWITCH_MODES)}")


def check_switch_window(start: int, end: int, n_steps: int) -> None:
    """A switch window must satisfy 0 <= start < end <= T - 1 (raises DataError)."""
    if not (0 <= int(start) < int(end) <= int(n_steps) - 1):
        raise DataError(
            f"switch window {start}-{end} is outside the trajectory: expected "
            f"0 <= START < END <= {int(n_steps) - 1} (T = {int(n_steps)} steps)",
            "switch",
        )


def eta_ramp(n_steps: int, start: int, end: int, *, like: Tensor | None = None) -> Tensor:
    """eta^B of eq. (23) for the T - 1 transitions of a T-step rollout, a ramp from 0 to 1.

    The ramp is linear over the steps [start, end]: steps up to ``start`` come from A alone,
    steps from ``end`` on from B alone; eta^A = 1 - eta^B.

    Args:
        n_steps: T steps of the rollout (the ramp has T - 1 entries, transition t drives t -> t+1).
        start: first step of the switch, 0 <= start < end.
        end: last step of the switch, end <= T - 1.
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
        w_a: (N, K, Z) forcing weights of A.
        w_b: (N, K, Z) forcing weights of B.
        g_a: (N, Z) latent goals of A.
        g_b: (N, Z) latent goals of B.
        start: first step of the switch window, 0 <= start < end.
        end: last step of the switch window, end <= T - 1.
        n_steps: T steps of the rollout.
        mode: ``"blend"`` or ``"goal_only"``.

    Returns:
        w: (N, T-1, K, Z) per-step weights, z_goal: (N, T-1, Z) per-step goals,
        eta: (T-1, 2) the normalised (eta^A, eta^B) per transition (rows sum to 1).
    """
    import torch

    check_switch_mode(mode)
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
        demo_a: (N, T, D) normalised demonstrations of A.
        demo_b: (N, T, D) normalised demonstrations of B (paired with A's row by row).
        start: first step of the switch window, 0 <= start < end.
        end: last step of the switch window, end <= n_steps - 1.
        mode: ``"blend"`` (weights and goals) or ``"goal_only"``.
        n_steps: length of the rollout (default T).
        tau: time constant.

    Returns:
        Rollout with x (N, n_steps, D) and z (N, n_steps, Z), normalised space.
    """
    import torch

    from vaedmp.models.base import Rollout

    require_dynamics(model, "switch movements")
    if not getattr(model, "switchable", True):
        raise VaedmpError(
            f"the {model.family} model cannot switch movements: a rhythmic DMP has one anchor "
            "and one set of weights, so the per-step goals and weights of eq. 23 are not "
            "defined for it"
        )
    n = demo_a.shape[1] if n_steps is None else int(n_steps)
    a, b = latent_state(model, demo_a), latent_state(model, demo_b)
    with torch.no_grad():
        w, z_goal, _ = switch_weights(a.w, b.w, a.z_goal, b.z_goal, start, end, n, mode)
        z = model.rollout_latent(a.z0, a.z_dot0, z_goal, w, n, tau=tau)  # (N, n, Z)
        return Rollout(x=model.decode(z), z=z)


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
    """Switch from movement A to movement B over steps [start, end] (eq. 23), in radians.

    Args:
        model: a trained model with dynamics.
        demos: the data set; each movement is its first demonstration (or an index).
        movement_a: the movement type (or demonstration index) switched from.
        movement_b: the movement type (or demonstration index) switched to.
        start: first step of the switch window.
        end: last step of the switch window, end <= T - 1.
        mode: ``"blend"`` (weights and goals) or ``"goal_only"``.

    Returns:
        One trajectory of T steps in original units.
    """
    from vaedmp.models.base import model_input

    check_switch_mode(mode)
    ka, kb = movement_index(demos, movement_a), movement_index(demos, movement_b)
    check_switch_window(start, end, demos.n_steps)
    xn = demos.normalised()
    r = switch_movement(
        model,
        model_input(model, xn[ka : ka + 1]),
        model_input(model, xn[kb : kb + 1]),
        start,
        end,
        mode=mode,
    )
    la, lb = demos.labels[ka], demos.labels[kb]
    return GeneratedMovement.from_rollout(
        demos,
        r,
        [f"{la}->{lb}@{start}-{end}"],
        {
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
