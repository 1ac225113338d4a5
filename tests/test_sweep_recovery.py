"""A sweep recovers from any kill: the trials of dead workers are failed (with a reason) and
retried before the budget is counted, a SIGTERM fails the running trials, every trial has one
MLflow child run in a final state, and the parent run ends only when no trial runs.

The quick tests use a stand-in objective in this process; the slow ones run the real
``vaedmp sweep FILE --workers 2`` (tiny ``train`` trials) in a subprocess, kill its process group
mid-trial (SIGKILL or SIGTERM) and rerun the same command."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient
from optuna.trial import TrialState

from conftest import mechanics_spec
from vaedmp.sweep.runner import finished_count, prepare_study, run_sweep, run_worker
from vaedmp.sweep.status import format_status, study_status
from vaedmp.sweep.storage import make_storage, process_start, retried_number

SRC = Path(__file__).resolve().parents[1] / "src"
FINAL = {"FINISHED", "FAILED", "KILLED"}


def quadratic(trial: optuna.Trial) -> float:
    """Stand-in objective."""
    x = trial.suggest_float("model.alpha", 5.0, 50.0)
    return (x - 20.0) ** 2


def mech_spec(n_trials: int):
    return mechanics_spec(
        n_trials, study="rec", heartbeat={"interval": 10, "grace": 600, "max_retry": 1}
    )


def _orphan_trial(study, uri: str, pid: int) -> optuna.trial.FrozenTrial:
    """A RUNNING trial owned by process ``pid`` on this host, with its RUNNING child run."""
    trial = study.ask()
    trial.suggest_float("model.alpha", 5.0, 50.0)
    trial.set_user_attr("worker", f"{socket.gethostname()}:{pid}")
    trial.set_user_attr("worker_start", process_start(pid))
    client = MlflowClient(uri)
    client.create_run(
        study.user_attrs["mlflow_experiment_id"],
        run_name=f"trial-{trial.number:04d}",
        tags={
            "mlflow.parentRunId": study.user_attrs["mlflow_parent_run_id"],
            "optuna.trial_number": str(trial.number),
        },
    )
    return study._storage.get_trial(trial._trial_id)


def check_study(storage: str, uri: str, study_name: str, n_trials: int, real: bool = True) -> list:
    """Every trial finished, the budget exactly used, one final child run per trial.

    ``real``: trials of ``train`` (a stand-in objective opens no run: only the failed trials')."""
    study = optuna.load_study(study_name=study_name, storage=make_storage(storage))
    trials = study.get_trials()
    assert not [t.number for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    assert finished_count(trials) == n_trials
    retried = {retried_number(t) for t in trials} - {None}
    for t in trials:
        if t.state == TrialState.FAIL:
            assert t.user_attrs.get("fail_reason"), f"trial {t.number} failed without a reason"
        if t.number in retried:
            assert t.state == TrialState.FAIL
    client = MlflowClient(uri)
    parent = study.user_attrs["mlflow_parent_run_id"]
    children = client.search_runs(
        [study.user_attrs["mlflow_experiment_id"]],
        filter_string=f"tags.mlflow.parentRunId = '{parent}'",
    )
    numbers = sorted(int(r.data.tags["optuna.trial_number"]) for r in children)
    expected = [t.number for t in trials if real or t.state == TrialState.FAIL]
    assert numbers == expected, "exactly one child run per trial"
    by_number = {int(r.data.tags["optuna.trial_number"]): r for r in children}
    for t in trials:
        if t.number not in by_number:
            continue
        run = by_number[t.number]
        assert run.info.status in FINAL, (t.number, t.state, run.info.status)
        if t.state == TrialState.FAIL:
            assert run.info.status in ("FAILED", "KILLED") and run.data.tags["vaedmp.failure"]
    assert client.get_run(parent).info.status == "FINISHED"
    return trials


def test_dead_worker_trial_is_failed_before_the_budget_and_retried(tmp_path):
    storage, uri = f"sqlite:///{tmp_path / 'o.db'}", f"sqlite:///{tmp_path / 'm.db'}"
    spec = mech_spec(n_trials=3)
    study, _, parent = prepare_study(spec, storage, uri)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()  # a real process that ran and died: its pid is free
    dead = _orphan_trial(study, uri, gone.pid)
    result = run_sweep(spec, storage=storage, tracking_uri=uri, objective=quadratic, verbose=False)
    trials = check_study(storage, uri, "rec", 3, real=False)
    assert trials[dead.number].state == TrialState.FAIL
    assert f":{gone.pid} died" in trials[dead.number].user_attrs["fail_reason"]
    retry = [t for t in trials if retried_number(t) == dead.number]
    assert len(retry) == 1 and retry[0].params == dead.params
    assert retry[0].state == TrialState.COMPLETE and result.states == {"COMPLETE": 3, "FAIL": 1}


@pytest.mark.parametrize("ended", ["FINISHED", "KILLED"], ids=["after-finish", "after-prune"])
def test_a_worker_killed_between_ending_its_run_and_the_tell_leaves_a_failed_run(tmp_path, ended):
    """The kill lands after the worker ended its trial's run (FINISHED, or KILLED as pruned) but
    before it told Optuna: the trial is failed as its worker's, and its run ends FAILED too."""
    storage, uri = f"sqlite:///{tmp_path / 'o.db'}", f"sqlite:///{tmp_path / 'm.db'}"
    spec = mech_spec(n_trials=2)
    study, _, parent = prepare_study(spec, storage, uri)
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    dead = _orphan_trial(study, uri, gone.pid)
    client = MlflowClient(uri)
    (run,) = client.search_runs(
        [study.user_attrs["mlflow_experiment_id"]],
        filter_string=f"tags.`optuna.trial_number` = '{dead.number}'",
    )
    client.set_terminated(run.info.run_id, ended)
    run_sweep(spec, storage=storage, tracking_uri=uri, objective=quadratic, verbose=False)
    trials = check_study(storage, uri, "rec", 2, real=False)
    assert trials[dead.number].state == TrialState.FAIL
    after = client.get_run(run.info.run_id)
    assert after.info.status == "FAILED", after.info.status
    assert f":{gone.pid} died" in after.data.tags["vaedmp.failure"]


CALL = """
import os, signal, time
def call(log):
    os.kill(os.getpid(), signal.SIGTERM)
    t = time.monotonic()
    while time.monotonic() - t < 0.3:
        pass
    log.append("returned")
"""


@pytest.mark.parametrize("where", ["storage", "objective"])
def test_a_sigterm_in_a_trial_waits_until_a_storage_call_has_returned(where):
    """SIGTERM in a trial while the main thread is inside Optuna's storage code: the exception
    comes only after that call returned (an exception inside the journal storage's log replay
    would lose a log from the worker's view of the study). In the objective's own code it comes
    at once."""
    from vaedmp.sweep import recovery
    from vaedmp.sweep.storage import WorkerTerminated

    parts = ("x", "optuna", "storages") if where == "storage" else ("x", "objective")
    code = compile(CALL, os.path.join(os.sep, *parts, "fake.py"), "exec")
    ns: dict = {}
    exec(code, ns)
    log: list[str] = []
    restore = recovery.sigterm_raises()
    try:
        recovery._SIGTERM.in_trial = True
        with pytest.raises(WorkerTerminated):
            ns["call"](log)
            t = time.monotonic()
            while time.monotonic() - t < 2.0:
                pass
            log.append("not raised")
    finally:
        recovery._SIGTERM.in_trial = False
        restore()
    assert log == (["returned"] if where == "storage" else [])


class OtherWorker:
    """This worker's objective. In its first trial another worker (the live process ``owner``)
    starts a trial; in its second that worker is killed (kill -9) if ``kill``."""

    def __init__(self, owner: subprocess.Popen, kill: bool) -> None:
        self.owner, self.kill, self.n, self.other = owner, kill, 0, None

    def __call__(self, trial: optuna.Trial) -> float:
        self.n += 1
        if self.n == 1:
            self.other = trial.study.ask()
            self.other.set_user_attr("worker", f"{socket.gethostname()}:{self.owner.pid}")
            self.other.set_user_attr("worker_start", process_start(self.owner.pid))
        if self.n == 2 and self.kill:
            self.owner.kill()
            self.owner.wait()
        return quadratic(trial)


@pytest.mark.parametrize("kill", [False, True], ids=["other-runs", "other-killed"])
def test_budget_counts_the_running_trials_of_other_workers(tmp_path, kill):
    """n_trials 3; another worker starts a trial while this one runs its first. Still running,
    that trial claims the last slot: this worker stops after 2 trials (it ran a 4th before).
    Killed, it is failed and retried and this worker runs the retry (none left WAITING)."""
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    spec = mech_spec(n_trials=3)
    study = optuna.create_study(study_name="rec", storage=make_storage(storage))
    owner = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    objective = OtherWorker(owner, kill)
    try:
        run_worker(spec, storage, objective=objective)
        table = [(t.number, t.state.name, t.user_attrs.get("retry_of")) for t in study.get_trials()]
        other = study.get_trials()[objective.other.number]
        if not kill:
            assert objective.n == 2 and len(table) == 3, table
            assert other.state == TrialState.RUNNING, table
            study.tell(other.number, 1.0)  # the other worker finishes its trial
    finally:
        owner.kill()
        owner.wait()
    trials = study.get_trials()
    table = [(t.number, t.state.name, t.user_attrs.get("retry_of")) for t in trials]
    assert finished_count(trials) == 3, table
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)], table
    if kill:
        other = trials[objective.other.number]
        assert other.state == TrialState.FAIL and "died" in other.user_attrs["fail_reason"]
        retry = [t for t in trials if retried_number(t) == other.number]
        assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE, table
        assert objective.n == 3 and len(trials) == 4, table  # its 2 trials and the retry


@pytest.mark.slow
def test_parent_run_stays_running_while_a_live_worker_runs_a_trial(tmp_path):
    storage, uri = f"journal:///{tmp_path}/o.log", f"sqlite:///{tmp_path / 'm.db'}"
    spec = mech_spec(n_trials=3)
    study, _, parent = prepare_study(spec, storage, uri)
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        live = _orphan_trial(study, uri, other.pid)  # another command's worker, alive
        run_sweep(spec, storage=storage, tracking_uri=uri, objective=quadratic, verbose=False)
        states = [t.state for t in study.get_trials()]
        assert states.count(TrialState.COMPLETE) == 2, "the running trial counts against the budget"
        assert study.get_trials()[live.number].state == TrialState.RUNNING
        client = MlflowClient(uri)
        assert client.get_run(parent).info.status == "RUNNING"
        assert client.get_run(parent).data.tags["optuna.n_running"] == "1"
        assert "1 trial(s) RUNNING" in format_status(study_status(storage, "rec"))
    finally:
        other.kill()
        other.wait()
    # that worker is gone now: the rerun fails its trial, retries it and finishes the parent
    run_sweep(spec, storage=storage, tracking_uri=uri, objective=quadratic, verbose=False)
    trials = check_study(storage, uri, "rec", 3, real=False)
    assert "died" in trials[live.number].user_attrs["fail_reason"]
    assert MlflowClient(uri).get_run(parent).data.tags["optuna.n_running"] == "0"


# ---------------------------------------------------------------------------------- CLI, killed
def _sweep_file(tmp_path: Path, base: dict, study: str, **changes) -> Path:
    spec = {
        "study": study,
        "base": base,
        "space": {
            "data.l_sub": {"type": "int", "low": 10, "high": 20, "step": 5},
            "trainer.lr": {"type": "float", "low": 1e-4, "high": 1e-2, "log": True},
        },
        "n_trials": 4,
        "workers": 2,
        "sampler": {"name": "random", "seed": 0},
        "pruner": "none",
        "heartbeat": {"interval": 2, "grace": 600, "max_retry": 2},
        **changes,
    }
    path = tmp_path / f"{study}.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


def _start(path: Path, storage: str, uri: str, cwd: Path, workers: int = 2) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    cmd = [sys.executable, "-m", "vaedmp", "sweep", str(path), "--storage", storage]
    cmd += ["--tracking-uri", uri, "--n-trials", "4", "--workers", str(workers)]
    return subprocess.Popen(
        cmd, cwd=cwd, env=env, start_new_session=True, stderr=subprocess.PIPE, text=True
    )


def _wait_mid_trial(proc: subprocess.Popen, storage: str, uri: str, study: str) -> None:
    """Until a trial is RUNNING and its child run has logged a metric (training started)."""
    deadline = time.monotonic() + 240
    client = None  # opened once the sweep has created the MLflow store (a parallel creation races)
    while time.monotonic() < deadline:
        assert proc.poll() is None, f"the sweep ended before a kill: {proc.stderr.read()[-2000:]}"
        try:
            s = optuna.load_study(study_name=study, storage=make_storage(storage))
            running = {str(t.number) for t in s.get_trials(states=(TrialState.RUNNING,))}
            exp = s.user_attrs.get("mlflow_experiment_id")
        except (KeyError, RuntimeError):
            running, exp = set(), None
        if running and exp is not None:
            client = client or MlflowClient(uri)
            for r in client.search_runs([exp], filter_string="attributes.status = 'RUNNING'"):
                if r.data.tags.get("optuna.trial_number") in running and r.data.metrics:
                    return
        time.sleep(0.3)
    pytest.fail("no trial was running mid-training within 240 s")


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill9", "sigterm"])
@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_killed_sweep_finishes_when_rerun(tmp_path, sweep_base, kind, sig):
    storage = (
        f"sqlite:///{tmp_path / 'o.db'}" if kind == "sqlite" else f"journal:///{tmp_path}/o.log"
    )
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    killed_sweep_finishes(tmp_path, sweep_base(max_epochs=6), storage, uri, sig)


@pytest.mark.slow
@pytest.mark.parametrize("sig", [signal.SIGKILL, signal.SIGTERM], ids=["kill9", "sigterm"])
def test_a_killed_batched_sweep_fails_and_retries_its_whole_batch(tmp_path, sweep_base, sig):
    """``ensemble: 2``: both trials of the batch are RUNNING in one worker when it is killed;
    SIGTERM fails both (retried), kill -9 leaves both to the rerun's recovery."""
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    space = {"trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2, "log": True}}
    changes = {"ensemble": 2, "space": space, "workers": 1}
    killed_sweep_finishes(tmp_path, sweep_base(max_epochs=150), storage, uri, sig, changes)


def killed_sweep_finishes(
    tmp_path: Path, base: dict, storage: str, uri: str, sig, changes: dict | None = None
) -> None:
    """Start the sweep, kill its process group mid-trial with ``sig``, rerun, check the study.

    ``changes``: to the sweep file (an ``ensemble`` sweep: the whole batch is checked).
    """
    changes = changes or {}
    path = _sweep_file(tmp_path, base, "killed", **changes)
    workers = changes.get("workers", 2)
    proc = _start(path, storage, uri, tmp_path, workers)
    try:
        _wait_mid_trial(proc, storage, uri, "killed")
        os.killpg(proc.pid, sig)
        code = proc.wait(120)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    study = optuna.load_study(study_name="killed", storage=make_storage(storage))
    if sig == signal.SIGTERM:  # nothing RUNNING, the parent ended KILLED, the trials' runs final
        err = proc.stderr.read()[-4000:]
        assert code == 130, err
        trials = study.get_trials()
        table = "\n".join(f"{t.number} {t.state.name} {t.user_attrs}" for t in trials)
        assert not [t for t in trials if t.state == TrialState.RUNNING], f"{table}\n{err}"
        stopped = [t for t in trials if "SIGTERM" in str(t.user_attrs.get("fail_reason"))]
        assert stopped and all(t.state == TrialState.FAIL for t in stopped)
        client = MlflowClient(uri)
        assert client.get_run(study.user_attrs["mlflow_parent_run_id"]).info.status == "KILLED"
        if changes.get("ensemble"):  # the whole batch, and each trial's run ended KILLED
            assert [t.number for t in stopped] == [0, 1], table
            for t in stopped:
                runs = client.search_runs(
                    [study.user_attrs["mlflow_experiment_id"]],
                    filter_string=f"tags.`optuna.trial_number` = '{t.number}'",
                )
                assert [r.info.status for r in runs] == ["KILLED"], t.number
    else:
        running = [t.number for t in study.get_trials() if t.state == TrialState.RUNNING]
        assert running
        if changes.get("ensemble"):
            assert running == [0, 1]
    rerun = _start(path, storage, uri, tmp_path, workers)
    _, err = rerun.communicate(timeout=900)
    assert rerun.returncode == 0, err[-3000:]
    assert "4/4 trials done or running, 0 to run" not in err
    trials = check_study(storage, uri, "killed", 4)
    assert any(t.state == TrialState.FAIL for t in trials)  # the killed trials, failed ...
    assert any(retried_number(t) is not None for t in trials)  # ... and retried
