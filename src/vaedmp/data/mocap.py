"""Motion capture (BVH and CMU ASF/AMC) as demonstrations: the paper's preprocessing, skeleton FK.

Both readers (:mod:`vaedmp.data.bvh`, :mod:`vaedmp.data.asf_amc`) return a :class:`MocapClip`: a
:class:`Skeleton` taken from the file and the frames of its channel vector. One FK convention
serves both (BVH's):

    p_j = p_parent + R_parent @ (offset_j + translation channels of j)
    R_j = R_parent @ C_j @ R(channels of j) @ C_j^T,    R(c1, c2, c3) = R_c1 @ R_c2 @ R_c3

(channels in the listed order; ``C_j`` is the identity for BVH and the ASF bone's ``axis`` frame
for ASF, whose dof order is stored reversed so that the same product rule holds).

:func:`load_mocap` applies the preprocessing of the paper: root translation and orientation
removed (the root is fixed at the origin), rotation channels in radians and continuous in time
(:func:`continuous_radians`: each joint's Euler triple becomes, frame by frame, the equivalent
triple nearest the previous frame's, its twin ``(a + pi, pi - b, c + pi)`` or 2 pi shifts
included, so that neither flips nor wraps make a channel jump; whole turns bring each channel's
mean into [-pi, pi]), degrees of freedom that never move across all given files dropped (their
constant values are kept in the pose spec), each clip resampled to ``n_steps`` over its own
duration, linearly per channel (on continuous angles this interpolates between neighbouring
rotations). The per-joint zero mean is the container's (``Demonstrations.mean``).

Shapes: F frames, C channels, T steps, D kept channels, J joints (end sites included).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.data.demos import Demonstrations
from vaedmp.data.resample import euler_continuity, euler_twin_map, resample_linear_at, uniform_grid
from vaedmp.errors import DataError, check_names

_AXES = {"x": 0, "y": 1, "z": 2}
#: channel name (lower case) -> (kind, axis); BVH names and ASF dof names.
CHANNEL_KINDS = {
    **{f"{a}position": ("pos", i) for a, i in _AXES.items()},
    **{f"{a}rotation": ("rot", i) for a, i in _AXES.items()},
    **{f"t{a}": ("pos", i) for a, i in _AXES.items()},
    **{f"r{a}": ("rot", i) for a, i in _AXES.items()},
}


def channel_kind(name: str) -> tuple[str, int] | None:
    """``("pos" | "rot", axis index)`` of a channel name, or None when it is not one."""
    return CHANNEL_KINDS.get(name.lower())


@dataclass
class Skeleton:
    """A joint hierarchy read from a file.

    Attributes:
        names: J joint names (end sites as ``<parent>_end``), parents before children.
        parents: J parent indices, -1 for the root.
        offsets: (J, 3) offset of each joint from its parent, in the parent's frame, file units.
        channels: per joint, its channel names in the order of the frame vector.
        pre_rotations: per joint a (3, 3) constant frame C (ASF ``axis``), or None (identity).
        limits: per joint, per channel (lower, upper) in the file's angle unit, or None.
        units: the length unit of the file (e.g. ``"inches/0.45"`` or ``"file"``).
        scale_to_metres: factor from file length units to metres, None where unknown.
        angle_unit: ``"deg"`` or ``"rad"``: the unit of angles in the file (and of ``limits``).
        dof_order: ASF only: each bone's dofs in the file's (AMC) order, before reversal.
        source: the file the skeleton was read from.
    """

    names: list[str]
    parents: list[int]
    offsets: np.ndarray
    channels: list[list[str]]
    pre_rotations: list[np.ndarray | None] | None = None
    limits: list[list[tuple[float, float] | None]] | None = None
    units: str = "file"
    scale_to_metres: float | None = None
    angle_unit: str = "deg"
    dof_order: dict[str, list[str]] | None = None
    source: str = ""

    def __post_init__(self) -> None:
        self.offsets = np.asarray(self.offsets, dtype=np.float64).reshape(-1, 3)
        j = len(self.names)
        if len(self.parents) != j or len(self.channels) != j or self.offsets.shape[0] != j:
            raise DataError("skeleton: names, parents, offsets and channels differ in length")
        for i, p in enumerate(self.parents):
            if not -1 <= p < i:
                raise DataError(f"skeleton: joint {self.names[i]!r} listed before its parent")

    @property
    def channel_names(self) -> list[str]:
        """C names ``<joint>_<channel>`` of the frame vector."""
        return [f"{n}_{c}" for n, chs in zip(self.names, self.channels) for c in chs]

    @property
    def channel_joint(self) -> np.ndarray:
        """(C,) joint index of each channel."""
        return np.array([j for j, chs in enumerate(self.channels) for _ in chs], dtype=np.int64)

    @property
    def rotation_mask(self) -> np.ndarray:
        """(C,) True for rotation channels."""
        return np.array([channel_kind(c)[0] == "rot" for chs in self.channels for c in chs], bool)

    def channel_limits(self) -> list[tuple[float, float] | None]:
        """(C,) limits of each channel in the file's angle unit (None where there are none)."""
        out: list[tuple[float, float] | None] = []
        for j, chs in enumerate(self.channels):
            lim = self.limits[j] if self.limits is not None else None
            out.extend(lim[k] if lim is not None else None for k in range(len(chs)))
        return out


@dataclass
class MocapClip:
    """One motion capture file: its skeleton and the frames of its channel vector.

    Attributes:
        skeleton: the hierarchy.
        frames: (F, C) channel values in file units (angles in ``angle_unit``).
        frame_time: seconds between frames.
        path: the file the motion came from.
        angle_unit: ``"deg"`` or ``"rad"``.
    """

    skeleton: Skeleton
    frames: np.ndarray
    frame_time: float
    path: str = ""
    angle_unit: str = "deg"
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def n_frames(self) -> int:
        """F, the number of frames."""
        return int(self.frames.shape[0])

    @property
    def duration(self) -> float:
        """Length of the clip in seconds."""
        return self.frame_time * (self.n_frames - 1)

    def radians(self) -> np.ndarray:
        """(F, C) frames with the rotation channels in radians."""
        out = np.array(self.frames, dtype=np.float64)
        if self.angle_unit == "deg":
            rot = self.skeleton.rotation_mask
            out[:, rot] = np.deg2rad(out[:, rot])
        return out


# ---------------------------------------------------------------------- forward kinematics
def _axis_rotations(angles: np.ndarray, axis: int) -> np.ndarray:
    """(T, 3, 3) rotations by ``angles`` (T,) radians about one axis."""
    c, s = np.cos(angles), np.sin(angles)
    out = np.zeros(angles.shape + (3, 3))
    i, j = [(1, 2), (2, 0), (0, 1)][axis]
    out[:, axis, axis] = 1.0
    out[:, i, i], out[:, i, j], out[:, j, i], out[:, j, j] = c, -s, s, c
    return out


def forward_kinematics(
    names: list[str],
    parents: list[int],
    offsets: np.ndarray,
    channels: list[list[str]],
    full: np.ndarray,
    pre_rotations: list[Any] | None = None,
) -> np.ndarray:
    """Joint positions (T, J, 3) in file units from the full channel vector (T, C), radians.

    See the module docstring for the convention.
    """
    full = np.asarray(full, dtype=np.float64)
    t = full.shape[0]
    offsets = np.asarray(offsets, dtype=np.float64)
    n_j = len(names)
    pos = np.zeros((t, n_j, 3))  # (T, J, 3)
    rot = np.zeros((t, n_j, 3, 3))  # (T, J, 3, 3) global frames
    col = 0
    for j in range(n_j):
        p = parents[j]
        r_parent = np.broadcast_to(np.eye(3), (t, 3, 3)) if p < 0 else rot[:, p]
        p_parent = np.zeros((t, 3)) if p < 0 else pos[:, p]
        local_t = np.broadcast_to(offsets[j], (t, 3)).copy()  # (T, 3)
        local_r = np.broadcast_to(np.eye(3), (t, 3, 3)).copy()  # (T, 3, 3)
        for name in channels[j]:
            kind, axis = channel_kind(name)
            if kind == "pos":
                local_t[:, axis] += full[:, col]
            else:
                local_r = local_r @ _axis_rotations(full[:, col], axis)
            col += 1
        c = None if pre_rotations is None else pre_rotations[j]
        if c is not None:
            c = np.asarray(c, dtype=np.float64)
            local_r = c @ local_r @ c.T
        pos[:, j] = p_parent + np.einsum("tij,tj->ti", r_parent, local_t)
        rot[:, j] = r_parent @ local_r
    return pos


def skeleton_fk(pose: dict[str, Any], values: np.ndarray) -> np.ndarray:
    """Joint positions (T, J, 3) in metres from kept channel values (T, D) (radians).

    The dropped channels are filled back with ``pose["fill"]`` (their constant values; the root's
    translation and orientation are 0: the root stays at the origin). Lengths are multiplied by
    ``pose["scale_to_metres"]`` (1 where the file's unit is unknown).
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None]
    kept = np.asarray(pose["kept"], dtype=np.int64)
    if values.ndim != 2 or values.shape[1] != len(kept):
        raise DataError(f"skeleton_fk: values must be (T, {len(kept)}), got shape {values.shape}")
    full = np.tile(np.asarray(pose["fill"], dtype=np.float64), (values.shape[0], 1))  # (T, C)
    full[:, kept] = values
    pos = forward_kinematics(
        pose["names"],
        pose["parents"],
        pose["offsets"],
        pose["channels"],
        full,
        pose.get("pre_rotations"),
    )
    return pos * float(pose.get("scale_to_metres") or 1.0)


def skeleton_bones(pose: dict[str, Any]) -> list[tuple[int, int]]:
    """(parent, child) index pairs of the skeleton in ``pose`` (one per non-root joint)."""
    return [(int(p), j) for j, p in enumerate(pose["parents"]) if p >= 0]


# ---------------------------------------------------------------------- loading
def _skeleton_candidates(amc: Path) -> list[Path]:
    return [amc.with_suffix(".asf"), amc.with_name(amc.stem.split("_")[0] + ".asf")]


def skeleton_of(amc: str | Path) -> Path | None:
    """The ``.asf`` an ``.amc`` file finds beside it; None when there is none.

    ``<stem>.asf``, else its subject's ``<subject>.asf`` (``07_01.amc`` -> ``07.asf``).
    """
    return next((c for c in _skeleton_candidates(Path(amc)) if c.is_file()), None)


def read_clip(
    path: str | Path, asf: str | Path | None = None, frame_time: float | None = None
) -> MocapClip:
    """Read a ``.bvh`` file, or an ``.amc`` file with its ``.asf`` skeleton.

    An ``.amc`` path finds its skeleton as ``asf`` when given, else ``<stem>.asf`` beside it, else
    the subject's ``<subject>.asf`` (``07_01.amc`` -> ``07.asf``) in the same folder.
    """
    from vaedmp.data import asf_amc, bvh

    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".bvh":
        return bvh.read_bvh(path)
    if suffix == ".amc":
        if asf is None:
            asf = skeleton_of(path)
        if asf is None:
            looked = ", ".join(str(c) for c in _skeleton_candidates(path))
            raise DataError(
                f"no skeleton for this AMC file: looked for {looked}; pass asf=...", path
            )
        skel = asf_amc.read_asf(asf)
        return asf_amc.read_amc(path, skel, frame_time=frame_time or asf_amc.CMU_FRAME_TIME)
    raise DataError(f"unknown motion capture format {suffix!r}; expected .bvh or .amc", path)


def _read_clips(paths: list[str | Path], asf: str | Path | None) -> list[MocapClip]:
    """The clips of ``paths``: one channel layout, at least 2 frames each."""
    clips = [read_clip(p, asf=asf) for p in paths]
    layout = clips[0].skeleton.channel_names
    for clip in clips[1:]:
        if clip.skeleton.channel_names != layout:
            missing = sorted(set(layout) ^ set(clip.skeleton.channel_names))[:6]
            raise DataError(
                f"channel layout differs from {clips[0].path} (e.g. {missing}); all files must "
                "share one skeleton",
                clip.path,
            )
    for clip in clips:
        if clip.n_frames < 2:
            raise DataError(f"need at least 2 frames, got {clip.n_frames}", clip.path)
    return clips


def _euler_triples(skel: Skeleton) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Columns (G, 3) of the joints whose 3 rotation channels have a twin, its sign and offset."""
    cols, signs, offsets = [], [], []
    col = 0
    for chs in skel.channels:
        rot = [
            (col + k, channel_kind(c)[1]) for k, c in enumerate(chs) if channel_kind(c)[0] == "rot"
        ]
        col += len(chs)
        twin = euler_twin_map("".join("xyz"[a] for _, a in rot)) if len(rot) == 3 else None
        if twin is not None:
            cols.append([c for c, _ in rot])
            signs.append(twin[0])
            offsets.append(twin[1])
    shape = (len(cols), 3)
    return (
        np.asarray(cols, dtype=np.int64).reshape(shape),
        np.asarray(signs, dtype=np.float64).reshape(shape),
        np.asarray(offsets, dtype=np.float64).reshape(shape),
    )


def continuous_radians(clip: MocapClip) -> np.ndarray:
    """(F, C) frames in radians with continuous rotation channels, their means in [-pi, pi].

    Each joint's Euler triple is, frame by frame, the equivalent triple (itself or its twin, each
    up to 2 pi per angle) nearest to the previous frame's (:func:`euler_continuity`); rotation
    channels outside such triples (joints with 1 or 2 rotation channels) are unwrapped. Whole
    turns then bring each channel's mean into [-pi, pi]. Every frame keeps its rotations: the
    forward kinematics of the result equals that of the file's frames.
    """
    f = clip.radians()  # (F, C)
    skel = clip.skeleton
    rot = skel.rotation_mask
    cols, sign, offset = _euler_triples(skel)
    if len(cols):
        f[:, cols] = euler_continuity(f[:, cols], sign, offset)  # (F, G, 3)
    single = rot.copy()
    single[cols.ravel()] = False
    f[:, single] = np.unwrap(f[:, single], axis=0)  # no 2 pi jumps between frames
    turns = np.round(f[:, rot].mean(axis=0) / (2 * np.pi))
    f[:, rot] -= 2 * np.pi * turns
    return f


def _kept_limits(skel: Skeleton, keep: np.ndarray) -> np.ndarray | None:
    """(D, 2) limits of the kept channels in radians (+-inf where none); None without limits.

    The limits are in the skeleton's angle unit (an ASF's ``:units``), which an AMC file's
    ``:RADIANS``/``:DEGREES`` line does not change.
    """
    lims = skel.channel_limits()
    if not any(x is not None for x in lims):
        return None
    limits = np.array([x if x is not None else (-np.inf, np.inf) for x in lims], float)  # (C, 2)
    if skel.angle_unit == "deg":
        limits[skel.rotation_mask] = np.deg2rad(limits[skel.rotation_mask])
    return limits[keep]


def _skeleton_pose(
    skel: Skeleton, keep: np.ndarray, fill: np.ndarray, scale: float | None
) -> dict[str, Any]:
    """The ``"skeleton"`` pose spec (see :mod:`vaedmp.data.pose`) of the kept channels."""
    layout = skel.channel_names
    return {
        "kind": "skeleton",
        "names": list(skel.names),
        "parents": [int(p) for p in skel.parents],
        "offsets": skel.offsets.tolist(),
        "channels": [list(ch) for ch in skel.channels],
        "pre_rotations": None
        if skel.pre_rotations is None
        else [None if r is None else np.asarray(r).tolist() for r in skel.pre_rotations],
        "kept": [int(i) for i in np.flatnonzero(keep)],
        "fill": [float(v) for v in fill],
        "units": skel.units,
        "scale_to_metres": None if scale is None else float(scale),
        "joint_names": [layout[i] for i in np.flatnonzero(keep)],
    }


def _dropped_channels(skel: Skeleton, joints: list[str] | None, path: str) -> np.ndarray:
    """(C,) True for the channels of the named joints (DataError for a joint not in ``skel``)."""
    if not joints:
        return np.zeros(len(skel.channel_names), dtype=bool)
    if isinstance(joints, str) or not all(isinstance(j, str) for j in joints):
        raise DataError(f"drop_joints must be a list of joint names, got {joints!r}", path)
    unknown = [j for j in joints if j not in skel.names]
    if unknown:
        raise DataError(
            f"drop_joints: no joint {unknown[0]!r} in the skeleton; its joints are "
            + ", ".join(skel.names),
            path,
        )
    idx = [skel.names.index(j) for j in joints]
    return np.isin(skel.channel_joint, idx)


def load_mocap(
    paths: list[str | Path],
    n_steps: int = 70,
    labels: list[str] | None = None,
    keep_constant: bool = False,
    tolerance: float = 1e-6,
    asf: str | Path | None = None,
    scale_to_metres: float | None = None,
    name: str | None = None,
    drop_joints: list[str] | None = None,
) -> Demonstrations:
    """BVH or ASF/AMC files as demonstrations of joint angles (radians), the paper's way.

    Args:
        paths: ``.bvh`` or ``.amc`` files, all with the same channel layout (same joints and
            channels; bone lengths may differ: the first file's skeleton draws the poses).
        n_steps: T, steps a demonstration (each clip resampled over its own duration).
        labels: one movement type per file; default the file stems.
        keep_constant: keep the degrees of freedom that never move.
        tolerance: a channel whose range over all files is <= this (radians for rotations, file
            units for positions) counts as never moving.
        asf: the skeleton of every ``.amc`` file; default: each finds its own beside it
            (:func:`skeleton_of`).
        scale_to_metres: file length unit in metres (overrides the file's; BVH has none).
        name: data set name (default: the first path).
        drop_joints: joints whose channels are left out (e.g. CMU's ``rfingers``, ``rthumb``,
            ``lfingers``, ``lthumb``: see configs/cmu_paper.yaml); their mean values stay in
            the pose spec, as those of channels that never move.

    Returns:
        Demonstrations with values (N, T, D), D the kept non-root channels, joint names
        ``<Joint>_<channel>``, dt = mean clip duration / (T - 1) (``meta["durations"]`` has each
        clip's), joint limits from the ASF (radians; +-inf where none), pose kind ``"skeleton"``.
    """
    if not paths:
        raise DataError("load_mocap: no files given")
    if int(n_steps) != n_steps or n_steps < 2:
        raise DataError(f"n_steps must be an integer >= 2, got {n_steps!r}", str(paths[0]))
    labels = check_names("labels", labels, "[walking, kicking] (one per file)")
    if labels is not None and len(labels) != len(paths):
        raise DataError(f"{len(labels)} labels for {len(paths)} files", str(paths[0]))
    clips = _read_clips(paths, asf)
    skel = clips[0].skeleton
    layout = skel.channel_names
    full = [continuous_radians(clip) for clip in clips]
    c = len(layout)
    stacked = np.concatenate(full, axis=0)  # (sum F, C)
    root = skel.channel_joint == 0
    moving = np.ptp(stacked, axis=0) > tolerance
    dropped = _dropped_channels(skel, drop_joints, clips[0].path)
    keep = ~root & ~dropped & (moving | keep_constant)
    if not keep.any():
        raise DataError("no channel moves in these files (all constant or root)", clips[0].path)
    fill = np.where(root, 0.0, stacked.mean(axis=0))  # (C,)
    values, durations = [], []
    for clip, f in zip(clips, full):
        times = np.arange(clip.n_frames) * clip.frame_time
        grid = uniform_grid(0.0, times[-1], n_steps)
        values.append(resample_linear_at(f[:, keep], times, grid))  # (T, D)
        durations.append(clip.duration)
    limits = _kept_limits(skel, keep)
    scale = scale_to_metres if scale_to_metres is not None else skel.scale_to_metres
    pose = _skeleton_pose(skel, keep, fill, scale)
    return Demonstrations(
        name=name or str(paths[0]),
        values=np.stack(values),  # (N, T, D)
        dt=float(np.mean(durations)) / (n_steps - 1),
        joint_names=[layout[i] for i in np.flatnonzero(keep)],
        labels=list(labels) if labels is not None else [Path(p).stem for p in paths],
        sources=[f"mocap:{clip.path}" for clip in clips],
        joint_limits=limits,
        pose=pose,
        meta={
            "durations": durations,
            "frame_times": [clip.frame_time for clip in clips],
            "n_channels": c,
            "dropped_constant": [layout[i] for i in np.flatnonzero(~root & ~moving)],
            "dropped_joints": list(drop_joints or []),
            "paths": [str(p) for p in paths],
        },
    )
