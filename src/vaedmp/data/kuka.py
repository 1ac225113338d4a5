"""The paper's robot data set: a 6-DoF KUKA KR5 moving its tool along straight lines (sec. III-B).

The end effector moves linearly in Cartesian space from the start p0 = (0.9, -0.3) to each of the
goals p1..p5, at constant height z = 0.3 m with the tool pointing down (``SE3.Rx(pi)``), in
``n_steps`` = 76 steps. Each step's joint angles come from inverse kinematics seeded with the
previous step's solution (roboticstoolbox's compiled ``ets().ik_LM``), so a demonstration is a
smooth joint trajectory; every step is checked to be inside the joint limits. The two test goals
of the paper, p6 = (0.5, 0.5) and p7 = (0.8, 0.8), come with their optimal (straight-line) joint
trajectories as ground truth for the goal-changing experiment.

Timing: the paper gives no step duration; this module uses ``KR5_DT`` = 0.04 s (a 3 s movement
over 76 steps, ~0.3-0.4 m/s tool speed).

Forward kinematics (:func:`kr5_fk`) is a plain numpy standard-DH chain (no roboticstoolbox import):
it gives the positions of the base and of the six link frames, (T, 7, 3), in metres;
:func:`kr5_fk_torch` is the same chain in torch, differentiable (task-space goal changing).

Shapes: T steps, N demonstrations, 6 joints.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import lru_cache
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.data.demos import Demonstrations
from vaedmp.errors import DataError

if TYPE_CHECKING:  # torch is imported inside kr5_fk_torch only
    from torch import Tensor

#: seconds between two steps (not given in the paper; 76 steps = 3 s)
KR5_DT = 0.04
#: the tool's constant height above the base frame, metres
KR5_Z = 0.3
#: the start point p0 (x, y) of every demonstration, metres
KR5_START = (0.9, -0.3)
#: the demonstration goals p1..p5 (x, y), metres
KR5_GOALS: dict[str, tuple[float, float]] = {
    "p1": (0.3, 0.7),
    "p2": (0.5, 0.8),
    "p3": (0.7, 0.6),
    "p4": (0.9, 0.4),
    "p5": (1.0, 0.1),
}
#: the paper's test goals for goal changing: p6 inside the demonstrations' fan, p7 beyond it
KR5_TEST_GOALS: dict[str, tuple[float, float]] = {"p6": (0.5, 0.5), "p7": (0.8, 0.8)}

#: standard DH table of roboticstoolbox's ``DH.KR5``: rows (d, a, alpha) per joint, metres/radians
KR5_DH = np.array(
    [
        [0.4, 0.18, -np.pi / 2],
        [0.0, 0.6, 0.0],
        [0.0, 0.12, np.pi / 2],
        [-0.62, 0.0, -np.pi / 2],
        [0.0, 0.0, np.pi / 2],
        [-0.115, 0.0, np.pi],
    ]
)
#: (6, 2) joint limits in radians (lower, upper), the DH.KR5 model's qlim
KR5_LIMITS = np.deg2rad(
    np.array([[-155, 155], [-180, 65], [-15, 158], [-350, 350], [-130, 130], [-350, 350]], float)
)
KR5_JOINT_NAMES = [f"q{i}" for i in range(1, 7)]
#: names of the 7 points :func:`kr5_fk` returns
KR5_POINTS = ["base", "link1", "link2", "link3", "link4", "link5", "tool"]
#: (parent, child) index pairs into :data:`KR5_POINTS` to draw the arm
KR5_BONES: list[tuple[int, int]] = [(i, i + 1) for i in range(6)]

# seeds tried, in order, for the first (start) point: elbow-up configurations first
_FIRST_SEEDS = np.deg2rad(
    np.array(
        [
            [0, -60, 30, 0, 60, 0],
            [0, -45, 45, 0, 45, 0],
            [0, 0, 0, 0, 0, 0],
            [0, -90, 90, 0, 30, 0],
            [45, 60, 45, 30, 45, 30],
        ],
        float,
    )
)
_POS_TOL = 1e-3  # metres: the IK solution must sit on the line to 1 mm
_ROT_TOL = 1e-3  # radians: and the tool must point down
_MAX_STEP = np.deg2rad(10.0)  # a larger joint step between two samples means a branch jump


def kr5_fk_frames(values: np.ndarray) -> np.ndarray:
    """Homogeneous transforms of the base and the six link frames (standard DH).

    Args:
        values: (T, 6) joint angles in radians (or (6,) for one configuration).

    Returns:
        (T, 7, 4, 4) transforms from the base frame; index 0 is the identity, 6 the tool flange.
    """
    q = np.atleast_2d(np.asarray(values, dtype=np.float64))  # (T, 6)
    if q.shape[-1] != 6:
        raise DataError(f"KR5 joint values must be (T, 6), got shape {q.shape}", "kr5")
    t = q.shape[0]
    frames = np.empty((t, 7, 4, 4))
    frames[:, 0] = np.eye(4)
    for j, (d, a, alpha) in enumerate(KR5_DH):
        ct, st = np.cos(q[:, j]), np.sin(q[:, j])  # (T,)
        ca, sa = np.cos(alpha), np.sin(alpha)
        link = np.zeros((t, 4, 4))  # (T, 4, 4) Rz(theta) Tz(d) Tx(a) Rx(alpha)
        link[:, 0, 0], link[:, 0, 1], link[:, 0, 2], link[:, 0, 3] = ct, -st * ca, st * sa, a * ct
        link[:, 1, 0], link[:, 1, 1], link[:, 1, 2], link[:, 1, 3] = st, ct * ca, -ct * sa, a * st
        link[:, 2, 1], link[:, 2, 2], link[:, 2, 3] = sa, ca, d
        link[:, 3, 3] = 1.0
        frames[:, j + 1] = frames[:, j] @ link
    return frames


def kr5_fk(values: np.ndarray) -> np.ndarray:
    """Positions of the base and of each link frame of the KR5.

    Args:
        values: (T, 6) joint angles in radians.

    Returns:
        (T, 7, 3) positions in metres, in the order of :data:`KR5_POINTS` (the last is the tool).
    """
    return kr5_fk_frames(values)[..., :3, 3]


def kr5_fk_torch(values: Tensor) -> Tensor:
    """Differentiable torch version of :func:`kr5_fk` (the same DH table :data:`KR5_DH`).

    Args:
        values: (..., 6) joint angles in radians, any float dtype and device; batch dims allowed.

    Returns:
        (..., 7, 3) positions in metres of the base and the six link frames (the last is the
        tool), in the dtype and on the device of ``values``; gradients flow to ``values``.
    """
    import torch

    if not isinstance(values, torch.Tensor) or values.shape[-1:] != (6,):
        shape = tuple(values.shape) if hasattr(values, "shape") else type(values).__name__
        raise DataError(f"KR5 joint values must be a (..., 6) tensor, got shape {shape}", "kr5")
    q = values
    dh = torch.as_tensor(KR5_DH, dtype=q.dtype, device=q.device)  # (6, 3) d, a, alpha
    d, a = dh[:, 0], dh[:, 1]
    ca, sa = torch.cos(dh[:, 2]), torch.sin(dh[:, 2])
    ct, st = torch.cos(q), torch.sin(q)  # (..., 6)
    zero, one = torch.zeros_like(ct), torch.ones_like(ct)
    rows = (
        (ct, -st * ca, st * sa, a * ct),
        (st, ct * ca, -ct * sa, a * st),
        (zero, zero + sa, zero + ca, zero + d),
        (zero, zero, zero, one),
    )  # Rz(theta) Tz(d) Tx(a) Rx(alpha) of every joint
    links = torch.stack([torch.stack(r, dim=-1) for r in rows], dim=-2)  # (..., 6, 4, 4)
    frame = links[..., 0, :, :]
    points = [torch.zeros_like(frame[..., :3, 3]), frame[..., :3, 3]]
    for j in range(1, 6):
        frame = frame @ links[..., j, :, :]
        points.append(frame[..., :3, 3])
    return torch.stack(points, dim=-2)  # (..., 7, 3)


def line_points(
    p_start: Sequence[float], p_goal: Sequence[float], n_steps: int, z: float = KR5_Z
) -> np.ndarray:
    """(T, 3) points evenly spaced on the straight line from ``p_start`` to ``p_goal`` at height z."""
    xy = np.linspace(np.asarray(p_start, float), np.asarray(p_goal, float), n_steps)  # (T, 2)
    return np.concatenate([xy, np.full((n_steps, 1), float(z))], axis=1)


@lru_cache(maxsize=1)
def _ets():
    from roboticstoolbox.models.DH import KR5

    return KR5().ets()


def _tool_down(p: np.ndarray) -> np.ndarray:
    """(4, 4) target: position p, tool z axis pointing down (``SE3(p) * SE3.Rx(pi)``)."""
    target = np.diag([1.0, -1.0, -1.0, 1.0])
    target[:3, 3] = p
    return target


def _pose_error(q: np.ndarray, target: np.ndarray) -> tuple[float, float]:
    """(position error m, rotation error rad) of configuration q (6,) against a 4x4 target."""
    pose = kr5_fk_frames(q)[0, -1]
    dpos = float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
    cos = (np.trace(target[:3, :3].T @ pose[:3, :3]) - 1.0) / 2.0
    return dpos, float(np.arccos(np.clip(cos, -1.0, 1.0)))


def _within_limits(q: np.ndarray) -> bool:
    return bool(np.all(q >= KR5_LIMITS[:, 0] - 1e-9) and np.all(q <= KR5_LIMITS[:, 1] + 1e-9))


def _solve(target: np.ndarray, seed: np.ndarray, searches: int) -> np.ndarray | None:
    """One IK solve seeded at ``seed``; None unless it is on target and within the limits."""
    sol = _ets().ik_LM(target, q0=seed, ilimit=100, slimit=searches, tol=1e-10, joint_limits=True)
    q = np.asarray(sol.q, dtype=np.float64)
    if not sol.success or not _within_limits(q):
        return None
    dpos, drot = _pose_error(q, target)
    if dpos > _POS_TOL or drot > _ROT_TOL:
        return None
    return q


def ik_point(p: Sequence[float], seed: np.ndarray | None = None) -> np.ndarray:
    """Joint angles (6,) that put the tool at ``p`` (x, y, z), pointing down, inside the limits.

    Tries ``seed`` first (if given), then a fixed list of elbow-up seeds.

    Raises:
        DataError: if no seed gives a solution inside the joint limits (the point is out of reach).
    """
    target = _tool_down(np.asarray(p, dtype=np.float64))
    seeds = list(_FIRST_SEEDS) if seed is None else [np.asarray(seed, float), *_FIRST_SEEDS]
    for s in seeds:
        q = _solve(target, s, searches=1)
        if q is not None:
            return q
    raise DataError(
        f"no KR5 inverse-kinematics solution with the tool down at {tuple(np.round(p, 4))} "
        "inside the joint limits (is the point within reach, ~1.2 m from the base?)",
        "kuka",
    )


def ik_line(
    p_start: Sequence[float],
    p_goal: Sequence[float],
    n_steps: int = 76,
    seed: np.ndarray | None = None,
    z: float = KR5_Z,
) -> np.ndarray:
    """Joint trajectory moving the tool down-pointing along a straight line at height z.

    Each step's IK is seeded with the previous step's solution (the first with ``seed`` or a list of
    elbow-up seeds), so the trajectory stays on one IK branch.

    Args:
        p_start: (2,) start (x, y) in metres.
        p_goal: (2,) goal (x, y) in metres.
        n_steps: T, the number of samples including both ends.
        seed: (6,) joint angles to seed the first point with, or None.
        z: the constant height, metres.

    Returns:
        (T, 6) joint angles in radians, every step inside :data:`KR5_LIMITS`.

    Raises:
        DataError: a point has no solution inside the limits, or two consecutive steps differ by
            more than 10 degrees in a joint (the solver jumped to another branch).
    """
    if n_steps < 2:
        raise DataError(f"n_steps must be >= 2, got {n_steps}", "kuka")
    points = line_points(p_start, p_goal, n_steps, z)  # (T, 3)
    q = np.empty((n_steps, 6))
    q[0] = ik_point(points[0], seed)
    for i in range(1, n_steps):
        qi = _solve(_tool_down(points[i]), q[i - 1], searches=1)
        if qi is None:
            raise DataError(
                f"step {i} of the line {tuple(p_start)} -> {tuple(p_goal)} at "
                f"{tuple(np.round(points[i], 4))}: no IK solution near the previous step inside "
                "the KR5 joint limits",
                "kuka",
            )
        jump = np.abs(qi - q[i - 1])
        if jump.max() > _MAX_STEP:
            j = int(jump.argmax())
            raise DataError(
                f"step {i} of the line {tuple(p_start)} -> {tuple(p_goal)}: joint q{j + 1} jumps "
                f"{np.rad2deg(jump[j]):.1f} degrees (IK branch change); expected < 10",
                "kuka",
            )
        q[i] = qi
    return q


def _named_goals(goals, default: Mapping[str, tuple[float, float]]) -> dict[str, np.ndarray]:
    if goals is None:
        goals = default
    if isinstance(goals, (str, bytes)) or not isinstance(goals, (Mapping, list, tuple)):
        raise DataError(
            f"goals must be {{label: (x, y)}} or a list of (x, y) points, got {goals!r}", "kuka"
        )
    if isinstance(goals, Mapping):
        named = {str(k): _point(v, f"goal {k!r}") for k, v in goals.items()}
    else:
        named = {f"g{i + 1}": _point(v, f"goal {i + 1}") for i, v in enumerate(goals)}
    if not named:
        raise DataError("goals must name at least one (x, y) point", "kuka")
    return named


def _point(value: Any, what: str) -> np.ndarray:
    """A finite (x, y) pair in metres, or a DataError naming ``what``."""
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        v = None
    if v is None or v.shape != (2,) or not np.all(np.isfinite(v)):
        raise DataError(f"{what} must be a finite (x, y) pair in metres, got {value!r}", "kuka")
    return v


def load_kuka(
    n_steps: int = 76,
    goals: Mapping[str, Sequence[float]] | Sequence[Sequence[float]] | None = None,
    test_goals: bool = True,
    start: Sequence[float] = KR5_START,
    dt: float = KR5_DT,
) -> Demonstrations:
    """The KR5 goal-changing data set: straight tool lines from p0 to each goal, as joint angles.

    Args:
        n_steps: T steps per demonstration (76 in the paper).
        goals: {label: (x, y)} or a list of (x, y) (labels "g1", ...); default p1..p5.
        test_goals: also compute the optimal trajectories to p6 and p7 (extras ``test_joints``
            (2, T, 6) and ``test_ee_path`` (2, T, 3); ``meta["test_goals"]`` names them).
        start: p0 (x, y), metres.
        dt: seconds between two steps.

    Returns:
        Demonstrations with values (N, T, 6) in radians, labels = goal names, joint limits of the
        robot, ``pose = {"kind": "kr5"}``, extras ``ee_path`` (N, T, 3) (tool positions by FK) and
        meta ``p0``, ``goals``, ``z``, ``test_goals``.
    """
    named = _named_goals(goals, KR5_GOALS)
    p0 = _point(start, "start")
    q0 = ik_point([*p0, KR5_Z])  # (6,) one start configuration shared by every line
    values = np.stack([ik_line(p0, g, n_steps, seed=q0) for g in named.values()])  # (N, T, 6)
    extras = {"ee_path": np.stack([kr5_fk(v)[:, -1] for v in values])}  # (N, T, 3)
    meta: dict = {
        "p0": p0.tolist(),
        "z": KR5_Z,
        "goals": {k: v.tolist() for k, v in named.items()},
        "dt_note": "dt is not given in the paper; chosen so that a movement lasts (T - 1) * dt",
        "per_demo_extras": ["ee_path"],
    }
    if test_goals:
        tq = np.stack([ik_line(p0, g, n_steps, seed=q0) for g in KR5_TEST_GOALS.values()])
        extras["test_joints"] = tq  # (2, T, 6)
        extras["test_ee_path"] = np.stack([kr5_fk(v)[:, -1] for v in tq])  # (2, T, 3)
        meta["test_goals"] = {
            k: {"xy": list(v), "index": i} for i, (k, v) in enumerate(KR5_TEST_GOALS.items())
        }
    return Demonstrations(
        name="kuka",
        values=values,
        dt=dt,
        joint_names=list(KR5_JOINT_NAMES),
        labels=list(named),
        sources=[f"kuka:p0->{k}" for k in named],
        joint_limits=KR5_LIMITS.copy(),
        pose={"kind": "kr5"},
        extras=extras,
        meta=meta,
    )
