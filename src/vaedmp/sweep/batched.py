"""Sweep trials trained K at a time as one batched model (``ensemble: K`` in the sweep file).

A worker of such a sweep asks the study for up to K trials at once, builds their training
configs, and trains the trials whose configs share a shape (:func:`vaedmp.train.ensemble.shape_key`:
they differ only in learning rate, weight decay, annealing, clipping, epochs, the plateau
settings, the loss weights ``encoder_kl``, ``w_scale``, ``eps_scale`` or, for VAE-DMP,
alpha) as one ensemble (:func:`vaedmp.train.ensemble.train_members`). A trial alone in its
shape trains as in a sweep without ensembles, through Lightning. Each trial keeps everything a
one-by-one trial has: its own MLflow child run under the sweep's parent run, its pruning (the
pruner sees each of its validation epochs and can end it while the others train on), its
objective value, and its outcome told to the study as soon as its group has trained.

Faults are those of the one-trial path (:mod:`vaedmp.sweep.recovery`), for all K at once:
every asked trial is stamped with this worker and has its own heartbeat thread (RDB storages),
so a killed worker's trials are failed and retried by the next worker or command; a SIGTERM
fails every trial of the batch not yet told, with its reason and a retry, ends their MLflow
runs KILLED and stops the worker; a trial asked for after the study's budget was claimed is
surplus and fails without training.
"""

from __future__ import annotations

import contextlib
import gc
import logging
import time
import warnings
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from vaedmp.sweep import tracking
from vaedmp.sweep.recovery import (
    _SIGTERM,
    budget_claimed_before,
    fail_stopped_trial,
    finished_count,
    mark_surplus,
    raise_kept_sigterm,
    stamp,
)
from vaedmp.sweep.storage import TrialInterrupted, WorkerTerminated, fail_dead_trials

if TYPE_CHECKING:  # pragma: no cover
    import optuna

    from vaedmp.sweep.objective import TrialObjective
    from vaedmp.sweep.spec import SweepSpec

log = logging.getLogger("vaedmp.sweep")
#: the MLflow tag on a batched trial's run: the numbers of the trials trained with it
ENSEMBLE_TAG = "vaedmp.ensemble_trials"


def run_batched(
    study: optuna.Study,
    spec: SweepSpec,
    objective: TrialObjective,
    *,
    quota: int | None,
    timeout: float | None,
    progress: Callable[..., None] | None = None,
) -> None:
    """Run trials ``spec.ensemble`` at a time until the budget, ``quota`` or ``timeout`` ends.

    Raises:
        TrialInterrupted: SIGTERM (every untold trial of the batch failed and retried).
    """
    max_retry = spec.heartbeat["max_retry"]
    ran, start = 0, time.monotonic()
    while quota is None or ran < quota:
        if timeout is not None and time.monotonic() - start > timeout:
            break
        fail_dead_trials(study, max_retry=max_retry)
        trials = study.get_trials(deepcopy=False)
        room = spec.n_trials - finished_count(trials)
        room -= sum(t.state.name == "RUNNING" for t in trials)
        k = min(spec.ensemble, room, quota - ran if quota is not None else room)
        if k <= 0:
            break
        batch = []
        for _ in range(k):  # a SIGTERM here is kept (no trial is "in"): the batch fails at once
            with warnings.catch_warnings():  # the heartbeats are this module's own (_run_batch)
                warnings.filterwarnings("ignore", message="Heartbeat of storage")
                trial = study.ask()
            stamp(trial)
            batch.append(trial)
        ran += len(batch)
        stop = _run_batch(study, batch, objective, max_retry, progress)
        gc.collect()
        if stop:
            break
    raise_kept_sigterm()


def _run_batch(
    study: optuna.Study,
    batch: list[optuna.Trial],
    objective: TrialObjective,
    max_retry: int,
    progress: Callable[..., None] | None,
) -> bool:
    """Train one batch of asked trials and tell each; whether the worker must stop."""
    from optuna.storages._heartbeat import get_heartbeat_thread

    told: set[int] = set()
    stop = False
    with contextlib.ExitStack() as beats:
        for trial in batch:
            beats.enter_context(get_heartbeat_thread(trial._trial_id, study._storage))
        try:
            _SIGTERM.in_trial = True
            if _SIGTERM.pending:
                raise WorkerTerminated("SIGTERM")
            fail_dead_trials(study, max_retry=max_retry)
            jobs = []
            for trial in batch:
                if budget_claimed_before(study, trial.number):
                    mark_surplus(trial)
                    _tell(study, trial, told, "FAIL")
                    stop = True
                    continue
                try:
                    jobs.append((trial, objective.config(trial, objective.suggest(trial))))
                except Exception as exc:  # noqa: BLE001 - a suggest or config the trial cannot have
                    stop |= objective.record(trial, exc)
                    _tell(study, trial, told, "FAIL")
            for group in _groups(jobs):
                stop |= _train_group(study, group, objective, told)
                if progress is not None:
                    for trial, _ in group:
                        progress(study, study._storage.get_trial(trial._trial_id))
        except (WorkerTerminated, SystemExit) as exc:  # SystemExit: Lightning's own on SIGTERM
            _SIGTERM.in_trial = False  # a second SIGTERM waits until the batch is failed
            how = "SIGTERM" if isinstance(exc, WorkerTerminated) else type(exc).__name__
            reason = _fail_untold(study, batch, objective, told, exc, how, max_retry)
            raise TrialInterrupted(reason) from exc
        finally:
            _SIGTERM.in_trial = False
    return stop


def _groups(jobs: list[tuple[Any, Any]]) -> list[list[tuple[Any, Any]]]:
    """The (trial, config) jobs grouped by shape, in trial order; lone or unbatchable alone."""
    from vaedmp.train.ensemble import shape_key, unsupported

    groups: dict[str, list[tuple[Any, Any]]] = {}
    for trial, config in jobs:
        key = shape_key(config) if unsupported(config) is None else f"alone {trial.number}"
        groups.setdefault(key, []).append((trial, config))
    return list(groups.values())


def _train_group(
    study: optuna.Study,
    group: list[tuple[optuna.Trial, Any]],
    objective: TrialObjective,
    told: set[int],
) -> bool:
    """Train one group (an ensemble, or one trial through Lightning) and tell its trials."""
    import optuna

    stop = False
    if len(group) == 1:
        trial, config = group[0]
        try:
            value = objective.train_one(trial, config)
        except Exception as exc:  # noqa: BLE001 - any failure is the trial's FAIL
            stop |= objective.record(trial, exc)
            _tell(study, trial, told, "PRUNED" if isinstance(exc, optuna.TrialPruned) else "FAIL")
        else:
            _tell(study, trial, told, "COMPLETE", value)
        return stop
    from vaedmp.train.ensemble import train_members

    numbers = ",".join(str(t.number) for t, _ in group)
    for trial, _ in group:
        trial.set_user_attr("ensemble_trials", [t.number for t, _ in group])
    start = time.perf_counter()
    outcomes = train_members(
        [config for _, config in group],
        tracking_uri=objective.tracking_uri,
        run_names=[tracking.trial_run_name(t.number) for t, _ in group],
        tags=[{**tracking.trial_tags(t), ENSEMBLE_TAG: numbers} for t, _ in group],
        out_dir=objective.out_dir,
        threads=objective.threads,
        parent_run_id=objective.parent_run_id,
        on_epoch=[_pruning_hook(t, objective) for t, _ in group],
    )
    elapsed = time.perf_counter() - start
    log.info("vaedmp sweep: trials %s trained as one batched model in %.1f s", numbers, elapsed)
    for (trial, _), outcome in zip(group, outcomes):
        if isinstance(outcome, optuna.TrialPruned):
            objective.record(trial, outcome)
            _tell(study, trial, told, "PRUNED")
            continue
        if isinstance(outcome, BaseException):
            stop |= objective.record(trial, outcome)
            _tell(study, trial, told, "FAIL")
            continue
        try:
            value = objective.outcome(trial, outcome, elapsed)
        except Exception as exc:  # noqa: BLE001 - no objective metric, a non-finite one
            stop |= objective.record(trial, exc)
            _tell(study, trial, told, "FAIL")
        else:
            _tell(study, trial, told, "COMPLETE", value)
    return stop


def _pruning_hook(trial: optuna.Trial, objective: TrialObjective) -> Callable | None:
    """What Optuna's Lightning pruning callback does, for one ensemble member."""
    if objective.spec.pruner["name"] == "none":
        return None
    monitor = objective.spec.objective.monitor

    def hook(epoch: int, metrics: dict[str, float]) -> None:
        import optuna

        value = metrics.get(monitor)
        if value is None:
            return
        trial.report(float(value), step=epoch)
        if trial.should_prune():
            raise optuna.TrialPruned(f"Trial was pruned at epoch {epoch}.")

    return hook


def _tell(
    study: optuna.Study, trial: optuna.Trial, told: set[int], state: str, value: Any = None
) -> None:
    from optuna.trial import TrialState

    if state == "COMPLETE":
        study.tell(trial, value)
    else:
        study.tell(trial, state=TrialState[state])
    told.add(trial.number)


def _fail_untold(
    study: optuna.Study,
    batch: list[optuna.Trial],
    objective: TrialObjective,
    told: set[int],
    exc: BaseException,
    how: str,
    max_retry: int,
) -> str:
    """Fail and retry every trial of ``batch`` still RUNNING; their runs end KILLED."""
    from optuna.trial import TrialState

    reason = f"stopped by {how}"
    for trial in batch:
        if trial.number in told:
            continue
        if study._storage.get_trial(trial._trial_id).state != TrialState.RUNNING:
            continue  # told just before the signal came
        with contextlib.suppress(Exception):  # the run may not exist yet: it is made KILLED
            objective.record(trial, exc)
        reason = fail_stopped_trial(trial, how, max_retry)
        _tell(study, trial, told, "FAIL")
    return reason


__all__ = ["ENSEMBLE_TAG", "run_batched"]
