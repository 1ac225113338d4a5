"""Rerun recordings that compare methods (VAE-DMP, AE-DMP, DMP, ...) with the ground truth.

A recording is written to an ``.rrd`` file without a viewer; it carries a default blueprint so
that it opens ready to compare. Rerun is imported inside the functions (it costs ~0.7 s), so this
module is light. Everything logged is in original units: radians, metres, seconds.

Timelines: ``step`` (sequence, 0..T-1) and ``time`` (duration, seconds = step * dt).

Entity paths of :func:`write_recording` (``<m>`` a method's slug, ``ground_truth`` for the data,
``<d>`` a demonstration ``d<index>``, ``<j>`` a joint name's slug):

==================================  ==========================================================
``/pose/<m>/<d>``                   static Transform3D: the demonstration's place in its view
``/pose/<m>/<d>/points``            Points3D per step: the J points of the pose (FK of x)
``/pose/<m>/<d>/bones``             LineStrips3D per step: one 2-point strip per bone
``/pose/<m>/<d>/ee_path``           static LineStrips3D: the tool path (KR5 only)
``/optimal/<d>``                    static LineStrips3D: the straight start-goal line (KR5 only)
``/latent/<m>/<d>/trajectory``      static LineStrips2D/3D: the generated z (first 2 or 3 dims)
``/latent/<m>/<d>/demo``            static LineStrips2D/3D: the encoded demonstration (if given)
``/latent/<m>/<d>/now``             Points2D/3D per step: the current z
``/joints/<j>/<d>/<m>``             Scalars per step: the joint angle (radians)
``/error/<m>/<d>``                  Scalars per step: squared error against the ground truth,
                                    averaged over joints (radians^2)
``/error/<m>/mean``                 Scalars per step: the same averaged over the logged demos
``/meta``                           static TextDocument (markdown) + AnyValues (run id, hash...)
==================================  ==========================================================

Colours are fixed: one per method (:func:`method_color`) and one per movement class
(:data:`CLASS_PALETTE`, by the class's index in ``Demonstrations.classes``).

Experiment recordings (:func:`write_switching_recording`, :func:`write_goal_change_recording`,
:func:`write_latent_grid_recording`) take plain numpy arrays and have their own blueprints.

Shapes: N demonstrations, T steps, D joints, Z latent dims, J pose points, M methods.
"""

from __future__ import annotations

import json
import re
import uuid
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.errors import ConfigError, DataError

if TYPE_CHECKING:
    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel

Color = tuple[int, int, int]

GROUND_TRUTH = "ground truth"
#: fixed colours of the methods the platform knows (slug -> RGB)
METHOD_COLORS: dict[str, Color] = {
    "ground_truth": (200, 200, 200),  # light grey: visible on the dark background
    "vae-dmp": (31, 119, 180),
    "ae-dmp": (255, 127, 14),
    "ae-dmp_twin": (255, 187, 120),  # light orange: the AE-DMP twin (VAE-DMP without noise)
    "dmp": (44, 160, 44),
    "joint-dmp": (44, 160, 44),
    "vae": (148, 103, 189),
    "vae-dmp_single": (23, 190, 207),
    "optimal": (0, 0, 0),
}
#: display names of the model families (``MovementModel.family``)
FAMILY_NAMES: dict[str, str] = {
    "vae_dmp": "VAE-DMP",
    "vae_dmp_single": "VAE-DMP single",
    "ae_dmp": "AE-DMP",
    "ae_dmp_twin": "AE-DMP twin",
    "vae": "VAE",
    "joint_dmp": "DMP",
}
#: colours given, in order, to methods with other names
EXTRA_METHOD_COLORS: list[Color] = [
    (214, 39, 40),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (127, 127, 127),
]
#: movement-class colours, indexed by the class's position in ``Demonstrations.classes``
CLASS_PALETTE: list[Color] = [
    (228, 26, 28),
    (55, 126, 184),
    (77, 175, 74),
    (152, 78, 163),
    (255, 127, 0),
    (166, 86, 40),
    (247, 129, 191),
    (153, 153, 153),
    (255, 217, 47),
    (0, 139, 139),
]
BLUEPRINTS = ("compare", "none")
#: poses of several demonstrations in one view are spread sideways along this axis (per up-axis),
#: so that the default camera sees them in a row rather than receding into the distance
_SPREAD_AXIS = {"y": np.array([1.0, 0.0, 0.0]), "z": np.array([0.0, 1.0, 0.0])}


def slug(name: str) -> str:
    """An entity-path-safe version of a name: letters, digits, ``-`` and ``_``, lower case."""
    s = re.sub(r"[^0-9a-zA-Z_-]+", "_", str(name).strip()).strip("_").lower()
    return s or "unnamed"


def method_color(name: str, order: int = 0) -> Color:
    """The fixed colour of a method (by its slug or family), else the ``order``-th extra colour."""
    return METHOD_COLORS.get(
        slug(FAMILY_NAMES.get(name, name)), EXTRA_METHOD_COLORS[order % len(EXTRA_METHOD_COLORS)]
    )


def class_color(index: int) -> Color:
    """The colour of movement class number ``index``."""
    return CLASS_PALETTE[index % len(CLASS_PALETTE)]


@dataclass
class MethodTrack:
    """What one method produced for the demonstrations of a data set, in original units.

    Attributes:
        name: display name ("VAE-DMP"); its slug names the entities.
        x: (N, T, D) generated (or reconstructed) joint trajectories, radians.
        z: (N, T, Z) latent trajectories, or None (no latent space to show).
        color: RGB, or None for :func:`method_color`.
        z_demo: (N, T, Z) the demonstrations encoded by the same model (drawn beside z), or None.
    """

    name: str
    x: np.ndarray
    z: np.ndarray | None = None
    color: Color | None = None
    z_demo: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.x = np.asarray(self.x, dtype=np.float64)
        if self.x.ndim != 3:
            raise DataError(
                f"track {self.name!r}: x must be (N, T, D), got {self.x.shape}", "recording"
            )
        if not np.all(np.isfinite(self.x)):
            raise DataError(f"track {self.name!r}: x contains NaN/inf values", "recording")
        for key in ("z", "z_demo"):
            v = getattr(self, key)
            if v is None:
                continue
            v = np.asarray(v, dtype=np.float64)
            if v.ndim != 3 or v.shape[:2] != self.x.shape[:2] or v.shape[2] < 1:
                raise DataError(
                    f"track {self.name!r}: {key} must be (N, T, Z) with (N, T) = {self.x.shape[:2]}, "
                    f"got {v.shape}",
                    "recording",
                )
            setattr(self, key, v)
        if self.z is not None and self.z_demo is not None and self.z.shape != self.z_demo.shape:
            raise DataError(f"track {self.name!r}: z and z_demo differ in shape", "recording")
        if self.color is not None:
            c = tuple(int(v) for v in self.color)
            if len(c) != 3 or not all(0 <= v <= 255 for v in c):
                raise ConfigError("color", self.color, "an (r, g, b) triple of 0..255 integers")
            self.color = c  # type: ignore[assignment]


# ---------------------------------------------------------------------------------------------
# low-level helpers (rerun imported lazily)


def _rr():
    import rerun as rr

    return rr


def _open(path: str | Path, application_id: str, blueprint: Any | None):
    """A recording stream that writes to ``path`` (created with its parent folder)."""
    rr = _rr()
    path = Path(path)
    if path.suffix != ".rrd":
        raise ConfigError("path", str(path), "a file name ending in .rrd")
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr.RecordingStream(application_id, recording_id=str(uuid.uuid4()))
    rec.save(path, default_blueprint=blueprint)
    return rec, path


def _close(rec) -> None:
    rec.flush()
    rec.disconnect()


def _times(n_steps: int, dt: float) -> list:
    rr = _rr()
    steps = np.arange(n_steps)
    return [rr.TimeColumn("step", sequence=steps), rr.TimeColumn("time", duration=steps * dt)]


def _send_points3d(rec, entity: str, pts: np.ndarray, times: list) -> None:
    """pts: (T, J, 3) -> Points3D per step."""
    rr = _rr()
    t, j, _ = pts.shape
    cols = rr.Points3D.columns(positions=pts.reshape(t * j, 3)).partition([j] * t)
    rec.send_columns(entity, indexes=times, columns=cols)


def _send_bones(rec, entity: str, pts: np.ndarray, bones: Sequence[tuple[int, int]], times) -> None:
    """pts: (T, J, 3) -> LineStrips3D per step, one 2-point strip per bone."""
    rr = _rr()
    if not bones:
        return
    b = np.asarray(bones, dtype=np.int64)  # (B, 2)
    strips = pts[:, b]  # (T, B, 2, 3)
    t, nb = strips.shape[:2]
    cols = rr.LineStrips3D.columns(strips=strips.reshape(t * nb, 2, 3)).partition([nb] * t)
    rec.send_columns(entity, indexes=times, columns=cols)


def _send_scalars(rec, entity: str, values: np.ndarray, times: list) -> None:
    """values: (T,) -> Scalars per step."""
    rr = _rr()
    rec.send_columns(entity, indexes=times, columns=rr.Scalars.columns(scalars=values))


def _series_style(rec, entity: str, name: str, color: Color, width: float = 2.0) -> None:
    rr = _rr()
    rec.log(entity, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)


def _send_latent(rec, base: str, z: np.ndarray, color: Color, times: list, z_demo=None) -> None:
    """z: (T, Z) -> static trajectory, optional encoded demonstration, per-step current point.

    Z = 1 is drawn against time (x = step * 1/T); Z = 2 in 2D; Z >= 3 its first 3 dims in 3D.
    """
    rr = _rr()
    zz = _latent_coords(z)  # (T, 2|3)
    strips, points = (
        (rr.LineStrips2D, rr.Points2D) if zz.shape[1] == 2 else (rr.LineStrips3D, rr.Points3D)
    )
    rec.log(f"{base}/trajectory", strips([zz], colors=[color], radii=[0.01]), static=True)
    if z_demo is not None:
        zd = _latent_coords(z_demo)
        faded = tuple(int(0.5 * c + 0.5 * 255) for c in color)
        rec.log(f"{base}/demo", strips([zd], colors=[faded], radii=[0.006]), static=True)
    rec.log(f"{base}/now", points.from_fields(colors=[color], radii=[0.04]), static=True)
    cols = points.columns(positions=zz)
    rec.send_columns(f"{base}/now", indexes=times, columns=cols)


def _latent_coords(z: np.ndarray) -> np.ndarray:
    """(T, Z) -> (T, 2) or (T, 3): the first components; Z = 1 against normalised time."""
    z = np.asarray(z, dtype=np.float64)
    if z.shape[1] == 1:
        return np.stack([np.linspace(0.0, 1.0, z.shape[0]), z[:, 0]], axis=1)
    return z[:, : min(3, z.shape[1])]


def _log_meta(rec, metadata: Mapping[str, Any]) -> None:
    """Static /meta: a markdown document and the scalar fields as AnyValues."""
    rr = _rr()
    lines = ["# Recording metadata", ""]
    flat: dict[str, Any] = {}
    for k, v in metadata.items():
        if isinstance(v, (dict, list, tuple)):
            text = json.dumps(v, indent=2, sort_keys=True, default=str)
            lines += [f"## {k}", "", "```json", text, "```", ""]
            flat[k] = json.dumps(v, sort_keys=True, default=str)
        else:
            lines.append(f"- **{k}**: `{v}`")
            flat[k] = v if isinstance(v, (int, float, bool, str)) else str(v)
    rec.log("/meta", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
    if flat:
        rec.log("/meta", rr.AnyValues(**flat), static=True)


def _up_axis(pose: dict | None) -> str:
    return "z" if pose is not None and pose.get("kind") == "kr5" else "y"


def _view_coordinates(rec, pose: dict | None) -> None:
    rr = _rr()
    coords = (
        rr.ViewCoordinates.RIGHT_HAND_Z_UP
        if _up_axis(pose) == "z"
        else rr.ViewCoordinates.RIGHT_HAND_Y_UP
    )
    rec.log("/", coords, static=True)


def _resolve_joints(names: list[str], joints, gt: np.ndarray, default_n: int = 4) -> list[int]:
    """Joint indices to show: names or indices, or the ``default_n`` most varying in ``gt``."""
    if joints is None:
        var = gt.reshape(-1, gt.shape[-1]).var(0)  # (D,)
        return sorted(np.argsort(-var)[: min(default_n, len(names))].tolist())
    out = []
    for j in joints:
        if isinstance(j, (int, np.integer)):
            if not 0 <= int(j) < len(names):
                raise ConfigError("joints", j, f"a joint index in 0..{len(names) - 1}")
            out.append(int(j))
        elif str(j) in names:
            out.append(names.index(str(j)))
        else:
            raise ConfigError("joints", j, f"one of the joint names {names}")
    return out


# ---------------------------------------------------------------------------------------------
# the comparison recording


def write_recording(
    path: str | Path,
    demos: Demonstrations,
    tracks: Sequence[MethodTrack],
    *,
    indices: Sequence[int] | None = None,
    joints: Sequence[str | int] | None = None,
    metadata: Mapping[str, Any] | None = None,
    blueprint: str = "compare",
    application_id: str = "vaedmp",
    demo_ids: Sequence[int] | None = None,
    spacing: float | None = None,
    classes: Sequence[str] | None = None,
) -> Path:
    """Write a recording comparing each method's output with the ground truth (``demos``).

    Args:
        path: the ``.rrd`` file to write (its folder is created).
        demos: the ground truth; ``values`` (N, T, D) radians, its ``pose`` spec draws the poses.
        tracks: one :class:`MethodTrack` per method, each x (N, T, D) aligned with ``demos``.
        indices: which demonstrations to log (default all).
        joints: joint names or indices shown in the blueprint's time series (all joints are
            logged); default the 4 with the largest variance.
        metadata: static metadata (config, MLflow run id, ...); the data set's name and
            ``content_hash()`` are added.
        blueprint: ``"compare"`` (pose views in a row, latent views, joints and error) or
            ``"none"`` (rerun's automatic layout).
        application_id: rerun application id.
        demo_ids: the numbers used in the entity names ``d<id>`` of the N demonstrations
            (default 0..N-1; pass the original indices when ``demos`` is a subset).
        spacing: distance in metres between the poses of two demonstrations in one view
            (default: 1.5 x the pose's extent, 0 for the KR5 so that its paths overlay).
        classes: the movement classes whose order gives the class colours (default
            ``demos.classes``; pass the full set's classes when ``demos`` is a subset).

    Returns:
        The path written.
    """
    from vaedmp.data import pose as pose_mod

    if blueprint not in BLUEPRINTS:
        raise ConfigError("blueprint", blueprint, f"one of {list(BLUEPRINTS)}")
    n, t, d = demos.values.shape
    names = [slug(tr.name) for tr in tracks]
    if slug(GROUND_TRUTH) in names or len(set(names)) != len(names):
        raise ConfigError(
            "tracks", [tr.name for tr in tracks], "distinct names other than 'ground truth'"
        )
    for tr in tracks:
        if tr.x.shape != (n, t, d):
            raise DataError(
                f"track {tr.name!r}: x has shape {tr.x.shape}, the demonstrations {(n, t, d)}",
                "recording",
            )
    idx = list(range(n)) if indices is None else [int(i) for i in indices]
    if not idx or any(not 0 <= i < n for i in idx):
        raise ConfigError(
            "indices", indices, f"a non-empty list of demonstration indices in 0..{n - 1}"
        )
    ids = list(range(n)) if demo_ids is None else [int(i) for i in demo_ids]
    if len(ids) != n:
        raise ConfigError("demo_ids", demo_ids, f"{n} numbers, one per demonstration")
    jsel = _resolve_joints(demos.joint_names, joints, demos.values[idx])

    gt = MethodTrack(GROUND_TRUTH, demos.values, color=METHOD_COLORS["ground_truth"])
    all_tracks = [gt, *tracks]
    colors = [tr.color or method_color(tr.name, k) for k, tr in enumerate(tracks)]
    colors = [gt.color, *colors]
    slugs = [slug(tr.name) for tr in all_tracks]
    pose = demos.pose
    kind = None if pose is None else pose.get("kind")
    dnames = [f"d{ids[i]}" for i in idx]

    bp = None
    if blueprint == "compare":
        bp = compare_blueprint(
            [tr.name for tr in all_tracks],
            latent={tr.name: _latent_coords(tr.z[0]).shape[1] for tr in tracks if tr.z is not None},
            joints=[demos.joint_names[j] for j in jsel],
            demo=dnames[0],
            with_pose=pose is not None,
            with_optimal=kind == "kr5",
        )
    rec, path = _open(path, application_id, bp)
    try:
        times = _times(t, demos.dt)
        meta = {"data_set": demos.name, "data_hash": demos.content_hash(), "dt": demos.dt}
        meta["methods"] = [tr.name for tr in tracks]
        meta["demonstrations"] = {
            dn: f"{demos.labels[i]} ({demos.sources[i]})" for dn, i in zip(dnames, idx)
        }
        meta.update(metadata or {})
        _log_meta(rec, meta)
        classes = list(demos.classes if classes is None else classes)
        missing = sorted(set(demos.labels) - set(classes))
        if missing:
            raise ConfigError("classes", classes, f"a list naming every label, also {missing}")
        class_of = [classes.index(c) for c in demos.labels]

        # poses
        if pose is not None:
            _view_coordinates(rec, pose)
            bones = pose_mod.bones(pose)
            gt_pts = {i: pose_mod.joint_positions(pose, demos.values[i]) for i in idx}  # (T, J, 3)
            if spacing is None:
                ext = np.ptp(np.concatenate(list(gt_pts.values())).reshape(-1, 3), axis=0).max()
                spacing = 0.0 if kind == "kr5" else 1.5 * float(ext)
            axis = _SPREAD_AXIS[_up_axis(pose)]
            for tr, s, c in zip(all_tracks, slugs, colors):
                for k, (i, dn) in enumerate(zip(idx, dnames)):
                    base = f"/pose/{s}/{dn}"
                    pts = gt_pts[i] if tr is gt else pose_mod.joint_positions(pose, tr.x[i])
                    rec.log(base, _rr().Transform3D(translation=axis * spacing * k), static=True)
                    rec.log(
                        f"{base}/points",
                        _rr().Points3D.from_fields(colors=[c], radii=[0.02]),
                        static=True,
                    )
                    rec.log(
                        f"{base}/bones",
                        _rr().LineStrips3D.from_fields(colors=[c], radii=[0.012]),
                        static=True,
                    )
                    _send_points3d(rec, f"{base}/points", pts, times)
                    _send_bones(rec, f"{base}/bones", pts, bones, times)
                    if kind == "kr5":
                        rec.log(
                            f"{base}/ee_path",
                            _rr().LineStrips3D([pts[:, -1]], colors=[c], radii=[0.006]),
                            static=True,
                        )
            if kind == "kr5":
                for k, (i, dn) in enumerate(zip(idx, dnames)):
                    ee = gt_pts[i][:, -1]  # (T, 3)
                    rec.log(
                        f"/optimal/{dn}",
                        _rr().Transform3D(translation=axis * spacing * k),
                        static=True,
                    )
                    rec.log(
                        f"/optimal/{dn}/line",
                        _rr().LineStrips3D(
                            [ee[[0, -1]]], colors=[METHOD_COLORS["optimal"]], radii=[0.004]
                        ),
                        static=True,
                    )

        # latent trajectories, coloured by movement class
        for tr, s in zip(tracks, slugs[1:]):
            if tr.z is None:
                continue
            for i, dn in zip(idx, dnames):
                zd = None if tr.z_demo is None else tr.z_demo[i]
                _send_latent(rec, f"/latent/{s}/{dn}", tr.z[i], class_color(class_of[i]), times, zd)

        # joint angles (all joints) and the per-step error
        jslugs = [slug(j) for j in demos.joint_names]
        for tr, s, c in zip(all_tracks, slugs, colors):
            for i, dn in zip(idx, dnames):
                for j, js in enumerate(jslugs):
                    e = f"/joints/{js}/{dn}/{s}"
                    _series_style(rec, e, tr.name, c)
                    _send_scalars(rec, e, tr.x[i, :, j], times)
        for tr, s, c in zip(tracks, slugs[1:], colors[1:]):
            err = ((tr.x[idx] - demos.values[idx]) ** 2).mean(-1)  # (n, T)
            for k, dn in enumerate(dnames):
                _series_style(rec, f"/error/{s}/{dn}", f"{tr.name} {dn}", c, 1.0)
                _send_scalars(rec, f"/error/{s}/{dn}", err[k], times)
            _series_style(rec, f"/error/{s}/mean", tr.name, c, 2.5)
            _send_scalars(rec, f"/error/{s}/mean", err.mean(0), times)
    finally:
        _close(rec)
    return path


def compare_blueprint(
    methods: Sequence[str],
    *,
    latent: Mapping[str, int] | None = None,
    joints: Sequence[str] = (),
    demo: str = "d0",
    with_pose: bool = True,
    with_optimal: bool = False,
):
    """The default blueprint: the methods' pose views in a row (ground truth first), below them
    the latent views (``latent``: method name -> 2 or 3 dims shown), the time series of the chosen joints (for demonstration ``demo``) and the
    mean per-step error. Panels are collapsed so the recording opens ready to compare."""
    import rerun.blueprint as rrb

    rows = []
    if with_pose:
        views = []
        for m in methods:
            contents = [f"/pose/{slug(m)}/**"] + (["/optimal/**"] if with_optimal else [])
            views.append(rrb.Spatial3DView(name=m, origin="/", contents=contents))
        rows.append(rrb.Horizontal(*views))
    bottom = []
    for m, dims in (latent or {}).items():
        view = rrb.Spatial2DView if dims == 2 else rrb.Spatial3DView
        bottom.append(view(name=f"latent {m}", origin=f"/latent/{slug(m)}"))
    if joints:
        # no legends in the small joint plots: the error plot's legend names the colours
        series = [
            rrb.TimeSeriesView(
                name=f"{j} ({demo})",
                origin=f"/joints/{slug(j)}/{demo}",
                plot_legend=rrb.PlotLegend(visible=False),
            )
            for j in joints
        ]
        bottom.append(rrb.Grid(*series) if len(series) > 1 else series[0])
    if len(methods) > 1:
        # query expressions only support a trailing /**: name each method's entity
        bottom.append(
            rrb.TimeSeriesView(
                name="error (rad^2)",
                origin="/error",
                contents=[f"/error/{slug(m)}/mean" for m in methods[1:]],
            )
        )
    if bottom:
        rows.append(rrb.Horizontal(*bottom))
    root = rrb.Vertical(*rows, row_shares=[3, 2][: len(rows)]) if len(rows) > 1 else rows[0]
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="time"),
    )


def _model_dtype(model) -> Any:
    import torch

    for p in model.parameters():
        return p.dtype
    for b in model.buffers():
        if b.is_floating_point():
            return b.dtype
    return torch.float32


def is_joint_space(model: MovementModel) -> bool:
    """True for the joint-space DMP: its "latent" z is x itself, not worth a latent view."""
    family = str(getattr(model, "family", "")).lower().replace("-", "_")
    return family in {"dmp", "joint_dmp", "jointdmp"}


def model_track(model: MovementModel, demos: Demonstrations, name: str) -> MethodTrack:
    """Run one model on ``demos`` (normalised in, original units out) and make its track.

    Models with dynamics are rolled out with :meth:`MovementModel.generate` (what a robot would
    execute); the plain VAE (``has_dynamics`` False) reconstructs and encodes frame by frame.
    """
    import torch

    dtype = _model_dtype(model)
    x = torch.as_tensor(demos.normalised(), dtype=dtype)  # (N, T, D)
    was_training = model.training
    model.eval()
    try:
        with torch.no_grad():
            if model.has_dynamics:
                roll = model.generate(x)
                x_hat, z = roll.x, roll.z  # (N, T, D), (N, T, Z)
            else:
                x_hat = model.reconstruct(x)
                z = model.encode(x)
            joint = is_joint_space(model)
            z_demo = None if joint or not model.has_dynamics else model.encode(x)
    finally:
        model.train(was_training)
    x_orig = demos.to_original(x_hat.detach().cpu().double().numpy())
    z_np = None if joint else z.detach().cpu().double().numpy()
    zd = None if z_demo is None else z_demo.detach().cpu().double().numpy()
    return MethodTrack(name, x_orig, z_np, z_demo=zd)


def record_models(
    path: str | Path,
    demos: Demonstrations,
    models: Mapping[str, MovementModel],
    *,
    metadata: Mapping[str, Any] | None = None,
    indices: Sequence[int] | None = None,
    joints: Sequence[str | int] | None = None,
    application_id: str = "vaedmp",
) -> Path:
    """Run each model on the demonstrations and write the comparison recording.

    Args:
        path: the ``.rrd`` file.
        demos: the ground truth (original units); the models see ``demos.normalised()``.
        models: display name -> model, in the order of the pose views (a family name such as
            ``"vae_dmp"`` is shown as its display name, "VAE-DMP").
        metadata: static metadata (config, run ids, ...).
        indices: which demonstrations to run and log (default all).
        joints: joints shown in the blueprint's time series (see :func:`write_recording`).
        application_id: rerun application id.
    """
    if not models:
        raise ConfigError("models", {}, "at least one model")
    idx = list(range(demos.n_demos)) if indices is None else [int(i) for i in indices]
    if not idx or any(not 0 <= i < demos.n_demos for i in idx):
        raise ConfigError("indices", indices, f"demonstration indices in 0..{demos.n_demos - 1}")
    sub = demos.subset(idx)
    tracks = [model_track(m, sub, FAMILY_NAMES.get(name, name)) for name, m in models.items()]
    return write_recording(
        path,
        sub,
        tracks,
        joints=joints,
        metadata=metadata,
        application_id=application_id,
        demo_ids=idx,
        classes=demos.classes,
    )


# ---------------------------------------------------------------------------------------------
# experiment recordings


def _check(name: str, a, shape: tuple[int | None, ...]) -> np.ndarray:
    """``a`` as float64 with the given shape (None = any size); a DataError names the argument."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"{name} must have shape {want}, got {a.shape}", "recording")
    if not np.all(np.isfinite(a)):
        raise DataError(f"{name} contains NaN/inf values", "recording")
    return a


def _panels(root):
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline="time"),
    )


def write_switching_recording(
    path: str | Path,
    *,
    x_switch: np.ndarray,
    z_switch: np.ndarray,
    x_refs: Mapping[str, np.ndarray],
    z_refs: Mapping[str, np.ndarray] | None = None,
    eta: np.ndarray | None = None,
    dt: float,
    joint_names: Sequence[str],
    pose: dict[str, Any] | None = None,
    joints: Sequence[str | int] | None = None,
    switch_window: tuple[int, int] | None = None,
    metadata: Mapping[str, Any] | None = None,
    application_id: str = "vaedmp",
) -> Path:
    """A movement-switching recording (eq. 23): the switched movement beside the references.

    Entities: ``/pose/switched``, ``/pose/<ref>`` (points, bones per step), ``/latent/switched``,
    ``/latent/<ref>`` (trajectory + current point), ``/joints/<j>/{switched,<ref>}``,
    ``/eta/<ref>`` (the blending weights), ``/meta``.

    Args:
        path: the ``.rrd`` file.
        x_switch: (T, D) the switched movement, radians.
        z_switch: (T, Z) its latent trajectory.
        x_refs: movement name -> (T, D) the reference movements (A, B), radians, in switch order.
        z_refs: movement name -> (T, Z) their latent trajectories, or None.
        eta: (T, M) blending weight of each reference per step (M = len(x_refs)), or None.
        dt: seconds a step.
        joint_names: D names.
        pose: the data set's pose spec (draws poses), or None.
        joints: joints shown in the blueprint (names or indices; default the 2 most varying).
        switch_window: (first, last) step of the switch, stored in /meta and shown as a marker.
        metadata: static metadata.
        application_id: rerun application id.
    """
    from vaedmp.data import pose as pose_mod

    x_switch = _check("x_switch", x_switch, (None, None))
    t, d = x_switch.shape
    z_switch = _check("z_switch", z_switch, (t, None))
    if not x_refs:
        raise ConfigError("x_refs", {}, "at least one reference movement")
    refs = {str(k): _check(f"x_refs[{k!r}]", v, (t, d)) for k, v in x_refs.items()}
    zrefs = {str(k): _check(f"z_refs[{k!r}]", v, z_switch.shape) for k, v in (z_refs or {}).items()}
    if eta is not None:
        eta = _check("eta", eta, (t, len(refs)))
    if len(joint_names) != d:
        raise DataError(f"{len(joint_names)} joint names for D = {d}", "recording")
    names = [str(j) for j in joint_names]
    jsel = _resolve_joints(names, joints, np.stack(list(refs.values())), default_n=2)
    movements = {"switched": x_switch, **refs}
    colors = {"switched": METHOD_COLORS["vae-dmp"]}
    colors.update({k: class_color(i) for i, k in enumerate(refs)})
    slugs = {k: slug(k) for k in movements}
    if "switched" in [slugs[k] for k in refs]:
        raise ConfigError("x_refs", list(refs), "reference names other than 'switched'")

    import rerun.blueprint as rrb

    dims = _latent_coords(z_switch).shape[1]
    rows = []
    if pose is not None:
        rows.append(
            rrb.Horizontal(
                *[
                    rrb.Spatial3DView(name=k, origin="/", contents=f"/pose/{slugs[k]}/**")
                    for k in movements
                ]
            )
        )
    latent_view = (rrb.Spatial2DView if dims == 2 else rrb.Spatial3DView)(
        name="latent", origin="/latent"
    )
    series = [rrb.TimeSeriesView(name=names[j], origin=f"/joints/{slug(names[j])}") for j in jsel]
    bottom = [latent_view, *series]
    if eta is not None:
        bottom.append(rrb.TimeSeriesView(name="eta", origin="/eta"))
    rows.append(rrb.Horizontal(*bottom))
    root = rrb.Vertical(*rows, row_shares=[3, 2]) if len(rows) > 1 else rows[0]

    rr = _rr()
    rec, path = _open(path, application_id, _panels(root))
    try:
        times = _times(t, dt)
        meta = {"experiment": "switching", "dt": dt, "references": list(refs)}
        if switch_window is not None:
            meta["switch_window"] = [int(switch_window[0]), int(switch_window[1])]
        meta.update(metadata or {})
        _log_meta(rec, meta)
        if pose is not None:
            _view_coordinates(rec, pose)
            bones = pose_mod.bones(pose)
            for k, x in movements.items():
                pts = pose_mod.joint_positions(pose, x)  # (T, J, 3)
                base = f"/pose/{slugs[k]}"
                rec.log(
                    f"{base}/points",
                    rr.Points3D.from_fields(colors=[colors[k]], radii=[0.02]),
                    static=True,
                )
                rec.log(
                    f"{base}/bones",
                    rr.LineStrips3D.from_fields(colors=[colors[k]], radii=[0.012]),
                    static=True,
                )
                _send_points3d(rec, f"{base}/points", pts, times)
                _send_bones(rec, f"{base}/bones", pts, bones, times)
        _send_latent(rec, "/latent/switched", z_switch, colors["switched"], times)
        for k, z in zrefs.items():
            _send_latent(rec, f"/latent/{slugs[k]}", z, colors[k], times)
        for j, name in enumerate(names):
            for k, x in movements.items():
                e = f"/joints/{slug(name)}/{slugs[k]}"
                _series_style(rec, e, k, colors[k], 2.5 if k == "switched" else 1.5)
                _send_scalars(rec, e, x[:, j], times)
        if eta is not None:
            for m, k in enumerate(refs):
                _series_style(rec, f"/eta/{slugs[k]}", f"eta {k}", colors[k])
                _send_scalars(rec, f"/eta/{slugs[k]}", eta[:, m], times)
    finally:
        _close(rec)
    return path


def write_goal_change_recording(
    path: str | Path,
    *,
    methods: Mapping[str, np.ndarray],
    optimal: np.ndarray,
    dt: float,
    demos: np.ndarray | None = None,
    goal: np.ndarray | None = None,
    joint_limits: np.ndarray | None = None,
    joint_names: Sequence[str] | None = None,
    metadata: Mapping[str, Any] | None = None,
    application_id: str = "vaedmp",
) -> Path:
    """A KR5 goal-changing recording (sec. III-B, Fig. 12): each method's arm and tool path
    beside the optimal straight line, the demonstrations' tool paths, the joint angles with the
    joint limits, and each method's distance from the optimal path per step.

    Entities: ``/robot/<m>/{points,bones}`` per step, ``/robot/<m>/ee_path`` (static),
    ``/optimal/line``, ``/optimal/ee_path``, ``/goal``, ``/demos/d<i>``, ``/joints/<q>/<m>``,
    ``/joints/<q>/{lower,upper}``, ``/deviation/<m>`` (metres), ``/meta``.

    Args:
        path: the ``.rrd`` file.
        methods: name -> (T, 6) joint trajectory (radians) sent to the new goal.
        optimal: (T, 6) the optimal (straight-line) joint trajectory to that goal.
        dt: seconds a step.
        demos: (N, T, 6) the demonstrations' joint trajectories (their tool paths are drawn), or None.
        goal: (3,) the new goal position (metres); default the optimal path's end.
        joint_limits: (6, 2) lower/upper limits in radians (drawn on the joint plots), or None.
        joint_names: 6 names (default q1..q6).
        metadata: static metadata.
        application_id: rerun application id.
    """
    from vaedmp.data import pose as pose_mod

    kr5 = {"kind": "kr5"}
    optimal = _check("optimal", optimal, (None, 6))
    t = optimal.shape[0]
    if not methods:
        raise ConfigError("methods", {}, "at least one method's joint trajectory")
    traj = {str(k): _check(f"methods[{k!r}]", v, (t, 6)) for k, v in methods.items()}
    demo_q = None if demos is None else _check("demos", demos, (None, t, 6))
    lim = None if joint_limits is None else _check("joint_limits", joint_limits, (6, 2))
    names = (
        [f"q{i + 1}" for i in range(6)] if joint_names is None else [str(j) for j in joint_names]
    )
    if len(names) != 6:
        raise DataError(f"{len(names)} joint names for the KR5's 6 joints", "recording")
    slugs = {k: slug(k) for k in traj}
    if "optimal" in slugs.values() or len(set(slugs.values())) != len(slugs):
        raise ConfigError("methods", list(traj), "distinct method names other than 'optimal'")
    colors = {k: method_color(k, i) for i, k in enumerate(traj)}
    opt_pts = pose_mod.joint_positions(kr5, optimal)  # (T, 7, 3)
    goal = opt_pts[-1, -1] if goal is None else _check("goal", goal, (3,))

    import rerun.blueprint as rrb

    ocontents = ["/optimal/**", "/goal", "/demos/**"]
    views = [
        rrb.Spatial3DView(name=k, origin="/", contents=[f"/robot/{slugs[k]}/**", *ocontents])
        for k in traj
    ]
    series = [rrb.TimeSeriesView(name=n, origin=f"/joints/{slug(n)}") for n in names]
    root = rrb.Vertical(
        rrb.Horizontal(*views),
        rrb.Horizontal(
            rrb.Grid(*series),
            rrb.TimeSeriesView(name="distance from the optimal path (m)", origin="/deviation"),
        ),
        row_shares=[3, 2],
    )
    rr = _rr()
    rec, path = _open(path, application_id, _panels(root))
    try:
        times = _times(t, dt)
        meta = {
            "experiment": "goal_changing",
            "dt": dt,
            "goal": np.asarray(goal).tolist(),
            "methods": list(traj),
        }
        meta.update(metadata or {})
        _log_meta(rec, meta)
        _view_coordinates(rec, kr5)
        bones = pose_mod.bones(kr5)
        opt_c = METHOD_COLORS["optimal"]
        ee_opt = opt_pts[:, -1]  # (T, 3)
        rec.log(
            "/optimal/line",
            rr.LineStrips3D([ee_opt[[0, -1]]], colors=[opt_c], radii=[0.004]),
            static=True,
        )
        rec.log("/optimal/ee_path", rr.Points3D(ee_opt, colors=[opt_c], radii=[0.006]), static=True)
        rec.log("/goal", rr.Points3D([goal], colors=[(220, 20, 60)], radii=[0.03]), static=True)
        if demo_q is not None:
            for i, q in enumerate(demo_q):
                ee = pose_mod.joint_positions(kr5, q)[:, -1]
                rec.log(
                    f"/demos/d{i}",
                    rr.LineStrips3D([ee], colors=[(170, 170, 170)], radii=[0.004]),
                    static=True,
                )
        for k, q in traj.items():
            pts = pose_mod.joint_positions(kr5, q)  # (T, 7, 3)
            base = f"/robot/{slugs[k]}"
            rec.log(
                f"{base}/points",
                rr.Points3D.from_fields(colors=[colors[k]], radii=[0.025]),
                static=True,
            )
            rec.log(
                f"{base}/bones",
                rr.LineStrips3D.from_fields(colors=[colors[k]], radii=[0.015]),
                static=True,
            )
            _send_points3d(rec, f"{base}/points", pts, times)
            _send_bones(rec, f"{base}/bones", pts, bones, times)
            rec.log(
                f"{base}/ee_path",
                rr.LineStrips3D([pts[:, -1]], colors=[colors[k]], radii=[0.006]),
                static=True,
            )
            dev = np.linalg.norm(pts[:, -1] - ee_opt, axis=-1)  # (T,) metres
            _series_style(rec, f"/deviation/{slugs[k]}", k, colors[k])
            _send_scalars(rec, f"/deviation/{slugs[k]}", dev, times)
        for j, n in enumerate(names):
            js = slug(n)
            _series_style(rec, f"/joints/{js}/optimal", "optimal", opt_c)
            _send_scalars(rec, f"/joints/{js}/optimal", optimal[:, j], times)
            for k, q in traj.items():
                _series_style(rec, f"/joints/{js}/{slugs[k]}", k, colors[k])
                _send_scalars(rec, f"/joints/{js}/{slugs[k]}", q[:, j], times)
            if lim is not None:
                for side, col in (("lower", 0), ("upper", 1)):
                    e = f"/joints/{js}/{side}"
                    _series_style(rec, e, f"{side} limit", (200, 0, 0), 1.0)
                    _send_scalars(rec, e, np.full(t, lim[j, col]), times)
    finally:
        _close(rec)
    return path


def write_latent_grid_recording(
    path: str | Path,
    *,
    grid_z: np.ndarray,
    postures: np.ndarray,
    density: np.ndarray,
    pose: dict[str, Any],
    z_demos: np.ndarray | None = None,
    labels: Sequence[str] | None = None,
    classes: Sequence[str] | None = None,
    spacing: float = 1.0,
    metadata: Mapping[str, Any] | None = None,
    application_id: str = "vaedmp",
) -> Path:
    """Decoded postures on a grid in a 2D latent space with their prior density (Fig. 9).

    Each posture is drawn at its grid cell (``z * spacing`` on the ground plane), coloured by
    its density under the prior N(0, I) (dark = unlikely); a 2D latent view shows the grid
    points (same colours) and the demonstrations' latent trajectories in class colours.

    Entities (all static): ``/postures/points``, ``/postures/bones``, ``/latent/grid``
    (Points2D, density as AnyValues), ``/latent/demos/d<i>``, ``/meta``.

    Args:
        path: the ``.rrd`` file.
        grid_z: (M, 2) latent grid points (or (G1, G2, 2), flattened).
        postures: (M, D) decoded joint values, radians (or (G1, G2, D)).
        density: (M,) prior density of each grid point (or (G1, G2)).
        pose: the data set's pose spec.
        z_demos: (N, T, 2) the demonstrations' latent trajectories, or None.
        labels: N movement types of ``z_demos`` (class colours), or None.
        classes: the class order for the colours (default the sorted labels).
        spacing: metres between two postures one latent unit apart.
        metadata: static metadata.
        application_id: rerun application id.
    """
    from vaedmp.data import pose as pose_mod

    gz = np.asarray(grid_z, dtype=np.float64)
    gz = _check("grid_z", gz.reshape(-1, gz.shape[-1]) if gz.ndim == 3 else gz, (None, 2))
    m = gz.shape[0]
    post = np.asarray(postures, dtype=np.float64)
    post = _check("postures", post.reshape(m, -1) if post.ndim == 3 else post, (m, None))
    dens = _check("density", np.asarray(density, dtype=np.float64).reshape(-1), (m,))
    if not (np.isfinite(spacing) and spacing > 0):
        raise ConfigError("spacing", spacing, "a positive number of metres")
    zd = None if z_demos is None else _check("z_demos", z_demos, (None, None, 2))
    if zd is not None and labels is not None and len(labels) != zd.shape[0]:
        raise DataError(f"{len(labels)} labels for {zd.shape[0]} latent trajectories", "recording")
    lab = [str(c) for c in labels] if labels is not None else None
    cls = list(classes) if classes is not None else sorted(set(lab or []))

    import rerun.blueprint as rrb

    root = rrb.Horizontal(
        rrb.Spatial3DView(name="postures on the latent grid", origin="/", contents="/postures/**"),
        rrb.Spatial2DView(name="latent grid and prior density", origin="/latent"),
        column_shares=[3, 2],
    )
    rr = _rr()
    bp = rrb.Blueprint(
        root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed")
    )
    rec, path = _open(path, application_id, bp)
    try:
        meta = {"experiment": "latent_grid", "grid_points": m, "spacing": spacing}
        meta.update(metadata or {})
        _log_meta(rec, meta)
        _view_coordinates(rec, pose)
        pts = pose_mod.joint_positions(pose, post)  # (M, J, 3)
        up = _up_axis(pose)
        # the ground plane: x and the spread axis (z for y-up poses, y for z-up poses)
        plane = np.zeros((m, 3))
        plane[:, 0] = gz[:, 0] * spacing
        plane[:, 2 if up == "y" else 1] = gz[:, 1] * spacing
        placed = (
            pts - pts[:, :1] + plane[:, None]
        )  # (M, J, 3): each posture's first point at its cell
        rel = dens / dens.max() if dens.max() > 0 else dens
        shade = (40 + 215 * rel).astype(np.uint8)  # (M,)
        colors = np.stack([shade, (shade * 0.6).astype(np.uint8), 255 - shade], axis=1)  # (M, 3)
        j = pts.shape[1]
        rec.log(
            "/postures/points",
            rr.Points3D(placed.reshape(-1, 3), colors=np.repeat(colors, j, axis=0), radii=[0.015]),
            static=True,
        )
        b = np.asarray(pose_mod.bones(pose), dtype=np.int64)
        if len(b):
            strips = placed[:, b].reshape(-1, 2, 3)  # (M * B, 2, 3)
            rec.log(
                "/postures/bones",
                rr.LineStrips3D(strips, colors=np.repeat(colors, len(b), axis=0), radii=[0.01]),
                static=True,
            )
        rec.log("/latent/grid", rr.Points2D(gz, colors=colors, radii=[0.05]), static=True)
        rec.log("/latent/grid", rr.AnyValues(density=dens), static=True)
        if zd is not None:
            for i, z in enumerate(zd):
                c = (
                    class_color(cls.index(lab[i]))
                    if lab is not None and lab[i] in cls
                    else (0, 0, 0)
                )
                rec.log(
                    f"/latent/demos/d{i}",
                    rr.LineStrips2D([z], colors=[c], radii=[0.02]),
                    static=True,
                )
    finally:
        _close(rec)
    return path
