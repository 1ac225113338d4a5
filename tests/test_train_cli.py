"""`vaedmp fit | validate | test | predict`: fast help, dotted overrides, and a killed run that
resumes (real subprocesses, real SQLite MLflow store)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from conftest import tiny_run_config
from vaedmp.cli import main
from vaedmp.cli.train import split_dotted
from vaedmp.train.api import train


def write_source(demos, path: Path) -> Path:
    np.savez(
        path,
        values=demos.values,
        labels=np.array(demos.labels),
        joint_names=np.array(demos.joint_names),
        dt=demos.dt,
    )
    return path


def write_config(tmp_path: Path, source: Path, epochs: int = 2, **trainer) -> Path:
    path = tmp_path / "tiny.yaml"
    cfg = tiny_run_config(epochs, name="cli", source=str(source), **trainer)
    path.write_text(yaml.safe_dump(cfg))
    return path


def test_split_dotted():
    rest, over = split_dotted(
        [
            "-c",
            "x.yaml",
            "--model.latent_dim",
            "3",
            "--data.source=a.npz",
            "--seed",
            "4",
            "--resume",
            "r1",
            "--trainer.lr",
            "-1",
        ]
    )
    assert rest == ["-c", "x.yaml", "--resume", "r1"]
    assert over == ["model.latent_dim=3", "data.source=a.npz", "seed=4", "trainer.lr=-1"]


# CPU seconds, not wall-clock: the limit is on the work of building the parser and its imports,
# which a loaded machine does not change (importing torch alone takes several CPU seconds)
HELP_CODE = """\
import sys, time
t = time.process_time()
from vaedmp.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
heavy = [m for m in ('torch', 'lightning', 'mlflow', 'rerun') if m in sys.modules]
print('HEAVY', heavy, 'SECONDS', time.process_time() - t)
"""


@pytest.mark.parametrize(
    "argv,expect",
    [
        (["--help"], "quickstart"),
        (["fit", "--help"], "--model.latent_dim"),
        (["validate", "--help"], "--run"),
        (["predict", "--help"], "--mode"),
        (["quickstart", "--help"], "--epochs"),
        (["data", "--help"], "fetch-cmu"),
        (["experiment", "--help"], "--mode"),
        (["generate", "--help"], "--goal-mode"),
        (["report", "--help"], "--from-existing"),
        (["sweep", "--help"], "dashboard"),
        (["record", "--help"], "--compare"),
        (["view", "--help"], "--web"),
    ],
)
def test_help_is_fast_and_imports_nothing_heavy(argv, expect):
    out = subprocess.run(
        [sys.executable, "-c", HELP_CODE, *argv], capture_output=True, text=True, timeout=60
    )
    assert expect in out.stdout, out.stdout + out.stderr
    line = [x for x in out.stdout.splitlines() if x.startswith("HEAVY")][0]
    assert "HEAVY []" in line, line
    assert float(line.split()[-1]) < 0.5, line


def _fit(cfg: Path, *args: str) -> int:
    """``vaedmp fit -c CFG ARGS...`` in this process; the exit code."""
    return main(["fit", "-c", str(cfg), *args])


def test_print_config_applies_overrides(tmp_path, capsys, tiny_demos):
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    assert _fit(cfg, "--model.latent_dim", "3", "--trainer.max_epochs=9", "--print_config") == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["model"]["latent_dim"] == 3 and printed["trainer"]["max_epochs"] == 9


def test_bad_override_is_a_one_line_error(tmp_path, capsys, tiny_demos):
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    assert _fit(cfg, "--model.latnt_dim", "3", "--print_config") == 2
    err = capsys.readouterr().err
    assert "model.latnt_dim" in err and "latent_dim" in err and "Traceback" not in err


def test_fit_validate_test_predict(tmp_path, capsys, tiny_demos, mlflow_uri):
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    out_dir = str(tmp_path / "out")
    assert _fit(cfg, "--tracking-uri", mlflow_uri, "--quiet", "--out-dir", out_dir) == 0
    out = capsys.readouterr().out
    run_id = [line.split()[1] for line in out.splitlines() if line.startswith("run ")][0]
    assert "val/recon_mse" not in out and "MSE" in out

    assert main(["validate", "--run", run_id, "--tracking-uri", mlflow_uri]) == 0
    assert "val demonstrations" in capsys.readouterr().out
    assert main(["test", "--run", run_id, "--tracking-uri", mlflow_uri]) == 0
    from mlflow.tracking import MlflowClient

    metrics = MlflowClient(tracking_uri=mlflow_uri).get_run(run_id).data.metrics
    assert "test/recon_mse" in metrics and "test/gen_mse/a" in metrics

    npz = tmp_path / "pred.npz"
    assert main(["predict", "--run", run_id, "-o", str(npz), "--tracking-uri", mlflow_uri]) == 0
    with np.load(npz) as z:
        assert z["x"].shape == tiny_demos.values.shape
        assert np.allclose(z["t"], tiny_demos.times)
        assert np.allclose(z["ground_truth"], tiny_demos.values)
        assert list(z["labels"]) == tiny_demos.labels
        err = ((z["x"] - tiny_demos.values) ** 2).mean()
    assert np.isfinite(err) and err < 10 * tiny_demos.values.var()
    assert main(["validate", "--run", "nope", "--tracking-uri", mlflow_uri]) == 2
    assert "nope" in capsys.readouterr().err


def test_validate_without_a_validation_split_says_why(tmp_path, capsys, tiny_demos, mlflow_uri):
    # every demonstration its own label: `validate` said "no validation demonstrations
    # (val_fraction 0)" although val_fraction was 0.34
    from dataclasses import replace

    own = replace(tiny_demos, labels=[f"m{i}" for i in range(tiny_demos.n_demos)])
    run_id = _fitted_run(tmp_path, capsys, own, mlflow_uri)
    for argv in (["validate"], ["predict", "--split", "val", "-o", str(tmp_path / "p.npz")]):
        assert main([*argv, "--run", run_id, "--tracking-uri", mlflow_uri]) == 2
        err = _error_line(capsys.readouterr().err)
        assert "val_fraction 0" not in err and "every movement type" in err, err
        assert "one demonstration" in err and "split: time" in err, err


def _fitted_run(tmp_path, capsys, tiny_demos, uri, **data) -> str:
    """The run id of a 2-epoch tiny fit whose data section has ``data`` on top."""
    cfg_dict = tiny_run_config(
        2, name="cli", source=str(write_source(tiny_demos, tmp_path / "d.npz"))
    )
    cfg_dict["data"].update(data)
    cfg = tmp_path / "tiny.yaml"
    cfg.write_text(yaml.safe_dump(cfg_dict))
    assert _fit(cfg, "--tracking-uri", uri, "--quiet", "--out-dir", str(tmp_path / "out")) == 0
    out = capsys.readouterr().out
    return [line.split()[1] for line in out.splitlines() if line.startswith("run ")][0]


def test_trained_run_commands_check_paths_keys_and_stores_first(
    tmp_path, capsys, tiny_demos, mlflow_uri
):
    run_id = _fitted_run(tmp_path, capsys, tiny_demos, mlflow_uri, options={"dt": 0.05})
    base = ["--run", run_id, "--tracking-uri", mlflow_uri]
    (tmp_path / "a_dir").mkdir()
    (tmp_path / "a_file").write_text("x")
    for argv, message in (
        (["predict", *base, "-o", str(tmp_path / "p.csv")], "expected one of ['.npz']"),
        (["predict", *base, "-o", str(tmp_path / "a_dir")], "expected one of ['.npz']"),
        (["predict", *base, "-o", str(tmp_path / "a_dir.npz" / "x.npz")], "no such"),
        (["predict", *base, "-o", str(tmp_path / "a_file" / "x.npz")], "it is a file"),
        (["validate", *base, "--data.bogus", "1"], "'data.bogus'"),
        (["validate", "--run", run_id, "--tracking-uri", str(tmp_path / "mlflow.db")],
         "sqlite:///"),
        (["validate", "--run", run_id, "--tracking-uri", f"sqlite:///{tmp_path}/none.db"],
         "no MLflow tracking store at"),
    ):  # fmt: skip
        before = sorted(p.name for p in tmp_path.iterdir())
        code = main(argv)
        err = capsys.readouterr().err
        if "no such" in message:  # a folder that is not there yet is created: this one works
            assert code == 0, err
            continue
        assert code == 2 and message in err and "Traceback" not in err, (argv, err)
        assert sorted(p.name for p in tmp_path.iterdir()) == before  # nothing written
    # validate logs validate/... beside the training's val/... curve, not into it
    from mlflow.tracking import MlflowClient

    cl = MlflowClient(tracking_uri=mlflow_uri)
    epochs = [m.step for m in cl.get_metric_history(run_id, "val/recon_mse")]
    assert main(["validate", *base]) == 0
    assert [m.step for m in cl.get_metric_history(run_id, "val/recon_mse")] == epochs
    assert "validate/recon_mse" in cl.get_run(run_id).data.metrics


def test_another_data_source_drops_the_run_s_data_options(tmp_path, capsys, mlflow_uri):
    from vaedmp.data.sources import load_demonstrations

    walk = load_demonstrations("deepmimic", clips=["walk", "run"], n_steps=20, use_cache=False)
    run_id = _fitted_run(
        tmp_path, capsys, walk, mlflow_uri, source="deepmimic", n_steps=20,
        options={"clips": ["walk", "run"]},
    )  # fmt: skip
    other = write_source(walk, tmp_path / "walk.npz")  # clips= is no option of an .npz
    base = ["--run", run_id, "--tracking-uri", mlflow_uri, "--data.source", str(other)]
    assert main(["test", *base, "--no-log"]) == 0, capsys.readouterr().err
    assert "test demonstrations" in capsys.readouterr().out


def test_a_split_by_time_scores_validation_on_the_held_out_steps(
    tmp_path, capsys, tiny_demos, mlflow_uri
):
    from mlflow.tracking import MlflowClient

    run_id = _fitted_run(tmp_path, capsys, tiny_demos, mlflow_uri, split="time", val_fraction=0.3)
    metrics = MlflowClient(tracking_uri=mlflow_uri).get_run(run_id).data.metrics
    # the same demonstrations, different steps: [0, T_cut) for train, [T_cut, T) for val
    assert metrics["train/recon_mse"] != metrics["val/recon_mse"]
    assert main(["validate", "--run", run_id, "--tracking-uri", mlflow_uri, "--no-log"]) == 0
    from vaedmp.train.evaluate import evaluate
    from vaedmp.train.runs import load_run

    loaded = load_run(run_id, mlflow_uri)
    dm = loaded.datamodule()
    assert dm.eval_steps("val") == slice(dm.t_cut, None) and dm.t_cut == 14
    val = evaluate(loaded.model, dm.demos_val, "val", dm.eval_steps("val"))
    assert val["val/recon_mse"] == pytest.approx(metrics["val/recon_mse"], rel=1e-6)


def _fit_cmd(*args):
    return [sys.executable, "-m", "vaedmp.cli", "fit", *args]


def _run_id(uri: str) -> str:
    from mlflow.tracking import MlflowClient

    cl = MlflowClient(tracking_uri=uri)
    (run,) = cl.search_runs([cl.get_experiment_by_name("cli").experiment_id])
    return run.info.run_id


def _resume_in_a_process(run_id: str, uri: str, out: Path, cwd: Path, env: dict) -> None:
    """``vaedmp fit --resume RUN`` as a new process, which must succeed."""
    done = subprocess.run(
        _fit_cmd("--resume", run_id, "--tracking-uri", uri, "--out-dir", str(out), "--quiet"),
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert done.returncode == 0, done.stderr[-2000:]


@pytest.mark.slow  # a kill-and-resume fault test: a real fit killed mid-run
def test_killed_run_resumes(tmp_path, tiny_demos, mlflow_uri):
    # the kill comes as soon as the checkpoint of epoch 1 exists (so epoch 0 is logged and
    # last.ckpt, written atomically, is there), and the run has far more epochs than can pass
    # between two polls: it cannot finish first. Every epoch is written (checkpoint_every_s 0).
    epochs = 30
    source = write_source(tiny_demos, tmp_path / "d.npz")
    cfg = write_config(tmp_path, source, epochs=epochs, checkpoint_every_s=0)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        _fit_cmd("-c", str(cfg), "--tracking-uri", mlflow_uri, "--out-dir", str(out), "--quiet"),
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,
    )
    try:
        deadline = time.time() + 120
        ckpts: list[Path] = []
        while time.time() < deadline and proc.poll() is None:
            ckpts = [p for p in out.glob("checkpoints/*/epoch*.ckpt") if p.stem != "epoch0"]
            if ckpts:
                break
            time.sleep(0.05)
        assert ckpts, "no checkpoint after epoch 0 appeared before the process ended"
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    run_id = _run_id(mlflow_uri)
    from mlflow.tracking import MlflowClient

    cl = MlflowClient(tracking_uri=mlflow_uri)
    before = cl.get_metric_history(run_id, "train/loss")
    assert cl.get_run(run_id).info.status == "RUNNING"
    assert len(before) < epochs

    _resume_in_a_process(run_id, mlflow_uri, out, tmp_path, env)
    run = cl.get_run(run_id)
    assert run.info.status == "FINISHED"
    hist = cl.get_metric_history(run_id, "train/anneal_c")
    steps = [m.step for m in hist]
    # each epoch is logged once, before the kill or after the resume; an epoch whose checkpoint
    # was written but whose metrics were not yet logged when the kill came is not repeated
    assert len(steps) == len(set(steps)) and epochs - 1 <= len(steps) <= epochs
    values = [m.value for m in sorted(hist, key=lambda m: m.step)]
    assert values == sorted(values) and values[-1] == 1.0  # annealing went on after the resume
    after = cl.get_metric_history(run_id, "train/loss")
    assert max(m.step for m in after) > max(m.step for m in before)
    import torch

    ckpt = torch.load(out / "checkpoints" / run_id / "last.ckpt", weights_only=False)
    assert ckpt["epoch"] == epochs - 1


@pytest.mark.slow  # a kill-and-resume fault test: a real fit killed between two checkpoints
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill-9", "sigterm"])
def test_a_run_killed_between_checkpoints_trains_the_lost_epochs_again_logged_once(
    tmp_path, tiny_demos, mlflow_uri, sig
):
    """With checkpoints at most every checkpoint_every_s seconds, a kill -9 loses the epochs
    since the last one: the resume trains them again, to the weights of an uninterrupted run,
    and MLflow keeps one value per epoch (the first), not a second one from the resume. A
    SIGTERM loses none: the last finished epoch is written before the process ends."""
    epochs = 30
    source = write_source(tiny_demos, tmp_path / "d.npz")
    cfg = write_config(tmp_path, source, epochs=epochs, checkpoint_every_s=1000)
    out = tmp_path / "out"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(  # not --quiet: the epoch lines on stderr say how far it got
        _fit_cmd("-c", str(cfg), "--tracking-uri", mlflow_uri, "--out-dir", str(out)),
        cwd=tmp_path,
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if f"epoch 6/{epochs}" in line:
                break
        finished = proc.poll() is not None
        if not finished:
            os.killpg(proc.pid, sig)
        proc.wait(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait(timeout=30)
    assert not finished, "the run finished before it could be stopped"
    import torch
    from mlflow.tracking import MlflowClient

    run_id = _run_id(mlflow_uri)
    folder = out / "checkpoints" / run_id
    cl = MlflowClient(tracking_uri=mlflow_uri)
    before = {m.step: m.value for m in cl.get_metric_history(run_id, "train/loss")}
    assert len(before) >= 5  # epochs 1 to 5 were logged
    written = torch.load(folder / "last.ckpt", weights_only=False)["epoch"]
    if sig == signal.SIGKILL:  # epochs 1 to 5 are lost from the checkpoints
        assert proc.returncode == -signal.SIGKILL
        assert cl.get_run(run_id).info.status == "RUNNING"
        assert sorted(p.name for p in folder.glob("*.ckpt")) == ["epoch0.ckpt", "last.ckpt"]
        assert written == 0
    else:  # the last finished epoch is on disk; the exit code says SIGTERM (it was 0)
        assert proc.returncode == 143
        assert cl.get_run(run_id).info.status == "KILLED"
        assert written >= len(before) - 1
        assert sorted(p.name for p in folder.glob("*.ckpt")) == [
            f"epoch{written}.ckpt",
            "last.ckpt",
        ]

    _resume_in_a_process(run_id, mlflow_uri, out, tmp_path, env)
    assert cl.get_run(run_id).info.status == "FINISHED"
    hist = cl.get_metric_history(run_id, "train/loss")
    steps = [m.step for m in hist]
    assert len(steps) == len(set(steps)) and epochs - 1 <= len(steps) <= epochs
    assert {m.step: m.value for m in hist if m.step in before} == before
    last = torch.load(folder / "last.ckpt", weights_only=False)
    assert last["epoch"] == epochs - 1
    # the epochs trained again gave what the uninterrupted run gives
    whole = tiny_run_config(epochs, name="cli", source=str(source))
    whole["tracking"]["enabled"] = False
    ref = train(whole, out_dir=tmp_path / "ref", progress=False)
    state = {k.removeprefix("model."): v for k, v in last["state_dict"].items()}
    for k, v in ref.model.state_dict().items():
        assert torch.allclose(state[k], v, atol=1e-6), k


@pytest.mark.parametrize("command", ["fit", "validate", "test", "predict", "quickstart"])
def test_commands_are_registered(command, capsys):
    with pytest.raises(SystemExit) as ex:
        main([command, "--help"])
    assert ex.value.code == 0
    assert "usage" in capsys.readouterr().out


def _tree(root: Path) -> dict[str, int]:
    """Every file under ``root`` and its size."""
    return {str(p.relative_to(root)): p.stat().st_size for p in root.rglob("*") if p.is_file()}


def _error_line(err: str) -> str:
    """The one ``error:`` line of stderr (MLflow's artifact download bar aside); no traceback."""
    assert "Traceback" not in err, err
    lines = [x for x in err.splitlines() if "error:" in x]
    assert len(lines) == 1, err
    return lines[0]


def _resume(run_id: str, *args: str) -> int:
    return main(["fit", "--resume", run_id, *args])


def test_resume_from_a_truncated_checkpoint_is_a_one_line_error(
    tmp_path, capsys, tiny_demos, mlflow_uri
):
    # a run as a killed fit leaves it: its config.yaml, RUNNING, a last.ckpt cut in half (a kill
    # in the middle of a copy, a full disk) next to a sound epoch checkpoint
    import torch
    from mlflow.tracking import MlflowClient

    from vaedmp.train import tracking

    ckpts = tmp_path / "checkpoints"
    ckpts.mkdir()
    torch.save({"epoch": 1, "state_dict": {"w": torch.arange(5000.0)}}, ckpts / "epoch1.ckpt")
    whole = (ckpts / "epoch1.ckpt").read_bytes()
    last = ckpts / "last.ckpt"
    last.write_bytes(whole[: len(whole) // 2])
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    cl = MlflowClient(tracking_uri=mlflow_uri)
    run_id = cl.create_run(
        cl.create_experiment("cli"), tags={tracking.TAG_CHECKPOINT_DIR: str(ckpts)}
    ).info.run_id
    logged = tmp_path / "logged" / "config.yaml"  # the name fit logs its config under
    logged.parent.mkdir()
    logged.write_text(cfg.read_text())
    cl.log_artifact(run_id, str(logged))
    files = _tree(tmp_path / "checkpoints")
    capsys.readouterr()

    assert _resume(run_id, "--tracking-uri", mlflow_uri, "--quiet") == 2  # was a traceback
    err = _error_line(capsys.readouterr().err)
    assert f"{last}: checkpoint unreadable or truncated" in err
    assert "delete it" in err and "copy a sound one of epoch1.ckpt over it" in err
    # nothing written: the run is as it was, no metric, no checkpoint touched
    run = cl.get_run(run_id)
    assert run.info.status == "RUNNING" and run.data.metrics == {}
    assert _tree(ckpts) == files


@pytest.mark.slow
def test_resume_of_a_real_fit_from_a_truncated_checkpoint(tmp_path, capsys, tiny_demos, mlflow_uri):
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    out = tmp_path / "out"
    common = ["--tracking-uri", mlflow_uri, "--out-dir", str(out), "--quiet"]
    assert _fit(cfg, *common) == 0
    run_id = _run_id(mlflow_uri)
    last = out / "checkpoints" / run_id / "last.ckpt"
    whole = last.read_bytes()
    last.write_bytes(whole[: len(whole) // 2])
    from mlflow.tracking import MlflowClient

    cl = MlflowClient(tracking_uri=mlflow_uri)
    before = (cl.get_run(run_id).info.status, len(cl.get_metric_history(run_id, "train/loss")))
    files = _tree(out)
    capsys.readouterr()

    assert _resume(run_id, *common) == 2  # was a traceback from Lightning
    err = _error_line(capsys.readouterr().err)
    assert str(last) in err and "unreadable or truncated" in err and "epoch1.ckpt" in err
    after = (cl.get_run(run_id).info.status, len(cl.get_metric_history(run_id, "train/loss")))
    assert after == before == ("FINISHED", 2)
    assert _tree(out) == files
    # the advice works: the epoch checkpoint copied over it resumes (and trains one epoch more)
    last.write_bytes((last.parent / "epoch1.ckpt").read_bytes())
    assert _resume(run_id, *common, "--trainer.max_epochs", "3") == 0
    assert cl.get_run(run_id).info.status == "FINISHED"


@pytest.mark.parametrize(
    ("options", "key", "expected"),
    [
        (["--model.latent_dim", "abc"], "model.latent_dim", "an integer >= 1"),
        (["--model.alpha=-1"], "model.alpha", "a positive number"),
        (["--model.basis", "fourier"], "model.basis", "one of 'time', 'phase'"),
        (["--data.n_steps=3", "--model.alpha=200"], "data.n_steps", "a stable DMP"),
        # the first training step refused subsequences shorter than init_frames, after the run
        # had been created
        (
            ["--model.init_velocity", "encoder", "--model.init_frames", "6"],
            "model.init_frames",
            "at most data.l_sub = 5 with init_velocity 'encoder'",
        ),
    ],
)
def test_print_config_checks_model_values(tmp_path, capsys, options, key, expected):
    # `--print_config --model.latent_dim abc` printed the config without complaint
    cfg = write_config(tmp_path, tmp_path / "missing.npz")  # never read: no data is built
    before = _tree(tmp_path)
    assert _fit(cfg, *options, "--print_config") == 2
    captured = capsys.readouterr()
    err = _error_line(captured.err)
    assert captured.out == "" and f"config key '{key}'" in err and expected in err
    assert _tree(tmp_path) == before and not (tmp_path / "mlflow.db").exists()


@pytest.mark.parametrize(
    "model",
    [
        {"family": "ae_dmp", "latent_dim": 2, "hidden": 8, "hidden2": 8, "n_basis": 5},
        {"family": "ae_dmp_twin", "latent_dim": 2, "hidden": 8, "h": 2, "n_basis": 5},
    ],
    ids=["ae_dmp", "ae_dmp_twin"],
)
def test_one_frame_subsequences_for_a_two_frame_family_are_refused_before_the_run(
    tmp_path, capsys, tiny_demos, model
):
    # `fit --data.l_sub 1` with ae_dmp / ae_dmp_twin created an MLflow run, then its first
    # training step failed with "expected subsequences (B, L >= 2, D) ..." (no config key) and
    # left a FAILED run; VAE-DMP trains l_sub = 1 by its frame path and is not refused
    source = write_source(tiny_demos, tmp_path / "d.npz")
    cfg = tmp_path / "ae.yaml"
    cfg.write_text(yaml.safe_dump(tiny_run_config(1, model, name="cli", source=str(source))))
    uri = f"sqlite:///{tmp_path}/mlflow.db"
    before = _tree(tmp_path)
    for extra in (["--print_config"], ["--tracking-uri", uri, "--out-dir", str(tmp_path / "o")]):
        assert _fit(cfg, "--data.l_sub", "1", "--quiet", *extra) == 2
        err = _error_line(capsys.readouterr().err)
        assert "config key 'data.l_sub' = 1" in err and "at least 2" in err, err
        assert model["family"] in err
    assert _tree(tmp_path) == before and not (tmp_path / "mlflow.db").exists()


# ---------------------------------------------------------------------------------- configs
def test_repeated_config_files_merge_in_order(tmp_path, capsys):
    # `fit -c tiny.yaml -c over.yaml --print_config` printed over.yaml's keys only
    tiny = write_config(tmp_path, tmp_path / "missing.npz")  # never read: no data is built
    over = tmp_path / "over.yaml"
    over.write_text("model: {latent_dim: 4}\ntrainer: {max_epochs: 9}\n")
    assert main(["fit", "-c", str(tiny), "-c", str(over), "--seed", "5", "--print_config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    base = yaml.safe_load(tiny.read_text())
    assert printed["name"] == "cli" and printed["seed"] == 5
    assert printed["model"]["latent_dim"] == 4 and printed["trainer"]["max_epochs"] == 9
    assert printed["model"]["hidden"] == base["model"]["hidden"]  # tiny.yaml's, kept
    assert printed["data"]["source"] == str(tmp_path / "missing.npz")
    assert printed["trainer"]["lr"] == base["trainer"]["lr"]
    assert main(["fit", "-c", str(over), "-c", str(tiny), "--print_config"]) == 0
    swapped = yaml.safe_load(capsys.readouterr().out)
    assert swapped["name"] == "cli" and swapped["trainer"]["max_epochs"] == 2  # tiny.yaml wins
    # a bad value in the later file still fails the check, naming the key
    bad = tmp_path / "bad.yaml"
    bad.write_text("model: {latent_dim: 0}\n")
    assert main(["fit", "-c", str(tiny), "-c", str(bad), "--print_config"]) == 2
    captured = capsys.readouterr()
    assert captured.out == "" and "config key 'model.latent_dim'" in _error_line(captured.err)


def test_print_config_lists_every_model_key_with_its_default(tmp_path, capsys):
    cfg = tmp_path / "only_family.yaml"
    cfg.write_text("model: {family: vae_dmp}\n")
    assert main(["fit", "-c", str(cfg), "--model.h", "7", "--print_config"]) == 0
    printed = yaml.safe_load(capsys.readouterr().out)
    model = printed["model"]
    assert model["family"] == "vae_dmp" and model["h"] == 7
    assert (model["hidden"], model["n_basis"], model["alpha"], model["latent_dim"]) == (
        200,
        50,
        25.0,
        5,
    )
    assert len(model) == 25 and "n_dims" not in model and "n_steps" not in model
    assert printed["trainer"]["max_epochs"] == 100 and printed["tracking"]["record"] is True
    # what it prints is a config: it reads back to the same print
    again = tmp_path / "printed.yaml"
    again.write_text(yaml.safe_dump(printed))
    assert main(["fit", "-c", str(again), "--print_config"]) == 0
    assert yaml.safe_load(capsys.readouterr().out) == {**printed, "name": "only_family"}


def test_help_model_lists_every_family_and_key(capsys):
    from vaedmp.models import factory

    assert main(["fit", "--help-model"]) == 0  # no config needed
    out = capsys.readouterr().out
    for family in factory.FAMILIES:
        assert f"model.family: {family} -- " in out
        for key in factory.model_defaults(family):
            assert f"\n  {key} " in out, key
    assert main(["fit", "--help-model", "ae_dmp"]) == 0
    one = capsys.readouterr().out
    assert one.count("model.family:") == 1 and "hidden2" in one and "\n  h " not in one
    row = next(ln for ln in one.splitlines() if ln.split()[:1] == ["corruption"])
    assert row.split()[1:3] == ["float", "0.1"] and "corruption of the encoder input" in row
    assert main(["fit", "--help-model", "transformer"]) == 2
    assert "model.family" in _error_line(capsys.readouterr().err)


# ---------------------------------------------------------------------------------- resumes
def _histories(cl, run_id: str) -> dict[str, list[tuple[int, float]]]:
    """Every metric of the run with its (step, value) history."""
    return {
        key: sorted((m.step, m.value) for m in cl.get_metric_history(run_id, key))
        for key in cl.get_run(run_id).data.metrics
    }


def test_a_resume_that_cannot_continue_the_run_is_refused_before_it_is_touched(
    tmp_path, capsys, tiny_demos, mlflow_uri
):
    from mlflow.tracking import MlflowClient

    from vaedmp.train.mlflow_model import run_models
    from vaedmp.train.runs import load_run

    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    out = tmp_path / "out"
    common = ["--tracking-uri", mlflow_uri, "--out-dir", str(out), "--quiet"]
    assert _fit(cfg, *common, "--register", "tiny-reg") == 0
    run_id = _run_id(mlflow_uri)
    cl = MlflowClient(tracking_uri=mlflow_uri)
    (registered,) = [m.model_id for m in run_models(cl, cl.get_run(run_id))]
    before, files = _histories(cl, run_id), _tree(out)
    other = tmp_path / "other.yaml"
    other.write_text(cfg.read_text().replace("l_sub: 5", "l_sub: 4"))
    capsys.readouterr()

    refused = [
        # another model shape: the checkpoint failed to load and the FINISHED run ended FAILED
        (["--model.hidden", "32"], "config key 'model.hidden' = 32: expected the value of"),
        (["-c", str(other)], "config key 'data.l_sub' = 4: expected the value of"),
        # nothing left to train: the final metrics were logged again at the same step
        ([], "config key 'trainer.max_epochs' = 2: expected more than the 2 epochs"),
    ]
    for options, expected in refused:
        assert _resume(run_id, *common, *options) == 2
        err = _error_line(capsys.readouterr().err)
        assert expected in err, err
        assert cl.get_run(run_id).info.status == "FINISHED"
        assert _histories(cl, run_id) == before and _tree(out) == files

    # training on: each metric once per step, and the registered version keeps its model (the
    # resume deleted it: models:/tiny-reg/1 was a "Logged model ... not found" traceback)
    assert _resume(run_id, *common, "--trainer.max_epochs", "3") == 0
    after = _histories(cl, run_id)
    assert all(len(h) == len({step for step, _ in h}) for k, h in after.items() if k != "epoch"), {
        k: h for k, h in after.items() if len(h) != len({s for s, _ in h})
    }
    models = [m.model_id for m in run_models(cl, cl.get_run(run_id))]
    assert len(models) == 2 and models[1] == registered  # runs:/RUN/model: the newest
    old = load_run("models:/tiny-reg/1", mlflow_uri).model.state_dict()
    new = load_run(run_id, mlflow_uri).model.state_dict()
    assert any(not np.allclose(old[k].numpy(), new[k].numpy()) for k in new)


@pytest.mark.parametrize("name", ["team/tiny", "tiny:v2", "tiny@prod", "", " ", ".."])
def test_a_model_name_the_registry_refuses_is_one_line_before_training(
    tmp_path, capsys, tiny_demos, mlflow_uri, name
):
    # MLflow refused the name after the whole training (the run FINISHED, unregistered)
    cfg = write_config(tmp_path, write_source(tiny_demos, tmp_path / "d.npz"))
    before = _tree(tmp_path)
    out = str(tmp_path / "out")
    assert (
        _fit(cfg, "--tracking-uri", mlflow_uri, "--out-dir", out, "--quiet", "--register", name)
        == 2
    )
    err = _error_line(capsys.readouterr().err)
    assert f"config key '--register' = {name!r}: expected a model name without" in err
    assert _tree(tmp_path) == before and not (tmp_path / "mlflow.db").exists()
