"""The sweep stack of docker/compose.yaml run as real local services, without Docker.

PostgreSQL (Debian's package, started by the fixture of ``test_sweep_postgres``), ``mlflow
server`` on its ``mlflow`` database with artifacts served over HTTP, Optuna's gRPC storage proxy
(``vaedmp sweep proxy``), two sweep workers through it and optuna-dashboard, each started with its command from compose.yaml (``${VAR}`` substituted, the
service names mapped to 127.0.0.1 and free ports) behind the stack's ``docker/entrypoint.sh``.
The workers reach the study (through the proxy) and MLflow only through their URLs; each runs in
its own UTS namespace with its own host name where ``unshare`` allows it, as containers do, so a
killed worker's trial is found by its heartbeat (which the proxy records in PostgreSQL and
checks) rather than by its pid. One worker is killed
with SIGKILL mid-trial and restarted (compose's ``restart: on-failure``). Run with
``make test-stack`` (``pytest -m stack``); ``.ci/run`` runs it.
"""

from __future__ import annotations

import contextlib
import http.client
import math
import os
import secrets
import signal
import subprocess
import sys
import time
import urllib.parse
from pathlib import Path

import optuna
import pytest
import yaml

from test_docker_compose import env_example, interpolate
from test_sweep_postgres import postgres_url  # noqa: F401 - the PostgreSQL server fixture

pytestmark = pytest.mark.stack
REPO = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent
N_TRIALS = 5
STUDY = "stack-tiny"
DEADLINE_S = 480  # the whole stack test, start to end


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def own_hostname_works() -> bool:
    """Whether ``unshare --uts`` may give a process its own host name (root on Linux)."""
    try:
        probe = subprocess.run(
            ["unshare", "--uts", "sh", "-c", "hostname stack-probe && hostname"],
            capture_output=True,
            text=True,
            timeout=10,
        )
    except (OSError, subprocess.TimeoutExpired):
        return False
    return probe.returncode == 0 and probe.stdout.strip() == "stack-probe"


class Stack:
    """The services of compose.yaml as local processes; :meth:`close` kills what is left."""

    def __init__(self, tmp: Path, pg_port: int, password: str) -> None:
        self.tmp = tmp
        self.ports = {"mlflow": free_port(), "dashboard": free_port(), "optuna-proxy": free_port()}
        self.env = {
            **env_example(),
            "POSTGRES_PASSWORD": password,
            "MLFLOW_PORT": str(self.ports["mlflow"]),
            "MLFLOW_WORKERS": "1",  # 2 shared cores
            "DASHBOARD_PORT": str(self.ports["dashboard"]),
            "PROXY_GRACE": "6",  # the sweep file's heartbeat grace
            "SWEEP_FILE": str(tmp / "sweep.yaml"),
        }
        self.hosts = {
            "@postgres:5432": f"@127.0.0.1:{pg_port}",
            "mlflow:5000": f"127.0.0.1:{self.ports['mlflow']}",
            "optuna-proxy:13000": f"127.0.0.1:{self.ports['optuna-proxy']}",
        }
        self.paths = {"/mlartifacts": str(tmp / "mlartifacts"), "/data/outputs": str(tmp / "out")}
        raw = (REPO / "docker" / "compose.yaml").read_text()
        self.compose = yaml.safe_load(interpolate(raw, self.env))
        self.own_hostname = own_hostname_works()
        self.procs: dict[str, subprocess.Popen] = {}

    def command(self, service: str) -> list[str]:
        """The service's entrypoint and command from compose.yaml, mapped to this machine."""
        svc = self.compose["services"][service]
        entry = [str(REPO / e.removeprefix("/app/")) for e in svc["entrypoint"]]
        cmd, out = [str(c) for c in svc["command"]], []
        for prev, arg in zip([None, *cmd], cmd):
            if prev == "--host":
                arg = "127.0.0.1"
            elif prev == "--port":
                arg = str(self.ports[service])
            arg = self.paths.get(arg, arg)
            for a, b in self.hosts.items():
                arg = arg.replace(a, b)
            out.append(arg)
        return [*entry, str(BIN / out[0]), *out[1:]]

    def start(self, service: str, name: str | None = None) -> subprocess.Popen:
        """Start ``service`` (as ``name``) with the env file's variables; logs under tmp."""
        name = name or service
        env = {k: v for k, v in os.environ.items() if not k.startswith(("MLFLOW_", "PG"))}
        env.update(self.env, PATH=f"{BIN}{os.pathsep}{env.get('PATH', '')}", MPLBACKEND="Agg")
        cmd = self.command(service)
        if service == "worker" and self.own_hostname:  # its own host name, as a container
            cmd = ["unshare", "--uts", "sh", "-c", 'hostname "$0" && exec "$@"', name, *cmd]
        log = open(self.tmp / f"{name}.log", "wb")  # noqa: SIM115 - closed with the process
        proc = subprocess.Popen(
            cmd, env=env, cwd=self.tmp, stdout=log, stderr=subprocess.STDOUT, start_new_session=True
        )
        log.close()
        self.procs[name] = proc
        return proc

    def log(self, name: str) -> str:
        return (self.tmp / f"{name}.log").read_text(errors="replace")[-3000:]

    def close(self) -> None:
        for proc in self.procs.values():
            if proc.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGTERM)
        for proc in self.procs.values():
            try:
                proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=15)


def http_get(url: str, host: str | None = None) -> tuple[int, bytes]:
    """GET ``url`` (with another Host header if given): status and body."""
    parsed = urllib.parse.urlsplit(url)
    conn = http.client.HTTPConnection(parsed.hostname, parsed.port, timeout=10)
    try:
        target = parsed.path + (f"?{parsed.query}" if parsed.query else "")
        conn.request("GET", target, headers={"Host": host} if host else {})
        resp = conn.getresponse()
        return resp.status, resp.read()
    finally:
        conn.close()


def wait_until(what: str, check, timeout: float, stack: Stack, name: str):
    """Poll ``check()`` until it returns a true value; fail with the service's log."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        proc = stack.procs.get(name)
        if proc is not None and proc.poll() is not None:
            pytest.fail(f"{name} exited ({proc.returncode}) before {what}:\n{stack.log(name)}")
        with contextlib.suppress(OSError, http.client.HTTPException):
            if value := check():
                return value
        time.sleep(0.5)
    pytest.fail(f"no {what} within {timeout:.0f} s:\n{stack.log(name)}")


def prepare_postgres(admin_url: str, password: str) -> int:
    """The role and databases of the postgres service (its env file and postgres-init.sql) on
    the fixture's server, with password authentication for that role. Returns the port."""
    import psycopg2

    admin = psycopg2.connect(admin_url)
    admin.autocommit = True
    with admin.cursor() as cur:
        cur.execute("CREATE ROLE vaedmp LOGIN CREATEDB PASSWORD %s", (password,))
        cur.execute("CREATE DATABASE optuna OWNER vaedmp")  # the service's POSTGRES_DB
        cur.execute("SHOW hba_file")
        hba = Path(cur.fetchone()[0])
        hba.write_text("host all vaedmp 127.0.0.1/32 scram-sha-256\n" + hba.read_text())
        cur.execute("SELECT pg_reload_conf()")
    admin.close()
    port = int(admin_url.rsplit(":", 1)[1].split("/")[0])
    with pytest.raises(psycopg2.OperationalError, match="password"):
        psycopg2.connect(host="127.0.0.1", port=port, user="vaedmp", dbname="optuna")
    init = psycopg2.connect(
        host="127.0.0.1", port=port, user="vaedmp", dbname="optuna", password=password
    )
    init.autocommit = True
    with init.cursor() as cur:
        cur.execute((REPO / "docker" / "postgres-init.sql").read_text())
    init.close()
    return port


def sweep_spec(base: dict) -> dict:
    return {
        "study": STUDY,
        "experiment": "sweep-stack",
        "base": {**base, "tracking": {"record": False, "log_checkpoint": False}},
        "space": {
            "data.l_sub": {"type": "int", "low": 10, "high": 20, "step": 5},
            "trainer.lr": {"type": "float", "low": 1e-3, "high": 1e-2, "log": True},
        },
        "n_trials": N_TRIALS,
        "sampler": {"name": "random", "seed": 0},
        "pruner": "none",
        "heartbeat": {"interval": 2, "grace": 6, "max_retry": 1},
    }


@pytest.fixture
def stack(postgres_url, sweep_base, tmp_path):  # noqa: F811 - the imported fixture
    password = secrets.token_hex(12)
    server = postgres_url.rsplit("/", 1)[0]  # postgresql://postgres@127.0.0.1:PORT
    pg_port = prepare_postgres(f"{server}/postgres", password)
    (tmp_path / "sweep.yaml").write_text(yaml.safe_dump(sweep_spec(sweep_base(max_epochs=6))))
    s = Stack(tmp_path, pg_port, password)
    s.password = password
    # the test reads the study as the stack's role (the password in-process, not in argv)
    s.storage = f"postgresql+psycopg2://vaedmp:{password}@127.0.0.1:{pg_port}/optuna"
    yield s
    s.close()


def study_exists(storage: str) -> bool:
    """Whether a worker created the study (the test must not create the schema itself: its
    tables would belong to the test's role)."""
    import sqlalchemy

    engine = sqlalchemy.create_engine(storage)
    try:
        with engine.connect() as conn:
            if conn.execute(sqlalchemy.text("SELECT to_regclass('studies')")).scalar() is None:
                return False
            query = sqlalchemy.text("SELECT 1 FROM studies WHERE study_name = :n")
            return conn.execute(query, {"n": STUDY}).first() is not None
    finally:
        engine.dispose()


def trial_of(storage: str, host_pid: str):
    """The RUNNING trial of worker ``host:pid``, or None."""
    if not study_exists(storage):
        return None
    study = optuna.load_study(study_name=STUDY, storage=storage)
    for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,)):
        if str(t.user_attrs.get("worker", "")).endswith(host_pid):
            return t
    return None


def budget_done(storage: str) -> bool:
    from vaedmp.sweep.runner import finished_count

    trials = optuna.load_study(study_name=STUDY, storage=storage).get_trials(deepcopy=False)
    running = [t for t in trials if t.state.name in ("RUNNING", "WAITING")]
    return finished_count(trials) >= N_TRIALS and not running


def test_stack_survives_a_killed_worker(stack):
    start = time.monotonic()
    mlflow_url = f"http://127.0.0.1:{stack.ports['mlflow']}"
    dash_url = f"http://127.0.0.1:{stack.ports['dashboard']}"
    search = f"{mlflow_url}/api/2.0/mlflow/experiments/search?max_results=1"
    stack.start("mlflow")
    schema = stack.start("optuna-schema")  # compose: the workers and dashboard wait for it
    assert schema.wait(timeout=120) == 0, stack.log("optuna-schema")
    stack.start("dashboard")
    stack.start("optuna-proxy")  # compose: the workers wait for it to be healthy
    listening = "Optuna storage proxy on grpc://"
    wait_until("proxy", lambda: listening in stack.log("optuna-proxy"), 120, stack, "optuna-proxy")
    wait_until("MLflow answering", lambda: http_get(search)[0] == 200, 240, stack, "mlflow")
    # DNS-rebinding protection: a Host header outside --allowed-hosts is refused
    assert http_get(search, host="evil.example")[0] in (400, 403)
    a = stack.start("worker", "worker-1")
    stack.start("worker", "worker-2")
    host_a = f"{'worker-1' if stack.own_hostname else ''}:{a.pid}"
    victim = wait_until(
        "RUNNING trial of worker-1", lambda: trial_of(stack.storage, host_a), 180, stack, "worker-1"
    )
    time.sleep(2.0)  # mid-trial: it has an MLflow child run and some epochs
    os.kill(a.pid, signal.SIGKILL)
    assert a.wait(timeout=10) == -signal.SIGKILL
    stack.start("worker", "worker-1b")  # compose's restart: on-failure
    # no password on any command line of the stack
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        with contextlib.suppress(OSError):
            assert stack.password.encode() not in cmdline.read_bytes(), cmdline
    for name in ("worker-1b", "worker-2"):
        left = DEADLINE_S - (time.monotonic() - start)
        rc = stack.procs[name].wait(timeout=max(10, left))
        assert rc == 0, f"{name} exited {rc}:\n{stack.log(name)}"
    if not budget_done(stack.storage):  # `docker compose up` again: a worker finishes the budget
        rerun = stack.start("worker", "worker-3")
        assert rerun.wait(timeout=max(10, DEADLINE_S - (time.monotonic() - start))) == 0
    status, body = http_get(f"{dash_url}/api/studies")
    assert status == 200 and STUDY in body.decode()
    assert http_get(f"{dash_url}/dashboard/")[0] == 200
    check_mlflow(stack, mlflow_url)
    check_study(stack.storage, victim.number, stack.own_hostname)


def check_study(storage: str, victim: int, by_heartbeat: bool) -> None:
    """n_trials finished (complete, pruned, or failed with a reason), none running; the killed
    trial failed with the reason and retried."""
    from vaedmp.sweep.runner import finished_count

    trials = optuna.load_study(study_name=STUDY, storage=storage).get_trials()
    states = [t.state.name for t in trials]
    table = "\n".join(
        f"{t.number} {t.state.name} {t.user_attrs} {t.system_attrs.get('failed_trial')}"
        for t in trials
    )
    assert "RUNNING" not in states and "WAITING" not in states, table
    assert finished_count(trials) == N_TRIALS, table
    for t in trials:
        if t.state.name == "FAIL":
            assert t.user_attrs.get("fail_reason"), t.number
    killed = trials[victim]
    assert killed.state.name == "FAIL", states
    # a worker in its own UTS namespace is found by its heartbeat; on one host name by its pid
    assert ("heartbeat" if by_heartbeat else "died") in killed.user_attrs["fail_reason"]
    assert any(t.user_attrs.get("retry_of") == victim for t in trials), "no retry of the kill"
    assert sum(s == "COMPLETE" for s in states) >= N_TRIALS - 1, states


def check_mlflow(stack: Stack, uri: str) -> None:
    """Every trial has one child run in a final state; each complete trial's run holds its
    objective metric and artifacts, read back over HTTP from the artifacts destination."""
    from mlflow.artifacts import download_artifacts
    from mlflow.tracking import MlflowClient

    study = optuna.load_study(study_name=STUDY, storage=stack.storage)
    client = MlflowClient(uri)
    parent = study.user_attrs["mlflow_parent_run_id"]
    children = client.search_runs(
        [study.user_attrs["mlflow_experiment_id"]],
        filter_string=f"tags.mlflow.parentRunId = '{parent}'",
    )
    by_trial: dict[int, list] = {}
    for run in children:
        by_trial.setdefault(int(run.data.tags["optuna.trial_number"]), []).append(run)
    trials = study.get_trials()
    assert sorted(by_trial) == [t.number for t in trials]
    for t in trials:
        (run,) = by_trial[t.number]
        assert run.info.status in ("FINISHED", "FAILED", "KILLED"), (t.number, run.info.status)
        if t.state.name != "COMPLETE":
            continue
        assert run.info.status == "FINISHED"
        # the objective val/gen_rmse is the square root of the logged val/gen_mse
        assert math.sqrt(run.data.metrics["val/gen_mse"]) == pytest.approx(t.value, rel=1e-6)
        assert run.info.artifact_uri.startswith("mlflow-artifacts:")  # served by the server
        names = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"config.yaml", "model.pt"} <= names, names
        path = download_artifacts(
            run_id=run.info.run_id, artifact_path="config.yaml", tracking_uri=uri
        )
        config = yaml.safe_load(Path(path).read_text())
        assert config["data"]["l_sub"] == t.params["data.l_sub"]
    # one run artifact model.pt per complete trial; the copy inside each run's MLflow Model
    # (mlartifacts/<exp>/models/m-<id>/artifacts/data/model.pt, train/mlflow_model.py) not counted
    stored = [p for p in (stack.tmp / "mlartifacts").rglob("model.pt") if "models" not in p.parts]
    assert len(stored) == sum(t.state.name == "COMPLETE" for t in trials)
    assert client.get_run(parent).info.status == "FINISHED"  # ended once no trial ran
