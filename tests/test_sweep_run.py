"""A real sweep at tiny size: train() per trial, nested MLflow runs, pruned and failed trials,
``sweep status``, ``trial_config`` for ``fit --from-trial``, the CLI and the dashboard."""

from __future__ import annotations

import json
import socket
import urllib.request

import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient

from vaedmp.cli import main
from vaedmp.errors import ConfigError
from vaedmp.sweep.runner import run_sweep
from vaedmp.sweep.spec import from_dict
from vaedmp.sweep.status import format_status, start_dashboard, study_status, trial_config


def tiny_spec(base, **changes):
    d = {
        "study": "tiny",
        "base": base,
        # l_sub = 40 > n_steps = 30: an impossible combination, recorded as failed
        "space": {
            "data.l_sub": {"choices": [10, 20, 40]},
            "model.latent_dim": {"type": "int", "low": 2, "high": 3},
        },
        "n_trials": 5,
        "sampler": {"name": "grid", "seed": 0},
        "pruner": {"name": "median", "n_startup_trials": 1, "n_warmup_steps": 0},
    }
    d.update(changes)
    return from_dict(d)


@pytest.fixture(scope="module")
def swept(tmp_path_factory, sweep_base):
    tmp = tmp_path_factory.mktemp("sweep")
    storage = f"sqlite:///{tmp / 'optuna.db'}"
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    import os

    old = os.getcwd()
    os.chdir(tmp)
    try:
        result = run_sweep(
            tiny_spec(sweep_base()),
            storage=storage,
            tracking_uri=uri,
            out_dir=str(tmp / "out"),
            verbose=False,
        )
    finally:
        os.chdir(old)
    return result, storage, uri, tmp


def test_sweep_trials_states_and_nested_runs(swept):
    result, storage, uri, _ = swept
    study = optuna.load_study(study_name="tiny", storage=storage)
    trials = study.get_trials()
    states = {t.state.name for t in trials}
    assert len(trials) == 5 and "COMPLETE" in states and "FAIL" in states
    impossible = [t for t in trials if t.params["data.l_sub"] == 40]
    assert impossible and all(t.state.name == "FAIL" for t in impossible)
    assert all(t.user_attrs["fail_reason"] for t in impossible)

    client = MlflowClient(uri)
    parent = client.get_run(result.parent_run_id)
    assert parent.info.status == "FINISHED"
    children = client.search_runs(
        [result.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{result.parent_run_id}'"
    )
    by_number = {int(r.data.tags["optuna.trial_number"]): r for r in children}
    assert set(by_number) == {t.number for t in trials}  # one child run per trial
    expected = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}
    for t in trials:
        run = by_number[t.number]
        assert run.info.status == expected[t.state.name]
        if t.state.name == "FAIL":
            assert run.data.tags["vaedmp.failure"]
        if t.state.name == "COMPLETE":
            assert len(client.get_metric_history(run.info.run_id, "val/gen_mse")) >= 3  # per epoch
            assert run.data.params["data.l_sub"] == str(t.params["data.l_sub"])
    best = study.best_trial
    best_runs = [r for r in children if r.data.tags.get("optuna.best_trial") == "true"]
    assert [int(r.data.tags["optuna.trial_number"]) for r in best_runs] == [best.number]
    assert result.best_run_ids == [best_runs[0].info.run_id]
    # the objective is the generation error in radians: sqrt of the run's val/gen_mse
    assert best.value == pytest.approx(best_runs[0].data.metrics["val/gen_mse"] ** 0.5, rel=1e-5)
    arts = {a.path for a in client.list_artifacts(result.parent_run_id)}
    plots = {a.path for a in client.list_artifacts(result.parent_run_id, "plots")}
    assert "best_config.yaml" in arts
    assert {"plots/optimization_history.png", "plots/parallel_coordinate.png"} <= plots


def test_status_and_trial_config(swept):
    result, storage, uri, tmp = swept
    status = study_status(storage, "tiny")
    assert sum(status["states"].values()) == 5
    best = status["best"][0]
    text = format_status(status)
    assert f"best trial {best['number']}" in text and "FAIL" in text
    cfg = trial_config(storage, "tiny")
    assert cfg["data"]["l_sub"] == best["params"]["data.l_sub"]
    assert cfg["tracking"]["uri"] is None
    from vaedmp.train.config import load_config

    assert load_config(cfg).model["latent_dim"] == best["params"]["model.latent_dim"]
    with pytest.raises(ConfigError):
        trial_config(storage, "tiny", 99)
    with pytest.raises(ConfigError):
        study_status(storage, "no-such-study")


def test_cli_status_and_continue(swept, sweep_base, capsys, tmp_path):
    result, storage, uri, tmp = swept
    assert main(["sweep", "status", "tiny", "--storage", storage, "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["study"] == "tiny" and len(out["trials"]) == 5
    spec_file = tmp_path / "tiny.yaml"
    spec_file.write_text(yaml.safe_dump(tiny_spec(sweep_base()).to_dict()))
    # the same command again continues the same study (budget already used: no new trial)
    assert main(["sweep", str(spec_file), "--storage", storage, "--tracking-uri", uri]) == 0
    assert len(optuna.load_study(study_name="tiny", storage=storage).get_trials()) == 5
    assert main(["sweep", "status", "tiny", "--storage", str(tmp_path / "missing.db")]) == 2


def test_dashboard_binds_localhost(swept):
    _, storage, _, _ = swept
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    proc = start_dashboard(storage, port=port)
    try:
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/api/studies", timeout=5) as resp:
            studies = json.loads(resp.read())
        assert any(s["study_name"] == "tiny" for s in studies["study_summaries"])
    finally:
        proc.terminate()
        proc.wait(10)


def test_fit_from_trial_retrains_the_trials_config(swept, capsys, tmp_path):
    result, storage, uri, tmp = swept
    study = optuna.load_study(study_name="tiny", storage=storage)
    done = [t for t in study.get_trials() if t.state.name == "COMPLETE"]
    number = done[-1].number
    assert (
        main(["fit", "--from-trial", f"tiny:{number}", "--storage", storage, "--print_config"]) == 0
    )
    printed = yaml.safe_load(capsys.readouterr().out)
    assert printed["data"]["l_sub"] == done[-1].params["data.l_sub"]
    assert printed["model"]["latent_dim"] == done[-1].params["model.latent_dim"]
    # retrain the best trial for real, into a fresh MLflow store
    new_uri = f"sqlite:///{tmp_path / 'retrain.db'}"
    code = main(
        [
            "fit",
            "--from-trial",
            "tiny",
            "--storage",
            storage,
            "--tracking-uri",
            new_uri,
            "--quiet",
            "--no-record",
            "--out-dir",
            str(tmp_path / "out"),
        ]
    )
    assert code == 0
    runs = MlflowClient(new_uri).search_runs(
        [e.experiment_id for e in MlflowClient(new_uri).search_experiments()]
    )
    assert len(runs) == 1 and runs[0].info.status == "FINISHED"
    assert runs[0].data.params["data.l_sub"] == str(study.best_trial.params["data.l_sub"])
    assert main(["fit", "--from-trial", "tiny:99", "--storage", storage]) == 2


def test_status_gives_a_pruned_trial_no_objective_value(tmp_path):
    """Optuna stores a pruned trial's last intermediate (an epoch's MSE) as its value."""
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    study = optuna.create_study(study_name="p", storage=storage)
    study.set_user_attr("objective_names", ["val/gen_rmse"])

    def objective(trial):
        x = trial.suggest_float("model.alpha", 5.0, 50.0)
        trial.report(0.0004, step=0)  # the monitored val/gen_mse of epoch 1
        if trial.number == 1:
            raise optuna.TrialPruned()
        return x

    study.optimize(objective, n_trials=2)
    assert study.trials[1].state.name == "PRUNED" and study.trials[1].values == [0.0004]
    status = study_status(storage, "p")
    pruned = status["trials"][1]
    assert pruned["state"] == "PRUNED" and pruned["values"] is None and pruned["last_step"] == 0
    assert status["trials"][0]["values"] == study.trials[0].values
    assert "0.0004" not in format_status(status)
