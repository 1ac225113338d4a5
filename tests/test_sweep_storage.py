"""Optuna mechanics of the sweep workers with a stand-in objective: SQLite and journal storages,
two worker processes on one study, recovery from a worker killed mid-trial, the budget."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from conftest import mechanics_spec
from vaedmp.sweep.runner import finished_count, run_sweep, run_worker
from vaedmp.sweep.storage import make_storage, parse_storage

SRC = Path(__file__).resolve().parents[1] / "src"


def quadratic(trial: optuna.Trial) -> float:
    """Stand-in objective (module level: picklable for spawned workers)."""
    x = trial.suggest_float("model.alpha", 5.0, 50.0)
    if x > 45.0:
        raise ValueError("impossible combination")
    time.sleep(0.05)
    return (x - 20.0) ** 2


@pytest.mark.slow  # two worker processes training real trials
@pytest.mark.parametrize("kind", ["sqlite", "journal"])
# the parallel RDB case also runs against PostgreSQL in test_sweep_postgres.py
def test_two_workers_share_one_study_and_the_budget(tmp_path, kind):
    storage = (
        f"sqlite:///{tmp_path / 'o.db'}" if kind == "sqlite" else f"journal:///{tmp_path}/o.log"
    )
    spec = mechanics_spec(n_trials=8)
    result = run_sweep(
        spec,
        storage=storage,
        workers=2,
        tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}",
        objective=quadratic,
        verbose=False,
    )
    assert result.worker_exitcodes == [0, 0]
    study = optuna.load_study(study_name="mech", storage=make_storage(storage))
    trials = study.get_trials()
    assert len(trials) == 8 and finished_count(trials) == 8
    assert {t.user_attrs["worker"] for t in trials} and len(
        {t.user_attrs["worker"] for t in trials}
    ) == 2  # both processes ran trials
    assert len({t.params["model.alpha"] for t in trials}) == 8  # workers sample differently
    # rerunning the same command continues the study: nothing left at the same budget, 3 more
    # with a larger one
    run_sweep(
        spec, storage=storage, tracking_uri=result.tracking_uri, objective=quadratic, verbose=False
    )
    assert len(study.get_trials()) == 8
    run_sweep(
        spec,
        storage=storage,
        n_trials=11,
        tracking_uri=result.tracking_uri,
        objective=quadratic,
        verbose=False,
    )
    assert len(study.get_trials()) == 11
    assert result.best_values is not None and result.best_values[0] < 200.0


@pytest.mark.slow  # a fault test with real trials
def test_failing_trials_are_recorded_and_do_not_stop_the_sweep(tmp_path):
    def sometimes_fails(trial):
        x = trial.suggest_int("data.l_sub", 0, 3)
        if x % 2:
            raise ValueError(f"l_sub {x} > n_steps")
        return float(x)

    spec = mechanics_spec(n_trials=8, space={"data.l_sub": {"type": "int", "low": 0, "high": 3}})
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    run_sweep(
        spec,
        storage=storage,
        tracking_uri=f"sqlite:///{tmp_path / 'm.db'}",
        objective=sometimes_fails,
        verbose=False,
    )
    trials = optuna.load_study(study_name="mech", storage=make_storage(storage)).get_trials()
    failed = [t for t in trials if t.state == TrialState.FAIL]
    assert len(trials) == 8 and failed, "all trials run although some fail"
    assert all(t.params["data.l_sub"] % 2 == 1 for t in failed)


WORKER_SCRIPT = """
import sys, time
sys.path.insert(0, {src!r})
from vaedmp.sweep.runner import run_worker
from vaedmp.sweep.spec import from_dict
import json
spec = from_dict(json.loads({spec!r}))

def slow(trial):
    trial.suggest_float("model.alpha", 5.0, 50.0)
    print("STARTED", trial.number, flush=True)
    time.sleep(float({sleep}))
    return 1.0

run_worker(spec, {storage!r}, objective=slow, n_trials={n})
"""


def _worker(tmp_path, spec, storage, sleep, n):
    import json

    code = textwrap.dedent(WORKER_SCRIPT).format(
        src=str(SRC), spec=json.dumps(spec.to_dict()), storage=storage, sleep=sleep, n=n
    )
    script = tmp_path / f"worker_{sleep}.py"
    script.write_text(code)
    return subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, start_new_session=True
    )


@pytest.mark.parametrize("kind", ["sqlite", "journal"])
@pytest.mark.slow  # a kill fault test
def test_killed_worker_trial_is_failed_and_retried(tmp_path, kind):
    storage = (
        f"sqlite:///{tmp_path / 'o.db'}" if kind == "sqlite" else f"journal:///{tmp_path}/o.log"
    )
    spec = mechanics_spec(n_trials=3)
    from vaedmp.sweep.runner import prepare_study

    prepare_study(spec, storage, f"sqlite:///{tmp_path / 'm.db'}")
    victim = _worker(tmp_path, spec, storage, sleep=120, n=1)
    line = victim.stdout.readline()  # blocks until the trial runs
    assert line.startswith("STARTED")
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait(10)
    study = optuna.load_study(study_name="mech", storage=make_storage(storage))
    killed = study.get_trials()[0]
    assert killed.state == TrialState.RUNNING  # nobody knows yet
    if kind == "sqlite":  # the heartbeat must go stale: wait past its grace (3 s)
        time.sleep(4)
    # the journal storage needs no wait: the next worker sees that host:pid is gone
    run_worker(spec, storage, objective=lambda t: t.suggest_float("model.alpha", 5.0, 50.0))
    trials = study.get_trials()
    assert trials[0].state == TrialState.FAIL
    retry = [t for t in trials[1:] if t.params == killed.params]
    assert retry and retry[0].state == TrialState.COMPLETE, "the killed trial is retried"
    assert finished_count(trials) == 3  # the failed one counts through its retry
    assert parse_storage(storage).kind == kind


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (read from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


@pytest.mark.slow  # a kill fault test
def test_sigterm_to_the_sweep_stops_its_workers(tmp_path):
    script = tmp_path / "sweep_main.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import time
            from vaedmp.sweep.runner import run_sweep
            from vaedmp.sweep.spec import from_dict

            def slow(trial):
                trial.suggest_float("model.alpha", 5.0, 50.0)
                time.sleep(60)
                return 0.0

            if __name__ == "__main__":
                spec = from_dict({{
                    "study": "term", "base": {{"name": "b", "model": {{"family": "vae_dmp"}}}},
                    "space": {{"model.alpha": {{"type": "float", "low": 5.0, "high": 50.0}}}},
                    "n_trials": 4, "sampler": {{"name": "random", "seed": 0}}, "pruner": "none",
                }})
                run_sweep(spec, storage="journal:///{tmp_path}/t.log", workers=2,
                          tracking_uri="sqlite:///{tmp_path}/m.db", objective=slow, verbose=False)
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, env=env)
    try:
        deadline = time.monotonic() + 60
        workers: list[int] = []
        while len(workers) < 2:  # the two spawned workers
            assert time.monotonic() < deadline, "the workers did not start"
            assert parent.poll() is None
            workers = [p for p in _children(parent.pid) if "spawn_main" in _cmdline(p)]
            time.sleep(0.2)
        parent.send_signal(signal.SIGTERM)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "a sweep worker outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for p in _children(parent.pid):
            os.kill(p, signal.SIGKILL)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_stale_trial_reason_names_the_grace_period(tmp_path):
    """A worker on another host that stopped beating: failed with the grace period in seconds
    (read from the RDB storage inside Optuna's cache wrapper; it read "? s")."""
    from vaedmp.sweep.storage import fail_dead_trials

    grace = 6  # long enough that the first check falls inside it on a loaded machine
    storage = make_storage(
        f"sqlite:///{tmp_path / 'o.db'}", heartbeat_interval=1, grace_period=grace
    )
    study = optuna.create_study(study_name="stale", storage=storage)
    trial = study.ask()
    trial.set_user_attr("worker", "otherhost:4242")
    beat = time.monotonic()
    storage.record_heartbeat(trial._trial_id)
    assert fail_dead_trials(study) == []  # beating within the grace period
    # the storage keeps heartbeats to the second: wait more than one second past the grace
    time.sleep(max(0.0, grace + 1.5 - (time.monotonic() - beat)))
    assert fail_dead_trials(study) == [trial.number]
    failed = study.get_trials()[trial.number]
    assert failed.state == TrialState.FAIL
    assert (
        failed.user_attrs["fail_reason"] == f"worker otherhost:4242 sent no heartbeat for {grace} s"
    )
    assert study.get_trials()[-1].state == TrialState.WAITING  # its retry
