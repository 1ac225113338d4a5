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

Every validation error is a :class:`~vaedmp.errors.VaedmpError` raised before anything is written.

Shapes: N demonstrations, T steps, D joints, Z latent dims, K basis functions.
"""

from __future__ import annotations

import csv
import io
import json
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


def change_goal(
    model: MovementModel,
    demos: Tensor,
    goal: Tensor,
    *,
    latent: bool = False,
    n_steps: int | None = None,
    tau: float = 1.0,
) -> Rollout:
    """Send each demonstration's movement to a new goal (sec. II-G).

    Start, velocity and forcing weights come from the demonstration; the goal is replaced. The
    model's goal scaling (its DMP config) uses the demonstration's own goal and start as the
    fitted values (z_goal_fit, z0_fit).

    Args:
        model: a trained model with dynamics.
        demos: (N, T, D) normalised demonstrations that give start, weights and the fitted goal.
        goal: (N, D) new goals in the normalised data space, or (N, Z) latent goals if ``latent``.
        latent: whether ``goal`` is already a latent goal.
        n_steps: length of the rollout (default T).
        tau: time constant.

    Returns:
        Rollout with x (N, n_steps, D) and z (N, n_steps, Z), normalised space.
    """
    import torch

    from vaedmp.models.base import Rollout

    if not model.has_dynamics:
        raise VaedmpError(f"the {model.family} model has no dynamics: it cannot change goals")
    n = demos.shape[1] if n_steps is None else int(n_steps)
    with torch.no_grad():
        z0, z_dot0 = model.initial_state(demos)  # (N, Z)
        w = model.forcing_weights(demos)  # (N, K, Z)
        z_goal_fit = latent_goal(model, demos)  # (N, Z)
        z_goal = goal if latent else model.encode(goal)  # (N, Z)
        z = model.rollout_latent(
            z0, z_dot0, z_goal, w, n, tau=tau, z_goal_fit=z_goal_fit, z0_fit=z0
        )  # (N, n, Z)
        return Rollout(x=model.decode(z), z=z)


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


def generate_goal(
    model: MovementModel,
    demos: Demonstrations,
    goal: np.ndarray | list[float],
    *,
    movement: str | int = 0,
    tau: float = 1.0,
) -> GeneratedMovement:
    """Send a demonstrated movement to new goal(s) given in original units (radians).

    Args:
        goal: (D,) or (M, D) goals in original units; validated against D and the joint limits.
        movement: the movement type (its first demonstration) or a demonstration index.
        tau: time constant (the rollout has round((T - 1) tau) + 1 steps).
    """
    from vaedmp.dmp.core import n_steps_for_tau

    g = check_goal(demos, goal)  # (M, D)
    k = movement_index(demos, movement)
    m = g.shape[0]
    x_demo = _tensor(np.repeat(demos.normalised()[k : k + 1], m, axis=0), model)  # (M, T, D)
    n = n_steps_for_tau(demos.n_steps, tau)
    r = change_goal(model, x_demo, _tensor(demos.to_normalised(g), model), n_steps=n, tau=tau)
    return GeneratedMovement(
        times=_times(demos, n),
        x=demos.to_original(r.x.double().numpy()),
        z=r.z.double().numpy(),
        joint_names=list(demos.joint_names),
        labels=[f"{demos.labels[k]}->goal[{i}]" for i in range(m)],
        limits=demos.joint_limits,
        meta={"kind": "goal", "movement": demos.labels[k], "demo": k, "goal": g.tolist()},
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
