"""MLflow Models and complete run records, on a real SQLite store and a real ``vaedmp fit``.

One fit (module fixture) of a config whose model section sets only ``family`` and
``latent_dim``, run inside a fresh git checkout with ``--register``: its MLflow Model is loaded
in a fresh process, through the registry and through ``load_run``; its params, config.yaml,
tags, dataset input and recording are checked against each other.
"""

from __future__ import annotations

import contextlib
import getpass
import io
import json
import subprocess
import sys
from pathlib import Path

import mlflow
import mlflow.models
import numpy as np
import pytest
import yaml
from mlflow.tracking._tracking_service.utils import _use_tracking_uri

from conftest import make_demos
from vaedmp.cli import main
from vaedmp.errors import VaedmpError
from vaedmp.models.base import predict
from vaedmp.train import tracking
from vaedmp.train.config import load_config, resolved_dict
from vaedmp.train.runs import load_run

REGISTERED = "vaedmp-tiny"


def _git(cwd: Path, *args: str) -> str:
    out = subprocess.run(
        ["git", "-c", "user.name=t", "-c", "user.email=t@example.org", *args],
        cwd=cwd,
        capture_output=True,
        text=True,
        check=True,
    )
    return out.stdout.strip()


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """``vaedmp fit -c cfg.yaml --register vaedmp-tiny`` in a git checkout: what it made."""
    root = tmp_path_factory.mktemp("mlflow-model")
    _git(root, "init", "-q")
    _git(root, "commit", "-q", "--allow-empty", "-m", "init")
    demos = make_demos()
    source = root / "demos.npz"
    np.savez(
        source,
        values=demos.values,
        labels=np.array(demos.labels),
        joint_names=np.array(demos.joint_names),
        dt=demos.dt,
    )
    raw = {
        "name": "mm",
        "model": {"family": "vae_dmp", "latent_dim": 2},  # every other key: the default
        "data": {"source": str(source), "n_steps": None, "l_sub": 5, "stride": 3},
        "trainer": {"max_epochs": 1, "anneal_epochs": 1, "limit_train_batches": 2},
        "tracking": {"record": True, "log_checkpoint": False},
    }
    cfg_file = root / "mm.yaml"
    cfg_file.write_text(yaml.safe_dump(raw))
    uri = f"sqlite:///{root / 'mlflow.db'}"
    out = io.StringIO()
    with pytest.MonkeyPatch.context() as mp:
        mp.chdir(root)
        mp.delenv("MLFLOW_TRACKING_URI", raising=False)
        argv = ["fit", "-c", str(cfg_file), "--tracking-uri", uri, "--quiet"]
        with contextlib.redirect_stdout(out):
            code = main([*argv, "--out-dir", str(root / "out"), "--register", REGISTERED])
    printed = out.getvalue()
    assert code == 0, printed
    run_id = next(x.split()[1] for x in printed.splitlines() if x.startswith("run "))
    from mlflow.tracking import MlflowClient

    return {
        "root": root,
        "uri": uri,
        "run_id": run_id,
        "printed": printed,
        "cfg_file": cfg_file,
        "client": MlflowClient(tracking_uri=uri),
        "commit": _git(root, "rev-parse", "HEAD"),
    }


FRESH = """
import sys, numpy as np, mlflow
mlflow.set_tracking_uri(sys.argv[1])
model = mlflow.pyfunc.load_model(sys.argv[2])
x = np.load(sys.argv[3])
np.save(sys.argv[4], model.predict(x))
np.save(sys.argv[5], model.predict(x, params={"mode": "reconstruct"}))
"""


def test_pyfunc_model_in_a_fresh_process_predicts_like_load_run(fitted):
    run_id, uri, cl = fitted["run_id"], fitted["uri"], fitted["client"]
    loaded = load_run(run_id, uri)
    demos = loaded.demos
    x = fitted["root"] / "x.npy"
    np.save(x, demos.values)
    gen, rec = fitted["root"] / "gen.npy", fitted["root"] / "rec.npy"
    out = subprocess.run(
        [sys.executable, "-c", FRESH, uri, f"runs:/{run_id}/model", x, gen, rec],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=fitted["root"],
    )
    assert out.returncode == 0, out.stderr[-3000:]
    want = predict(loaded.model, demos)
    assert np.load(gen).shape == demos.values.shape
    np.testing.assert_allclose(np.load(gen), want.gen, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(np.load(rec), want.recon, rtol=1e-6, atol=1e-9)
    assert not np.allclose(np.load(gen), np.load(rec))  # the mode param is used
    # the logged model: found by search_logged_models, no pickle, a tensor signature, an example
    exp_id = cl.get_run(run_id).info.experiment_id
    import mlflow

    with _use_tracking_uri(uri):  # the fluent API's URI, restored after
        (logged,) = mlflow.search_logged_models(experiment_ids=[exp_id], output_format="list")
        local = Path(mlflow.artifacts.download_artifacts(f"models:/{logged.model_id}"))
    assert (logged.name, logged.source_run_id) == ("model", run_id)
    assert logged.params["model.hidden"] == "200"  # the run's params travel with the model
    meta = yaml.safe_load((local / "MLmodel").read_text())
    assert meta["flavors"]["python_function"]["loader_module"] == "vaedmp.train.mlflow_model"
    inputs = json.loads(meta["signature"]["inputs"])
    assert inputs[0]["tensor-spec"]["shape"] == [-1, demos.n_steps, demos.n_dims]
    assert meta["saved_input_example_info"]["type"] == "ndarray"
    assert not list(local.rglob("*.pkl")) and (local / "data" / "model.pt").is_file()


def test_registered_model_loads_through_load_run(fitted):
    run_id, uri = fitted["run_id"], fitted["uri"]
    assert f"registered model {REGISTERED} version 1 (models:/{REGISTERED}/1)" in fitted["printed"]
    by_run = load_run(run_id, uri)
    for ref in (f"models:/{REGISTERED}/1", f"models:/{REGISTERED}/latest"):
        got = load_run(ref, uri)
        assert got.run_id == run_id and got.config == by_run.config
        a, b = got.model.state_dict(), by_run.model.state_dict()
        assert all(np.array_equal(a[k].numpy(), b[k].numpy()) for k in a)
    with pytest.raises(VaedmpError, match="models:/nope/1"):
        load_run("models:/nope/1", uri)
    # every --run option takes it: predict writes the registered model's trajectories
    npz = fitted["root"] / "pred.npz"
    with contextlib.redirect_stdout(io.StringIO()):
        code = main(
            ["predict", "--run", f"models:/{REGISTERED}/1", "-o", str(npz)]
            + ["--tracking-uri", uri]
        )
    assert code == 0
    with np.load(npz) as f:
        np.testing.assert_allclose(f["x"], predict(by_run.model, by_run.demos).gen)
        assert str(f["run_id"]) == run_id


def test_run_record_holds_the_resolved_config_and_provenance(fitted):
    run_id, cl = fitted["run_id"], fitted["client"]
    run = cl.get_run(run_id)
    params, tags = run.data.params, run.data.tags
    # the config file set only family and latent_dim; the params hold every model default
    assert params["model.latent_dim"] == "2"
    assert (params["model.hidden"], params["model.n_basis"], params["model.alpha"]) == (
        "200",
        "50",
        "25.0",
    )
    assert params["trainer.lr"] == "0.001" and params["tracking.record"] == "True"
    want = resolved_dict(load_config(fitted["cfg_file"]))
    logged = yaml.safe_load(
        Path(
            __import__("mlflow").artifacts.download_artifacts(
                run_id=run_id, artifact_path="config.yaml", tracking_uri=fitted["uri"]
            )
        ).read_text()
    )
    assert logged == want and len(logged["model"]) > 20
    assert tags["mlflow.source.git.commit"] == fitted["commit"]
    assert tags["mlflow.user"] == getpass.getuser()
    assert run.info.run_name == "mm-vae_dmp-d2-lsub5-s0"


def test_dataset_input_and_recording_carry_the_run_hash(fitted, tmp_path):
    from rerun.chunk import RrdReader

    run_id, cl, uri = fitted["run_id"], fitted["client"], fitted["uri"]
    run = cl.get_run(run_id)
    (inp,) = run.inputs.dataset_inputs
    ds = inp.dataset
    run_hash = run.data.params["data.hash"]
    assert ds.digest == run_hash == run.data.tags["vaedmp.data.hash"]
    assert ds.name == run.data.params["data.name"]
    assert str(fitted["root"] / "demos.npz") in ds.source
    assert {t.key: t.value for t in inp.tags}["mlflow.data.context"] == "train"
    import mlflow.artifacts

    rrd = mlflow.artifacts.download_artifacts(
        run_id=run_id, artifact_path="recording.rrd", dst_path=str(tmp_path), tracking_uri=uri
    )
    meta: dict = {}
    for c in RrdReader(rrd).stream().filter(content="/meta", is_static=True).to_chunks():
        for row in c.to_record_batch().to_pylist():
            meta.update({k: v for k, v in row.items() if v is not None})
    assert meta["data_hash"] == [run_hash]


def test_pyfunc_predict_refuses_no_demonstrations_and_non_finite_angles(fitted):
    # (0, T, D) was torch's "cannot reshape tensor of 0 elements" traceback; a NaN angle gave
    # NaN trajectories without a word
    run_id, uri = fitted["run_id"], fitted["uri"]
    with _use_tracking_uri(uri):
        model = mlflow.pyfunc.load_model(f"runs:/{run_id}/model")
    x = load_run(run_id, uri).demos.values[:2].astype(np.float64)
    empty = x[:0]
    with pytest.raises(VaedmpError, match=r"input of shape \(0, .*N >= 1"):
        model.predict(empty)
    bad = x.copy()
    bad[1, 3, 0] = np.nan
    for mode in ("generate", "reconstruct"):
        with pytest.raises(VaedmpError, match=r"input holds NaN or inf \(1 of \d+ values\)"):
            model.predict(bad, params={"mode": mode})
    assert np.isfinite(model.predict(x)).all()


def test_git_commit_is_none_outside_a_checkout(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert tracking.git_commit() is None
    assert "mlflow.source.git.commit" not in tracking.provenance_tags()
    assert tracking.provenance_tags()["mlflow.user"] == getpass.getuser()


def test_relogging_a_resumed_runs_model_keeps_one_and_the_registered_one(fitted, tmp_path):
    """Last in the file: the run's model is logged again here, as a resume does."""
    from vaedmp.train.artifact import MODEL_ARTIFACT
    from vaedmp.train.mlflow_model import log_pyfunc, run_models

    run_id, cl = fitted["run_id"], fitted["client"]
    (registered,) = [m.model_id for m in run_models(cl, cl.get_run(run_id))]
    pt = tracking.download(run_id, MODEL_ARTIFACT, fitted["uri"], tmp_path)
    example = load_run(run_id, fitted["uri"]).demos.values[:1]
    first = log_pyfunc(cl, run_id, pt, example, replace=True)
    newest = log_pyfunc(cl, run_id, pt, example, replace=True)
    # the unregistered earlier model goes; the registered version's stays (its deletion broke
    # models:/vaedmp-tiny/1), and runs:/RUN/model is the newest
    assert [m.model_id for m in run_models(cl, cl.get_run(run_id))] == [newest, registered]
    assert first != newest
    assert load_run(f"models:/{REGISTERED}/1", fitted["uri"]).run_id == run_id
    with _use_tracking_uri(fitted["uri"]):
        info = mlflow.models.get_model_info(f"runs:/{run_id}/model")
    assert info.model_id == newest


@pytest.fixture
def mlflow_server(tmp_path):
    """``mlflow server`` on a free 127.0.0.1 port with a SQLite store in tmp_path; its URI."""
    import os
    import signal
    import socket
    import time
    import urllib.request

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    mlflow_bin = Path(sys.executable).parent / "mlflow"
    cmd = [str(mlflow_bin), "server", "--backend-store-uri", f"sqlite:///{tmp_path / 's.db'}"]
    cmd += ["--artifacts-destination", str(tmp_path / "art"), "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--workers", "1"]
    proc = subprocess.Popen(
        cmd,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    uri = f"http://127.0.0.1:{port}"
    try:
        deadline = time.monotonic() + 180
        while True:
            try:
                with urllib.request.urlopen(f"{uri}/health", timeout=2) as r:
                    if r.read().strip() == b"OK":
                        break
            except OSError:
                if proc.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError("mlflow server did not start") from None
                time.sleep(0.5)
        yield uri
    finally:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)


@pytest.mark.slow  # an mlflow server and a training run (about a minute)
def test_model_over_http_registers_and_loads(mlflow_server, tmp_path, monkeypatch):
    import mlflow

    from conftest import tiny_run_config
    from vaedmp.train.api import train
    from vaedmp.train.mlflow_model import register

    monkeypatch.chdir(tmp_path)
    demos = make_demos()
    res = train(
        tiny_run_config(1),
        demos=demos,
        tracking_uri=mlflow_server,
        out_dir=tmp_path,
        progress=False,
    )
    assert register(mlflow_server, res.model_id, "http-model") == 1
    got = load_run("models:/http-model/1", mlflow_server, demos=demos)
    assert got.run_id == res.run_id
    with _use_tracking_uri(mlflow_server):
        pyfunc = mlflow.pyfunc.load_model(f"runs:/{res.run_id}/model")
    np.testing.assert_allclose(
        pyfunc.predict(demos.values), predict(got.model, got.demos).gen, rtol=1e-6, atol=1e-9
    )


def test_a_plain_vaes_model_reconstructs_by_default(train_tiny, tiny_demos, mlflow_uri):
    """The plain VAE has no dynamics: its MLflow Model's ``mode`` defaults to reconstruct (in
    the signature, which MLflow applies when it checks the input example, and in predict)."""
    import mlflow

    from conftest import tiny_run_config

    cfg = tiny_run_config(1, {"family": "vae", "latent_dim": 2, "hidden": 16})
    res = train_tiny(cfg)
    with _use_tracking_uri(mlflow_uri):
        pyfunc = mlflow.pyfunc.load_model(f"runs:/{res.run_id}/model")
    params = pyfunc.metadata.get_params_schema().to_dict()
    assert params == [{"name": "mode", "type": "string", "default": "reconstruct", "shape": None}]
    x = tiny_demos.values[:2]
    out = pyfunc.predict(x)
    np.testing.assert_allclose(out, pyfunc.predict(x, params={"mode": "reconstruct"}))
    assert out.shape == x.shape
    with pytest.raises(VaedmpError, match="no dynamics"):
        pyfunc.predict(x, params={"mode": "generate"})


def test_registering_a_new_version_prints_nothing_of_mlflows_own(fitted, capsys):
    """MLflow printed "Registered model ... already exists. Creating a new version ..." and
    "Created version '2' ..." on stderr, beside the command's own line."""
    from vaedmp.train.mlflow_model import register, resolve_model_uri

    cl = fitted["client"]
    _, model_id = resolve_model_uri(cl, f"models:/{REGISTERED}/1")
    capsys.readouterr()
    version = register(fitted["uri"], model_id, f"{REGISTERED}-again")  # a new name
    again = register(fitted["uri"], model_id, f"{REGISTERED}-again")  # its version 2
    assert (version, again) == (1, 2)
    assert capsys.readouterr().err == ""
