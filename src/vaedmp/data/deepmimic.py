"""The embedded default data: DeepMimic humanoid clips shipped in ``pybullet_data``.

Each clip file (``pybullet_data/data/motions/*.txt``) is JSON ``{"Loop": "wrap"|"none",
"Frames": [[44 numbers], ...]}``. Per frame: 0 the duration to the next frame, 1-3 the root
position, 4-7 the root orientation quaternion in (w, x, y, z) order, then the local joint rotations
relative to the parent link: chest 8-11, neck 12-15, right hip 16-19, right knee 20 (angle), right
ankle 21-24, right shoulder 25-28, right elbow 29 (angle), left hip 30-33, left knee 34, left ankle
35-38, left shoulder 39-42, left elbow 43.

As joint angles (radians) a frame becomes 28 values, in this order (:data:`JOINT_NAMES`):

    chest, neck, r_hip, r_ankle, r_shoulder, l_hip, l_ankle, l_shoulder   rotation vectors, 3 each
    r_knee, r_elbow, l_knee, l_elbow                                      hinge angles about local z

and 31 with the root orientation (``root_rx, root_ry, root_rz`` first) when ``include_root``. The
root position is always dropped (the body centre is fixed, as in the paper).

Movement classes (:data:`CLIP_CLASSES`): walking = walk and the five ``walker/...`` clips; jogging =
run; kicking = kick, spinkick; punching = punch; dancing = dance_a, dance_b (the nearest slow
whole-body movements to the paper's tai chi); every other clip is its own class under its own name
(jump, cartwheel, backflip, crawl, roll, spin, getup_facedown, getup_faceup).

Shapes: T steps, D = 28 or 31 joint values, J = len(HUMANOID_POINTS) points.
"""

from __future__ import annotations

import importlib.resources
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from vaedmp.data.demos import Demonstrations
from vaedmp.data.resample import (
    quaternion_continuity,
    resample_linear_at,
    resample_quaternions_at,
    rotvec_continuity,
    uniform_grid,
)
from vaedmp.errors import DataError, check_names, read_text

FRAME_WIDTH = 44

#: spherical joints: name -> first column of its (w, x, y, z) quaternion in a frame.
SPHERICAL = {
    "chest": 8,
    "neck": 12,
    "r_hip": 16,
    "r_ankle": 21,
    "r_shoulder": 25,
    "l_hip": 30,
    "l_ankle": 35,
    "l_shoulder": 39,
}
#: hinge joints (rotation about the local z axis): name -> column of its angle.
HINGES = {"r_knee": 20, "r_elbow": 29, "l_knee": 34, "l_elbow": 43}
ROOT_QUAT = 4

JOINT_NAMES = [f"{j}_r{a}" for j in SPHERICAL for a in "xyz"] + list(HINGES)
ROOT_NAMES = ["root_rx", "root_ry", "root_rz"]

#: clip name -> movement class. Clip names are file stems relative to ``data/motions`` without the
#: ``humanoid3d_`` prefix; the walker clips keep their folder (``walker/turn_left0``).
CLIP_CLASSES = {
    "walk": "walking",
    "walker/0walk_forward": "walking",
    "walker/turn_left0": "walking",
    "walker/turn_left1": "walking",
    "walker/turn_right0": "walking",
    "walker/turn_right1": "walking",
    "run": "jogging",
    "kick": "kicking",
    "spinkick": "kicking",
    "punch": "punching",
    "dance_a": "dancing",
    "dance_b": "dancing",
}
DEFAULT_CLASSES = ["walking", "jogging", "kicking", "punching", "dancing"]

# ---------------------------------------------------------------------- skeleton (metres)
# From pybullet_data/humanoid/humanoid.urdf times globalScaling = 0.25: joint origins, each in its
# parent link's frame. The URDF has no rpy anywhere, so link frames equal joint frames and every
# link frame is aligned with its parent's at zero rotation; y is up, x forward, +z to the right.
_S = 0.25
OFFSETS = {
    "chest": np.array([0.0, 0.944604, 0.0]) * _S,
    "neck": np.array([0.0, 0.895576, 0.0]) * _S,
    "head": np.array([0.0, 0.700000, 0.0]) * _S,  # centre of the neck link's sphere
    "r_hip": np.array([0.0, 0.0, 0.339548]) * _S,
    "r_knee": np.array([0.0, -1.686184, 0.0]) * _S,
    "r_ankle": np.array([0.0, -1.639480, 0.0]) * _S,
    "r_toe": np.array([0.180 + 0.354, -0.090, 0.0]) * _S,  # front of the foot box
    "r_shoulder": np.array([-0.096200, 0.974000, 0.732440]) * _S,
    "r_elbow": np.array([0.0, -1.099152, 0.0]) * _S,
    "r_wrist": np.array([0.0, -1.035788, 0.0]) * _S,
}
for _k in ("hip", "knee", "ankle", "toe", "shoulder", "elbow", "wrist"):
    OFFSETS[f"l_{_k}"] = OFFSETS[f"r_{_k}"] * np.array([1.0, 1.0, -1.0])

#: point names of :func:`humanoid_fk`, each with its parent point (None for the root).
_TREE = [
    ("root", None),
    ("chest", "root"),
    ("neck", "chest"),
    ("head", "neck"),
    ("r_hip", "root"),
    ("r_knee", "r_hip"),
    ("r_ankle", "r_knee"),
    ("r_toe", "r_ankle"),
    ("r_shoulder", "chest"),
    ("r_elbow", "r_shoulder"),
    ("r_wrist", "r_elbow"),
    ("l_hip", "root"),
    ("l_knee", "l_hip"),
    ("l_ankle", "l_knee"),
    ("l_toe", "l_ankle"),
    ("l_shoulder", "chest"),
    ("l_elbow", "l_shoulder"),
    ("l_wrist", "l_elbow"),
]
HUMANOID_POINTS: list[str] = [name for name, _ in _TREE]
_INDEX = {name: i for i, name in enumerate(HUMANOID_POINTS)}
HUMANOID_BONES: list[tuple[int, int]] = [(_INDEX[p], _INDEX[c]) for c, p in _TREE if p is not None]


@dataclass(frozen=True)
class ClipInfo:
    """One clip of the embedded data: its name, frame count, frame duration, looping and class."""

    name: str
    frames: int
    dt: float
    loop: bool
    movement: str
    path: str


@dataclass
class MotionClip:
    """A parsed DeepMimic file: time stamps (T,), frames (T, 44) and whether it loops."""

    name: str
    path: Path
    times: np.ndarray
    frames: np.ndarray
    loop: bool

    @property
    def duration(self) -> float:
        """Length of the clip in seconds."""
        return float(self.times[-1])


def motions_dir() -> Path:
    """The ``data/motions`` folder of the installed ``pybullet_data`` package."""
    try:
        root = importlib.resources.files("pybullet_data")
    except ModuleNotFoundError as exc:
        raise DataError("the embedded DeepMimic clips need `pip install pybullet`") from exc
    return Path(str(root)) / "data" / "motions"


def _clip_files() -> dict[str, Path]:
    folder = motions_dir()
    files = {p.stem[len("humanoid3d_") :]: p for p in sorted(folder.glob("humanoid3d_*.txt"))}
    for p in sorted((folder / "walker").glob("*.txt")):
        files[f"walker/{p.stem}"] = p
    return files


def clip_class(name: str) -> str:
    """The movement class of a clip name (its own name when it has no class of the paper)."""
    return CLIP_CLASSES.get(name, name)


def _frame_lines(text: str) -> list[int]:
    """1-based line numbers where each element of the ``"Frames"`` array starts."""
    start = text.find('"Frames"')
    lines, depth = [], 0
    if start < 0:
        return lines
    for i in range(start, len(text)):
        ch = text[i]
        if ch == "[":
            depth += 1
            if depth == 2:
                lines.append(text.count("\n", 0, i) + 1)
        elif ch == "]":
            depth -= 1
            if depth == 0:
                break
    return lines


def read_motion_file(path: str | Path, name: str | None = None) -> MotionClip:
    """Parse one DeepMimic motion file (JSON), checking every frame's width.

    Raises:
        DataError: malformed JSON (with the line), no ``Frames``, a frame that is not 44 numbers
            (with its index and line), non-positive durations.
    """
    path = Path(path)
    text = read_text(path, "DeepMimic clip")
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise DataError(
            f"malformed JSON: {exc.msg} (column {exc.colno})", path, exc.lineno
        ) from exc
    if not isinstance(doc, dict) or not isinstance(doc.get("Frames"), list):
        raise DataError('expected a JSON object with a "Frames" list of frames', path, 1)
    frames = doc["Frames"]
    if len(frames) < 2:
        raise DataError(f"expected at least 2 frames, got {len(frames)}", path)
    for i, f in enumerate(frames):
        ok = isinstance(f, list) and len(f) == FRAME_WIDTH
        ok = ok and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in f)
        if not ok:
            lines = _frame_lines(text)
            line = lines[i] if i < len(lines) else None
            got = f"{len(f)} values" if isinstance(f, list) else type(f).__name__
            raise DataError(
                f"frame {i}: expected {FRAME_WIDTH} numbers (duration, root position 3, root "
                f"quaternion 4, joints 36), got {got}",
                path,
                line,
            )
    arr = np.asarray(frames, dtype=np.float64)  # (T, 44)
    if not np.all(np.isfinite(arr)):
        i = int(np.argwhere(~np.isfinite(arr))[0, 0])
        raise DataError(f"frame {i}: non-finite value", path)
    durations = arr[:-1, 0]
    if np.any(durations <= 0):
        i = int(np.argmax(durations <= 0))
        raise DataError(f"frame {i}: duration must be > 0 s, got {durations[i]}", path)
    times = np.concatenate([[0.0], np.cumsum(durations)])  # (T,)
    loop = str(doc.get("Loop", "none")).lower() == "wrap"
    return MotionClip(name or path.stem, path, times, arr, loop)


def list_clips() -> list[ClipInfo]:
    """All humanoid clips of ``pybullet_data`` (humanoid3d_* and the five walker clips)."""
    out = []
    for name, path in _clip_files().items():
        clip = read_motion_file(path, name)
        dt = float(np.median(np.diff(clip.times)))
        out.append(ClipInfo(name, len(clip.times), dt, clip.loop, clip_class(name), str(path)))
    return out


def load_clip(name: str) -> MotionClip:
    """Read a clip by name (``walk``, ``walker/turn_left0``, ``humanoid3d_walk``) or by file path."""
    files = _clip_files()
    key = name[len("humanoid3d_") :] if name.startswith("humanoid3d_") else name
    if key in files:
        return read_motion_file(files[key], key)
    p = Path(name)
    if p.suffix in (".txt", ".json") and p.is_file():
        return read_motion_file(p)
    raise DataError(f"unknown DeepMimic clip {name!r}; valid clips: {', '.join(files)}")


def _quats_wxyz_to_xyzw(frames: np.ndarray, col: int) -> np.ndarray:
    q = frames[:, col : col + 4]
    return quaternion_continuity(q[:, [1, 2, 3, 0]])  # (T, 4) x, y, z, w


def clip_angles(clip: MotionClip, new_times: np.ndarray, include_root: bool = False) -> np.ndarray:
    """Joint-angle values (n, D) of ``clip`` at ``new_times`` (n,) seconds.

    For a looping clip times beyond the clip's duration wrap around: the clip is extended by one
    period (frames 1.. shifted by the duration; the root orientation composed with the cycle's
    net rotation), so a window may start anywhere in the cycle.
    """
    times, frames = clip.times, clip.frames
    new_times = np.asarray(new_times, dtype=np.float64)
    period = clip.duration
    if clip.loop and new_times.max() > period + 1e-9:
        times = np.concatenate([times, times[1:] + period])
        frames = np.concatenate([frames, frames[1:]])
        # root orientation keeps turning: second cycle = (q_end q_start^-1) q(t)
        r = Rotation.from_quat(clip.frames[:, [5, 6, 7, 4]])
        delta = r[-1] * r[0].inv()
        q2 = (delta * r[1:]).as_quat()[:, [3, 0, 1, 2]]
        frames[len(clip.times) :, 4:8] = q2
    cols = []
    if include_root:
        cols.append(
            resample_quaternions_at(_quats_wxyz_to_xyzw(frames, ROOT_QUAT), times, new_times)
        )
    for col in SPHERICAL.values():
        cols.append(resample_quaternions_at(_quats_wxyz_to_xyzw(frames, col), times, new_times))
    rotvecs = [rotvec_continuity(Rotation.from_quat(q).as_rotvec()) for q in cols]  # (n, 3) each
    hinges = resample_linear_at(frames[:, list(HINGES.values())], times, new_times)  # (n, 4)
    return np.concatenate(rotvecs + [hinges], axis=1)  # (n, D)


def _selected_clips(clips: list[str] | None, classes: list[str] | None) -> list[MotionClip]:
    """The clips of :func:`load_deepmimic`'s ``clips`` and ``classes``, loaded."""
    if clips is None:
        names = [c for c, k in CLIP_CLASSES.items() if k in (classes or DEFAULT_CLASSES)]
        if classes is not None:
            names += [c.name for c in list_clips() if c.movement in classes and c.name not in names]
    else:
        names = list(clips)
    loaded = [load_clip(n) for n in names]
    if classes is not None:
        known = {clip_class(c.name) for c in loaded} | {c.movement for c in list_clips()}
        unknown = sorted(set(classes) - known)
        if unknown:
            raise DataError(
                f"unknown movement class(es) {unknown}; valid classes: {sorted(known)}", "deepmimic"
            )
        loaded = [c for c in loaded if clip_class(c.name) in classes]
    if not loaded:
        raise DataError(f"no clips selected (clips={clips!r}, classes={classes!r})", "deepmimic")
    return loaded


def _joint_limits(names: list[str]) -> np.ndarray:
    """(D, 2) limits: knees [-pi, 0], elbows [0, pi], the root unbounded, others [-pi, pi]."""
    limits = np.tile([-np.pi, np.pi], (len(names), 1))
    for j, name in enumerate(names):
        if name.startswith("root_"):
            limits[j] = [-np.inf, np.inf]  # the root may turn by more than pi (spinkick)
        elif name.endswith("_knee"):
            limits[j] = [-np.pi, 0.0]
        elif name.endswith("_elbow"):
            limits[j] = [0.0, np.pi]
    return limits


def load_deepmimic(
    clips: list[str] | None = None,
    n_steps: int = 70,
    windows: int = 1,
    include_root: bool = False,
    classes: list[str] | None = None,
) -> Demonstrations:
    """The DeepMimic humanoid clips as demonstrations of joint angles (radians).

    The default set (``clips=None``) is the multi-class training set closest to the paper's:
    walking (walk + the 5 walker clips), jogging (run), kicking (kick, spinkick), punching (punch)
    and dancing (dance_a, dance_b): 12 demonstrations for ``windows=1``.

    Each clip is resampled to ``n_steps`` over its duration: quaternions by slerp, hinge angles
    linearly, then the 8 spherical joints become rotation vectors (continuous in time). A looping
    clip gives ``windows`` demonstrations, window k covering one period from offset
    ``k / windows`` of the period, wrapping around; a non-looping clip gives one.

    Args:
        clips: clip names (see :func:`list_clips`) or paths of DeepMimic files; None for the
            default set.
        n_steps: T, steps a demonstration.
        windows: phase-shifted windows per looping clip (>= 1).
        include_root: prepend the root orientation (3 rotation-vector values: D = 31, else 28).
            Clips whose root turns a full circle (spinkick, spin) pass the exponential map's
            singularity at 2 pi: their root values jump there.
        classes: keep only clips of these movement classes (e.g. ``["walking", "kicking"]``).

    Returns:
        Demonstrations with values (N, n_steps, D), dt = mean clip duration / (n_steps - 1);
        labels the movement classes, sources ``deepmimic:<clip>[@offset]`` (offset in seconds).
        Joint limits: knees [-pi, 0], elbows [0, pi], rotation-vector components [-pi, pi], the
        root's unbounded.
        ``meta["durations"]`` holds each demonstration's duration in seconds.

    Raises:
        DataError: an unknown clip or class, a malformed clip file, bad ``n_steps``/``windows``.
    """
    if int(n_steps) != n_steps or n_steps < 2:
        raise DataError(f"n_steps must be an integer >= 2, got {n_steps!r}", "deepmimic")
    if int(windows) != windows or windows < 1:
        raise DataError(f"windows must be an integer >= 1, got {windows!r}", "deepmimic")
    clips = check_names("clips", clips, "[walk, run]")
    classes = check_names("classes", classes, "[walking, kicking]")
    loaded = _selected_clips(clips, classes)

    values, labels, sources, durations = [], [], [], []
    for clip in loaded:
        period = clip.duration
        offsets = [k * period / windows for k in range(windows)] if clip.loop else [0.0]
        for k, off in enumerate(offsets):
            grid = uniform_grid(off, off + period, n_steps)  # (T,)
            values.append(clip_angles(clip, grid, include_root))  # (T, D)
            labels.append(clip_class(clip.name))
            sources.append(f"deepmimic:{clip.name}" + (f"@{off:.4f}" if k > 0 else ""))
            durations.append(period)
    names_out = (ROOT_NAMES if include_root else []) + JOINT_NAMES
    limits = _joint_limits(names_out)
    return Demonstrations(
        name="deepmimic",
        values=np.stack(values),  # (N, T, D)
        dt=float(np.mean(durations)) / (n_steps - 1),
        joint_names=names_out,
        labels=labels,
        sources=sources,
        joint_limits=limits,
        pose={"kind": "deepmimic", "include_root": include_root, "joint_names": names_out},
        meta={"durations": durations, "windows": windows, "clips": [c.name for c in loaded]},
    )


def _rotation_matrices(
    values: np.ndarray, names: list[str]
) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Local rotation matrices (T, 3, 3) of every joint and the root's, from named values."""
    t = values.shape[0]
    col = {n: i for i, n in enumerate(names)}

    def get(name: str) -> np.ndarray:
        return values[:, col[name]] if name in col else np.zeros(t)

    def rotvec(joint: str) -> np.ndarray:
        r = np.stack([get(f"{joint}_r{a}") for a in "xyz"], axis=1)  # (T, 3)
        return Rotation.from_rotvec(r).as_matrix()  # (T, 3, 3)

    local = {j: rotvec(j) for j in SPHERICAL}
    for h in HINGES:
        local[h] = Rotation.from_rotvec(get(h)[:, None] * np.array([0.0, 0.0, 1.0])).as_matrix()
    return local, rotvec("root")


def humanoid_fk(
    values: np.ndarray, include_root: bool = False, joint_names: list[str] | None = None
) -> np.ndarray:
    """Forward kinematics of the DeepMimic humanoid: joint angles -> 3D points (metres).

    The root is fixed at the origin (y up, x forward, +z right); its orientation is the identity
    unless the values carry ``root_r*`` columns. Joint rotations are local, each relative to its
    parent link, applied as ``R_child = R_parent @ R_local`` and ``p_child = p_parent + R_parent @
    offset`` with the URDF offsets (:data:`OFFSETS`).

    Args:
        values: (T, D) radians, columns as :data:`JOINT_NAMES` (D = 28) or with the root first
            (D = 31), or any columns named by ``joint_names`` (missing ones are zero).
        include_root: whether the first 3 columns are the root orientation (when no names given).
        joint_names: D column names.

    Returns:
        (T, J, 3) positions of :data:`HUMANOID_POINTS`.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None]
    if joint_names is None:
        joint_names = (ROOT_NAMES if include_root else []) + JOINT_NAMES
    if values.ndim != 2 or values.shape[1] != len(joint_names):
        raise DataError(
            f"humanoid_fk: values must be (T, {len(joint_names)}) for joints {joint_names[:3]}..., "
            f"got shape {values.shape}"
        )
    t = values.shape[0]
    local, root_rot = _rotation_matrices(values, list(joint_names))
    pos = np.zeros((t, len(HUMANOID_POINTS), 3))  # (T, J, 3)
    rot = {"root": root_rot}  # global frames (T, 3, 3) of the links
    for j, (name, parent) in enumerate(_TREE):
        if parent is None:
            continue
        pos[:, j] = pos[:, _INDEX[parent]] + np.einsum("tij,j->ti", rot[parent], OFFSETS[name])
        if name in local:
            rot[name] = rot[parent] @ local[name]
    return pos
