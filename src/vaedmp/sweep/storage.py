"""Optuna storages from one URL string, with heartbeats and recovery of dead workers.

URL forms (``--storage``):

* ``sqlite:///optuna.db`` -- the embedded default: one local SQLite file (a few local workers).
* ``journal:///abs/path/study.log``, ``journal:relative.log`` or a plain path ending in
  ``.log``/``.journal`` -- an append-only journal file (``JournalFileBackend``): many local workers,
  or several machines on a shared file system.
* ``postgresql://user:pass@host:port/db`` -- multi-machine sweeps (taken as
  ``postgresql+psycopg2://``; another ``postgresql+driver://`` is kept).

RDB storages (SQLite, PostgreSQL) get a heartbeat: a trial whose worker stopped beating for
``grace`` seconds is marked FAIL by the next worker that starts a trial, and
``RetryHeartbeatStaleTrialCallback`` enqueues a retry with the same parameters. The journal backend has no
heartbeat; there every trial records ``host:pid`` of its worker and :func:`fail_dead_local_trials`
does the same for trials whose worker process on *this* host is gone.
"""

from __future__ import annotations

import os
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError

if TYPE_CHECKING:  # pragma: no cover
    import optuna

DEFAULT_STORAGE = "sqlite:///optuna.db"
WORKER_ATTR = "worker"
RETRY_OF_ATTR = "retry_of"


@dataclass(frozen=True)
class StorageURL:
    """A parsed storage URL. ``kind`` is ``"sqlite"``, ``"journal"`` or ``"postgresql"``."""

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
    if "://" not in text and text.endswith((".log", ".journal")):
        return StorageURL("journal", text, Path(text))
    if "://" not in text and text.endswith((".db", ".sqlite", ".sqlite3")):
        return StorageURL("sqlite", f"sqlite:///{text}", Path(text))
    raise ConfigError(
        "storage",
        url,
        "sqlite:///file.db, journal:///file.log (or a path ending in .log) or postgresql://...",
    )


def make_storage(
    url: str | StorageURL | None,
    *,
    heartbeat_interval: int = 10,
    grace_period: int = 30,
    max_retry: int = 1,
) -> optuna.storages.BaseStorage:
    """Build the Optuna storage for ``url``.

    Args:
        url: a storage URL (see the module docstring) or a parsed :class:`StorageURL`.
        heartbeat_interval: seconds between heartbeats of a running trial (RDB storages).
        grace_period: seconds without a heartbeat after which a trial counts as dead.
        max_retry: how often a trial of a dead worker is retried with the same parameters.
    """
    import warnings

    import optuna
    from optuna.storages import JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    # heartbeats, fail_stale_trials and retried_trial_number are "experimental" since 2.9: they
    # work (tested in tests/test_sweep_storage.py); keep the warning out of every worker's output
    warnings.filterwarnings("ignore", category=optuna.exceptions.ExperimentalWarning)
    parsed = url if isinstance(url, StorageURL) else parse_storage(url)
    if parsed.kind == "journal":
        assert parsed.path is not None
        parsed.path.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(parsed.path)))
    engine_kwargs: dict[str, Any]
    if parsed.kind == "sqlite":
        assert parsed.path is not None
        parsed.path.parent.mkdir(parents=True, exist_ok=True)
        engine_kwargs = {"connect_args": {"timeout": 60}}
    else:
        engine_kwargs = {"pool_pre_ping": True}
    return RDBStorage(
        parsed.url,
        engine_kwargs=engine_kwargs,
        heartbeat_interval=heartbeat_interval,
        grace_period=grace_period,
        heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(max_retry=max_retry),
    )


def worker_id() -> str:
    """``host:pid`` of this process, stored on each trial it runs."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def fail_dead_local_trials(study: optuna.Study, *, max_retry: int = 1) -> list[int]:
    """Mark FAIL the RUNNING trials whose worker process on this host has died; retry them.

    Used for storages without a heartbeat (the journal file). A retry is enqueued with the same
    parameters and ``retry_of`` set, unless the trial was already retried ``max_retry`` times.

    Returns:
        the numbers of the trials that were failed.
    """
    from optuna.trial import TrialState

    host = socket.gethostname()
    failed = []
    trials = study.get_trials(deepcopy=False)
    by_number = {x.number: x for x in trials}
    for t in trials:
        if t.state != TrialState.RUNNING:
            continue
        owner = str(t.user_attrs.get(WORKER_ATTR, ""))
        owner_host, _, pid = owner.rpartition(":")
        if owner_host != host or not pid.isdigit() or _pid_alive(int(pid)):
            continue
        try:
            study._storage.set_trial_user_attr(t._trial_id, "fail_reason", f"worker {owner} died")
            study._storage.set_trial_state_values(t._trial_id, state=TrialState.FAIL)
        except RuntimeError:  # another worker got there first
            continue
        failed.append(t.number)
        depth, cur = 0, t  # how many retries led to this trial
        while RETRY_OF_ATTR in cur.user_attrs and int(cur.user_attrs[RETRY_OF_ATTR]) in by_number:
            depth += 1
            cur = by_number[int(cur.user_attrs[RETRY_OF_ATTR])]
        if depth < max_retry:
            study.enqueue_trial(t.params, user_attrs={RETRY_OF_ATTR: t.number})
    return failed


def retried_number(trial: optuna.trial.FrozenTrial) -> int | None:
    """The number of the failed trial that ``trial`` retries, or None (both retry mechanisms)."""
    from optuna.storages import RetryHeartbeatStaleTrialCallback

    if RETRY_OF_ATTR in trial.user_attrs:
        return int(trial.user_attrs[RETRY_OF_ATTR])
    return RetryHeartbeatStaleTrialCallback.retried_trial_number(trial)
