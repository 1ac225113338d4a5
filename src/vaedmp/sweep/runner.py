"""Run a sweep: create the study and the MLflow parent run once, then K worker processes.

``run_sweep(spec)`` is what ``vaedmp sweep FILE`` calls. The study (with its sampler's
directions) and the MLflow experiment + parent run are created in this process *before* any
worker starts: several workers racing on a fresh SQLite file crash on alembic's UNIQUE
constraint. Local workers are ``multiprocessing`` processes with one torch thread each, forked
from a forkserver that imported what a trial needs once (spawned where there is no forkserver:
:mod:`vaedmp.sweep.workers`); a worker on another machine joins by running the same command with
the same ``--storage`` URL.

The trial budget ``n_trials`` is the study's total: finished trials (COMPLETE, PRUNED, FAIL; a
failed trial that was retried counts once, through its retry) are counted, so running the same
command again continues the same study up to its budget. A worker starts no trial while finished
plus RUNNING trials (of any worker) reach it, and runs WAITING retries first
(:class:`~vaedmp.sweep.recovery.StopAtBudget`).
"""

from __future__ import annotations

import contextlib
import logging
import os
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError
from vaedmp.sweep import tracking
from vaedmp.sweep.recovery import (
    Recovering,
    StopAtBudget,
    finished_count,
    raise_kept_sigterm,
    recover,
    sigterm_as_interrupt,
    sigterm_raises,
)
from vaedmp.sweep.spec import SweepSpec, from_dict
from vaedmp.sweep.storage import (
    StorageURL,
    WorkerTerminated,
    fail_dead_trials,
    make_storage,
    parse_storage,
    worker_id,
)
from vaedmp.sweep.workers import (
    WorkerLaunch,
    join_worker,
    launch_workers,
    warm_up,
    worker_main,
)
from vaedmp.train import tracking as run_tracking

if TYPE_CHECKING:  # pragma: no cover
    import optuna

    from vaedmp.sweep.objective import TrialProgress

ObjectiveFn = Callable[["optuna.Trial"], Any]
log = logging.getLogger("vaedmp.sweep")
#: seconds a worker gets after Ctrl-C or SIGTERM to fail and retry its trial itself (ending
#: Lightning's fit, its MLflow run and the storage calls) before it is killed; a killed worker's
#: trial is failed by the sweep's recovery instead
WORKER_STOP_S = 30.0


@dataclass
class SweepResult:
    """What :func:`run_sweep` returns."""

    study: str
    storage: str  # redacted URL
    tracking_uri: str
    experiment_id: str
    parent_run_id: str
    states: dict[str, int]
    best_numbers: list[int]
    best_values: list[float] | None
    best_params: dict[str, Any]
    best_run_ids: list[str]
    wall_s: float
    worker_exitcodes: list[int] = field(default_factory=list)
    workers: list[WorkerLaunch] = field(default_factory=list)  # local worker processes


# ---------------------------------------------------------------------------------- budget
def remaining_trials(study: optuna.Study, n_trials: int) -> int:
    """Budget left: ``n_trials`` minus finished and running trials (never negative)."""
    from optuna.trial import TrialState

    trials = study.get_trials(deepcopy=False)
    running = sum(t.state == TrialState.RUNNING for t in trials)
    return max(0, n_trials - finished_count(trials) - running)


# ---------------------------------------------------------------------------------- study
def resolve_tracking_uri(spec: SweepSpec, tracking_uri: str | None = None) -> str:
    """``--tracking-uri``, the sweep file's, the base config's ``tracking.uri`` or the default.

    Raises:
        ConfigError: a plain path instead of a URI (MLflow would take it for its retired
            ``file:`` store), named by where it came from (``--tracking-uri``, ``tracking_uri``
            or ``base.tracking.uri``).
    """
    base_uri = (spec.base.get("tracking") or {}).get("uri")
    for key, uri in (
        ("--tracking-uri", tracking_uri),
        ("tracking_uri", spec.tracking_uri),
        ("base.tracking.uri", base_uri),
    ):
        if uri:
            try:
                return run_tracking.resolve_uri(uri)
            except ConfigError as exc:
                raise ConfigError(key, uri, exc.expected) from None
    return run_tracking.resolve_uri()


def open_tracking_store(uri: str) -> None:
    """Open the MLflow store at ``uri`` once, before anything of the study is written.

    A scheme MLflow has no store for (``foo://``) fails in MLflow's client with a traceback;
    it is caught here, before the Optuna storage is created, so that a bad URI leaves no study
    behind.

    Raises:
        ConfigError: ``tracking_uri``, with the first sentence of MLflow's reason.
    """
    from mlflow.exceptions import MlflowException

    try:
        run_tracking.client(uri)
    except MlflowException as exc:
        reason = str(exc).strip().split(". ")[0]
        raise ConfigError(
            "tracking_uri", uri, f"an MLflow tracking URI such as sqlite:///mlflow.db ({reason})"
        ) from None


def check_space_matches_study(spec: SweepSpec, study: optuna.Study) -> None:
    """Refuse a search space that the study's earlier trials make impossible to sample.

    Optuna refuses to record a parameter whose distribution kind (int, float, categorical), log
    scale or categorical choices differ from those of the same parameter in earlier trials of
    the study: continuing such a study would fail every new trial in its first ``suggest``. A
    changed range of an int or float parameter is fine and is not refused.

    Raises:
        ConfigError: ``space.NAME``, the earlier distribution, and the way out (the earlier
            distribution, or a new ``study`` name).
    """
    from optuna.distributions import check_distribution_compatibility

    earlier: dict[str, Any] = {}
    for t in study.get_trials(deepcopy=False):
        for name, dist in t.distributions.items():
            earlier.setdefault(name, dist)
    for p in spec.space:
        old = earlier.get(p.name)
        if old is None:
            continue
        try:
            check_distribution_compatibility(old, p.distribution())
        except ValueError as exc:
            raise ConfigError(
                f"space.{p.name}",
                p.written(),
                f"the distribution of this parameter in the earlier trials of study "
                f"{spec.study!r}, {old} ({exc}), or a new study name",
            ) from None


def _storage_for(spec: SweepSpec, storage: str | None) -> StorageURL:
    return parse_storage(storage or spec.storage)


def _make_storage(spec: SweepSpec, parsed: StorageURL):
    hb = spec.heartbeat
    return make_storage(
        parsed,
        heartbeat_interval=hb["interval"],
        grace_period=hb["grace"],
        max_retry=hb["max_retry"],
    )


def prepare_study(
    spec: SweepSpec, storage: str | None = None, tracking_uri: str | None = None
) -> tuple[optuna.Study, str, str]:
    """Create (or load) the study and its MLflow parent run, in this process, once.

    Returns:
        (study, experiment_id, parent_run_id).

    Raises:
        ConfigError: an existing study with other objective directions.
    """
    import optuna

    # everything that can refuse the input comes before the storage is created: a bad sampler
    # or pruner argument or tracking URI leaves no database file and no study behind
    sampler, pruner = spec.make_sampler(), spec.make_pruner()
    uri = resolve_tracking_uri(spec, tracking_uri)
    open_tracking_store(uri)
    parsed = _storage_for(spec, storage)
    st = _make_storage(spec, parsed)
    directions = spec.objective.directions
    try:
        existing = optuna.load_study(study_name=spec.study, storage=st)
    except KeyError:
        existing = None
    if existing is not None:
        old = [d.name.lower() for d in existing.directions]
        if old != directions:
            raise ConfigError(
                "objective", directions, f"the directions of study {spec.study!r}: {old}"
            )
        check_space_matches_study(spec, existing)
    study = optuna.create_study(
        study_name=spec.study,
        storage=st,
        sampler=sampler,
        pruner=pruner,
        directions=directions,
        load_if_exists=True,
    )
    study.set_user_attr("objective_names", spec.objective.names)
    study.set_user_attr("n_trials", spec.n_trials)
    study.set_user_attr("sweep_file", spec.source)
    exp_id, parent = tracking.ensure_parent_run(
        study,
        uri,
        spec.experiment_name,
        tags={
            "optuna.storage": parsed.redacted(),
            "optuna.sampler": spec.sampler["name"],
            "optuna.pruner": spec.pruner["name"],
            "optuna.metric": spec.objective.metric,
        },
    )
    return study, exp_id, parent


# ---------------------------------------------------------------------------------- worker
def run_worker(
    spec: SweepSpec | dict[str, Any],
    storage: str | None = None,
    *,
    tracking_uri: str | None = None,
    n_trials: int | None = None,
    timeout: float | None = None,
    threads: int | None = 1,
    worker_index: int = 0,
    objective: ObjectiveFn | None = None,
    out_dir: str = "outputs",
    progress: Callable[..., None] | None = None,
) -> int:
    """Run trials of an existing study until its budget is used up.

    The worker also stops after ``n_trials`` trials of its own or ``timeout`` seconds.

    Args:
        spec: the sweep (a dict from ``SweepSpec.to_dict`` in a spawned process).
        storage: the storage URL (default: the sweep file's, else ``sqlite:///optuna.db``).
        tracking_uri: the MLflow URI of the parent run.
        n_trials: at most this many trials in this worker (None: until the study's budget is
            finished or claimed, retries of other workers' failed trials included).
        timeout: seconds; no new trial starts after that.
        threads: torch CPU threads of this worker (None: leave torch's setting; with a
            stand-in ``objective`` set only where torch is already imported).
        worker_index: offsets the sampler seed so that workers do not sample alike.
        objective: a different objective (a picklable callable for spawned workers); default
            :class:`~vaedmp.sweep.objective.TrialObjective`, which calls ``train``.
        out_dir: where ``train`` writes checkpoints.
        progress: an Optuna callback after each trial (the sweep's progress lines).

    Returns:
        the number of trials this worker ran.
    """
    if isinstance(spec, dict):
        spec = from_dict(spec, source=spec.get("source"))
    if threads is not None and (objective is None or "torch" in sys.modules):
        import torch

        torch.set_num_threads(threads)
    parsed = _storage_for(spec, storage)
    study = _load_worker_study(spec, parsed, worker_index)
    budget = remaining_trials(study, spec.n_trials)
    quota = None if n_trials is None else min(n_trials, budget)
    if budget <= 0 or quota == 0:
        return 0
    _refuse_batched_stand_in(spec, objective)
    if objective is None:
        objective = _train_objective(spec, study, tracking_uri, threads, out_dir)
    before = len(study.get_trials(deepcopy=False))
    stop = StopAtBudget(spec.n_trials, spec.heartbeat["max_retry"], quota=quota)
    restore = sigterm_raises()  # SIGTERM fails the running trial (TrialInterrupted) and stops
    timeout = timeout if timeout is not None else spec.timeout
    try:
        if spec.ensemble > 1:  # K trials at a time, as one batched model where shapes agree
            from vaedmp.sweep.batched import run_batched

            run_batched(
                study,
                spec,
                objective,  # type: ignore[arg-type]
                quota=quota,
                timeout=timeout,
                progress=progress,
            )
        else:
            study.optimize(
                Recovering(objective, spec.heartbeat["max_retry"]),
                n_trials=quota,
                timeout=timeout,
                catch=(Exception,),
                callbacks=[*([progress] if progress else []), stop],
                gc_after_trial=True,
                show_progress_bar=False,
            )
            raise_kept_sigterm()  # a SIGTERM between trials: the worker stops as terminated
    finally:
        restore()
    return max(0, len(study.get_trials(deepcopy=False)) - before)


def _refuse_batched_stand_in(spec: SweepSpec, objective: ObjectiveFn | None) -> None:
    """A stand-in objective trains nothing to batch: ``ensemble`` must then be 1."""
    if objective is not None and spec.ensemble > 1:
        raise ConfigError("ensemble", spec.ensemble, "1 with a stand-in objective")


def _load_worker_study(spec: SweepSpec, parsed: StorageURL, worker_index: int) -> optuna.Study:
    """Load the study with this worker's sampler seed; fail the trials of dead workers first.

    Dead: a stale heartbeat (RDB storages) or a recorded worker process on this host that is
    gone (every storage).
    """
    import optuna

    sampler_spec = dict(spec.sampler)
    if sampler_spec.get("seed") is not None:
        sampler_spec["seed"] = int(sampler_spec["seed"]) + worker_index
    sampler = SweepSpec.make_sampler(_with_sampler(spec, sampler_spec))
    study = optuna.load_study(
        study_name=spec.study,
        storage=_make_storage(spec, parsed),
        sampler=sampler,
        pruner=spec.make_pruner(),
    )
    fail_dead_trials(study, max_retry=spec.heartbeat["max_retry"])
    return study


def _train_objective(
    spec: SweepSpec,
    study: optuna.Study,
    tracking_uri: str | None,
    threads: int | None,
    out_dir: str,
) -> ObjectiveFn:
    """The default objective: one ``train`` run per trial under the study's MLflow parent."""
    from vaedmp.sweep.objective import TrialObjective

    parent = study.user_attrs.get(tracking.PARENT_ATTR)
    exp_id = study.user_attrs.get(tracking.EXPERIMENT_ATTR)
    if parent is None or exp_id is None:
        raise ConfigError("study", spec.study, "a study created by run_sweep (no MLflow parent)")
    return TrialObjective(
        spec,
        tracking_uri=resolve_tracking_uri(spec, tracking_uri),
        experiment_id=exp_id,
        parent_run_id=parent,
        threads=threads,
        out_dir=out_dir,
    )


def _with_sampler(spec: SweepSpec, sampler: dict[str, Any]) -> SweepSpec:
    import copy

    other = copy.copy(spec)
    other.sampler = sampler
    return other


# ---------------------------------------------------------------------------------- sweep
def run_sweep(
    spec: SweepSpec,
    *,
    storage: str | None = None,
    n_trials: int | None = None,
    workers: int | None = None,
    timeout: float | None = None,
    tracking_uri: str | None = None,
    threads: int | None = 1,
    objective: ObjectiveFn | None = None,
    out_dir: str = "outputs",
    seed_offset: int = 0,
    ensemble: int | None = None,
    verbose: bool = True,
    start_method: str | None = None,
) -> SweepResult:
    """Run (or continue) the sweep ``spec`` and return its summary.

    Args:
        spec: the sweep (``load_spec("sweeps/humanoid.yaml")``).
        storage: ``--storage`` URL (default: the file's ``storage``, else ``sqlite:///optuna.db``).
        n_trials: overrides the file's trial budget.
        workers: overrides the file's worker count.
        timeout: overrides the file's timeout (seconds per worker).
        tracking_uri: MLflow URI (default: file, base config, ``MLFLOW_TRACKING_URI``, ./mlflow.db).
        threads: torch threads per worker.
        objective: a stand-in objective (picklable when ``workers > 1``); default: ``train``.
        out_dir: where ``train`` writes checkpoints.
        seed_offset: added to the sampler seed of every worker (local worker i gets
            ``seed + seed_offset + i``), so that workers joining from other machines or
            containers do not draw the same parameters; see :func:`auto_seed_offset`.
        verbose: log one line at the start and a summary at the end (logger
            ``vaedmp.sweep``, INFO).
        start_method: how local workers start: ``forkserver`` (the default on Linux) or
            ``spawn`` (elsewhere); see :mod:`vaedmp.sweep.workers`.
        ensemble: overrides the file's ``ensemble``: each worker trains this many trials at a
            time, as one batched model where their shapes agree (:mod:`vaedmp.sweep.batched`).
    """
    start = time.perf_counter()
    spec = spec.with_options(n_trials=n_trials, workers=workers, timeout=timeout, ensemble=ensemble)
    _refuse_batched_stand_in(spec, objective)
    if threads is not None and (
        isinstance(threads, bool) or not isinstance(threads, int) or threads < 1
    ):
        raise ConfigError("threads", threads, "an integer >= 1 (torch threads per worker)")
    from vaedmp.sweep.objective import check_metric

    if objective is None:  # the trials train: every trial's config must load
        from vaedmp.sweep.objective import check_trial_configs

        check_trial_configs(spec)
    if spec.workers > 1:  # the forkserver imports what a trial needs while the study is prepared
        warm_up(start_method)
    uri = resolve_tracking_uri(spec, tracking_uri)
    parsed = _storage_for(spec, storage)
    study, exp_id, parent = prepare_study(spec, storage or spec.storage, uri)
    check_metric(study, spec.objective.metric)  # an earlier run of this sweep found it missing
    recover(study, uri, spec.heartbeat["max_retry"])  # before the budget is counted
    remaining = remaining_trials(study, spec.n_trials)
    k = max(1, min(spec.workers, remaining)) if remaining else 0
    if verbose:
        log.info(
            "vaedmp sweep: study %r on %s: %d/%d trials done or running, %d to run with "
            "%d worker(s); MLflow %s parent run %s",
            spec.study,
            parsed.redacted(),
            spec.n_trials - remaining,
            spec.n_trials,
            remaining,
            k,
            uri,
            parent,
        )
    common: dict[str, Any] = {
        "storage": storage or spec.storage,
        "tracking_uri": uri,
        "timeout": spec.timeout,
        "threads": threads,
        "objective": objective,
        "out_dir": out_dir,
    }
    launches = _run_workers(spec, study, uri, (k, remaining, seed_offset, start_method), common)
    summary = tracking.finalize_parent_run(study, uri)
    check_metric(study, spec.objective.metric)  # a trial's run lacked it: the workers stopped
    if not summary["terminated"] and verbose:
        log.info(
            "vaedmp sweep: trials still RUNNING elsewhere: the MLflow parent run stays RUNNING"
        )
    result = summarize(study, exp_id, parent, uri, parsed, time.perf_counter() - start)
    result.best_run_ids = summary["best_run_ids"]
    result.workers = launches
    result.worker_exitcodes = [int(w.exitcode or 0) for w in launches]
    if verbose:
        log.info("%s", format_result(result))
    return result


def _run_workers(
    spec: SweepSpec,
    study: optuna.Study,
    uri: str,
    plan: tuple[int, int, int, str | None],
    common: dict[str, Any],
) -> list[WorkerLaunch]:
    """Run ``remaining`` trials in this process (k = 1) or in ``k`` worker processes.

    ``plan``: (k, remaining, seed_offset, start_method). Returns the worker processes (none
    for k = 1) with their exit codes.

    On Ctrl-C or SIGTERM the trials the workers left RUNNING are failed, the parent run ends
    KILLED unless trials of other commands still run, and KeyboardInterrupt is raised.
    """
    from vaedmp.sweep.objective import TrialProgress

    k, remaining, seed_offset, start_method = plan
    launches: list[WorkerLaunch] = []
    tracker = TrialProgress(study, remaining, spec.objective.direction)
    try:
        if k == 1:
            run_worker(spec, n_trials=None, worker_index=seed_offset, progress=tracker, **common)
        elif k > 1:
            kwargs = []
            for i in range(k):  # worker i: its share of the budget, its sampler seed
                quota = remaining // k + (1 if i < remaining % k else 0)
                own = {"spec": spec.to_dict(), "n_trials": quota, "worker_index": seed_offset + i}
                kwargs.append({**own, **common})
            launches = _spawn_workers(kwargs, tracker, start_method)
            tracker.poll(study)
    except (KeyboardInterrupt, WorkerTerminated):
        # a fresh view of the study: the interrupt may have landed inside one of this process's
        # storage calls (the journal storage replays its log into memory), leaving its cache behind
        study = _fresh_study(spec, common["storage"])
        recover(study, uri, spec.heartbeat["max_retry"])
        tracking.finalize_parent_run(study, uri, status="KILLED")
        raise KeyboardInterrupt from None
    return launches


def _fresh_study(spec: SweepSpec, storage: str | None) -> optuna.Study:
    """The study loaded again through a new storage object (no state shared with the old one)."""
    import optuna

    return optuna.load_study(
        study_name=spec.study, storage=_make_storage(spec, _storage_for(spec, storage))
    )


def _spawn_workers(
    kwargs: list[dict[str, Any]], tracker: TrialProgress, start_method: str | None
) -> list[WorkerLaunch]:
    """Run one worker process ``run_worker(**kwargs[i])`` per entry until all have ended.

    While they run, ``tracker`` polls the study every 2 s (one progress line a finished trial).
    Ctrl-C or SIGTERM while they start or run stops every worker (none is orphaned) and
    re-raises.
    """
    procs: list[Any] = []
    launches: list[WorkerLaunch] = []
    restore = sigterm_as_interrupt()
    try:
        launch_workers(worker_main, kwargs, start_method, procs, launches)
        for p, w in zip(procs, launches):
            while not join_worker(p, 2.0, w.ticks):
                tracker.poll(tracker.study)
    except KeyboardInterrupt:
        for p, w in zip(procs, launches):  # by pid: a dead forkserver's worker looks ended
            if not join_worker(p, 0, w.ticks):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGTERM)
        for p, w in zip(procs, launches):  # time to fail its trial itself, on a busy machine too
            if not join_worker(p, WORKER_STOP_S, w.ticks):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(p.pid, signal.SIGKILL)
                join_worker(p, 10, w.ticks)
        raise
    finally:
        restore()
    for p, w in zip(procs, launches):
        w.exitcode = p.exitcode
    return launches


def auto_seed_offset() -> int:
    """A seed offset from this host and process (``--seed-offset auto``)."""
    import zlib

    return zlib.crc32(worker_id().encode()) % 100_000


def summarize(
    study: optuna.Study, exp_id: str, parent: str, uri: str, parsed: StorageURL, wall_s: float
) -> SweepResult:
    """The :class:`SweepResult` of a study: trial states and the best trial (no run ids yet)."""
    best = tracking.best_trials(study)
    return SweepResult(
        study=study.study_name,
        storage=parsed.redacted(),
        tracking_uri=uri,
        experiment_id=exp_id,
        parent_run_id=parent,
        states=tracking.trial_states(study),
        best_numbers=[t.number for t in best],
        best_values=list(best[0].values) if best else None,
        best_params=dict(best[0].params) if best else {},
        best_run_ids=[],
        wall_s=wall_s,
    )


def format_result(r: SweepResult) -> str:
    """The sweep's summary lines: trial states, the best trial, its MLflow run."""
    states = ", ".join(f"{v} {k.lower()}" for k, v in sorted(r.states.items()))
    lines = [f"study {r.study!r}: {states} in {r.wall_s:.0f} s"]
    if r.best_numbers:
        lines.append(
            f"best trial {r.best_numbers[0]}: value {r.best_values} params {r.best_params}"
        )
        if r.best_run_ids:
            lines.append(f"best run {r.best_run_ids[0]} under parent run {r.parent_run_id}")
    else:
        lines.append("no completed trial yet")
    return "\n".join(lines)
