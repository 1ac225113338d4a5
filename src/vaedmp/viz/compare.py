"""Rerun recordings that compare methods (VAE-DMP, AE-DMP, DMP, ...) with the ground truth.

A recording is written to an ``.rrd`` file without a viewer; it carries a default blueprint so
that it opens ready to compare. Everything logged is in original units: radians, metres,
seconds. Timelines: ``step`` (sequence, 0..T-1) and ``time`` (duration, seconds = step * dt).

Entity paths of :func:`write_recording` (``<m>`` a method's slug, ``ground_truth`` for the data,
``<d>`` a demonstration ``d<index>``, ``<j>`` a joint name's slug):

==================================  ==========================================================
``/pose/<m>/<d>``                   static Transform3D: the demonstration's place in its view,
                                    AnyValues: method, demonstration, movement type, source
``/pose/<m>/<d>/points``            Points3D per step: the J points of the pose (FK of x),
                                    labelled "<method> <d> <movement type>"
``/pose/<m>/<d>/bones``             LineStrips3D per step: one 2-point strip per bone
``/pose/<m>/<d>/ee_path``           static LineStrips3D: the tool path (KR5 only)
``/optimal/<d>``                    static LineStrips3D: the straight start-goal line (KR5 only)
``/latent/<m>/<d>/trajectory``      static LineStrips2D/3D: the generated z (first 2 or 3 dims)
``/latent/<m>/<d>/demo``            static LineStrips2D/3D: the encoded demonstration (if given)
``/latent/<m>/<d>/now``             Points2D/3D per step: the current z
``/joints/<j>/<d>/<m>``             Scalars per step: the joint angle (radians), every joint
                                    of every logged demonstration
``/error/<m>/<d>``                  Scalars per step: squared error against the ground truth,
                                    averaged over joints (radians^2)
``/error/<m>/mean``                 Scalars per step: the same averaged over the logged demos
``/meta``                           static TextDocument (markdown) + AnyValues (run id, hash...)
==================================  ==========================================================

Colours come from :mod:`vaedmp.viz.style`: one per method, one per movement class. The
default blueprint is :func:`vaedmp.viz.compare_layout.compare_blueprint`.

Shapes: N demonstrations, T steps, D joints, Z latent dims, J pose points, M methods.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.data.demos import most_moving_joints
from vaedmp.errors import ConfigError, DataError
from vaedmp.viz import rerun_io as rio
from vaedmp.viz.compare_layout import compare_blueprint, pose_bounds, pose_layout
from vaedmp.viz.style import (
    FAMILY_NAMES,
    GROUND_TRUTH,
    METHOD_COLORS,
    Color,
    class_color,
    method_color,
    slug,
)

if TYPE_CHECKING:
    from vaedmp.data.demos import Demonstrations
    from vaedmp.models.base import MovementModel

BLUEPRINTS = ("compare", "none")
__all__ = ["MethodTrack", "compare_blueprint", "record_models", "record_runs", "write_recording"]


@dataclass
class MethodTrack:
    """What one method produced for the demonstrations of a data set, in original units.

    Attributes:
        name: display name ("VAE-DMP"); its slug names the entities.
        x: (N, T, D) generated (or reconstructed) joint trajectories, radians.
        z: (N, T, Z) latent trajectories, or None (no latent space to show).
        color: RGB, or None for :func:`~vaedmp.viz.style.method_color`.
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


def resolve_joints(names: list[str], joints, values: np.ndarray, default_n: int = 4) -> list[int]:
    """Joint indices to show: names or indices, else the ``default_n`` most moving in ``values``.

    Args:
        names: the D joint names.
        joints: names or indices, or None for the most moving joints (in index order).
        values: (..., D) the values that decide which joints move most.
        default_n: how many joints when ``joints`` is None.
    """
    if joints is None:
        return sorted(most_moving_joints(values, min(default_n, len(names))))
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


def _check_tracks(demos: Demonstrations, tracks: Sequence[MethodTrack]) -> None:
    names = [slug(tr.name) for tr in tracks]
    if slug(GROUND_TRUTH) in names or len(set(names)) != len(names):
        raise ConfigError(
            "tracks", [tr.name for tr in tracks], "distinct names other than 'ground truth'"
        )
    shape = demos.values.shape
    for tr in tracks:
        if tr.x.shape != shape:
            raise DataError(
                f"track {tr.name!r}: x has shape {tr.x.shape}, the demonstrations {shape}",
                "recording",
            )


def _selection(n: int, indices: Sequence[int] | None, key: str = "indices") -> list[int]:
    """The demonstrations selected by ``indices`` (default all N); ``key`` names the option.

    An index given twice is refused: both copies would be logged to the same ``d<i>`` entities,
    two rows per step on one timeline.
    """
    idx = list(range(n)) if indices is None else [int(i) for i in indices]
    if not idx or any(not 0 <= i < n for i in idx) or len(set(idx)) != len(idx):
        shown = indices if key == "indices" else ",".join(map(str, idx))
        raise ConfigError(
            key, shown, f"a non-empty list of distinct demonstration indices in 0..{n - 1}"
        )
    return idx


def _class_indices(demos: Demonstrations, classes: Sequence[str] | None) -> list[int]:
    """The class number (colour) of each demonstration."""
    classes = list(demos.classes if classes is None else classes)
    missing = sorted(set(demos.labels) - set(classes))
    if missing:
        raise ConfigError("classes", classes, f"a list naming every label, also {missing}")
    return [classes.index(c) for c in demos.labels]


def _compare_meta(demos, tracks, idx, dnames) -> dict[str, Any]:
    """The data set's name, hash and step, the methods and the logged demonstrations."""
    meta = {"data_set": demos.name, "data_hash": demos.content_hash(), "dt": demos.dt}
    meta["methods"] = [tr.name for tr in tracks]
    meta["demonstrations"] = {
        dn: f"{demos.labels[i]} ({demos.sources[i]})" for dn, i in zip(dnames, idx)
    }
    return meta


def _log_poses(rec, demos, tracks, colors, idx, dnames, spacing, times) -> None:
    """Every track's labelled pose per demonstration, spread sideways; the KR5's paths."""
    from vaedmp.data import pose as pose_mod

    r = rio.rr()
    pose = demos.pose
    kr5 = pose.get("kind") == "kr5"
    rio.view_coordinates(rec, pose)
    bones = pose_mod.bones(pose)
    gt_pts, offsets = pose_layout(demos, idx, spacing)
    for n_track, (tr, c) in enumerate(zip(tracks, colors)):
        for i, dn, off in zip(idx, dnames, offsets):
            base = f"/pose/{slug(tr.name)}/{dn}"
            pts = gt_pts[i] if n_track == 0 else pose_mod.joint_positions(pose, tr.x[i])
            rec.log(base, r.Transform3D(translation=off), static=True)
            about = {"method": tr.name, "demonstration": dn, "movement": demos.labels[i]}
            rec.log(base, r.AnyValues(**about, source=demos.sources[i]), static=True)
            label = f"{tr.name} {dn} {demos.labels[i]}"
            rio.log_skeleton(rec, base, pts, bones, c, times, label=label)
            if kr5:
                line = r.LineStrips3D([pts[:, -1]], colors=[c], radii=[0.006])
                rec.log(f"{base}/ee_path", line, static=True)
    if kr5:
        for i, dn, off in zip(idx, dnames, offsets):
            ee = gt_pts[i][:, -1]  # (T, 3)
            rec.log(f"/optimal/{dn}", r.Transform3D(translation=off), static=True)
            line = r.LineStrips3D([ee[[0, -1]]], colors=[METHOD_COLORS["optimal"]], radii=[0.004])
            rec.log(f"/optimal/{dn}/line", line, static=True)


def _log_series(rec, demos, tracks, colors, idx, dnames, class_of, times) -> None:
    """Latent trajectories (class colours), all joint angles and the per-step error."""
    slugs = [slug(tr.name) for tr in tracks]
    for tr, s in zip(tracks[1:], slugs[1:]):
        if tr.z is None:
            continue
        for i, dn in zip(idx, dnames):
            zd = None if tr.z_demo is None else tr.z_demo[i]
            rio.send_latent(rec, f"/latent/{s}/{dn}", tr.z[i], class_color(class_of[i]), times, zd)
    jslugs = [slug(j) for j in demos.joint_names]
    for tr, s, c in zip(tracks, slugs, colors):
        for i, dn in zip(idx, dnames):
            for j, js in enumerate(jslugs):
                e = f"/joints/{js}/{dn}/{s}"
                rio.series_style(rec, e, tr.name, c)
                rio.send_scalars(rec, e, tr.x[i, :, j], times)
    for tr, s, c in zip(tracks[1:], slugs[1:], colors[1:]):
        err = ((tr.x[idx] - demos.values[idx]) ** 2).mean(-1)  # (n, T)
        for k, dn in enumerate(dnames):
            rio.series_style(rec, f"/error/{s}/{dn}", f"{tr.name} {dn}", c, 1.0)
            rio.send_scalars(rec, f"/error/{s}/{dn}", err[k], times)
        rio.series_style(rec, f"/error/{s}/mean", tr.name, c, 2.5)
        rio.send_scalars(rec, f"/error/{s}/mean", err.mean(0), times)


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
        blueprint: ``"compare"`` (pose views side by side and overlaid on the ground truth,
            cameras framing the skeletons, latent views, joints per demonstration, error,
            metadata) or ``"none"`` (rerun's automatic layout).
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
    if blueprint not in BLUEPRINTS:
        raise ConfigError("blueprint", blueprint, f"one of {list(BLUEPRINTS)}")
    _check_tracks(demos, tracks)
    idx = _selection(demos.n_demos, indices)
    ids = list(range(demos.n_demos)) if demo_ids is None else [int(i) for i in demo_ids]
    if len(ids) != demos.n_demos:
        raise ConfigError("demo_ids", demo_ids, f"{demos.n_demos} numbers, one per demonstration")
    jsel = resolve_joints(demos.joint_names, joints, demos.values[idx])
    gt = MethodTrack(GROUND_TRUTH, demos.values, color=METHOD_COLORS["ground_truth"])
    all_tracks = [gt, *tracks]
    colors = [gt.color, *[tr.color or method_color(tr.name, k) for k, tr in enumerate(tracks)]]
    class_of = _class_indices(demos, classes)  # before the file is opened: no partial .rrd
    pose = demos.pose
    dnames = [f"d{ids[i]}" for i in idx]
    bp = None
    if blueprint == "compare":
        eye = None
        if pose is not None:
            lo, hi = pose_bounds(*pose_layout(demos, idx, spacing), idx)
            eye = rio.eye_controls(lo, hi, rio.up_axis(pose))
        bp = compare_blueprint(
            [tr.name for tr in all_tracks],
            latent={
                tr.name: rio.latent_coords(tr.z[0]).shape[1] for tr in tracks if tr.z is not None
            },
            joints=[demos.joint_names[j] for j in jsel],
            demos={dn: f"{demos.labels[i]} ({demos.sources[i]})" for dn, i in zip(dnames, idx)},
            with_pose=pose is not None,
            with_optimal=pose is not None and pose.get("kind") == "kr5",
            eye=eye,
        )
    rec, path = rio.open_recording(path, application_id, bp)
    try:
        times = rio.timelines(demos.n_steps, demos.dt)
        rio.log_meta(rec, {**_compare_meta(demos, tracks, idx, dnames), **(metadata or {})})
        if pose is not None:
            _log_poses(rec, demos, all_tracks, colors, idx, dnames, spacing, times)
        _log_series(rec, demos, all_tracks, colors, idx, dnames, class_of, times)
    finally:
        rio.close_recording(rec)
    return path


# ---------------------------------------------------------------------------------------------
# models and runs


def model_track(model: MovementModel, demos: Demonstrations, name: str) -> MethodTrack:
    """Run one model on ``demos`` (normalised in, original units out) and make its track.

    Models with dynamics are rolled out with :meth:`MovementModel.generate` (what a robot would
    execute); the plain VAE (``has_dynamics`` False) reconstructs and encodes frame by frame. A
    joint-space model has no latent view.
    """
    from vaedmp.models.base import predict

    p = predict(model, demos)
    return MethodTrack(name, p.executed, p.z, z_demo=p.z_demo)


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

    Returns:
        The path written.
    """
    if not models:
        raise ConfigError("models", {}, "at least one model")
    idx = _selection(demos.n_demos, indices)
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


def _config_dict(config: object) -> object:
    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        return dataclasses.asdict(config)
    return config


def _check_distinct_runs(runs: Sequence[Any]) -> None:
    """Refuse a run given twice (``--run X --compare X``): its two tracks would be the same."""
    seen: set[str] = set()
    for run in runs:
        if run.run_id in seen:
            raise ConfigError("--compare", run.run_id, "each run once; it is already given")
        seen.add(run.run_id)


def record_runs(
    runs: Sequence[Any],
    output: str | Path,
    *,
    indices: Sequence[int] | None = None,
    joints: Sequence[str] | None = None,
    tracking_uri: str | None = None,
) -> Path:
    """Write a comparison recording of trained runs; the first run's data is the ground truth.

    Every model is run on the ground truth normalised with its *own* run's statistics. Runs
    whose data differ in shape or joint names cannot be compared (ConfigError). The file is
    not verified here (see :func:`vaedmp.viz.rerun_io.verify_rrd`).

    Args:
        runs: objects with ``.model`` (a MovementModel), ``.demos`` (its Demonstrations),
            ``.run_id`` and ``.config`` (a dataclass or a plain mapping), first the reference.
        output: the ``.rrd`` file to write.
        indices: demonstration indices of the first run's data to record (default all).
        joints: joints shown in the blueprint's time series.
        tracking_uri: the MLflow tracking URI the runs came from, stored in the metadata.

    Returns:
        The recording's path.
    """
    if not runs:
        raise ConfigError("--run", None, "at least one MLflow run id")
    rio.check_rrd_path(output, "--output")  # every check before any model runs
    gt = runs[0].demos
    idx = _selection(gt.n_demos, indices, "--demos")
    sub = gt.subset(idx)
    resolve_joints(gt.joint_names, joints, sub.values)
    _check_distinct_runs(runs)
    tracks, used, meta_runs = [], set(), []
    for run in runs:
        d = run.demos
        if (d.n_steps, d.n_dims, d.joint_names) != (gt.n_steps, gt.n_dims, gt.joint_names):
            raise ConfigError(
                "--compare",
                run.run_id,
                f"a run on data with the first run's T = {gt.n_steps}, D = {gt.n_dims} and joint names",
            )
        family = getattr(run.model, "family", "model")
        name = FAMILY_NAMES.get(family, family)
        if slug(name) in used:
            name = f"{name} {run.run_id[:8]}"
        used.add(slug(name))
        tracks.append(model_track(run.model, sub.with_statistics(d.mean, d.scale), name))
        meta_runs.append(
            {
                "method": name,
                "run_id": run.run_id,
                "family": family,
                "data_hash": d.content_hash(),
                "config": _config_dict(run.config),
            }
        )
    # data_hash: the first run's (all its data, as its MLflow run records), not the subset's
    metadata: dict[str, Any] = {"run_id": runs[0].run_id, "runs": meta_runs}
    metadata["data_hash"] = gt.content_hash()
    if tracking_uri:
        metadata["tracking_uri"] = tracking_uri
    return write_recording(
        output, sub, tracks, joints=joints, metadata=metadata, demo_ids=idx, classes=gt.classes
    )
