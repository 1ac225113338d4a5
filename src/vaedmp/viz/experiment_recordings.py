"""Rerun recordings of the experiments: movement switching, goal changing, the latent grid.

They take plain numpy arrays in original units (radians, metres, seconds) and have their own
blueprints; the low-level logging is :mod:`vaedmp.viz.rerun_io`, the colours
:mod:`vaedmp.viz.style`.

Shapes: T steps, D joints, Z latent dims, M references or grid points, N demonstrations.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.errors import ConfigError, DataError
from vaedmp.viz import rerun_io as rio
from vaedmp.viz.compare import resolve_joints
from vaedmp.viz.style import METHOD_COLORS, class_color, method_color, slug

# ---------------------------------------------------------------------------------------------
# switching


def _switching_blueprint(slugs: Mapping[str, str], with_pose: bool, dims: int, names, jsel, eta):
    import rerun.blueprint as rrb

    rows = []
    if with_pose:
        views = [
            rrb.Spatial3DView(name=k, origin="/", contents=f"/pose/{s}/**")
            for k, s in slugs.items()
        ]
        rows.append(rrb.Horizontal(*views))
    latent_view = (rrb.Spatial2DView if dims == 2 else rrb.Spatial3DView)(
        name="latent", origin="/latent"
    )
    series = [rrb.TimeSeriesView(name=names[j], origin=f"/joints/{slug(names[j])}") for j in jsel]
    bottom = [latent_view, *series]
    if eta is not None:
        bottom.append(rrb.TimeSeriesView(name="eta", origin="/eta"))
    rows.append(rrb.Horizontal(*bottom))
    root = rrb.Vertical(*rows, row_shares=[3, 2]) if len(rows) > 1 else rows[0]
    return rio.panels_blueprint(root)


def _log_switching_series(rec, movements, zs, eta, names, slugs, colors, times) -> None:
    """Latent trajectories, every joint's angle and the blending weights of the references."""
    for k, z in zs.items():
        rio.send_latent(rec, f"/latent/{slugs[k]}", z, colors[k], times)
    for j, name in enumerate(names):
        for k, x in movements.items():
            e = f"/joints/{slug(name)}/{slugs[k]}"
            rio.series_style(rec, e, k, colors[k], 2.5 if k == "switched" else 1.5)
            rio.send_scalars(rec, e, x[:, j], times)
    refs = [k for k in movements if k != "switched"]
    for m, k in enumerate(refs if eta is not None else []):
        rio.series_style(rec, f"/eta/{slugs[k]}", f"eta {k}", colors[k])
        rio.send_scalars(rec, f"/eta/{slugs[k]}", eta[:, m], times)


def _switching_inputs(x_switch, z_switch, x_refs, z_refs, eta, joint_names):
    """The checked arrays of :func:`write_switching_recording` and the joint names as strings."""
    x_switch = rio.check_array("x_switch", x_switch, (None, None))
    t, d = x_switch.shape
    z_switch = rio.check_array("z_switch", z_switch, (t, None))
    if not x_refs:
        raise ConfigError("x_refs", {}, "at least one reference movement")
    refs = {str(k): rio.check_array(f"x_refs[{k!r}]", v, (t, d)) for k, v in x_refs.items()}
    zrefs = {
        str(k): rio.check_array(f"z_refs[{k!r}]", v, z_switch.shape)
        for k, v in (z_refs or {}).items()
    }
    if eta is not None:
        eta = rio.check_array("eta", eta, (t, len(refs)))
    if len(joint_names) != d:
        raise DataError(f"{len(joint_names)} joint names for D = {d}", "recording")
    return x_switch, z_switch, refs, zrefs, eta, [str(j) for j in joint_names]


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

    Returns:
        The path written.
    """
    from vaedmp.data import pose as pose_mod

    x_switch, z_switch, refs, zrefs, eta, names = _switching_inputs(
        x_switch, z_switch, x_refs, z_refs, eta, joint_names
    )
    jsel = resolve_joints(names, joints, np.stack(list(refs.values())), default_n=2)
    movements = {"switched": x_switch, **refs}
    colors = {"switched": METHOD_COLORS["vae-dmp"]}
    colors.update({k: class_color(i) for i, k in enumerate(refs)})
    slugs = {k: slug(k) for k in movements}
    if "switched" in [slugs[k] for k in refs]:
        raise ConfigError("x_refs", list(refs), "reference names other than 'switched'")
    dims = rio.latent_coords(z_switch).shape[1]
    bp = _switching_blueprint(slugs, pose is not None, dims, names, jsel, eta)
    rec, path = rio.open_recording(path, application_id, bp)
    try:
        times = rio.timelines(x_switch.shape[0], dt)
        meta = {"experiment": "switching", "dt": dt, "references": list(refs)}
        if switch_window is not None:
            meta["switch_window"] = [int(switch_window[0]), int(switch_window[1])]
        meta.update(metadata or {})
        rio.log_meta(rec, meta)
        if pose is not None:
            rio.view_coordinates(rec, pose)
            bones = pose_mod.bones(pose)
            for k, x in movements.items():
                pts = pose_mod.joint_positions(pose, x)  # (T, J, 3)
                rio.log_skeleton(rec, f"/pose/{slugs[k]}", pts, bones, colors[k], times)
        zs = {"switched": z_switch, **zrefs}
        _log_switching_series(rec, movements, zs, eta, names, slugs, colors, times)
    finally:
        rio.close_recording(rec)
    return path


# ---------------------------------------------------------------------------------------------
# goal changing


def _goal_blueprint(slugs: Mapping[str, str], names: Sequence[str]):
    import rerun.blueprint as rrb

    ocontents = ["/optimal/**", "/goal", "/demos/**"]
    views = [
        rrb.Spatial3DView(name=k, origin="/", contents=[f"/robot/{s}/**", *ocontents])
        for k, s in slugs.items()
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
    return rio.panels_blueprint(root)


def _log_goal_scene(rec, ee_opt: np.ndarray, goal: np.ndarray, demo_q: np.ndarray | None) -> None:
    """The optimal straight line and tool path, the goal and the demonstrations' tool paths."""
    from vaedmp.data import pose as pose_mod

    r = rio.rr()
    opt_c = METHOD_COLORS["optimal"]
    line = r.LineStrips3D([ee_opt[[0, -1]]], colors=[opt_c], radii=[0.004])
    rec.log("/optimal/line", line, static=True)
    rec.log("/optimal/ee_path", r.Points3D(ee_opt, colors=[opt_c], radii=[0.006]), static=True)
    rec.log("/goal", r.Points3D([goal], colors=[(220, 20, 60)], radii=[0.03]), static=True)
    for i, q in enumerate([] if demo_q is None else demo_q):
        ee = pose_mod.joint_positions({"kind": "kr5"}, q)[:, -1]
        line = r.LineStrips3D([ee], colors=[(170, 170, 170)], radii=[0.004])
        rec.log(f"/demos/d{i}", line, static=True)


def _log_goal_robots(rec, traj, slugs, colors, ee_opt: np.ndarray, times) -> None:
    """Each method's arm per step, its tool path and its distance from the optimal tool path."""
    from vaedmp.data import pose as pose_mod

    kr5 = {"kind": "kr5"}
    bones = pose_mod.bones(kr5)
    for k, q in traj.items():
        pts = pose_mod.joint_positions(kr5, q)  # (T, 7, 3)
        base = f"/robot/{slugs[k]}"
        rio.log_skeleton(rec, base, pts, bones, colors[k], times, radii=(0.025, 0.015))
        line = rio.rr().LineStrips3D([pts[:, -1]], colors=[colors[k]], radii=[0.006])
        rec.log(f"{base}/ee_path", line, static=True)
        dev = np.linalg.norm(pts[:, -1] - ee_opt, axis=-1)  # (T,) metres
        rio.series_style(rec, f"/deviation/{slugs[k]}", k, colors[k])
        rio.send_scalars(rec, f"/deviation/{slugs[k]}", dev, times)


def _log_goal_joints(rec, names, optimal, traj, slugs, colors, lim, times) -> None:
    """Per joint: the optimal angle, each method's angle and the joint limits."""
    t = optimal.shape[0]
    for j, n in enumerate(names):
        js = slug(n)
        rio.series_style(rec, f"/joints/{js}/optimal", "optimal", METHOD_COLORS["optimal"])
        rio.send_scalars(rec, f"/joints/{js}/optimal", optimal[:, j], times)
        for k, q in traj.items():
            rio.series_style(rec, f"/joints/{js}/{slugs[k]}", k, colors[k])
            rio.send_scalars(rec, f"/joints/{js}/{slugs[k]}", q[:, j], times)
        if lim is not None:
            for side, col in (("lower", 0), ("upper", 1)):
                e = f"/joints/{js}/{side}"
                rio.series_style(rec, e, f"{side} limit", (200, 0, 0), 1.0)
                rio.send_scalars(rec, e, np.full(t, lim[j, col]), times)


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
    """A KR5 goal-changing recording (sec. III-B, Fig. 12): each method beside the optimal path.

    Each method's arm and tool path is drawn beside the optimal straight line, with the
    demonstrations' tool paths, the joint angles with the joint limits, and each method's
    distance from the optimal path per step.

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

    Returns:
        The path written.
    """
    from vaedmp.data import pose as pose_mod

    kr5 = {"kind": "kr5"}
    optimal = rio.check_array("optimal", optimal, (None, 6))
    t = optimal.shape[0]
    if not methods:
        raise ConfigError("methods", {}, "at least one method's joint trajectory")
    traj = {str(k): rio.check_array(f"methods[{k!r}]", v, (t, 6)) for k, v in methods.items()}
    demo_q = None if demos is None else rio.check_array("demos", demos, (None, t, 6))
    lim = None if joint_limits is None else rio.check_array("joint_limits", joint_limits, (6, 2))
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
    goal = opt_pts[-1, -1] if goal is None else rio.check_array("goal", goal, (3,))
    rec, path = rio.open_recording(path, application_id, _goal_blueprint(slugs, names))
    try:
        times = rio.timelines(t, dt)
        meta = {"experiment": "goal_changing", "dt": dt, "goal": np.asarray(goal).tolist()}
        meta["methods"] = list(traj)
        meta.update(metadata or {})
        rio.log_meta(rec, meta)
        rio.view_coordinates(rec, kr5)
        ee_opt = opt_pts[:, -1]  # (T, 3)
        _log_goal_scene(rec, ee_opt, goal, demo_q)
        _log_goal_robots(rec, traj, slugs, colors, ee_opt, times)
        _log_goal_joints(rec, names, optimal, traj, slugs, colors, lim, times)
    finally:
        rio.close_recording(rec)
    return path


# ---------------------------------------------------------------------------------------------
# the latent grid


def _grid_blueprint():
    import rerun.blueprint as rrb

    root = rrb.Horizontal(
        rrb.Spatial3DView(name="postures on the latent grid", origin="/", contents="/postures/**"),
        rrb.Spatial2DView(name="latent grid and prior density", origin="/latent"),
        column_shares=[3, 2],
    )
    return rrb.Blueprint(
        root, rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed")
    )


def _grid_colors(dens: np.ndarray) -> np.ndarray:
    """(M,) prior density -> (M, 3) RGB: dark blue for unlikely, light orange for likely."""
    rel = dens / dens.max() if dens.max() > 0 else dens
    shade = (40 + 215 * rel).astype(np.uint8)  # (M,)
    return np.stack([shade, (shade * 0.6).astype(np.uint8), 255 - shade], axis=1)


def _log_grid_postures(rec, pose, gz, post, colors, spacing) -> None:
    """Each decoded posture with its first point at its grid cell on the ground plane."""
    from vaedmp.data import pose as pose_mod

    r = rio.rr()
    m = gz.shape[0]
    pts = pose_mod.joint_positions(pose, post)  # (M, J, 3)
    # the ground plane: x and the spread axis (z for y-up poses, y for z-up poses)
    plane = np.zeros((m, 3))
    plane[:, 0] = gz[:, 0] * spacing
    plane[:, 2 if rio.up_axis(pose) == "y" else 1] = gz[:, 1] * spacing
    placed = pts - pts[:, :1] + plane[:, None]  # (M, J, 3)
    points = r.Points3D(
        placed.reshape(-1, 3), colors=np.repeat(colors, pts.shape[1], axis=0), radii=[0.015]
    )
    rec.log("/postures/points", points, static=True)
    b = np.asarray(pose_mod.bones(pose), dtype=np.int64)
    if len(b):
        strips = placed[:, b].reshape(-1, 2, 3)  # (M * B, 2, 3)
        lines = r.LineStrips3D(strips, colors=np.repeat(colors, len(b), axis=0), radii=[0.01])
        rec.log("/postures/bones", lines, static=True)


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

    Returns:
        The path written.
    """
    gz = np.asarray(grid_z, dtype=np.float64)
    gz = rio.check_array("grid_z", gz.reshape(-1, gz.shape[-1]) if gz.ndim == 3 else gz, (None, 2))
    m = gz.shape[0]
    post = np.asarray(postures, dtype=np.float64)
    post = rio.check_array("postures", post.reshape(m, -1) if post.ndim == 3 else post, (m, None))
    dens = rio.check_array("density", np.asarray(density, dtype=np.float64).reshape(-1), (m,))
    if not (np.isfinite(spacing) and spacing > 0):
        raise ConfigError("spacing", spacing, "a positive number of metres")
    zd = None if z_demos is None else rio.check_array("z_demos", z_demos, (None, None, 2))
    if zd is not None and labels is not None and len(labels) != zd.shape[0]:
        raise DataError(f"{len(labels)} labels for {zd.shape[0]} latent trajectories", "recording")
    lab = [str(c) for c in labels] if labels is not None else None
    cls = list(classes) if classes is not None else sorted(set(lab or []))
    rec, path = rio.open_recording(path, application_id, _grid_blueprint())
    try:
        r = rio.rr()
        meta = {"experiment": "latent_grid", "grid_points": m, "spacing": spacing}
        meta.update(metadata or {})
        rio.log_meta(rec, meta)
        rio.view_coordinates(rec, pose)
        colors = _grid_colors(dens)  # (M, 3)
        _log_grid_postures(rec, pose, gz, post, colors, spacing)
        rec.log("/latent/grid", r.Points2D(gz, colors=colors, radii=[0.05]), static=True)
        rec.log("/latent/grid", r.AnyValues(density=dens), static=True)
        for i, z in enumerate([] if zd is None else zd):
            known = lab is not None and lab[i] in cls
            c = class_color(cls.index(lab[i])) if known else (0, 0, 0)
            rec.log(
                f"/latent/demos/d{i}", r.LineStrips2D([z], colors=[c], radii=[0.02]), static=True
            )
    finally:
        rio.close_recording(rec)
    return path
