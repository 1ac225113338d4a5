"""Recordings read back with rerun's own reader (rerun.chunk.RrdReader): entity paths, the
``step`` and ``time`` timelines, counts and values against the data set's forward kinematics."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from vaedmp.errors import ConfigError, DataError

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

from vaedmp.data import pose as pose_mod  # noqa: E402
from vaedmp.viz import compare as R  # noqa: E402
from vaedmp.viz import experiment_recordings as X  # noqa: E402
from vaedmp.viz import style as S  # noqa: E402

RERUN = Path(sys.executable).parent / "rerun"


# ------------------------------------------------------------------------------- helpers
def chunks(path, entity, static=None):
    stream = RrdReader(path).stream().filter(content=entity, is_static=static)
    return [c for c in stream.to_chunks() if c.entity_path == entity]


def entities(path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream().to_chunks()}


def column(path, entity, component, static=False):
    """Rows of ``component`` at ``entity``, sorted by step, with the step and time columns."""
    rows = []
    for c in chunks(path, entity, static=static):
        rb = c.to_record_batch()
        names = rb.schema.names
        if component not in names:
            continue
        vals = rb.column(component).to_pylist()
        steps = rb.column("step").to_pylist() if "step" in names else [None] * len(vals)
        times = rb.column("time").to_pylist() if "time" in names else [None] * len(vals)
        rows += list(zip(steps, times, vals))
    rows.sort(key=lambda r: (r[0] is None, r[0]))
    return rows


def verify(path):
    proc = subprocess.run([str(RERUN), "rrd", "verify", str(path)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr


@pytest.fixture(scope="module")
def deepmimic():
    from vaedmp.data.deepmimic import load_deepmimic

    return load_deepmimic()


@pytest.fixture(scope="module")
def compare_rrd(deepmimic, tmp_path_factory):
    rng = np.random.default_rng(1)
    d = deepmimic
    n, t, _ = d.values.shape
    tracks = [
        R.MethodTrack(
            "VAE-DMP",
            d.values + 0.05 * rng.standard_normal(d.values.shape),
            rng.normal(size=(n, t, 2)),
        ),
        R.MethodTrack(
            "AE-DMP", d.values + 0.1, rng.normal(size=(n, t, 5)), z_demo=rng.normal(size=(n, t, 5))
        ),
        R.MethodTrack("DMP", d.values - 0.02),
    ]
    path = tmp_path_factory.mktemp("rec") / "compare.rrd"
    idx = [0, 6, 7]
    out = R.write_recording(
        path, d, tracks, indices=idx, metadata={"run_id": "run123", "config": {"latent_dim": 2}}
    )
    return out, tracks, idx


# ------------------------------------------------------------------------------- compare
def test_compare_recording_entities_and_verify(compare_rrd):
    path, tracks, idx = compare_rrd
    verify(path)
    rec = RrdReader(path)
    assert [r.application_id for r in rec.recordings()] == ["vaedmp"]
    assert len(rec.blueprints()) == 1  # the default blueprint travels with the file
    ents = entities(path)
    for m in ("ground_truth", "vae-dmp", "ae-dmp", "dmp"):
        for i in idx:
            assert f"/pose/{m}/d{i}/points" in ents
            assert f"/pose/{m}/d{i}/bones" in ents
    for i in idx:
        assert f"/latent/vae-dmp/d{i}/now" in ents
        assert f"/latent/ae-dmp/d{i}/demo" in ents
    assert not any(e.startswith("/latent/dmp") for e in ents)  # no z -> no latent view
    assert not any(e.startswith("/pose/vae-dmp/d1/") for e in ents)  # not selected
    assert "/error/vae-dmp/mean" in ents and "/error/ground_truth/mean" not in ents
    assert "/meta" in ents


def test_ground_truth_pose_equals_forward_kinematics(compare_rrd, deepmimic):
    path, _, idx = compare_rrd
    i = idx[1]
    fk = pose_mod.joint_positions(deepmimic.pose, deepmimic.values[i])  # (T, J, 3)
    rows = column(path, f"/pose/ground_truth/d{i}/points", "Points3D:positions")
    assert [r[0] for r in rows] == list(range(deepmimic.n_steps))
    for k in (0, 17, deepmimic.n_steps - 1):
        np.testing.assert_allclose(np.array(rows[k][2]), fk[k], atol=1e-6)
    # time timeline = step * dt, in nanoseconds
    times = np.array([r[1].value if hasattr(r[1], "value") else r[1] for r in rows], dtype=float)
    np.testing.assert_allclose(times * 1e-9, np.arange(deepmimic.n_steps) * deepmimic.dt, atol=1e-6)
    bones = column(path, f"/pose/ground_truth/d{i}/bones", "LineStrips3D:strips")
    b = pose_mod.bones(deepmimic.pose)
    assert len(bones) == deepmimic.n_steps and len(bones[5][2]) == len(b)
    np.testing.assert_allclose(np.array(bones[5][2][0]), fk[5][list(b[0])], atol=1e-6)


def test_method_pose_latent_joints_and_error_values(compare_rrd, deepmimic):
    path, tracks, idx = compare_rrd
    vae = tracks[0]
    i = idx[2]
    fk = pose_mod.joint_positions(deepmimic.pose, vae.x[i])
    rows = column(path, f"/pose/vae-dmp/d{i}/points", "Points3D:positions")
    np.testing.assert_allclose(np.array(rows[30][2]), fk[30], atol=1e-5)
    z_rows = column(path, f"/latent/vae-dmp/d{i}/now", "Points2D:positions")
    np.testing.assert_allclose(np.array([r[2][0] for r in z_rows]), vae.z[i], atol=1e-6)
    z3 = column(path, f"/latent/ae-dmp/d{i}/now", "Points3D:positions")
    np.testing.assert_allclose(np.array([r[2][0] for r in z3]), tracks[1].z[i][:, :3], atol=1e-6)
    jname = S.slug(deepmimic.joint_names[3])
    for method, x in (("ground_truth", deepmimic.values), ("dmp", tracks[2].x)):
        s = column(path, f"/joints/{jname}/d{i}/{method}", "Scalars:scalars")
        np.testing.assert_allclose(np.array([r[2][0] for r in s]), x[i, :, 3], atol=1e-12)
    err = column(path, f"/error/ae-dmp/d{i}", "Scalars:scalars")
    want = ((tracks[1].x[i] - deepmimic.values[i]) ** 2).mean(-1)
    np.testing.assert_allclose(np.array([r[2][0] for r in err]), want, rtol=1e-9)
    mean = column(path, "/error/ae-dmp/mean", "Scalars:scalars")
    want_mean = ((tracks[1].x[idx] - deepmimic.values[idx]) ** 2).mean(-1).mean(0)
    np.testing.assert_allclose(np.array([r[2][0] for r in mean]), want_mean, rtol=1e-9)


def test_static_metadata_and_colours(compare_rrd, deepmimic):
    path, _, idx = compare_rrd
    meta = {}
    for c in chunks(path, "/meta", static=True):
        for row in c.to_record_batch().to_pylist():
            meta.update({k: v for k, v in row.items() if v is not None})
    assert meta["run_id"] == ["run123"]
    assert meta["data_hash"] == [deepmimic.content_hash()]
    assert "latent_dim" in meta["TextDocument:text"][0]
    # one colour per method; the latent trajectory in the class colour of its demonstration
    style = column(
        path,
        f"/joints/{S.slug(deepmimic.joint_names[0])}/d0/vae-dmp",
        "SeriesLines:colors",
        static=True,
    )
    rgba = style[0][2][0]
    assert (rgba >> 24, (rgba >> 16) & 255, (rgba >> 8) & 255) == S.METHOD_COLORS["vae-dmp"]
    for i in idx:
        lines = column(path, f"/latent/vae-dmp/d{i}/trajectory", "LineStrips2D:colors", static=True)
        rgba = lines[0][2][0]
        cls = deepmimic.classes.index(deepmimic.labels[i])
        assert (rgba >> 24, (rgba >> 16) & 255, (rgba >> 8) & 255) == S.class_color(cls)


def test_every_family_has_a_display_name_and_its_own_colour():
    from vaedmp.models.factory import FAMILIES

    for family in FAMILIES:
        assert S.slug(S.FAMILY_NAMES[family]) in S.METHOD_COLORS, family
    # AE-DMP [5] and the AE-DMP twin (VAE-DMP without noise) are told apart
    assert S.FAMILY_NAMES["ae_dmp"] == "AE-DMP" and S.FAMILY_NAMES["ae_dmp_twin"] == "AE-DMP twin"
    assert S.method_color("ae_dmp_twin") == S.method_color("AE-DMP twin")
    assert S.method_color("ae_dmp_twin") != S.method_color("ae_dmp")


def test_demonstrations_are_spread_apart(compare_rrd):
    path, _, idx = compare_rrd
    t0 = column(path, f"/pose/vae-dmp/d{idx[0]}", "Transform3D:translation", static=True)[0][2][0]
    t1 = column(path, f"/pose/vae-dmp/d{idx[1]}", "Transform3D:translation", static=True)[0][2][0]
    assert np.linalg.norm(np.subtract(t1, t0)) > 0.5


# ------------------------------------------------------------------------------- KR5
@pytest.fixture(scope="module")
def kuka():
    from vaedmp.data.kuka import load_kuka

    return load_kuka(n_steps=20)


def test_kr5_recording_has_paths_and_optimal_line(kuka, tmp_path):
    track = R.MethodTrack("DMP", kuka.values + 0.01)
    path = R.write_recording(tmp_path / "kr5.rrd", kuka, [track])
    verify(path)
    ents = entities(path)
    assert "/optimal/d0/line" in ents and "/pose/dmp/d4/ee_path" in ents
    ee = column(path, "/pose/ground_truth/d2/ee_path", "LineStrips3D:strips", static=True)[0][2][0]
    np.testing.assert_allclose(np.array(ee), kuka.extras["ee_path"][2], atol=1e-6)
    line = column(path, "/optimal/d2/line", "LineStrips3D:strips", static=True)[0][2][0]
    np.testing.assert_allclose(np.array(line), kuka.extras["ee_path"][2][[0, -1]], atol=1e-6)
    pts = column(path, "/pose/ground_truth/d1/points", "Points3D:positions")
    assert len(pts) == kuka.n_steps and len(pts[0][2]) == 7


# ------------------------------------------------------------------------------- models
def test_record_models_runs_each_model(tmp_path):
    import torch

    from conftest import make_demos
    from vaedmp.models.factory import build_model

    d = make_demos(n_steps=30, n_dims=28)
    from vaedmp.data.deepmimic import load_deepmimic

    d.pose = load_deepmimic(clips=["humanoid3d_walk"], n_steps=30).pose
    torch.manual_seed(0)
    dmp = build_model("joint_dmp", n_dims=28, n_steps=30)
    dmp.fit_closed_form(torch.as_tensor(d.normalised(), dtype=torch.float32))
    models = {
        "vae_dmp": build_model("vae_dmp", n_dims=28, n_steps=30, latent_dim=2),
        "VAE": build_model("vae", n_dims=28, n_steps=30, latent_dim=3),
        "ae_dmp": build_model("ae_dmp", n_dims=28, n_steps=30, hidden=32, hidden2=16),
        "DMP": dmp,
    }
    path = R.record_models(tmp_path / "m.rrd", d, models, metadata={"run_id": "r"}, indices=[1, 4])
    verify(path)
    ents = entities(path)
    assert "/latent/vae-dmp/d4/now" in ents and "/latent/vae/d1/now" in ents
    assert "/latent/ae-dmp/d4/now" in ents  # AE-DMP [5], shown by its family's display name
    assert not any(e.startswith("/latent/dmp") for e in ents)
    with torch.no_grad():
        x = torch.as_tensor(d.normalised()[[1, 4]], dtype=torch.float32)
        want = d.to_original(dmp.generate(x).x.double().numpy())
    s = column(path, "/joints/j2/d4/dmp", "Scalars:scalars")
    np.testing.assert_allclose(np.array([r[2][0] for r in s]), want[1, :, 2], atol=1e-5)


@dataclass
class FakeRun:
    """What record_runs needs of a run: the model, its data, its id and its config."""

    model: object
    demos: object
    run_id: str
    config: object


def _meta(path):
    meta = {}
    for c in chunks(path, "/meta", static=True):
        for row in c.to_record_batch().to_pylist():
            meta.update({k: v for k, v in row.items() if v is not None})
    return meta


def test_record_runs_compares_runs_on_the_first_runs_data(tmp_path):
    import json

    import torch

    from conftest import make_demos
    from vaedmp.models.base import predict
    from vaedmp.models.factory import build_model

    d1 = make_demos(n_steps=20, n_dims=4)
    d2 = make_demos(n_steps=20, n_dims=4, seed=3)  # same shapes and names, other statistics
    torch.manual_seed(0)
    vae = build_model("vae_dmp", n_dims=4, n_steps=20, latent_dim=2)
    dmp = build_model("joint_dmp", n_dims=4, n_steps=20)
    dmp.fit_closed_form(torch.as_tensor(d2.normalised(), dtype=torch.float32))
    dmp2 = build_model("joint_dmp", n_dims=4, n_steps=20)
    dmp2.fit_closed_form(torch.as_tensor(d1.normalised(), dtype=torch.float32))
    runs = [
        FakeRun(vae, d1, "aaaaaaaa1111", {"latent_dim": 2}),
        FakeRun(dmp, d2, "bbbbbbbb2222", {"family": "joint_dmp"}),
        FakeRun(dmp2, d1, "cccccccc3333", {"family": "joint_dmp"}),
    ]
    path = R.record_runs(runs, tmp_path / "runs.rrd", indices=[1, 4], tracking_uri="sqlite:///x")
    verify(path)
    ents = entities(path)
    assert "/latent/vae-dmp/d4/now" in ents and "/pose/dmp/d1/points" not in ents  # no pose spec
    assert "/error/dmp/mean" in ents and "/error/dmp_cccccccc/mean" in ents  # same family twice
    meta = _meta(path)
    assert meta["run_id"] == ["aaaaaaaa1111"] and meta["tracking_uri"] == ["sqlite:///x"]
    per_run = json.loads(meta["runs"][0])
    assert [r["method"] for r in per_run] == ["VAE-DMP", "DMP", "DMP cccccccc"]
    assert [r["data_hash"] for r in per_run] == [
        d1.content_hash(),
        d2.content_hash(),
        d1.content_hash(),
    ]
    assert per_run[0]["config"] == {"latent_dim": 2} and per_run[1]["family"] == "joint_dmp"
    # each model runs on the first run's data normalised with its own run's statistics
    want = predict(dmp, d1.subset([1, 4]).with_statistics(d2.mean, d2.scale)).executed
    s = column(path, "/joints/j2/d4/dmp", "Scalars:scalars")
    np.testing.assert_allclose(np.array([r[2][0] for r in s]), want[1, :, 2], atol=1e-9)
    gt = column(path, "/joints/j2/d4/ground_truth", "Scalars:scalars")
    np.testing.assert_allclose(np.array([r[2][0] for r in gt]), d1.values[4, :, 2])


def test_record_runs_rejects_runs_that_cannot_be_compared(tmp_path):
    from conftest import make_demos
    from vaedmp.models.factory import build_model

    d = make_demos(n_steps=20, n_dims=4)
    other = make_demos(n_steps=20, n_dims=3)
    model = build_model("vae_dmp", n_dims=4, n_steps=20, latent_dim=2)
    small = build_model("vae_dmp", n_dims=3, n_steps=20, latent_dim=2)
    with pytest.raises(ConfigError, match="at least one"):
        R.record_runs([], tmp_path / "a.rrd")
    with pytest.raises(ConfigError, match="first run's T = 20, D = 4"):
        R.record_runs(
            [FakeRun(model, d, "r1", {}), FakeRun(small, other, "r2", {})], tmp_path / "a.rrd"
        )
    with pytest.raises(ConfigError, match="indices in 0..8"):
        R.record_runs([FakeRun(model, d, "r1", {})], tmp_path / "a.rrd", indices=[9])
    assert not (tmp_path / "a.rrd").exists()


def test_bad_inputs_raise_clear_errors(deepmimic, tmp_path):
    good = R.MethodTrack("A", deepmimic.values)
    with pytest.raises(DataError, match="x has shape"):
        R.write_recording(tmp_path / "a.rrd", deepmimic, [R.MethodTrack("A", deepmimic.values[:2])])
    with pytest.raises(ConfigError, match="rrd"):
        R.write_recording(tmp_path / "a.txt", deepmimic, [good])
    with pytest.raises(ConfigError, match="joints"):
        R.write_recording(tmp_path / "a.rrd", deepmimic, [good], joints=["no_such_joint"])
    with pytest.raises(ConfigError, match="indices"):
        R.write_recording(tmp_path / "a.rrd", deepmimic, [good], indices=[99])
    with pytest.raises(ConfigError, match="distinct"):
        R.write_recording(
            tmp_path / "a.rrd", deepmimic, [good, R.MethodTrack("a", deepmimic.values)]
        )
    with pytest.raises(DataError, match="z must be"):
        R.MethodTrack("A", deepmimic.values, z=np.zeros((1, 2, 3)))
    with pytest.raises(DataError, match="NaN"):
        R.MethodTrack("A", np.full((1, 3, 2), np.nan))


def test_bad_record_input_fails_before_any_model_runs_and_writes_nothing(tmp_path, monkeypatch):
    """A folder, a file below a file, a wrong suffix, a repeated demonstration or run, an unknown
    joint: one-line errors raised before a model runs, and no file written."""
    from conftest import make_demos
    from vaedmp.models.factory import build_model

    d = make_demos(n_steps=20, n_dims=4)
    run = FakeRun(build_model("vae_dmp", n_dims=4, n_steps=20, latent_dim=2), d, "r1", {})

    def no_model_runs(*args, **kwargs):
        raise AssertionError("a model ran before the input was checked")

    monkeypatch.setattr(R, "model_track", no_model_runs)
    (tmp_path / "folder.rrd").mkdir()
    (tmp_path / "afile").write_text("")
    bad = {
        "folder.rrd": (DataError, "it is a folder"),
        "afile/x.rrd": (DataError, "cannot write below .*afile: it is a file"),
        "out.txt": (ConfigError, "'--output' = .*out.txt'.*ending in .rrd"),
    }
    for name, (error, message) in bad.items():
        with pytest.raises(error, match=message):
            R.record_runs([run], tmp_path / name)
    out = tmp_path / "new" / "a.rrd"
    with pytest.raises(ConfigError, match="'--demos' = '0,3,0': .*distinct"):
        R.record_runs([run], out, indices=[0, 3, 0])
    with pytest.raises(ConfigError, match="joints"):
        R.record_runs([run], out, joints=["no_such_joint"])
    with pytest.raises(ConfigError, match="'--compare' = 'r1'"):
        R.record_runs([run, run], out)
    assert not out.parent.exists() and not (tmp_path / "out.txt").exists()
    assert sorted(p.name for p in (tmp_path / "folder.rrd").iterdir()) == []


def test_classes_that_miss_a_label_leave_no_partial_recording(deepmimic, tmp_path):
    path = tmp_path / "a.rrd"
    with pytest.raises(ConfigError, match="classes"):
        R.write_recording(path, deepmimic, [R.MethodTrack("A", deepmimic.values)], classes=["x"])
    assert not path.exists()


# ------------------------------------------------------------------------------- experiments
def test_switching_recording(deepmimic, tmp_path):
    a, b = deepmimic.values[0], deepmimic.values[6]
    t = deepmimic.n_steps
    eta = np.clip((np.arange(t) - 20) / 18.0, 0, 1)[:, None]
    eta = np.concatenate([1 - eta, eta], axis=1)  # (T, 2)
    x = eta[:, :1] * a + eta[:, 1:] * b
    z = np.stack([np.sin(np.arange(t) / 5), np.cos(np.arange(t) / 5), np.zeros(t)], 1)
    path = X.write_switching_recording(
        tmp_path / "switch.rrd",
        x_switch=x,
        z_switch=z,
        x_refs={"walking": a, "jogging": b},
        z_refs={"walking": z + 1, "jogging": z - 1},
        eta=eta,
        dt=deepmimic.dt,
        joint_names=deepmimic.joint_names,
        pose=deepmimic.pose,
        switch_window=(20, 38),
    )
    verify(path)
    ents = entities(path)
    assert {
        "/pose/switched/points",
        "/pose/walking/bones",
        "/latent/jogging/now",
        "/eta/jogging",
    } <= ents
    pts = column(path, "/pose/switched/points", "Points3D:positions")
    np.testing.assert_allclose(
        np.array(pts[25][2]), pose_mod.joint_positions(deepmimic.pose, x)[25], atol=1e-6
    )
    e = column(path, "/eta/jogging", "Scalars:scalars")
    np.testing.assert_allclose([r[2][0] for r in e], eta[:, 1])
    zz = column(path, "/latent/switched/now", "Points3D:positions")
    np.testing.assert_allclose(np.array([r[2][0] for r in zz]), z, atol=1e-6)
    with pytest.raises(DataError, match="eta"):
        X.write_switching_recording(
            tmp_path / "bad.rrd",
            x_switch=x,
            z_switch=z,
            x_refs={"a": a},
            eta=eta,
            dt=0.1,
            joint_names=deepmimic.joint_names,
        )


def test_goal_change_recording(kuka, tmp_path):
    opt = kuka.extras["test_joints"][1]  # (T, 6) optimal trajectory to p7
    dmp = opt + np.linspace(0, 0.3, opt.shape[0])[:, None]
    path = X.write_goal_change_recording(
        tmp_path / "goal.rrd",
        methods={"VAE-DMP": opt + 0.01, "DMP": dmp},
        optimal=opt,
        dt=kuka.dt,
        demos=kuka.values,
        joint_limits=kuka.joint_limits,
    )
    verify(path)
    ents = entities(path)
    assert {
        "/robot/vae-dmp/points",
        "/robot/dmp/ee_path",
        "/optimal/line",
        "/goal",
        "/demos/d4",
    } <= ents
    assert {"/joints/q3/upper", "/joints/q3/optimal", "/deviation/dmp"} <= ents
    dev = np.array([r[2][0] for r in column(path, "/deviation/dmp", "Scalars:scalars")])
    ee_opt = pose_mod.joint_positions({"kind": "kr5"}, opt)[:, -1]
    ee_dmp = pose_mod.joint_positions({"kind": "kr5"}, dmp)[:, -1]
    np.testing.assert_allclose(dev, np.linalg.norm(ee_dmp - ee_opt, axis=1), atol=1e-9)
    assert dev[0] == pytest.approx(0.0) and dev[-1] > 0.05
    goal = column(path, "/goal", "Points3D:positions", static=True)[0][2][0]
    np.testing.assert_allclose(goal, kuka.extras["test_ee_path"][1][-1], atol=1e-6)


def test_latent_grid_recording(deepmimic, tmp_path):
    g = np.linspace(-2, 2, 4)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1)  # (4, 4, 2)
    post = deepmimic.values[0, :16].reshape(4, 4, -1)  # (4, 4, D) stand-in decoded postures
    dens = np.exp(-0.5 * (grid**2).sum(-1)) / (2 * np.pi)
    path = X.write_latent_grid_recording(
        tmp_path / "grid.rrd",
        grid_z=grid,
        postures=post,
        density=dens,
        pose=deepmimic.pose,
        z_demos=np.zeros((2, 5, 2)),
        labels=["walking", "kicking"],
        spacing=1.5,
    )
    verify(path)
    ents = entities(path)
    assert {"/postures/points", "/postures/bones", "/latent/grid", "/latent/demos/d1"} <= ents
    pts = np.array(column(path, "/postures/points", "Points3D:positions", static=True)[0][2])
    j = len(pose_mod.point_names(deepmimic.pose))
    assert pts.shape == (16 * j, 3)
    # each posture's root sits at its grid cell on the ground plane (x, z for y-up)
    np.testing.assert_allclose(pts[::j][:, [0, 2]], grid.reshape(-1, 2) * 1.5, atol=1e-6)
    d = column(path, "/latent/grid", "density", static=True)[0][2]
    np.testing.assert_allclose(d, dens.reshape(-1))
    with pytest.raises(DataError, match="density"):
        X.write_latent_grid_recording(
            tmp_path / "b.rrd", grid_z=grid, postures=post, density=dens[:2], pose=deepmimic.pose
        )
