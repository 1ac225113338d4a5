"""The comparison recording explains itself: its default blueprint (read back from the file with
rerun's reader) overlays the ground truth with each method, plots the joints of every logged
demonstration with legends, shows the metadata and frames the skeletons; the poses are labelled
with method, demonstration and movement type."""

from __future__ import annotations

import numpy as np
import pytest

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from test_recording import chunks, column, compare_rrd, deepmimic, entities  # noqa: E402, F401
from vaedmp.data import pose as pose_mod  # noqa: E402
from vaedmp.viz import style as S  # noqa: E402


@pytest.fixture(scope="module")
def recorded(request):
    """test_recording's comparison recording: (path, tracks, indices)."""
    return request.getfixturevalue("compare_rrd")


@pytest.fixture(scope="module")
def clips(request):
    """The DeepMimic data set the recording was made of."""
    return request.getfixturevalue("deepmimic")


def blueprint_views(path) -> dict[str, dict]:
    """The views of the blueprint stored in the file, by name: class, origin, queries, legend
    and camera, read back with rerun's reader."""
    reader = RrdReader(path)
    parts: dict[str, dict] = {}
    for c in reader.stream(store=reader.blueprints()[0]).to_chunks():
        for row in c.to_record_batch().to_pylist():
            parts.setdefault(str(c.entity_path), {}).update(
                {k: v for k, v in row.items() if v is not None}
            )
    views = {}
    for ent, row in parts.items():
        if ent.startswith("/view/") and ent.count("/") == 2:
            eye = parts.get(f"{ent}/EyeControls3D", {})
            views[row["ViewBlueprint:display_name"][0]] = {
                "kind": row["ViewBlueprint:class_identifier"][0],
                "origin": row["ViewBlueprint:space_origin"][0],
                "queries": parts[f"{ent}/ViewContents"]["ViewContents:query"],
                "legend": parts.get(f"{ent}/PlotLegend", {}).get("PlotLegend:visible"),
                "eye": {k.split(":")[1]: v[0] for k, v in eye.items() if k.startswith("Eye")},
            }
    return views


def test_compare_blueprint_queries_only_entities_that_exist(recorded):
    """Rerun query expressions support only a trailing /** wildcard: every view's contents must
    name entity paths the recording really has (a mid-path * matches nothing: an empty view)."""
    path, tracks, idx = recorded
    logged = {str(e) for e in entities(path)}
    views = blueprint_views(path)
    for name, view in views.items():
        for expr in view["queries"]:
            assert "*" not in expr.removesuffix("/**"), f"{name}: {expr}"
            prefix = expr.replace("$origin", view["origin"]).removesuffix("/**").rstrip("/")
            assert any(e == prefix or e.startswith(prefix + "/") for e in logged), (name, expr)
    # 4 side by side, 3 overlays, 2 latent, 4 joints x 3 demonstrations, the error, the metadata
    assert len(views) == 4 + 3 + 2 + 4 * len(idx) + 1 + 1


def test_pose_entities_are_labelled(recorded, clips):
    path, _, idx = recorded
    for method, slug in (("VAE-DMP", "vae-dmp"), ("ground truth", "ground_truth")):
        for i in idx:
            style = column(path, f"/pose/{slug}/d{i}/points", "Points3D:labels", static=True)
            assert style[0][2] == [f"{method} d{i} {clips.labels[i]}"]
            shown = column(path, f"/pose/{slug}/d{i}/points", "Points3D:show_labels", static=True)
            assert shown[0][2] == [True]
    about = {}
    for c in chunks(path, f"/pose/dmp/d{idx[1]}", static=True):
        for row in c.to_record_batch().to_pylist():
            about.update({k: v for k, v in row.items() if v is not None})
    assert about["method"] == ["DMP"] and about["demonstration"] == [f"d{idx[1]}"]
    assert about["movement"] == [clips.labels[idx[1]]] == ["jogging"]
    assert about["source"] == [clips.sources[idx[1]]]


def test_blueprint_overlays_ground_truth_with_each_method(recorded):
    path, tracks, _ = recorded
    views = blueprint_views(path)
    for tr in tracks:
        s = S.slug(tr.name)
        side = views[tr.name]
        assert side["kind"] == "3D" and side["queries"] == [f"/pose/{s}/**"]
        overlay = views[f"ground truth + {tr.name}"]
        assert overlay["kind"] == "3D"
        assert overlay["queries"] == ["/pose/ground_truth/**", f"/pose/{s}/**"]
    assert views["ground truth"]["queries"] == ["/pose/ground_truth/**"]


def test_joint_plots_for_every_demonstration_with_legends(recorded, clips):
    path, tracks, idx = recorded
    views = blueprint_views(path)
    ents = entities(path)
    series = {n: v for n, v in views.items() if v["kind"] == "TimeSeries"}
    assert all(v["legend"] == [True] for v in series.values()), series
    joints = {n.split(" (")[0] for n in series if n != "error (rad^2)"}
    assert len(joints) == 4
    methods = ["ground_truth", *(S.slug(t.name) for t in tracks)]
    for i in idx:
        for j in joints:
            view = series[f"{j} (d{i})"]
            assert view["origin"] == f"/joints/{S.slug(j)}/d{i}"
            # one entity per demonstration and method under the view's origin
            assert {f"{view['origin']}/{m}" for m in methods} <= ents
    # every joint of every logged demonstration is recorded, not only the plotted ones
    assert {f"/joints/{S.slug(j)}/d{i}/dmp" for j in clips.joint_names for i in idx} <= ents


def test_blueprint_shows_the_metadata(recorded):
    path, _, _ = recorded
    view = blueprint_views(path)["metadata"]
    assert view["kind"] == "TextDocument" and view["origin"] == "/meta"
    text = column(path, "/meta", "TextDocument:text", static=True)[0][2][0]
    assert "run123" in text and "data_hash" in text


def test_pose_cameras_frame_the_skeletons(recorded, clips):
    """Every pose view's camera looks at the centre of the logged skeletons and sees every
    joint of every step within 25 degrees of its axis (the view is about 45 degrees high)."""
    path, tracks, idx = recorded
    views = blueprint_views(path)
    placed = []
    for i in idx:
        fk = pose_mod.joint_positions(clips.pose, clips.values[i]).reshape(-1, 3)
        off = column(path, f"/pose/ground_truth/d{i}", "Transform3D:translation", static=True)
        placed.append(fk + np.array(off[0][2][0]))
    pts = np.concatenate(placed)
    centre = (pts.min(0) + pts.max(0)) / 2
    pose_views = [v for v in views.values() if v["kind"] == "3D" and "latent" not in v["origin"]]
    assert len(pose_views) == 7
    for view in pose_views:
        eye = view["eye"]
        np.testing.assert_allclose(eye["look_target"], centre, atol=1e-4)
        assert eye["eye_up"] == [0.0, 1.0, 0.0]
        axis = np.subtract(eye["look_target"], eye["position"])
        to_pts = pts - np.array(eye["position"])
        cos = to_pts @ axis / np.linalg.norm(to_pts, axis=1) / np.linalg.norm(axis)
        angles = np.degrees(np.arccos(np.clip(cos, -1, 1)))
        assert angles.max() < 25.0
        # close enough that the skeletons fill the view: the widest one spans > 10 degrees
        assert angles.max() > 10.0
