"""The local worker processes of a sweep: a forkserver that imports what a trial needs once.

A trial imports torch, Lightning, MLflow, Optuna and the training code (about 10 s of imports on
one core). A ``spawn`` worker pays them itself, so K local workers pay them K times before their
first trial. On Linux the workers come from a ``multiprocessing`` *forkserver* instead: one
fresh interpreter (started by :func:`warm_up` as early as possible, while ``run_sweep`` still
prepares the study and the MLflow parent run) imports :data:`WORKER_PRELOAD` once, and every
worker is a ``fork`` of it: it starts with those modules loaded, in well under a second. The
server runs no torch operation and has one thread (a fork copies only the forking thread, so
a second one could leave a lock held in every worker): its environment (:data:`SERVER_ENV`)
holds OpenMP and OpenBLAS at one thread and Arrow's jemalloc (imported with MLflow's pandas)
without its background thread. CUDA is not initialised there: ``PYTORCH_NVML_BASED_CUDA_CHECK=1``
keeps even a ``torch.cuda.is_available()`` during an import off the CUDA driver, so a worker
can use a GPU after its fork. Each worker sets its own torch threads (``threads``, one by
default). Elsewhere, or with ``start_method="spawn"``, the workers are spawned and import the
same modules before their first trial.

A forked worker inherits the server's environment, not the parent's at launch time, so
:func:`worker_main` first takes the environment the parent had when it launched the worker
(what a spawned worker would have seen).

Start-up of a worker: from its launch in :func:`launch_workers` (``time.time()`` in
:attr:`WorkerLaunch.launched`) to the start of its first trial (the trial's
``datetime_start``); ``benchmarks/bench_sweep.py`` reports it.
"""

from __future__ import annotations

import contextlib
import importlib
import multiprocessing as mp
import os
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

from vaedmp.sweep.storage import process_start

# what one trial of the default objective (train) imports; each import is skipped if absent
WORKER_PRELOAD = (
    "torch",
    "lightning.pytorch",
    "mlflow",
    "mlflow.pyfunc",
    "mlflow.store.tracking.sqlalchemy_store",
    "optuna",
    "optuna_integration.pytorch_lightning",
    "matplotlib.backends.backend_agg",
    "vaedmp.sweep.runner",
    "vaedmp.sweep.objective",
    "vaedmp.train.api",
    "vaedmp.train.module",
    "vaedmp.train.callbacks",
    "vaedmp.train.mlflow_model",
    "vaedmp.models.factory",
    "vaedmp.data.sources",
    "vaedmp.viz.plots",
)
START_METHODS = ("forkserver", "spawn")
# the forkserver's own environment: no CUDA driver from an import, no thread besides its own
SERVER_ENV = {
    "PYTORCH_NVML_BASED_CUDA_CHECK": "1",
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "JE_ARROW_MALLOC_CONF": "background_thread:false",
}


@dataclass
class WorkerLaunch:
    """One local worker process: pid, launch time (``time.time()``), exit code, start ticks.

    ``ticks``: the process's start time from /proc (None elsewhere), against a reused pid.
    """

    pid: int
    launched: float
    exitcode: int | None = None
    ticks: str | None = None


def default_start_method() -> str:
    """``forkserver`` on Linux (where it exists), else ``spawn``."""
    linux = sys.platform.startswith("linux")
    return "forkserver" if linux and "forkserver" in mp.get_all_start_methods() else "spawn"


def worker_context(method: str | None = None) -> mp.context.BaseContext:
    """The ``multiprocessing`` context of the workers (``method``: forkserver or spawn).

    Raises:
        ValueError: another method, or forkserver where the platform has none.
    """
    method = method or default_start_method()
    if method not in START_METHODS or method not in mp.get_all_start_methods():
        have = [m for m in START_METHODS if m in mp.get_all_start_methods()]
        raise ValueError(f"start_method {method!r}: expected one of {have}")
    ctx = mp.get_context(method)
    if method == "forkserver":
        ctx.set_forkserver_preload(list(WORKER_PRELOAD))
    return ctx


def warm_up(method: str | None = None) -> mp.context.BaseContext:
    """Start the forkserver now (it imports :data:`WORKER_PRELOAD` in the background).

    A server already running (an earlier sweep of this process) is kept. Returns the context.
    """
    ctx = worker_context(method)
    if ctx.get_start_method() == "forkserver":
        from multiprocessing import forkserver

        with _environment(SERVER_ENV):
            forkserver.ensure_running()
    return ctx


@contextlib.contextmanager
def _environment(values: dict[str, str]) -> Iterator[None]:
    """``values`` in ``os.environ`` while the block runs; the old values (or none) after."""
    old = {k: os.environ.get(k) for k in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for k, v in old.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def preload() -> list[str]:
    """Import :data:`WORKER_PRELOAD` in this process; the modules that are not installed."""
    missing = []
    for name in WORKER_PRELOAD:
        try:
            importlib.import_module(name)
        except ImportError:
            missing.append(name)
    return missing


def launch_workers(
    target: Callable[[dict[str, Any]], None],
    kwargs: list[dict[str, Any]],
    method: str | None,
    procs: list[mp.process.BaseProcess],
    launches: list[WorkerLaunch],
) -> None:
    """Start one process ``target(kwargs[i])`` per entry (named ``vaedmp-sweep-worker-i``).

    Each gets this process's environment of now (``env``) on top of its kwargs. The processes
    and their :class:`WorkerLaunch` records are appended to ``procs`` and ``launches`` as they
    start, so that a caller interrupted meanwhile can stop those already running.
    """
    ctx = warm_up(method)
    for i, kw in enumerate(kwargs):
        p = ctx.Process(
            target=target,
            args=({**kw, "env": dict(os.environ)},),
            name=f"vaedmp-sweep-worker-{i}",
        )
        launched = time.time()
        p.start()  # a forkserver still importing: waits until it forks the worker
        procs.append(p)
        launches.append(WorkerLaunch(int(p.pid or 0), launched, ticks=process_start(p.pid)))


def join_worker(p: mp.process.BaseProcess, timeout: float, ticks: str | None = None) -> bool:
    """Wait up to ``timeout`` s for the worker ``p`` to end; True once its process is gone.

    A forkserver that died (a SIGTERM to the process group) reports its workers ended at once;
    a worker still finishing its SIGTERM (failing and retrying its trial) is waited for by pid
    (``ticks``: its start time, :attr:`WorkerLaunch.ticks`, so that a reused pid is not it).
    """
    deadline = time.monotonic() + timeout
    p.join(timeout)
    while not _gone(p.pid, ticks):
        if time.monotonic() >= deadline:
            return False
        time.sleep(0.05)
    return True


def _gone(pid: int | None, ticks: str | None) -> bool:
    """No process ``pid`` started at ``ticks`` (a zombie counts as gone: it has ended)."""
    if pid is None:
        return False
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    except PermissionError:  # another user's process took the pid
        return True
    try:
        with open(f"/proc/{pid}/stat") as fh:
            fields = fh.read().rsplit(")", 1)[1].split()
    except FileNotFoundError:  # ended just now
        return True
    except OSError:  # no /proc: only os.kill tells, a zombie looks alive
        return False
    return fields[0] == "Z" or (ticks is not None and fields[19] != ticks)


def worker_main(kwargs: dict[str, Any]) -> None:
    """Entry point of a worker process: the parent's environment, imports, ``run_worker``.

    ``kwargs``: :func:`vaedmp.sweep.runner.run_worker`'s, plus ``env`` (the parent's
    environment at launch). A SIGTERM fails the running trial (retried) and exits with 143.
    """
    env = kwargs.pop("env", None)
    if env is not None:
        os.environ.clear()
        os.environ.update(env)
    os.environ.setdefault("OMP_NUM_THREADS", str(kwargs.get("threads") or 1))
    import warnings

    warnings.filterwarnings("ignore", category=UserWarning)
    if kwargs.get("objective") is None:
        preload()  # no-op in a fork of the server; a spawned worker imports before its trial
    from vaedmp.sweep.runner import run_worker
    from vaedmp.sweep.storage import TrialInterrupted, WorkerTerminated

    try:
        run_worker(**kwargs)
    except (TrialInterrupted, WorkerTerminated):  # SIGTERM: the trial is failed, retried
        raise SystemExit(143) from None
