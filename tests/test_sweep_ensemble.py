"""Sweep trials trained K at a time as one batched model (``ensemble: K``), for real.

A batched trial gives the value it gives trained one by one, keeps its own MLflow child run
under the sweep's parent run, is pruned on its own, and a SIGTERM or kill -9 of its worker
fails and retries every trial of its batch (``test_sweep_recovery.py`` has the CLI runs).
"""

from __future__ import annotations

import optuna
import pytest
from mlflow.tracking import MlflowClient

from vaedmp.sweep.batched import ENSEMBLE_TAG
from vaedmp.sweep.runner import prepare_study, run_sweep
from vaedmp.sweep.spec import from_dict


def spec(base, **changes):
    d = {
        "study": "batched",
        "base": base,
        "space": {
            "trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2, "log": True},
            "model.encoder_kl": {"choices": [0.0, 1.0]},
        },
        "n_trials": 5,
        "sampler": {"name": "random", "seed": 0},
        "pruner": "none",
    }
    d.update(changes)
    return from_dict(d)


def sweep(tmp_path, name, s, **options):
    storage = f"sqlite:///{tmp_path / f'{name}.db'}"
    uri = f"sqlite:///{tmp_path / f'{name}-mlflow.db'}"
    result = run_sweep(
        s, storage=storage, tracking_uri=uri, out_dir=str(tmp_path / name), verbose=False, **options
    )
    return result, optuna.load_study(study_name=s.study, storage=storage), uri


def by_number(study):
    return {t.number: t for t in study.get_trials()}


@pytest.mark.parametrize(
    "space",
    [
        None,  # every trial shares the shape: batches of 3, then 2
        {  # the latent size changes the shape: trials train with those of their own size
            "trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2, "log": True},
            "model.latent_dim": {"choices": [2, 3]},
        },
        {  # VAE-DMP's alpha does not: each member steps eq. (8) with its own
            "trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2, "log": True},
            "model.alpha": {"type": "float", "low": 10.0, "high": 30.0},
        },
    ],
    ids=["one-shape", "two-shapes", "alpha"],
)
def test_batched_trials_give_their_one_by_one_values_and_keep_their_own_runs(
    tmp_path, sweep_base, space
):
    changes = {"space": space} if space else {}
    base = sweep_base(max_epochs=4)
    _, alone, _ = sweep(tmp_path, "alone", spec(base, **changes))
    result, batched, uri = sweep(tmp_path, "batched", spec(base, **changes), ensemble=3)
    one, many = by_number(alone), by_number(batched)
    assert len(many) == 5 and all(t.state.name == "COMPLETE" for t in many.values())
    for n, t in many.items():
        assert t.params == one[n].params  # the same sampler draws, in the same order
        assert t.value == pytest.approx(one[n].value, rel=1e-4), n
    groups = {n: t.user_attrs.get("ensemble_trials") for n, t in many.items()}
    if space is None or "model.alpha" in space:
        assert groups == {0: [0, 1, 2], 1: [0, 1, 2], 2: [0, 1, 2], 3: [3, 4], 4: [3, 4]}
    else:  # asked 3 then 2; within a batch, the trials of one latent size train together
        sizes = {n: t.params["model.latent_dim"] for n, t in many.items()}
        for n, group in groups.items():
            batch = [0, 1, 2] if n < 3 else [3, 4]
            alike = [m for m in batch if sizes[m] == sizes[n]]
            assert group == (alike if len(alike) > 1 else None), (n, sizes)
        assert any(g is None for g in groups.values())  # a lone trial trained through Lightning
        assert any(g is not None for g in groups.values())
    client = MlflowClient(uri)
    children = client.search_runs(
        [result.experiment_id], filter_string=f"tags.mlflow.parentRunId = '{result.parent_run_id}'"
    )
    runs = {int(r.data.tags["optuna.trial_number"]): r for r in children}
    assert set(runs) == set(many)  # one child run per trial, under the sweep's parent
    for n, run in runs.items():
        assert run.info.status == "FINISHED"
        assert many[n].user_attrs["mlflow_run_id"] == run.info.run_id
        assert run.data.metrics["val/gen_mse"] > 0
        tag = run.data.tags.get(ENSEMBLE_TAG)
        assert tag == (",".join(map(str, groups[n])) if groups[n] else None)
        files = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert "model.pt" in files


def test_a_batched_trial_is_pruned_alone_while_the_others_train_on(tmp_path, sweep_base):
    """The median pruner sees each member's validation epochs: a learning rate too small to
    learn is pruned after the warm-up, the other member of its batch completes."""
    s = spec(
        sweep_base(max_epochs=6),
        n_trials=3,
        pruner={"name": "median", "n_startup_trials": 1, "n_warmup_steps": 1},
    )
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    options = {"storage": storage, "tracking_uri": uri, "out_dir": str(tmp_path / "o")}
    study, _, _ = prepare_study(s.with_options(n_trials=1), storage, uri)
    study.enqueue_trial({"trainer.lr": 3e-3, "model.encoder_kl": 1.0})
    run_sweep(s.with_options(n_trials=1), verbose=False, **options)  # the pruner's reference
    for lr in (1e-2, 1e-7):  # too small to learn: pruned
        study.enqueue_trial({"trainer.lr": lr, "model.encoder_kl": 1.0})
    run_sweep(s, verbose=False, ensemble=2, **options)
    trials = by_number(optuna.load_study(study_name="batched", storage=storage))
    assert [trials[n].state.name for n in range(3)] == ["COMPLETE", "COMPLETE", "PRUNED"]
    assert trials[2].user_attrs["ensemble_trials"] == [1, 2]
    assert trials[2].last_step < 5  # pruned before its last epoch (0-based 5)
    client = MlflowClient(uri)
    pruned = client.get_run(trials[2].user_attrs.get("mlflow_run_id") or _run_of(client, trials[2]))
    assert pruned.info.status == "KILLED"
    assert pruned.data.tags["vaedmp.failure"].startswith("pruned: ")
    assert len(client.get_metric_history(pruned.info.run_id, "val/loss")) == trials[2].last_step + 1
    done = client.get_run(trials[1].user_attrs["mlflow_run_id"])
    assert len(client.get_metric_history(done.info.run_id, "val/loss")) == 6


def _run_of(client: MlflowClient, trial) -> str:
    """The child run of ``trial`` (a pruned trial has no ``run_id`` attribute)."""
    for exp in client.search_experiments():
        for run in client.search_runs(
            [exp.experiment_id], filter_string=f"tags.`optuna.trial_number` = '{trial.number}'"
        ):
            if run.data.tags.get(ENSEMBLE_TAG):
                return run.info.run_id
    raise AssertionError(f"no run for trial {trial.number}")
