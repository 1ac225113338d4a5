"""Optuna storages from one URL string, with heartbeats and recovery of dead workers.

URL forms (``--storage``):

* ``sqlite:///optuna.db`` -- the embedded default: one local SQLite file (a few local workers).
* ``journal:///abs/path/study.log``, ``journal:relative.log`` or a plain path ending in
  ``.log``/``.journal`` -- an append-only journal file (``JournalFileBackend``): many local workers,
  or several machines on a shared file system.
* ``postgresql://user:pass@host:port/db`` -- multi-machine sweeps (taken as
  ``postgresql+psycopg2://``; another ``postgresql+driver://`` is kept).
* ``grpc://host:port`` -- many workers through Optuna's gRPC storage proxy
  (``vaedmp sweep proxy``, :mod:`vaedmp.sweep.proxy`), which alone holds the database
  connections; heartbeats go through it and it fails the trials of dead workers.

Every trial records ``host:pid`` of its worker (user attribute ``worker``, with the process's
start time in ``worker_start`` against reused pids). :func:`fail_dead_trials` marks FAIL, with a
``fail_reason``, the RUNNING trials whose worker is gone: on every storage those whose process on
*this* host no longer exists, on RDB storages (SQLite, PostgreSQL, with a heartbeat) also those
whose worker on any host stopped beating for ``grace`` seconds. ``run_sweep`` calls it before it
counts the budget, and every worker before each trial. A failed trial is retried once per
``max_retry`` (:func:`retry_trial`: the same parameters, ``retry_of`` set); a worker stopped by
SIGTERM fails its trial the same way (:class:`WorkerTerminated`).
"""

from __future__ import annotations

import os
import socket
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError, VaedmpError

if TYPE_CHECKING:  # pragma: no cover
    import optuna

DEFAULT_STORAGE = "sqlite:///optuna.db"
WORKER_ATTR = "worker"
WORKER_START_ATTR = "worker_start"
RETRY_OF_ATTR = "retry_of"
FAIL_REASON_ATTR = "fail_reason"
SURPLUS_ATTR = "surplus"  # a trial asked for after the budget was claimed: FAIL, not counted


class WorkerTerminated(BaseException):
    """Raised in a sweep worker by SIGTERM; not an ``Exception``, so no ``except`` swallows it."""


class TrialInterrupted(KeyboardInterrupt):
    """Raised out of a trial stopped by SIGTERM: Optuna marks the trial FAIL and re-raises it."""


@dataclass(frozen=True)
class StorageURL:
    """A parsed storage URL: ``kind`` is ``"sqlite"``, ``"journal"``, ``"postgresql"``, ``"grpc"``."""

    kind: str
    url: str  # what Optuna / optuna-dashboard take: an RDB URL or the journal file path
    path: Path | None = None  # the file, for sqlite and journal

    def redacted(self) -> str:
        """The URL with any password replaced by ``***`` (safe for logs and MLflow tags)."""
        if self.kind != "postgresql" or "@" not in self.url:
            return self.url
        scheme, rest = self.url.split("://", 1)
        cred, host = rest.rsplit("@", 1)
        user = cred.split(":", 1)[0]
        return f"{scheme}://{user}:***@{host}" if ":" in cred else self.url


def parse_storage(url: str | os.PathLike[str] | None) -> StorageURL:
    """Parse a ``--storage`` value (see the module docstring); ``None`` gives the default."""
    text = DEFAULT_STORAGE if url is None else str(url).strip()
    if text.startswith("sqlite:///"):
        path = Path(text[len("sqlite:///") :])
        return StorageURL("sqlite", f"sqlite:///{path}", path)
    if text.startswith(("postgresql://", "postgresql+", "postgres://")):
        # SQLAlchemy 2.1 maps a bare postgresql:// to psycopg 3; the platform ships psycopg2
        scheme, rest = text.split("://", 1)
        if scheme in ("postgresql", "postgres"):
            scheme = "postgresql+psycopg2"
        return StorageURL("postgresql", f"{scheme}://{rest}")
    if text.startswith("journal:"):
        rest = text[len("journal:") :]
        rest = rest[2:] if rest.startswith("//") else rest
        if not rest:
            raise ConfigError("storage", url, "journal:///path/to/file.log")
        return StorageURL("journal", rest, Path(rest))
    if text.startswith("grpc://"):
        return StorageURL("grpc", _grpc_url(text, url))
    if "://" not in text and text.endswith((".log", ".journal")):
        return StorageURL("journal", text, Path(text))
    if "://" not in text and text.endswith((".db", ".sqlite", ".sqlite3")):
        return StorageURL("sqlite", f"sqlite:///{text}", Path(text))
    raise ConfigError(
        "storage",
        url,
        "sqlite:///file.db, journal:///file.log (or a path ending in .log), postgresql://... "
        "or grpc://HOST:PORT",
    )


def _grpc_url(text: str, url: object) -> str:
    """``grpc://HOST:PORT`` checked: a host and a port in 1..65535, nothing after it."""
    host, _, port = text.removeprefix("grpc://").rstrip("/").rpartition(":")
    if not host or "/" in host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError("storage", url, "grpc://HOST:PORT (the address of `vaedmp sweep proxy`)")
    return f"grpc://{host}:{int(port)}"


def make_storage(
    url: str | StorageURL | None,
    *,
    heartbeat_interval: int = 10,
    grace_period: int = 30,
    max_retry: int = 1,
    pool_size: int | None = None,
    connect_timeout: float = 30.0,
) -> optuna.storages.BaseStorage:
    """Build the Optuna storage for ``url``.

    Args:
        url: a storage URL (see the module docstring) or a parsed :class:`StorageURL`.
        heartbeat_interval: seconds between heartbeats of a running trial (RDB and grpc).
        grace_period: seconds without a heartbeat after which a trial counts as dead.
        max_retry: how often a trial of a dead worker is retried with the same parameters.
        pool_size: RDB storages: at most this many database connections (None: SQLAlchemy's
            pool, 5 kept and 10 more at once; a worker holds about 2: its trial and heartbeat).
        connect_timeout: grpc: seconds to wait for the proxy to answer.
    """
    import warnings

    import optuna
    from optuna.storages import JournalStorage, RDBStorage
    from optuna.storages.journal import JournalFileBackend

    # heartbeats, fail_stale_trials and retried_trial_number are "experimental" since 2.9: they
    # work (tested in tests/test_sweep_storage.py); keep the warning out of every worker's output
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    parsed = url if isinstance(url, StorageURL) else parse_storage(url)
    if parsed.kind == "grpc":
        return load_proxy().grpc_storage(parsed, heartbeat_interval, grace_period, connect_timeout)
    if parsed.kind == "journal":
        assert parsed.path is not None
        parsed.path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(parsed.path)))
    engine_kwargs: dict[str, Any]
    if parsed.kind == "sqlite":
        assert parsed.path is not None
        parsed.path.parent.mkdir(parents=True, exist_ok=True)
        # no implicit transactions: `_begin_immediate` opens every one, holding the write lock
        engine_kwargs = {"connect_args": {"timeout": 60, "isolation_level": None}}
    else:
        engine_kwargs = {"pool_pre_ping": True}
    if pool_size is not None:
        engine_kwargs.update(pool_size=pool_size, max_overflow=0)
    storage = _with_schema_retry(
        lambda: RDBStorage(
            parsed.url,
            engine_kwargs=engine_kwargs,
            heartbeat_interval=heartbeat_interval,
            grace_period=grace_period,
            heartbeat_stale_trial_callback=RetryStaleTrial(max_retry),
        )
    )
    if parsed.kind == "sqlite":
        import sqlalchemy

        sqlalchemy.event.listen(storage.engine, "begin", _begin_immediate)
    return storage


def _begin_immediate(connection: Any) -> None:
    """Open a SQLite transaction with the database's write lock (``BEGIN IMMEDIATE``).

    Optuna reads a row ``FOR UPDATE`` and then changes it, e.g. a WAITING trial it sets RUNNING.
    SQLite has no ``FOR UPDATE``, and Python's sqlite3 begins a transaction only at the first
    write, so two workers could both read the same WAITING trial and both run it (measured: 4
    processes popping 80 enqueued trials popped 94 to 104). Holding the lock from the start of
    each transaction makes the read and the write one step; other workers wait (``timeout``).
    """
    connection.exec_driver_sql("BEGIN IMMEDIATE")


def load_proxy() -> Any:
    """The module :mod:`vaedmp.sweep.proxy`; a one-line error where grpcio is not installed."""
    try:
        from vaedmp.sweep import proxy
    except ImportError as exc:
        raise VaedmpError(
            f"grpc:// storages and `vaedmp sweep proxy` need grpcio ({exc}): "
            "pip install 'vaedmp[postgres]'"
        ) from None
    return proxy


SCHEMA_ATTEMPTS = 5


def _with_schema_retry(create: Callable[[], Any], attempts: int = SCHEMA_ATTEMPTS) -> Any:
    """``create()``, retried with a short randomised backoff while another process makes the schema.

    Processes creating Optuna's tables on a new database at the same moment race: on PostgreSQL
    the loser gets ``type "studydirection" already exists`` or a duplicate key in ``pg_type``
    (``sqlalchemy.exc.IntegrityError`` / ``ProgrammingError``), or Optuna's
    ``StorageInternalError`` around it; SQLite answers ``database is locked``
    (``sqlalchemy.exc.OperationalError``). The next attempt finds the tables made. Any other
    error, and the last attempt's, is raised as it is.
    """
    import random
    import time

    import optuna
    import sqlalchemy.exc

    racing = (
        sqlalchemy.exc.IntegrityError,
        sqlalchemy.exc.ProgrammingError,
        optuna.exceptions.StorageInternalError,
    )
    for attempt in range(1, attempts + 1):
        try:
            return create()
        except (*racing, sqlalchemy.exc.OperationalError) as exc:
            lost_race = isinstance(exc, racing) or "locked" in str(exc)
            if not lost_race or attempt == attempts:
                raise
            time.sleep(random.uniform(0.1, 0.5) * attempt)
    raise AssertionError("unreachable")  # pragma: no cover


def worker_id() -> str:
    """``host:pid`` of this process, stored on each trial it runs."""
    return f"{socket.gethostname()}:{os.getpid()}"


def process_start(pid: int | None = None) -> str | None:
    """The start time of process ``pid`` (this one by default) in clock ticks, from /proc."""
    try:
        stat = Path(f"/proc/{pid or os.getpid()}/stat").read_text()
    except OSError:
        return None
    return stat.rsplit(")", 1)[1].split()[19]


def _pid_alive(pid: int, start: str | None) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass
    now = process_start(pid)
    return start is None or now is None or now == start  # another start time: a reused pid


def dead_worker_reason(
    trial: optuna.trial.FrozenTrial, host: str, stale_ids: set[int], grace: int | None = None
) -> str | None:
    """Why the worker of the RUNNING ``trial`` is gone, or None while it may still run."""
    owner = str(trial.user_attrs.get(WORKER_ATTR, ""))
    owner_host, _, pid = owner.rpartition(":")
    start = trial.user_attrs.get(WORKER_START_ATTR)
    if owner_host == host and pid.isdigit() and not _pid_alive(int(pid), start):
        return f"worker {owner} died (no such process on {host})"
    if trial._trial_id in stale_ids:
        return f"worker {owner or '(unknown)'} sent no heartbeat for {grace or '?'} s"
    return None


def grace_seconds(storage: Any) -> int | None:
    """The heartbeat grace period of ``storage`` in seconds (None: no heartbeat).

    Optuna wraps an ``RDBStorage`` in a ``_CachedStorage`` (``_backend``) that lacks the
    attribute; an unset grace period is Optuna's default, twice the heartbeat interval.
    """
    inner = getattr(storage, "_backend", storage)
    interval = getattr(inner, "heartbeat_interval", None)
    if interval is None:
        return None
    grace = getattr(inner, "grace_period", None)
    return int(grace) if grace is not None else 2 * int(interval)


def fail_dead_trials(study: optuna.Study, *, max_retry: int = 1) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker is gone, with a ``fail_reason``; retry them.

    Gone: the recorded ``host:pid`` is this host and the process no longer exists (every
    storage), or no heartbeat came for the grace period (storages with a heartbeat). Each failed
    trial is retried by :func:`retry_trial` unless it already was ``max_retry`` times.

    Returns:
        the numbers of the trials that were failed.
    """
    from optuna.storages._heartbeat import BaseHeartbeat, is_heartbeat_enabled
    from optuna.trial import TrialState

    storage = study._storage
    stale: set[int] = set()
    grace = None
    if isinstance(storage, BaseHeartbeat) and is_heartbeat_enabled(storage):
        stale = set(storage._get_stale_trial_ids(study._study_id))
        grace = grace_seconds(storage)
    host = socket.gethostname()
    failed = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        reason = dead_worker_reason(t, host, stale, grace)
        if reason is None:
            continue
        try:
            storage.set_trial_user_attr(t._trial_id, FAIL_REASON_ATTR, reason)
            if not storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL):
                continue
        except RuntimeError:  # another process failed or finished it first
            continue
        failed.append(t.number)
        retry_trial(study, t, max_retry)
    return failed


def retry_depth(study: optuna.Study, trial: Any) -> int:
    """How many retries led to ``trial`` (0 for an original trial)."""
    by_number = {x.number: x for x in study.get_trials(deepcopy=False)}
    depth, cur, seen = 0, trial, {trial.number}
    while (prev := retried_number(cur)) is not None and prev in by_number and prev not in seen:
        depth += 1
        seen.add(prev)
        cur = by_number[prev]
    return depth


def retry_trial(study: optuna.Study, trial: Any, max_retry: int) -> bool:
    """Enqueue a retry of the failed ``trial`` (same parameters, ``retry_of``) within ``max_retry``.

    Returns:
        whether a retry was enqueued.
    """
    if retry_depth(study, trial) >= max_retry:
        return False
    study.enqueue_trial(dict(trial.params), user_attrs={RETRY_OF_ATTR: trial.number})
    return True


class RetryStaleTrial:
    """The heartbeat callback of RDB storages: retry a stale trial like any dead worker's."""

    def __init__(self, max_retry: int) -> None:
        self.max_retry = max_retry

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Retry ``trial``, which Optuna just failed because its heartbeat went stale."""
        retry_trial(study, trial, self.max_retry)


def retried_number(trial: Any) -> int | None:
    """The number of the failed trial that ``trial`` retries, or None (both retry mechanisms)."""
    if RETRY_OF_ATTR in trial.user_attrs:
        return int(trial.user_attrs[RETRY_OF_ATTR])
    failed = trial.system_attrs.get("failed_trial")  # RetryHeartbeatStaleTrialCallback's
    return None if failed is None else int(failed)
