"""Bad input to ``vaedmp sweep FILE``: one line naming the file, line or key, and nothing written.

Each case fails before a trial trains, so the command runs in a second or two: no Optuna
database, no MLflow store, no checkpoint folder is left behind.
"""

from __future__ import annotations

import optuna
import pytest
import yaml

from conftest import mechanics_spec
from vaedmp.cli import main
from vaedmp.sweep.runner import run_sweep

BASE = {
    "name": "tiny",
    "model": {"family": "vae_dmp", "latent_dim": 2},
    "data": {"source": "deepmimic", "n_steps": 30, "l_sub": 10},
    "trainer": {"max_epochs": 1},
}
SPACE = {"model.latent_dim": {"type": "int", "low": 2, "high": 3}}


def write_sweep(tmp_path, **changes):
    """A sweep file in ``tmp_path/sweeps`` (block style: one key a line); its path."""
    d = {"study": "bad", "base": BASE, "space": SPACE, "n_trials": 2, "pruner": "none"}
    d.update(changes)
    folder = tmp_path / "sweeps"
    folder.mkdir(exist_ok=True)
    path = folder / "s.yaml"
    path.write_text(yaml.safe_dump(d, sort_keys=False, default_flow_style=False))
    return path


def run_cli(tmp_path, path, *options):
    """``vaedmp sweep PATH`` with its stores in ``tmp_path/stores``; (exit code, the files there)."""
    stores = tmp_path / "stores"
    argv = ["sweep", str(path), "--out-dir", str(stores / "out")]
    if "--storage" not in options:
        argv += ["--storage", f"sqlite:///{stores / 'optuna.db'}"]
    if "--tracking-uri" not in options:
        argv += ["--tracking-uri", f"sqlite:///{stores / 'mlflow.db'}"]
    code = main([*argv, *options])
    return code, sorted(p.name for p in stores.glob("*")) if stores.exists() else []


def line_of(path, text):
    """The 1-based line of ``path`` that contains ``text``."""
    return next(i for i, ln in enumerate(path.read_text().splitlines(), 1) if text in ln)


def located_error(tmp_path, capsys, changes, written):
    """Run a sweep file with ``changes``: exit 2, nothing written, one line at ``written``."""
    path = write_sweep(tmp_path, **changes)
    code, files = run_cli(tmp_path, path)
    err = capsys.readouterr().err.strip()
    assert code == 2 and files == []
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    assert err.startswith(f"vaedmp sweep: error: {path}:{line_of(path, written)}: ")
    return err


@pytest.mark.parametrize(
    ("changes", "key", "written"),
    [
        (  # a parameter the model family does not have: every trial failed in load_config
            {"space": {**SPACE, "model.latent_dims": {"type": "int", "low": 2, "high": 3}}},
            "space.model.latent_dims",
            "model.latent_dims:",
        ),
        (  # a misspelt section
            {"space": {"modle.latent_dim": {"type": "int", "low": 2, "high": 3}}},
            "space.modle.latent_dim",
            "modle.latent_dim:",
        ),
        ({"overrides": ["trainer.max_epochz=1"]}, "overrides", "overrides:"),
        (
            {"base": {**BASE, "model": {"family": "vae_dmpp"}}},
            "base.model.family",
            "family: vae_dmpp",
        ),
        (  # a value the model's own checks refuse at one end of the range: those trials failed
            {"space": {**SPACE, "model.alpha": {"type": "float", "low": -1.0, "high": 25.0}}},
            "space.model.alpha",
            "model.alpha:",
        ),
        (  # several devices: every trial would have trained in a process (and run) per device
            {"base": {**BASE, "trainer": {"max_epochs": 1, "devices": 2}}},
            "base.trainer.devices",
            "devices: 2",
        ),
        (  # a device count the CPU accelerator refuses: Lightning's TypeError in every trial
            {"base": {**BASE, "trainer": {"max_epochs": 1, "accelerator": "cpu", "devices": -1}}},
            "base.trainer.devices",
            "devices: -1",
        ),
    ],
)
def test_a_trial_config_the_training_config_refuses_is_one_line_and_writes_nothing(
    tmp_path, capsys, changes, key, written
):
    err = located_error(tmp_path, capsys, changes, written)
    assert f"config key {key!r}" in err


def test_a_choice_the_training_config_refuses_is_named_with_its_value(tmp_path, capsys):
    space = {"model.family": {"choices": ["vae_dmp", "no_such_family"]}}
    code, files = run_cli(tmp_path, write_sweep(tmp_path, space=space))
    err = capsys.readouterr().err
    assert code == 2 and files == []
    assert "'space.model.family' = 'no_such_family'" in err


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"sampler": {"name": "tpe", "n_startup_trial": 3}}, "sampler"),
        ({"pruner": {"name": "median", "warmup": 3}}, "pruner"),
    ],
)
def test_a_bad_sampler_or_pruner_argument_leaves_no_database(tmp_path, capsys, changes, key):
    path = write_sweep(tmp_path, **changes)
    code, files = run_cli(tmp_path, path)
    err = capsys.readouterr().err.strip()
    assert code == 2 and files == []  # the Optuna database was created before the sampler
    assert err.startswith(f"vaedmp sweep: error: {path}:{line_of(path, key + ':')}: ")
    assert f"config key {key!r}" in err


@pytest.mark.parametrize(
    ("options", "key"),
    [
        (("--threads", "0"), "--threads"),
        (("--tracking-uri", "foo://nowhere"), "tracking_uri"),
        (("--tracking-uri", "runs/mlflow.db"), "--tracking-uri"),
    ],
)
def test_bad_options_are_one_line_and_write_nothing(tmp_path, capsys, options, key):
    code, files = run_cli(tmp_path, write_sweep(tmp_path), *options)
    err = capsys.readouterr().err.strip()
    assert code == 2 and files == []
    assert len(err.splitlines()) == 1 and f"config key {key!r}" in err


def test_a_plain_path_as_the_files_tracking_uri_names_its_key(tmp_path, capsys):
    path = write_sweep(tmp_path, tracking_uri="mlflow.db")
    code = main(["sweep", str(path), "--storage", f"sqlite:///{tmp_path / 'o.db'}"])
    err = capsys.readouterr().err
    assert code == 2 and not (tmp_path / "o.db").exists()
    assert "config key 'tracking_uri' = 'mlflow.db'" in err and "sqlite:///" in err


def test_threads_zero_through_the_api_is_a_config_error(tmp_path):
    from vaedmp.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        run_sweep(mechanics_spec(), storage=f"sqlite:///{tmp_path / 'o.db'}", threads=0)
    assert info.value.key == "threads" and not (tmp_path / "o.db").exists()


def h_as_int(trial: optuna.Trial) -> float:
    """Stand-in objective of the first sweep: ``model.h`` an int in 3..5."""
    return float(trial.suggest_int("model.h", 3, 5))


def test_continuing_a_study_with_another_kind_of_parameter_is_refused(tmp_path, capsys):
    storage, uri = f"sqlite:///{tmp_path / 'o.db'}", f"sqlite:///{tmp_path / 'm.db'}"
    space = {"model.h": {"type": "int", "low": 3, "high": 5}}
    spec = mechanics_spec(n_trials=2, study="kinds", space=space)
    run_sweep(spec, storage=storage, tracking_uri=uri, objective=h_as_int, verbose=False)
    # a wider range of the same kind continues the study
    wider = mechanics_spec(
        n_trials=3, study="kinds", space={"model.h": {"type": "int", "low": 3, "high": 8}}
    )
    run_sweep(wider, storage=storage, tracking_uri=uri, objective=h_as_int, verbose=False)
    assert len(optuna.load_study(study_name="kinds", storage=storage).trials) == 3

    # the same parameter as a categorical: before, every new trial failed in its first suggest
    # ("Cannot set different distribution kind ..."), with no fail reason, and the command exited 0
    path = write_sweep(
        tmp_path,
        study="kinds",
        base={"name": "b", "model": {"family": "vae_dmp"}},
        space={"model.h": {"choices": [3, 4]}},
        n_trials=5,
    )
    capsys.readouterr()  # MLflow's lines of the first sweeps
    code = main(["sweep", str(path), "--storage", storage, "--tracking-uri", uri])
    err = capsys.readouterr().err.strip()
    assert code == 2 and "Traceback" not in err
    assert err.startswith(f"vaedmp sweep: error: {path}:{line_of(path, 'model.h:')}: ")
    assert "config key 'space.model.h'" in err and "IntDistribution" in err
    study = optuna.load_study(study_name="kinds", storage=storage)
    assert len(study.trials) == 3 and study.user_attrs["n_trials"] == 3  # nothing written


@pytest.mark.parametrize(
    ("changes", "states"),
    [
        ({}, ["FAIL"]),  # one by one: the sweep stops after the first trial
        (  # batched: after the first batch, both of its trials trained and failed
            {"ensemble": 2, "space": {"trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2}}},
            ["FAIL", "FAIL"],
        ),
    ],
    ids=["one-by-one", "batched"],
)
def test_a_metric_the_runs_do_not_log_stops_the_sweep_after_the_first_trials(
    tmp_path, capsys, changes, states
):
    """A misspelt objective metric: the trials trained to their end, then failed on it; the
    rerun refuses before training another."""
    path = write_sweep(tmp_path, objective={"metric": "val/gen_rmsee"}, n_trials=4, **changes)
    storage = f"sqlite:///{tmp_path / 'stores' / 'optuna.db'}"
    for attempt in ("first", "rerun"):
        code, _ = run_cli(tmp_path, path, "--workers", "1")
        err = [ln for ln in capsys.readouterr().err.splitlines() if "error" in ln]
        assert code == 2 and len(err) == 1, (attempt, err)
        assert "config key 'objective.metric' = 'val/gen_rmsee'" in err[0]
        assert "val/gen_mse" in err[0]
        trials = optuna.load_study(study_name="bad", storage=storage).trials
        assert [t.state.name for t in trials] == states, attempt
        if len(states) > 1:
            assert all(t.user_attrs["ensemble_trials"] == [0, 1] for t in trials)
        else:
            assert "the sweep stopped after that trial" in err[0]


@pytest.mark.parametrize(
    ("changes", "written", "expected"),
    [
        ({"ensemble": 0}, "ensemble: 0", "an integer >= 1"),
        (  # the trials of one batched model cannot each have their own training seconds
            {"ensemble": 2, "objective": {"metric": "val/gen_rmse", "train_time": True}},
            "ensemble: 2",
            "objective.train_time",
        ),
        (  # a base config an ensemble cannot train: every trial would fail on it
            {"ensemble": 2, "base": {**BASE, "trainer": {"max_epochs": 1, "max_steps": 5}}},
            "ensemble: 2",
            "max_steps is not supported",
        ),
    ],
)
def test_an_ensemble_the_trials_cannot_have_is_one_line_and_writes_nothing(
    tmp_path, capsys, changes, written, expected
):
    err = located_error(tmp_path, capsys, changes, written)
    assert "config key 'ensemble'" in err and expected in err


def test_ensemble_zero_on_the_command_line_names_the_option(tmp_path, capsys):
    code, files = run_cli(tmp_path, write_sweep(tmp_path), "--ensemble", "0")
    err = capsys.readouterr().err.strip()
    assert code == 2 and files == []
    assert len(err.splitlines()) == 1 and "ensemble" in err and "an integer >= 1" in err


def test_an_ensemble_with_a_stand_in_objective_is_refused(tmp_path):
    from vaedmp.errors import ConfigError

    with pytest.raises(ConfigError) as info:
        run_sweep(
            mechanics_spec(),
            storage=f"sqlite:///{tmp_path / 'o.db'}",
            objective=h_as_int,
            ensemble=2,
        )
    assert info.value.key == "ensemble" and not (tmp_path / "o.db").exists()
