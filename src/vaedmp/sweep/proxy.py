"""Optuna's gRPC storage proxy for many workers: one process holds the database connections.

``vaedmp sweep proxy --storage postgresql://...`` runs :func:`serve`: Optuna's
``OptunaStorageProxyService`` in front of one RDB storage (PostgreSQL, or SQLite for one
machine), on ``127.0.0.1:13000`` by default. Workers use ``--storage grpc://HOST:PORT``
(:class:`HeartbeatGrpcStorage`) and hold no database connection: the proxy holds at most
``threads + 1`` of them (its gRPC threads and its recovery thread), whatever the worker count.

Heartbeats through the proxy. Optuna's ``GrpcStorageProxy`` has no heartbeat, so a worker that
dies would leave its trial RUNNING for good. Here the worker's heartbeat thread (Optuna's own,
every ``heartbeat.interval`` s) sends the trial system attribute ``vaedmp:heartbeat``; the proxy
does not store it but records an RDB heartbeat for the trial (``trial_heartbeats``, stamped with
the database's clock), and its recovery thread runs :func:`~vaedmp.sweep.storage.fail_dead_trials`
on every study every ``grace / 3`` s: a RUNNING trial without a heartbeat for ``grace`` s is
failed with a ``fail_reason`` and retried (``max_retry``), exactly as for workers on PostgreSQL
directly (which see the same heartbeats).

The proxy speaks plain, unauthenticated gRPC: anyone who reaches its port can read and change
every study. Bind it to 127.0.0.1 or a private network address only (docker/README.md).
"""

from __future__ import annotations

import logging
import socket
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import grpc
import optuna
from optuna.storages import GrpcStorageProxy
from optuna.storages._grpc.auto_generated import api_pb2, api_pb2_grpc
from optuna.storages._grpc.servicer import OptunaStorageProxyService
from optuna.storages._heartbeat import BaseHeartbeat

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.sweep.storage import StorageURL, fail_dead_trials, make_storage, parse_storage

if TYPE_CHECKING:  # pragma: no cover
    from collections.abc import Callable

HEARTBEAT_ATTR = "vaedmp:heartbeat"
DEFAULT_PORT = 13000
log = logging.getLogger("vaedmp.sweep")


class HeartbeatGrpcStorage(GrpcStorageProxy, BaseHeartbeat):
    """A ``GrpcStorageProxy`` whose running trials beat through the proxy (see the module doc).

    Optuna starts its heartbeat thread for it (``is_heartbeat_enabled``); the stale trials are
    found by the proxy, so :meth:`_get_stale_trial_ids` is empty on the worker side.

    Args:
        host, port: the proxy's address.
        heartbeat_interval: seconds between two beats of a running trial.
        grace_period: the sweep file's grace (the proxy applies its own ``--grace``).
    """

    def __init__(
        self, *, host: str, port: int, heartbeat_interval: int = 10, grace_period: int = 30
    ) -> None:
        super().__init__(host=host, port=port)
        self.heartbeat_interval = heartbeat_interval
        self.grace_period = grace_period

    def record_heartbeat(self, trial_id: int) -> None:
        """One beat for ``trial_id``; a proxy that does not answer now is logged, not raised."""
        try:
            self.set_trial_system_attr(trial_id, HEARTBEAT_ATTR, self.grace_period)
        except grpc.RpcError as exc:  # the thread keeps beating; the proxy may come back
            log.warning("vaedmp sweep: heartbeat of trial id %d lost: %s", trial_id, exc.code())

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        return []

    def get_heartbeat_interval(self) -> int | None:
        """Seconds between beats."""
        return self.heartbeat_interval

    def get_heartbeat_stale_trial_callback(self) -> Callable[..., None] | None:
        """None: the proxy fails and retries stale trials."""
        return None


def grpc_storage(
    parsed: StorageURL, heartbeat_interval: int, grace_period: int, connect_timeout: float
) -> HeartbeatGrpcStorage:
    """The worker's storage for ``grpc://HOST:PORT``, once the proxy answers.

    Raises:
        VaedmpError: no proxy answers within ``connect_timeout`` seconds.
    """
    host, port = grpc_address(parsed.url)
    storage = HeartbeatGrpcStorage(
        host=host, port=port, heartbeat_interval=heartbeat_interval, grace_period=grace_period
    )
    try:
        storage.wait_server_ready(timeout=connect_timeout)
    except ConnectionError:
        storage.close()
        raise VaedmpError(
            f"storage {parsed.url}: no Optuna storage proxy answers within {connect_timeout:g} s "
            "(start one with `vaedmp sweep proxy --storage postgresql://...`)"
        ) from None
    return storage


def grpc_address(url: str) -> tuple[str, int]:
    """(host, port) of ``grpc://HOST:PORT`` (an IPv6 host keeps its brackets, as gRPC wants)."""
    host, _, port = url.removeprefix("grpc://").rstrip("/").rpartition(":")
    return host, int(port)


class SharedRead:
    """One read of a study's trials, shared by every request that arrived before it started."""

    def __init__(self) -> None:
        self.started = False
        self.done = threading.Event()
        self.trials: list[Any] = []
        self.error: BaseException | None = None


class HeartbeatServicer(OptunaStorageProxyService):
    """Optuna's proxy service; a ``vaedmp:heartbeat`` attribute becomes an RDB heartbeat.

    ``GetTrials`` -- about 9 of them per trial: ask, the pruner at every report, the budget and
    dead-worker checks -- reads the study's unfinished trials from the database under the cache's
    one lock, so with many workers the reads queue up. Here concurrent requests for one study
    share one read (:class:`SharedRead`): a request joins the next read that has not started
    yet, so what it gets was read after it arrived (it sees every write made before it).
    """

    def __init__(self, storage: Any) -> None:
        super().__init__(storage)
        self._reads: dict[int, SharedRead] = {}
        self._reads_lock = threading.Lock()
        self._study_locks: dict[int, threading.Lock] = {}

    def SetTrialSystemAttribute(self, request: Any, context: Any) -> Any:
        """Record a heartbeat for the beat attribute; store any other attribute."""
        if request.key != HEARTBEAT_ATTR:
            return super().SetTrialSystemAttribute(request, context)
        self._backend.record_heartbeat(request.trial_id)
        return api_pb2.SetTrialSystemAttributeReply()

    def GetTrials(self, request: Any, context: Any) -> Any:
        """The trials newer than ``trial_id_greater_than`` or in ``included_trial_ids``."""
        from optuna.storages._grpc.servicer import _to_proto_trial

        try:
            trials = self._shared_trials(request.study_id)
        except KeyError as exc:
            context.abort(code=grpc.StatusCode.NOT_FOUND, details=str(exc))
        wanted, above = set(request.included_trial_ids), request.trial_id_greater_than
        return api_pb2.GetTrialsReply(
            trials=[
                _to_proto_trial(t) for t in trials if t._trial_id > above or t._trial_id in wanted
            ]
        )

    def _shared_trials(self, study_id: int) -> list[Any]:
        with self._reads_lock:
            read = self._reads.get(study_id)
            leader = read is None or read.started
            if leader:
                read = self._reads[study_id] = SharedRead()
            study_lock = self._study_locks.setdefault(study_id, threading.Lock())
        assert read is not None
        if leader:
            with study_lock:  # the previous read of this study ends; requests join this one
                with self._reads_lock:
                    read.started = True
                try:
                    read.trials = self._backend.get_all_trials(study_id, deepcopy=False)
                except BaseException as exc:  # noqa: BLE001 - handed to every request of this read
                    read.error = exc
                finally:
                    read.done.set()
        read.done.wait()
        if read.error is not None:
            raise read.error
        return read.trials


def rdb_backend(url: str | None, threads: int, grace: int) -> tuple[StorageURL, Any]:
    """The proxy's storage: the RDB of ``url`` with Optuna's cache, ``threads + 1`` connections.

    Raises:
        ConfigError: ``url`` is not an RDB storage (journal files and grpc:// cannot be proxied).
        VaedmpError: the database does not answer.
    """
    import sqlalchemy.exc

    parsed = parse_storage(url)
    if parsed.kind not in ("postgresql", "sqlite"):
        raise ConfigError("--storage", url, "an RDB storage: postgresql://... or sqlite:///...")
    try:
        rdb = make_storage(
            parsed, heartbeat_interval=max(1, grace // 3), grace_period=grace, pool_size=threads + 1
        )
    except sqlalchemy.exc.OperationalError as exc:
        first = str(exc.orig or exc).strip().splitlines()[0]
        raise VaedmpError(f"storage {parsed.redacted()}: cannot connect: {first}") from None
    return parsed, optuna.storages.get_storage(rdb)


def check_port_free(host: str, port: int) -> None:
    """Raise a one-line ConfigError when ``host:port`` cannot be bound (in use, no such address)."""
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError as exc:
            raise ConfigError("--port", port, f"a free port on {host} ({exc.strerror})") from None


class Recovery(threading.Thread):
    """The proxy's thread: every ``every`` s, fail (and retry) the dead workers' trials."""

    def __init__(self, storage: Any, every: float, max_retry: int) -> None:
        super().__init__(name="vaedmp-proxy-recovery", daemon=True)
        self.storage, self.every, self.max_retry = storage, every, max_retry
        self.stop_event = threading.Event()

    def run(self) -> None:
        """Check until stopped; an error of one round is logged and the next round runs."""
        while not self.stop_event.wait(self.every):
            try:
                self.check()
            except Exception as exc:  # noqa: BLE001 - the database may be back next round
                log.warning("vaedmp sweep proxy: recovery round failed: %s", exc)

    def check(self) -> dict[str, list[int]]:
        """One round over every study; the failed trial numbers by study name."""
        failed = {}
        for summary in self.storage.get_all_studies():
            study = optuna.Study(study_name=summary.study_name, storage=self.storage)
            numbers = fail_dead_trials(study, max_retry=self.max_retry)
            if numbers:
                failed[summary.study_name] = numbers
                log.info(
                    "vaedmp sweep proxy: study %r: failed trial(s) %s of dead workers",
                    summary.study_name,
                    numbers,
                )
        return failed


def make_server(storage: Any, host: str, port: int, threads: int) -> grpc.Server:
    """A gRPC server of :class:`HeartbeatServicer` on ``host:port`` (not started).

    ``grpc.so_reuseport`` is off: a second proxy on the same port fails instead of sharing it.
    """
    server = grpc.server(
        ThreadPoolExecutor(max_workers=threads, thread_name_prefix="vaedmp-proxy"),
        options=[("grpc.so_reuseport", 0)],
    )
    api_pb2_grpc.add_StorageServiceServicer_to_server(HeartbeatServicer(storage), server)
    try:
        bound = server.add_insecure_port(f"{host}:{port}")
    except RuntimeError:
        bound = 0
    if not bound:
        raise ConfigError("--port", port, f"a port that {host} can bind (in use?)")
    return server


def serve(
    storage: str | None,
    *,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    threads: int = 10,
    grace: int = 30,
    max_retry: int = 1,
    ready: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> int:
    """Run the proxy until ``stop`` is set (the CLI sets it on SIGTERM/SIGINT); exit code 0.

    Args:
        storage: the RDB URL the proxy holds (``postgresql://...`` or ``sqlite:///...``).
        host: the address it listens on (127.0.0.1 by default: only this machine).
        port: its port.
        threads: gRPC threads; the database connections are at most ``threads + 1``.
        grace: seconds without a heartbeat after which a worker's trial is failed.
        max_retry: retries of a trial whose worker died.
        ready: called with the line that says where the proxy listens, once it does.
        stop: the event that ends it.
    """
    for key, value, low in (
        ("--threads", threads, 1),
        ("--grace", grace, 1),
        ("--max-retry", max_retry, 0),
    ):
        if value < low:
            raise ConfigError(key, value, f"an integer >= {low}")
    check_port_free(host, port)
    parsed, backend = rdb_backend(storage, threads, grace)
    server = make_server(backend, host, port, threads)
    recovery = Recovery(backend, max(1.0, grace / 3), max_retry)
    stop = stop or threading.Event()
    server.start()
    recovery.start()
    if ready is not None:
        ready(
            f"Optuna storage proxy on grpc://{host}:{port} for {parsed.redacted()} "
            f"({threads} threads, at most {threads + 1} database connections, grace {grace} s)"
        )
    try:
        stop.wait()
    finally:
        recovery.stop_event.set()
        server.stop(grace=5).wait(10)
        recovery.join(10)
        _dispose(backend)
    return 0


def _dispose(backend: Any) -> None:
    """Close the proxy's database connections."""
    rdb = getattr(backend, "_backend", backend)
    engine = getattr(rdb, "engine", None)
    if engine is not None:
        engine.dispose()
