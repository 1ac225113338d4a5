"""Local sweep workers: enqueued trials run exactly once, forked from a preloaded forkserver on
Linux (one thread, no CUDA, the parent's environment), spawned elsewhere or on request, with
one torch thread each (or ``threads``)."""

from __future__ import annotations

import os
import signal
import socket
import sys
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from conftest import mechanics_spec
from vaedmp.sweep.runner import prepare_study, run_sweep
from vaedmp.sweep.storage import make_storage
from vaedmp.sweep.workers import (
    SERVER_ENV,
    default_start_method,
    join_worker,
    launch_workers,
    worker_context,
)

LINUX = sys.platform.startswith("linux")
ENQUEUED = [{"model.alpha": a} for a in (6.0, 11.5, 17.25, 23.0, 31.5, 44.0)]


def probe(trial: optuna.Trial) -> float:
    """Stand-in objective (module level: picklable): records where and how it ran."""
    import torch

    x = trial.suggest_float("model.alpha", 5.0, 50.0)
    trial.set_user_attr("ppid", os.getppid())
    trial.set_user_attr("torch_threads", torch.get_num_threads())
    trial.set_user_attr("cuda_initialized", torch.cuda.is_initialized())
    trial.set_user_attr("marker", os.environ.get("VAEDMP_TEST_MARKER"))
    return (x - 20.0) ** 2


def nap(kwargs: dict) -> None:
    """A worker process target that sleeps ``kwargs["s"]`` seconds."""
    time.sleep(kwargs["s"])


@pytest.fixture(scope="module")
def mlflow_store(tmp_path_factory) -> str:
    """One MLflow store for the module (each sweep its own study and experiment)."""
    return f"sqlite:///{tmp_path_factory.mktemp('mlflow') / 'm.db'}"


def enqueued_sweep(tmp_path: Path, uri: str, workers: int, kind: str = "journal", **kw):
    """The 6 ENQUEUED trials (n_trials 6) with ``workers`` on a fresh study: (result, trials)."""
    storage = {
        "sqlite": f"sqlite:///{tmp_path / 'o.db'}",
        "journal": f"journal:///{tmp_path}/o.log",
    }
    study_name = f"enq-{tmp_path.name}"
    heartbeat = {"interval": 2, "grace": 120, "max_retry": 1}  # no stale trial on a busy machine
    spec = mechanics_spec(len(ENQUEUED), study=study_name, heartbeat=heartbeat)
    study, _, _ = prepare_study(spec, storage[kind], uri)
    for params in ENQUEUED:
        study.enqueue_trial(params)
    result = run_sweep(
        spec,
        storage=storage[kind],
        workers=workers,
        tracking_uri=uri,
        objective=probe,
        verbose=False,
        **kw,
    )
    loaded = optuna.load_study(study_name=study_name, storage=make_storage(storage[kind]))
    return result, loaded.get_trials()


def assert_exactly_the_enqueued(trials) -> None:
    ran = sorted(t.params["model.alpha"] for t in trials)
    assert ran == sorted(p["model.alpha"] for p in ENQUEUED), ran  # no extra, none twice
    assert all(t.state == TrialState.COMPLETE for t in trials)


def test_enqueued_trials_run_exactly_once_in_process(tmp_path, mlflow_store):
    result, trials = enqueued_sweep(tmp_path, mlflow_store, 1, "sqlite")
    assert_exactly_the_enqueued(trials)
    assert result.workers == [] and {t.user_attrs["ppid"] for t in trials} == {os.getppid()}


@pytest.mark.skipif(not LINUX, reason="the forkserver start method is Linux-only here")
def test_two_forked_workers_run_the_enqueued_trials_once_with_one_thread(
    tmp_path, mlflow_store, monkeypatch
):
    monkeypatch.setenv("VAEDMP_TEST_MARKER", "set after the forkserver may have started")
    monkeypatch.setenv("OMP_NUM_THREADS", "2")  # the workers' one thread comes from `threads`
    assert default_start_method() == "forkserver"
    result, trials = enqueued_sweep(tmp_path, mlflow_store, 2, "sqlite")
    assert_exactly_the_enqueued(trials)
    assert result.worker_exitcodes == [0, 0]
    pids = {w.pid for w in result.workers}
    host = socket.gethostname()
    assert {t.user_attrs["worker"] for t in trials} == {f"{host}:{p}" for p in pids}
    from multiprocessing import forkserver

    server = forkserver._forkserver._forkserver_pid
    assert server is not None and server != os.getpid()
    assert {t.user_attrs["ppid"] for t in trials} == {server}  # forks of the forkserver
    assert {t.user_attrs["torch_threads"] for t in trials} == {1}
    assert {t.user_attrs["cuda_initialized"] for t in trials} == {False}
    assert {t.user_attrs["marker"] for t in trials} == {os.environ["VAEDMP_TEST_MARKER"]}
    # the server: one thread (a fork copies only the forking one), no CUDA driver, its env
    assert len(os.listdir(f"/proc/{server}/task")) == 1
    assert "libcuda" not in Path(f"/proc/{server}/maps").read_text()
    env = Path(f"/proc/{server}/environ").read_bytes().decode(errors="replace").split("\0")
    assert {f"{k}={v}" for k, v in SERVER_ENV.items()} <= set(env)
    assert "torch" in sys.modules  # the workers' threads were set because torch was preloaded


@pytest.mark.skipif(not LINUX, reason="the forkserver start method is Linux-only here")
def test_threads_are_set_in_each_forked_worker(tmp_path, mlflow_store):
    _, trials = enqueued_sweep(tmp_path, mlflow_store, 2, threads=2)
    assert_exactly_the_enqueued(trials)
    assert {t.user_attrs["torch_threads"] for t in trials} == {2}


def test_spawned_workers_are_children_of_the_sweep(tmp_path, mlflow_store):
    result, trials = enqueued_sweep(tmp_path, mlflow_store, 2, start_method="spawn")
    assert_exactly_the_enqueued(trials)
    assert result.worker_exitcodes == [0, 0]
    assert {t.user_attrs["ppid"] for t in trials} == {os.getpid()}
    assert {t.user_attrs["torch_threads"] for t in trials} == {1}


def test_unknown_start_method_is_one_line_error():
    with pytest.raises(ValueError, match=r"start_method 'fork': expected one of \[.*'spawn'\]"):
        worker_context("fork")


@pytest.mark.skipif(not LINUX, reason="the forkserver start method is Linux-only here")
def test_a_worker_outliving_its_forkserver_is_still_waited_for():
    """A SIGTERM to the sweep's process group also ends the forkserver; its workers, still
    failing their trials, report ended at once: join_worker waits for the process itself."""
    from multiprocessing import forkserver

    procs, launches = [], []
    launch_workers(nap, [{"s": 3.0}], "forkserver", procs, launches)
    os.kill(forkserver._forkserver._forkserver_pid, signal.SIGKILL)
    t0 = time.monotonic()
    procs[0].join(5)
    assert not procs[0].is_alive()  # what multiprocessing believes: the server is gone
    assert not join_worker(procs[0], 0.2, launches[0].ticks)  # but the worker still sleeps
    assert join_worker(procs[0], 30, launches[0].ticks)
    assert time.monotonic() - t0 >= 1.0
