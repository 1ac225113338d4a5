"""``vaedmp generate`` / ``experiment`` / ``report`` from ``vaedmp.cli.main``: a real MLflow run
(joint-space DMP trained through train() into a SQLite store), bad input -> exit 2, nothing
written."""

from __future__ import annotations

import numpy as np
import pytest

from vaedmp.cli import main


def _joint_dmp_run(tmp, name: str, data: dict, **config) -> tuple:
    """(run id, tracking URI, data) of a joint-space DMP trained into a SQLite store in ``tmp``."""
    from vaedmp.experiments.training import run_config
    from vaedmp.train.api import train

    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    data = {"val_fraction": 0.0, **data}
    cfg = run_config(name, "reduced", family="joint_dmp", data=data, tracking_uri=uri, **config)
    res = train(cfg, tracking_uri=uri, progress=False, out_dir=str(tmp / "out"))
    return res.run_id, uri, res.demos


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A joint-space DMP of two DeepMimic movement types."""
    data = {"source": "deepmimic", "options": {"classes": ["walking", "jogging"]}}
    return _joint_dmp_run(tmp_path_factory.mktemp("mlflow"), "cli", data)


def _gen(run, tmp_path, *args, out="o.npz"):
    rid, uri, _ = run
    return main(["generate", "--run", rid, "--tracking-uri", uri, "-o", str(tmp_path / out), *args])


def test_generate_switch_goal_sample(run, tmp_path):
    from vaedmp.generalize import read_trajectories

    _, _, demos = run
    assert _gen(run, tmp_path, "--switch", "walking:jogging@5-15", out="s.npz") == 0
    s = read_trajectories(tmp_path / "s.npz")
    assert s["x"].shape == (1, demos.n_steps, demos.n_dims)
    np.testing.assert_allclose(s["times"], demos.times)
    goal = demos.values[0, -1] + 0.05
    assert _gen(run, tmp_path, "--goal", ",".join(map(str, goal)), out="g.csv") == 0
    g = read_trajectories(tmp_path / "g.csv")
    np.testing.assert_allclose(g["x"][0, -1], goal, atol=0.05)
    assert _gen(run, tmp_path, "--sample", "3", "--rrd", str(tmp_path / "s.rrd"), out="n.npz") == 0
    assert read_trajectories(tmp_path / "n.npz")["x"].shape[0] == 3
    # the recording comes from the recording module: generated vs ground truth, per sample
    from rerun.chunk import RrdReader

    ents = {c.entity_path for c in RrdReader(tmp_path / "s.rrd").stream().to_chunks()}
    assert any("generated" in e for e in ents) and any("ground_truth" in e for e in ents)
    assert any("/d2" in e for e in ents) and not any("/d3" in e for e in ents)


@pytest.mark.parametrize(
    "args,message",
    [
        (["--switch", "walking:flying@5-15"], "unknown movement 'flying'"),
        (["--switch", "walking:jogging@5-99"], "switch window"),
        (["--switch", "walking-jogging"], "A:B@START-END"),
        (["--goal", "0.1,0.2"], "expected D = 28"),
        (["--goal", ",".join(["9.0"] * 28)], "outside its limits"),
        (["--goal", "a,b"], "comma-separated"),
        (["--goal", "0.1,0.2", "--goal-mode", "fly"], "one of ['encode', 'invert', 'task']"),
        (["--goal", "0.8,0.8,0.3", "--goal-mode", "task"], "needs a forward kinematics"),
        (["--goal", "0.1,0.2", "--goal-mode", "invert"], "expected D = 28"),
        (["--sample", "2", "--settle"], "apply to it only"),
    ],
)
def test_generate_bad_input_exit_2_nothing_written(run, tmp_path, capsys, args, message):
    assert _gen(run, tmp_path, *args) == 2
    _one_line_error(capsys.readouterr().err, message)
    assert list(tmp_path.iterdir()) == []


def _one_line_error(err: str, message: str) -> None:
    """The error is one line ``vaedmp generate: error: ...`` naming ``message``, no traceback
    (MLflow's artifact download may draw a progress bar with carriage returns before it)."""
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if "error" in ln.lower()]
    assert len(lines) == 1 and lines[0].startswith("vaedmp generate: error: "), err
    assert message in lines[0] and "Traceback" not in err


@pytest.fixture(scope="module")
def kr5_run(tmp_path_factory):
    """A joint-space DMP of the KR5 set (20 steps) in a SQLite store: a source with FK."""
    data = {"source": "kuka", "n_steps": 20, "options": {}}
    tmp = tmp_path_factory.mktemp("mlflow-kr5")
    return _joint_dmp_run(tmp, "cli-kr5", data, model={"goal_scaling": "delta"})


@pytest.mark.slow  # its fixture trains on the KR5 set
def test_generate_task_goal_on_the_kr5(kr5_run, tmp_path, capsys):
    from vaedmp.data.kuka import kr5_fk
    from vaedmp.generalize import read_trajectories

    _, _, demos = kr5_run
    goal = [0.7, 0.5, 0.3]
    args = ["--goal", ",".join(map(str, goal)), "--goal-mode", "task", "--settle"]
    assert _gen(kr5_run, tmp_path, *args, "--rrd", str(tmp_path / "t.rrd"), out="t.npz") == 0
    assert (tmp_path / "t.rrd").stat().st_size > 1000  # the recording takes the longer movement
    assert "goal mode task" in capsys.readouterr().out
    t = read_trajectories(tmp_path / "t.npz")
    n = t["x"].shape[1]
    assert n > demos.n_steps and t["meta"]["settle"]["settled"]
    np.testing.assert_allclose(t["times"], np.arange(n) * demos.dt)  # time stamps continue
    assert np.linalg.norm(kr5_fk(t["x"][0, -1])[0, -1] - goal) < 0.01
    assert t["meta"]["goal_mode"] == "task" and t["meta"]["goal"] == [goal]


@pytest.mark.parametrize(
    "args,message",
    [
        (["--goal", "0.8,0.8", "--goal-mode", "task"], "expected 3"),
        (["--goal", "0.8,0.8,0.3,0.0", "--goal-mode", "task"], "expected 3"),
        (["--goal", "0.8,0.8,0.3", "--goal-mode", "invert"], "expected D = 6"),
        (["--goal", "0.8,0.8,0.3", "--goal-mode", "Task"], "one of ['encode', 'invert', 'task']"),
    ],
)
def test_generate_bad_task_goal_exit_2_nothing_written(kr5_run, tmp_path, capsys, args, message):
    assert _gen(kr5_run, tmp_path, *args) == 2
    _one_line_error(capsys.readouterr().err, message)
    assert list(tmp_path.iterdir()) == []


def test_generate_unknown_run_and_bad_output(run, tmp_path, capsys):
    _, uri, _ = run
    code = main(
        [
            "generate",
            "--run",
            "0" * 32,
            "--tracking-uri",
            uri,
            "--sample",
            "2",
            "-o",
            str(tmp_path / "o.npz"),
        ]
    )
    assert code == 2 and "no MLflow run" in capsys.readouterr().err
    assert _gen(run, tmp_path, "--sample", "2", out="o.txt") == 2
    assert "output format" in capsys.readouterr().err
    assert list(tmp_path.iterdir()) == []


def test_bad_recording_or_output_paths_fail_before_any_file_is_written(run, tmp_path, capsys):
    (tmp_path / "adir.rrd").mkdir()
    (tmp_path / "a_file").write_text("x")
    for args, out, message in (
        (["--rrd", str(tmp_path / "adir.rrd")], "o.csv", "it is a folder"),
        (["--rrd", str(tmp_path / "a_file" / "x.rrd")], "o.csv", "it is a file, not a folder"),
        (
            ["--rrd", str(tmp_path / "x.txt")],
            "o.csv",
            f"'--rrd' = '{tmp_path / 'x.txt'}': expected a file name ending in .rrd",
        ),
        ([], "a_file/o.npz", "it is a file, not a folder"),
    ):
        assert _gen(run, tmp_path, "--sample", "2", *args, out=out) == 2
        _one_line_error(capsys.readouterr().err, message)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "adir.rrd"]


def test_a_goal_starting_with_a_negative_value_is_read_as_the_goal(run, tmp_path):
    from vaedmp.generalize import read_trajectories

    _, _, demos = run
    goal = demos.values[0, -1].copy()
    goal[0] = -abs(goal[0]) - 0.01  # the first value negative: argparse would read an option
    assert _gen(run, tmp_path, "--goal", ",".join(map(str, goal)), out="neg.npz") == 0
    t = read_trajectories(tmp_path / "neg.npz")
    np.testing.assert_allclose(t["meta"]["goal"], [goal.tolist()])
    assert t["meta"]["run_id"] == run[0] and "model_uri" not in t["meta"]


def test_experiment_unknown_name_and_mode(tmp_path):
    for argv in (["experiment", "dancing"], ["experiment", "latent", "--mode", "huge"]):
        with pytest.raises(SystemExit) as exc:
            main(argv + ["--out-dir", str(tmp_path)])
        assert exc.value.code == 2
    assert list(tmp_path.iterdir()) == []


def test_report_from_existing_without_results_fails(tmp_path, capsys):
    assert main(["report", "--from-existing", "--out-dir", str(tmp_path / "r")]) == 2
    assert "no result of experiment" in capsys.readouterr().err
