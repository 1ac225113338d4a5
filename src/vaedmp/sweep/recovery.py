"""Recovery of a sweep from killed workers: stamping trials, SIGTERM, failing dead trials first.

* :class:`Recovering` wraps the objective: it stamps ``host:pid`` (and the process start time)
  on each trial, fails the trials of dead workers before each new one, and turns a SIGTERM in
  the trial into a FAIL with a reason and a retry (Optuna itself would leave it RUNNING).
* :func:`recover` is what ``run_sweep`` calls before it counts the budget: the trials of dead
  workers are failed (and retried) and their MLflow child runs ended FAILED.
* :func:`sigterm_raises` / :func:`sigterm_as_interrupt`: SIGTERM handlers for a worker and for
  the parent waiting on its workers.
* :class:`StopAtBudget` stops a worker once the study's budget is finished or claimed by
  running trials (see :func:`finished_count`), after it ran the WAITING retries.
* :func:`budget_claimed_before`: a trial asked for by a worker that raced past that check is
  surplus: :class:`Recovering` fails it before its objective runs, and it does not count.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from vaedmp.sweep import tracking
from vaedmp.sweep.storage import (
    FAIL_REASON_ATTR,
    SURPLUS_ATTR,
    WORKER_ATTR,
    WORKER_START_ATTR,
    TrialInterrupted,
    WorkerTerminated,
    fail_dead_trials,
    process_start,
    retried_number,
    retry_trial,
    worker_id,
)

if TYPE_CHECKING:  # pragma: no cover
    import optuna

log = logging.getLogger("vaedmp.sweep")


class Recovering:
    """An objective wrapper: stamps the worker on each trial, fails dead workers' trials first.

    A :class:`WorkerTerminated` (SIGTERM) or ``SystemExit`` inside the trial records ``fail_reason``, enqueues a
    retry (within ``max_retry``) and leaves as :class:`TrialInterrupted`, which Optuna turns into
    a FAIL before it re-raises it (the worker then stops).
    """

    def __init__(self, func: Callable[[optuna.Trial], Any], max_retry: int) -> None:
        self.func = func
        self.max_retry = max_retry

    def __call__(self, trial: optuna.Trial) -> Any:
        """Run one trial of ``func``.

        A SIGTERM that came while no trial ran (:func:`sigterm_raises` kept it: between
        Optuna's ``ask`` and this call, say) fails this trial at once, with its reason; one
        during the trial's own set-up (stamping, failing dead workers' trials) fails it too.
        """
        try:
            _SIGTERM.in_trial = True
            if _SIGTERM.pending:
                raise WorkerTerminated("SIGTERM")
            stamp(trial)
            fail_dead_trials(trial.study, max_retry=self.max_retry)
            if budget_claimed_before(trial.study, trial.number):
                reason = mark_surplus(trial)
                trial.study.stop()
                raise BudgetClaimed(reason)
            return self.func(trial)
        except (WorkerTerminated, SystemExit) as exc:  # SystemExit: Lightning's own on SIGTERM
            _SIGTERM.in_trial = False  # a second SIGTERM waits until the trial is failed
            how = "SIGTERM" if isinstance(exc, WorkerTerminated) else type(exc).__name__
            reason = fail_stopped_trial(trial, how, self.max_retry)
            raise TrialInterrupted(reason) from exc
        finally:
            _SIGTERM.in_trial = False


def stamp(trial: optuna.Trial) -> None:
    """Record this worker (``host:pid``) and its process start on ``trial``."""
    trial.set_user_attr(WORKER_ATTR, worker_id())
    trial.set_user_attr(WORKER_START_ATTR, process_start())


def mark_surplus(trial: optuna.Trial) -> str:
    """Mark ``trial`` surplus (:func:`budget_claimed_before`); returns the reason it fails with."""
    reason = "surplus: the study's n_trials were claimed by earlier trials"
    trial.set_user_attr(SURPLUS_ATTR, True)
    trial.set_user_attr(FAIL_REASON_ATTR, reason)
    return reason


def fail_stopped_trial(trial: optuna.Trial, how: str, max_retry: int) -> str:
    """A trial its worker stopped (``how``: SIGTERM): its reason, and its retry enqueued.

    The reason (kept if the trial has one already) is returned; the caller tells the FAIL.
    """
    reason = f"worker {worker_id()} stopped by {how}"
    study = trial.study
    if not study._storage.get_trial(trial._trial_id).user_attrs.get(FAIL_REASON_ATTR):
        trial.set_user_attr(FAIL_REASON_ATTR, reason)
    retry_trial(study, study._storage.get_trial(trial._trial_id), max_retry)
    return reason


class BudgetClaimed(Exception):
    """Raised in a trial asked for after the study's budget was claimed (Optuna fails it)."""


def finished_count(trials: list[optuna.trial.FrozenTrial]) -> int:
    """Trials that used up budget: COMPLETE + PRUNED + FAIL, a retried FAIL counted only once.

    A surplus trial (:func:`budget_claimed_before`) is a FAIL that does not count.
    """
    from optuna.trial import TrialState

    retried = {n for n in (retried_number(t) for t in trials) if n is not None}
    done = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
    return sum(
        1
        for t in trials
        if t.state in done
        and not (t.state == TrialState.FAIL and (t.number in retried or _surplus(t)))
    )


def _surplus(trial: optuna.trial.FrozenTrial) -> bool:
    return bool(trial.user_attrs.get(SURPLUS_ATTR))


def budget_claimed_before(study: optuna.Study, number: int) -> bool:
    """Whether the trials numbered below ``number`` already claim the study's ``n_trials``.

    Workers that check the budget after each trial race: two see one trial left and both ask
    for one. Trial numbers are unique and ordered, so the first ``n_trials`` claiming trials in
    number order are the budget: claiming are the COMPLETE, PRUNED, RUNNING and WAITING trials
    and the FAILs not retried (a retried FAIL claims through its retry), never a surplus trial.
    A trial beyond them is surplus. False where the study has no ``n_trials`` attribute (a
    study made without ``prepare_study``).
    """
    from optuna.trial import TrialState

    n_trials = study.user_attrs.get("n_trials")
    if not isinstance(n_trials, int):
        return False
    trials = study.get_trials(deepcopy=False)
    retried = {n for n in (retried_number(t) for t in trials) if n is not None}
    claiming = 0
    for t in trials:
        if t.number >= number or _surplus(t):
            continue
        if t.state != TrialState.FAIL or t.number not in retried:
            claiming += 1
    return claiming >= n_trials


class StopAtBudget:
    """Optuna callback after each trial: stop the worker once the budget is finished or claimed.

    Claimed: finished trials (:func:`finished_count`) plus RUNNING ones (of any worker) reach
    ``n_trials``; the trials of dead workers are failed (and retried) first, so they do not
    claim budget. A WAITING trial -- the retry of a failed trial, which no longer counts -- is
    run before the worker stops. A RUNNING trial of another worker that fails after this worker
    stopped is retried by the worker still running, or by the next run of the command.
    ``quota``: this worker's own limit (Optuna's ``n_trials``), reached without a look.
    """

    def __init__(self, n_trials: int, max_retry: int = 1, *, quota: int | None = None) -> None:
        self.n_trials, self.max_retry, self.quota, self.ran = n_trials, max_retry, quota, 0

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Stop the study unless budget is left or a WAITING trial is to be run."""
        from optuna.trial import TrialState

        self.ran += 1
        if self.quota is not None and self.ran >= self.quota:
            return  # Optuna stops on its own n_trials
        fail_dead_trials(study, max_retry=self.max_retry)
        trials = study.get_trials(deepcopy=False)
        if any(t.state == TrialState.WAITING for t in trials):
            return
        running = sum(t.state == TrialState.RUNNING for t in trials)
        if finished_count(trials) + running >= self.n_trials:
            study.stop()


def recover(study: optuna.Study, tracking_uri: str, max_retry: int) -> list[int]:
    """Fail (and retry) the RUNNING trials of dead workers; end their MLflow runs FAILED.

    Returns:
        the numbers of the trials failed now.
    """
    failed = fail_dead_trials(study, max_retry=max_retry)
    if failed:
        log.info("vaedmp sweep: failed trial(s) %s of dead workers", failed)
    tracking.close_failed_trial_runs(study, tracking_uri)
    return failed


class _SIGTERM:
    """The state of a worker's SIGTERM handler (:func:`sigterm_raises`)."""

    in_trial = False  # inside Recovering: raise (once outside storage and MLflow code)
    pending = False  # a SIGTERM came while no trial ran
    deferred = False  # a SIGTERM in a trial waits for the main thread to leave such code


#: code a SIGTERM must not interrupt with an exception: Optuna's storages (the journal storage
#: counts a log as read before it applies it, so an exception there loses the log from this
#: process's view of the study), SQLAlchemy's transactions and MLflow's client calls
UNSAFE_CODE = tuple(
    os.sep + os.path.join(*parts) + os.sep
    for parts in (("optuna", "storages"), ("sqlalchemy",), ("mlflow",))
)
#: seconds between two looks whether a deferred SIGTERM can raise now
DEFER_S = 0.02


def in_unsafe_code(frame: Any) -> bool:
    """Whether ``frame`` or a caller of it runs in :data:`UNSAFE_CODE`."""
    while frame is not None:
        name = frame.f_code.co_filename
        if any(part in name for part in UNSAFE_CODE):
            return True
        frame = frame.f_back
    return False


def sigterm_raises() -> Callable[[], Any]:
    """A worker's SIGTERM handler (main thread only); returns the restorer.

    Inside a trial (:class:`Recovering`) SIGTERM raises :class:`WorkerTerminated`, which fails
    the trial with its reason -- but never inside a storage or MLflow call (:data:`UNSAFE_CODE`):
    there the raise is deferred, looked at again every :data:`DEFER_S` s (SIGALRM), until the
    call has returned. Outside a trial it is kept: a trial Optuna has just created (RUNNING,
    not yet stamped with its worker) would otherwise stay RUNNING with no owner to recover it.
    The next trial then fails at its start, or :func:`raise_kept_sigterm` raises it once the
    worker's loop has ended.
    """
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    _SIGTERM.in_trial = _SIGTERM.pending = _SIGTERM.deferred = False

    def maybe_raise(frame: Any) -> None:
        if not _SIGTERM.in_trial:  # the trial ended meanwhile: the next one fails at its start
            _SIGTERM.deferred, _SIGTERM.pending = False, True
        elif in_unsafe_code(frame):
            _SIGTERM.deferred = True
            signal.setitimer(signal.ITIMER_REAL, DEFER_S)
        else:
            _SIGTERM.deferred = False
            raise WorkerTerminated("SIGTERM")

    def on_alarm(signum, frame):
        if _SIGTERM.deferred:
            maybe_raise(frame)

    previous = signal.signal(signal.SIGTERM, lambda signum, frame: maybe_raise(frame))
    previous_alarm = signal.signal(signal.SIGALRM, on_alarm)

    def restore() -> None:
        signal.setitimer(signal.ITIMER_REAL, 0)
        signal.signal(signal.SIGTERM, previous)
        signal.signal(signal.SIGALRM, previous_alarm)

    return restore


def raise_kept_sigterm() -> None:
    """Raise :class:`WorkerTerminated` for a SIGTERM :func:`sigterm_raises` kept, if any."""
    if _SIGTERM.pending:
        _SIGTERM.pending = False
        raise WorkerTerminated("SIGTERM")


def sigterm_as_interrupt() -> Callable[[], Any]:
    """SIGTERM raises KeyboardInterrupt while the parent waits on its workers; the restorer."""
    return _on_sigterm(KeyboardInterrupt)


def _on_sigterm(exc_type: type[BaseException], *args: Any) -> Callable[[], Any]:
    import signal
    import threading

    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def handler(signum, frame):
        raise exc_type(*args)

    previous = signal.signal(signal.SIGTERM, handler)
    return lambda: signal.signal(signal.SIGTERM, previous)
