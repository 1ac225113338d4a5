"""The load test: 32 worker processes on one study, 4 of them killed mid-run, nothing lost.

PostgreSQL (Debian's package, the fixture of ``test_sweep_postgres``) holds the study and, in
its own database, a real ``mlflow server``'s runs. Each worker is ``tests/sweep_scale_worker.py``:
the platform's :func:`~vaedmp.sweep.runner.run_worker` with a stand-in objective that sleeps
instead of training, opens a real MLflow child run per trial on the server and reports an
intermediate value every step to the median pruner. It runs once with the workers on PostgreSQL
directly and once through ``vaedmp sweep proxy`` (Optuna's gRPC storage proxy). While it runs,
the test samples PostgreSQL's connections and the age of every running trial's heartbeat; once
a quarter of the budget is finished it kills 4 random workers in their trials (SIGKILL).

Checks: the budget finished exactly, none RUNNING or WAITING, no trial number twice; only the
killed workers' trials failed (and each was retried); every trial has exactly one MLflow child
run in a final state with its metrics; no "too many connections", no "database is locked" in
any log; no live worker's heartbeat older than the grace period; through the proxy, at most
``threads + 1`` database connections. Everything listens on 127.0.0.1; a hard deadline stops it.
Run with ``make test-scale`` (``pytest -m scale``); ``.ci/run`` runs it.
"""

from __future__ import annotations

import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import optuna
import pytest

from test_sweep_postgres import postgres_url  # noqa: F401 - the PostgreSQL server fixture
from test_sweep_storage import free_port, start_proxy, stop_proxy
from vaedmp.sweep import tracking
from vaedmp.sweep.recovery import finished_count
from vaedmp.sweep.runner import prepare_study
from vaedmp.sweep.spec import from_dict

pytestmark = pytest.mark.scale
HERE = Path(__file__).resolve().parent
BIN = Path(sys.executable).parent
WORKERS = 32
KILLED = 4
N_TRIALS = 96
SLEEP_S, STEPS = 1.0, 3
GRACE_S = 10
PROXY_THREADS = 10
DEADLINE_S = 600  # one variant's workers, start to end (about 1 min on a quiet 2-core machine)
# as in docker/compose.yaml: uvicorn's supervisor kills a worker that answers its health check
# later than 5 s (its default), which a busy machine does: every client of it then fails
UVICORN_OPTS = "--timeout-worker-healthcheck 60 --timeout-keep-alive 60"
BAD_LINES = ("too many connections", "too many clients", "database is locked")


def admin(url: str, dbname: str = "postgres"):
    import psycopg2

    conn = psycopg2.connect(f"{url.rsplit('/', 1)[0]}/{dbname}")
    conn.autocommit = True
    return conn


@pytest.fixture(scope="module")
def mlflow_server(postgres_url, tmp_path_factory):  # noqa: F811 - the imported fixture
    """``mlflow server`` on a PostgreSQL database of its own, artifacts served, on 127.0.0.1."""
    conn = admin(postgres_url)
    with conn.cursor() as cur:
        cur.execute("CREATE DATABASE scale_mlflow")
    conn.close()
    tmp = tmp_path_factory.mktemp("mlflow-server")
    port = free_port()
    backend = postgres_url.replace("postgresql://", "postgresql+psycopg2://", 1)
    cmd = [str(BIN / "mlflow"), "server", "--backend-store-uri", backend.rsplit("/", 1)[0]]
    cmd[-1] += "/scale_mlflow"
    cmd += ["--artifacts-destination", str(tmp / "artifacts"), "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--workers", "2", "--uvicorn-opts", UVICORN_OPTS]
    env = {k: v for k, v in os.environ.items() if not k.startswith("MLFLOW_")}
    log = tmp / "mlflow.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen(
            cmd, env=env, stdout=out, stderr=subprocess.STDOUT, start_new_session=True
        )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 240
    while True:
        assert proc.poll() is None, log.read_text()[-3000:]
        assert time.monotonic() < deadline, f"no mlflow server: {log.read_text()[-3000:]}"
        with contextlib.suppress(OSError):
            if urllib.request.urlopen(f"{url}/health", timeout=5).status == 200:
                break
        time.sleep(1)
    yield url, log
    os.killpg(proc.pid, signal.SIGTERM)
    try:
        proc.wait(30)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait(10)


def scale_spec(study: str) -> dict:
    return {
        "study": study,
        "experiment": study,
        "base": {"name": "b", "model": {"family": "vae_dmp"}},
        "space": {"model.alpha": {"type": "float", "low": 5.0, "high": 50.0}},
        "n_trials": N_TRIALS,
        "sampler": {"name": "random", "seed": 0},
        "pruner": {"name": "median", "n_startup_trials": 8, "n_warmup_steps": 1},
        "heartbeat": {"interval": 1, "grace": GRACE_S, "max_retry": 1},
    }


class Monitor:
    """Samples PostgreSQL: connections per database, heartbeat ages of running trials."""

    def __init__(self, postgres: str, db: str) -> None:
        self.conn = admin(postgres, db)
        self.db = db
        self.peak: dict[str, int] = {}
        self.max_age = 0.0
        self.exempt: set[int] = set()  # trial ids of killed workers

    def sample(self) -> None:
        with self.conn.cursor() as cur:
            cur.execute(
                "SELECT datname, count(*) FROM pg_stat_activity WHERE datname IS NOT NULL "
                "AND pid <> pg_backend_pid() GROUP BY datname"
            )
            for db, n in cur.fetchall():
                self.peak[db] = max(self.peak.get(db, 0), int(n))
            with contextlib.suppress(Exception):  # before the first worker made the tables
                cur.execute(
                    "SELECT t.trial_id, EXTRACT(EPOCH FROM LOCALTIMESTAMP - h.heartbeat) FROM "
                    "trials t JOIN trial_heartbeats h ON h.trial_id = t.trial_id "
                    "WHERE t.state = 'RUNNING'"
                )
                for trial_id, age in cur.fetchall():
                    if trial_id not in self.exempt:
                        self.max_age = max(self.max_age, float(age))

    def close(self) -> None:
        self.conn.close()


def start_workers(tmp: Path, spec: dict, storage: str, tracking_uri: str, procs: dict) -> dict:
    """WORKERS processes of ``sweep_scale_worker.py`` into ``procs``: {pid: (process, log)}."""
    for i in range(WORKERS):
        config = tmp / f"worker-{i}.json"
        config.write_text(
            json.dumps(
                {
                    "spec": spec,
                    "storage": storage,
                    "tracking_uri": tracking_uri,
                    "sleep": SLEEP_S,
                    "steps": STEPS,
                    "worker_index": i,
                    "go": str(tmp / "go"),
                }
            )
        )
        log = tmp / f"worker-{i}.log"
        with open(log, "wb") as out:
            p = subprocess.Popen(
                [sys.executable, str(HERE / "sweep_scale_worker.py"), str(config)],
                stdout=out,
                stderr=subprocess.STDOUT,
                start_new_session=True,
            )
        procs[p.pid] = (p, log)
    deadline = time.monotonic() + 180
    for p, log in procs.values():  # all imported and ready: they start together
        while not log.read_text().startswith("READY"):
            assert p.poll() is None, log.read_text()[-3000:]
            assert time.monotonic() < deadline, "the workers did not start within 180 s"
            time.sleep(0.2)
    (tmp / "go").touch()
    return procs


def kill_in_trials(study: optuna.Study, procs: dict, monitor: Monitor, n: int) -> dict[int, int]:
    """SIGKILL up to ``n`` random live workers that run a trial now; {pid: trial number}."""
    running = {}
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        pid = int(str(t.user_attrs.get("worker", ":0")).rsplit(":", 1)[1])
        if pid in procs and procs[pid][0].poll() is None:
            running[pid] = t
    victims = random.Random(0).sample(sorted(running), min(n, len(running)))
    for pid in victims:
        os.kill(pid, signal.SIGKILL)
        monitor.exempt.add(running[pid]._trial_id)
    return {pid: running[pid].number for pid in victims}


def run_load(study: optuna.Study, procs: dict, monitor: Monitor) -> dict[int, int]:
    """Wait for every worker, killing KILLED of them once a quarter of the budget is done."""
    killed: dict[int, int] = {}
    deadline = time.monotonic() + DEADLINE_S
    while [p for p, _ in procs.values() if p.poll() is None]:  # every one polled: reaped
        if time.monotonic() > deadline:
            for p, _ in procs.values():
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
            pytest.fail(f"the load test ran past {DEADLINE_S} s")
        monitor.sample()
        if len(killed) < KILLED and finished_count(study.get_trials(deepcopy=False)) >= (
            N_TRIALS // 4
        ):
            # a round may find fewer than KILLED workers in a trial: the next kills the rest
            killed.update(kill_in_trials(study, procs, monitor, KILLED - len(killed)))
        time.sleep(0.5)
    assert len(killed) == KILLED, f"only {len(killed)} workers were in a trial to kill"
    for pid, (p, log) in procs.items():
        expected = -signal.SIGKILL if pid in killed else 0
        assert p.returncode == expected, f"worker {pid}: {p.returncode}\n{log.read_text()[-3000:]}"
    return killed


@pytest.mark.parametrize("variant", ["direct", "grpc"])
def test_32_workers_on_one_study_lose_nothing(postgres_url, mlflow_server, tmp_path, variant):  # noqa: F811
    mlflow_url, mlflow_log = mlflow_server
    db = f"scale_{variant}"
    conn = admin(postgres_url)
    with conn.cursor() as cur:
        cur.execute(f"CREATE DATABASE {db}")
    conn.close()
    direct = f"{postgres_url.rsplit('/', 1)[0]}/{db}"
    proxy = None
    storage = direct
    if variant == "grpc":
        proxy, storage = start_proxy(
            direct, tmp_path / "proxy.log", "--grace", str(GRACE_S), "--threads", str(PROXY_THREADS)
        )
    spec = scale_spec(f"scale-{variant}")
    study, _, _ = prepare_study(from_dict(spec), storage, mlflow_url)
    monitor = Monitor(postgres_url, db)
    procs: dict[int, tuple] = {}
    try:
        procs = start_workers(tmp_path, spec, storage, mlflow_url, procs)
        killed = run_load(study, procs, monitor)
        tracking.finalize_parent_run(study, mlflow_url)  # what the sweep command does at its end
        monitor.sample()
        check_trials(study, killed)
        check_runs(study, mlflow_url)
    finally:
        monitor.close()
        for p, _ in procs.values():  # none is left behind, whatever failed
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGKILL)
        if proxy is not None:
            assert stop_proxy(proxy) == 0
    assert "died" not in mlflow_log.read_text(), "uvicorn killed an MLflow server process"
    logs = [log for _, log in procs.values()] + [mlflow_log]
    logs += [tmp_path / "proxy.log"] if proxy is not None else []
    for log in logs:
        text = log.read_text(errors="replace")
        for bad in BAD_LINES:
            assert bad not in text, (log, text[-3000:])
    assert monitor.max_age < GRACE_S, f"a live worker's heartbeat was {monitor.max_age:.1f} s old"
    if variant == "grpc":  # the proxy's connections; the monitor's own is not counted
        assert monitor.peak[db] <= PROXY_THREADS + 1, monitor.peak


def check_trials(study: optuna.Study, killed: dict[int, int]) -> None:
    """The budget finished exactly; only the killed workers' trials failed, each retried."""
    trials = study.get_trials()
    table = "\n".join(f"{t.number} {t.state.name} {t.user_attrs}" for t in trials)
    numbers = [t.number for t in trials]
    assert sorted(numbers) == list(range(len(trials))), "a trial number twice"
    assert not [t for t in trials if t.state.name in ("RUNNING", "WAITING")], table
    assert finished_count(trials) == N_TRIALS, table
    # a surplus trial, asked for after the budget was claimed, fails at once and does not count
    surplus = {t.number for t in trials if t.user_attrs.get("surplus")}
    assert all(trials[n].state.name == "FAIL" and not trials[n].params for n in surplus), table
    failed = {t.number: t for t in trials if t.state.name == "FAIL" and t.number not in surplus}
    # only killed workers' trials failed (no live worker's trial went stale), at most one per
    # killed worker: a victim may have ended its trial in the instant before the kill landed
    failed_pids = [int(t.user_attrs["worker"].rsplit(":", 1)[1]) for t in failed.values()]
    assert set(failed_pids) <= set(killed) and len(set(failed_pids)) == len(failed_pids), table
    assert len(failed) >= 1, table
    for number, t in failed.items():
        # found by its pid (other workers, the proxy) or by its heartbeat (the proxy, PostgreSQL)
        reason = t.user_attrs["fail_reason"]
        assert "died" in reason or f"no heartbeat for {GRACE_S} s" in reason, t.user_attrs
        (retry,) = [r for r in trials if r.user_attrs.get("retry_of") == number]
        # a worker killed between ask and its first suggestion leaves a trial without params;
        # its retry then samples its own
        assert retry.params == t.params or not t.params, (t.params, retry.params)
        assert retry.state.name in ("COMPLETE", "PRUNED"), table
    assert sum(t.state.name == "PRUNED" for t in trials) > 0  # the pruner saw the reports
    assert len({t.user_attrs["worker"] for t in trials}) == WORKERS


def check_runs(study: optuna.Study, uri: str) -> None:
    """One MLflow child run per trial, in a final state, with its metrics."""
    from mlflow.tracking import MlflowClient

    client = MlflowClient(uri)
    exp_id = study.user_attrs[tracking.EXPERIMENT_ATTR]
    runs = tracking.child_runs(uri, exp_id, study.user_attrs[tracking.PARENT_ATTR])
    by_trial: dict[int, list] = {}
    for run in runs:
        by_trial.setdefault(int(run.data.tags["optuna.trial_number"]), []).append(run)
    trials = study.get_trials()
    assert sorted(by_trial) == [t.number for t in trials]
    status = {"COMPLETE": "FINISHED", "PRUNED": "KILLED", "FAIL": "FAILED"}
    for t in trials:
        (run,) = by_trial[t.number]
        assert run.info.status == status[t.state.name], (t.number, t.state, run.info.status)
        if t.state.name == "COMPLETE":
            assert run.data.metrics["objective"] == pytest.approx(t.value)
            history = client.get_metric_history(run.info.run_id, "val/loss")
            assert sorted(m.step for m in history) == list(range(STEPS))
        elif t.state.name == "PRUNED":
            assert "val/loss" in run.data.metrics
