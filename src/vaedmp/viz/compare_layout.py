"""Where the comparison recording puts its poses, and its default blueprint.

:func:`pose_layout` places the demonstrations of one pose view side by side; the blueprint
(:func:`compare_blueprint`) frames them with its cameras. The entity paths are those of
:mod:`vaedmp.viz.compare`.

Shapes: T steps, J pose points, n logged demonstrations.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from vaedmp.viz import rerun_io as rio
from vaedmp.viz.style import slug

if TYPE_CHECKING:
    from vaedmp.data.demos import Demonstrations


def pose_layout(
    demos: Demonstrations, idx: Sequence[int], spacing: float | None
) -> tuple[dict[int, np.ndarray], list[np.ndarray]]:
    """The ground truth's joint positions and each logged demonstration's offset in its view.

    Args:
        demos: the ground truth, with a pose spec.
        idx: the logged demonstrations.
        spacing: metres between two demonstrations, or None for 1.5 x the pose's extent
            (0 for the KR5, whose paths overlay).

    Returns:
        ``(points, offsets)``: index -> (T, J, 3) positions, and one (3,) offset per ``idx``.
    """
    from vaedmp.data import pose as pose_mod

    pts = {i: pose_mod.joint_positions(demos.pose, demos.values[i]) for i in idx}
    if spacing is None:
        ext = np.ptp(np.concatenate(list(pts.values())).reshape(-1, 3), axis=0).max()
        spacing = 0.0 if demos.pose.get("kind") == "kr5" else 1.5 * float(ext)
    axis = rio.SPREAD_AXIS[rio.up_axis(demos.pose)]
    return pts, [axis * spacing * k for k in range(len(idx))]


def pose_bounds(points: Mapping[int, np.ndarray], offsets: Sequence[np.ndarray], idx):
    """``(lo, hi)``: the box around every logged pose of every step, offsets applied."""
    placed = np.concatenate([points[i].reshape(-1, 3) + off for i, off in zip(idx, offsets)])
    return placed.min(axis=0), placed.max(axis=0)


def _pose_views(methods, with_optimal: bool, eye) -> tuple[list, list]:
    """The side-by-side views (one per method) and the overlays (ground truth + one method)."""
    import rerun.blueprint as rrb

    extra = ["/optimal/**"] if with_optimal else []
    side = [
        rrb.Spatial3DView(
            name=m, origin="/", contents=[f"/pose/{slug(m)}/**", *extra], eye_controls=eye
        )
        for m in methods
    ]
    gt = f"/pose/{slug(methods[0])}/**"
    overlay = [
        rrb.Spatial3DView(
            name=f"{methods[0]} + {m}",
            origin="/",
            contents=[gt, f"/pose/{slug(m)}/**", *extra],
            eye_controls=eye,
        )
        for m in methods[1:]
    ]
    return side, overlay


def _joint_tabs(joints: Sequence[str], demos: Mapping[str, str]):
    """One tab per logged demonstration, each a grid of the chosen joints' plots."""
    import rerun.blueprint as rrb

    tabs = []
    for dn, caption in demos.items():
        series = [
            rrb.TimeSeriesView(
                name=f"{j} ({dn})",
                origin=f"/joints/{slug(j)}/{dn}",
                plot_legend=rrb.PlotLegend(visible=True),
            )
            for j in joints
        ]
        tabs.append(rrb.Grid(*series, name=f"joints {dn}: {caption}"))
    return rrb.Tabs(*tabs, name="joints", active_tab=0)


def compare_blueprint(
    methods: Sequence[str],
    *,
    latent: Mapping[str, int] | None = None,
    joints: Sequence[str] = (),
    demos: Mapping[str, str] | Sequence[str] = ("d0",),
    with_pose: bool = True,
    with_optimal: bool = False,
    eye: Any | None = None,
):
    """The default blueprint of :func:`vaedmp.viz.compare.write_recording`, ready to compare.

    Rows: the methods' pose views side by side (ground truth first); the ground truth overlaid
    with each method; then the latent views (``latent``: method name -> 2 or 3 dims shown), the
    chosen joints' time series in one tab per demonstration, the mean per-step error and the
    metadata text (``/meta``). Every time-series view shows its legend.

    Args:
        methods: display names, the ground truth first.
        latent: method name -> latent dims shown (2 or 3), for the methods with a latent space.
        joints: the joints whose time series are shown.
        demos: the logged demonstrations' entity names (``d<i>``), or a mapping from those to a
            caption (movement type and source) naming their tab.
        with_pose: whether the recording has poses.
        with_optimal: whether the pose views also show ``/optimal`` (KR5).
        eye: the camera of every pose view (:func:`vaedmp.viz.rerun_io.eye_controls`), or
            None for rerun's default.
    """
    import rerun.blueprint as rrb

    demos = demos if isinstance(demos, Mapping) else {d: d for d in demos}
    rows, shares = [], []
    if with_pose:
        side, overlay = _pose_views(methods, with_optimal, eye)
        rows.append(rrb.Horizontal(*side, name="side by side"))
        shares.append(3)
        if overlay:
            rows.append(rrb.Horizontal(*overlay, name="overlaid on the ground truth"))
            shares.append(3)
    bottom = []
    for m, dims in (latent or {}).items():
        view = rrb.Spatial2DView if dims == 2 else rrb.Spatial3DView
        bottom.append(view(name=f"latent {m}", origin=f"/latent/{slug(m)}"))
    if joints and demos:
        bottom.append(_joint_tabs(joints, demos))
    if len(methods) > 1:
        # query expressions only support a trailing /**: name each method's entity
        bottom.append(
            rrb.TimeSeriesView(
                name="error (rad^2)",
                origin="/error",
                contents=[f"/error/{slug(m)}/mean" for m in methods[1:]],
                plot_legend=rrb.PlotLegend(visible=True),
            )
        )
    bottom.append(rrb.TextDocumentView(name="metadata", origin="/meta"))
    rows.append(rrb.Horizontal(*bottom))
    shares.append(2)
    root = rrb.Vertical(*rows, row_shares=shares) if len(rows) > 1 else rows[0]
    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="time"),
    )
