"""Optuna mechanics of the sweep workers with a stand-in objective: SQLite and journal storages,
two worker processes on one study, recovery from a worker killed mid-trial, the budget."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from conftest import mechanics_spec
from vaedmp.sweep.runner import finished_count, run_sweep, run_worker
from vaedmp.sweep.storage import make_storage, parse_storage

SRC = Path(__file__).resolve().parents[1] / "src"


def quadratic(trial: optuna.Trial) -> float:
    """Stand-in objective (module level: picklable for spawned workers)."""
    x = trial.suggest_float("model.alpha", 5.0, 50.0)
    if x > 45.0:
        raise ValueError("impossible combination")
    time.sleep(0.05)
    return (x - 20.0) ** 2


@pytest.mark.slow  # two worker processes training real trials
@pytest.mark.parametrize("kind", ["sqlite", "journal"])
# the parallel RDB case also runs against PostgreSQL in test_sweep_postgres.py
def test_two_workers_share_one_study_and_the_budget(tmp_path, kind):
    storage = (
        f"sqlite:///{tmp_path / 'o.db'}" if kind == "sqlite" else f"journal:///{tmp_path}/o.log"
    )
    spec = mechanics_spec(n_trials=8)
    result = run_sweep(
        spec,
        storage=storage,
        workers=2,
        tracking_uri=f"sqlite:///{tmp_path / 'mlflow.db'}",
        objective=quadratic,
        verbose=False,
    )
    assert result.worker_exitcodes == [0, 0]
    study = optuna.load_study(study_name="mech", storage=make_storage(storage))
    trials = study.get_trials()
    assert len(trials) == 8 and finished_count(trials) == 8
    assert {t.user_attrs["worker"] for t in trials} and len(
        {t.user_attrs["worker"] for t in trials}
    ) == 2  # both processes ran trials
    assert len({t.params["model.alpha"] for t in trials}) == 8  # workers sample differently
    # rerunning the same command continues the study: nothing left at the same budget, 3 more
    # with a larger one
    run_sweep(
        spec, storage=storage, tracking_uri=result.tracking_uri, objective=quadratic, verbose=False
    )
    assert len(study.get_trials()) == 8
    run_sweep(
        spec,
        storage=storage,
        n_trials=11,
        tracking_uri=result.tracking_uri,
        objective=quadratic,
        verbose=False,
    )
    assert len(study.get_trials()) == 11
    assert result.best_values is not None and result.best_values[0] < 200.0


@pytest.mark.slow  # a fault test with real trials
def test_failing_trials_are_recorded_and_do_not_stop_the_sweep(tmp_path):
    def sometimes_fails(trial):
        x = trial.suggest_int("data.l_sub", 0, 3)
        if x % 2:
            raise ValueError(f"l_sub {x} > n_steps")
        return float(x)

    spec = mechanics_spec(n_trials=8, space={"data.l_sub": {"type": "int", "low": 0, "high": 3}})
    storage = f"sqlite:///{tmp_path / 'o.db'}"
    run_sweep(
        spec,
        storage=storage,
        tracking_uri=f"sqlite:///{tmp_path / 'm.db'}",
        objective=sometimes_fails,
        verbose=False,
    )
    trials = optuna.load_study(study_name="mech", storage=make_storage(storage)).get_trials()
    failed = [t for t in trials if t.state == TrialState.FAIL]
    assert len(trials) == 8 and failed, "all trials run although some fail"
    assert all(t.params["data.l_sub"] % 2 == 1 for t in failed)


WORKER_SCRIPT = """
import sys, time
sys.path.insert(0, {src!r})
from vaedmp.sweep.runner import run_worker
from vaedmp.sweep.spec import from_dict
import json
spec = from_dict(json.loads({spec!r}))

def slow(trial):
    trial.suggest_float("model.alpha", 5.0, 50.0)
    print("STARTED", trial.number, flush=True)
    time.sleep(float({sleep}))
    return 1.0

run_worker(spec, {storage!r}, objective=slow, n_trials={n})
"""


def _worker(tmp_path, spec, storage, sleep, n):
    import json

    code = textwrap.dedent(WORKER_SCRIPT).format(
        src=str(SRC), spec=json.dumps(spec.to_dict()), storage=storage, sleep=sleep, n=n
    )
    script = tmp_path / f"worker_{sleep}.py"
    script.write_text(code)
    return subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, start_new_session=True
    )


@pytest.mark.parametrize("kind", ["sqlite", "journal"])
@pytest.mark.slow  # a kill fault test
def test_killed_worker_trial_is_failed_and_retried(tmp_path, kind):
    storage = (
        f"sqlite:///{tmp_path / 'o.db'}" if kind == "sqlite" else f"journal:///{tmp_path}/o.log"
    )
    spec = mechanics_spec(n_trials=3)
    from vaedmp.sweep.runner import prepare_study

    prepare_study(spec, storage, f"sqlite:///{tmp_path / 'm.db'}")
    victim = _worker(tmp_path, spec, storage, sleep=120, n=1)
    line = victim.stdout.readline()  # blocks until the trial runs
    assert line.startswith("STARTED")
    os.killpg(victim.pid, signal.SIGKILL)
    victim.wait(10)
    study = optuna.load_study(study_name="mech", storage=make_storage(storage))
    killed = study.get_trials()[0]
    assert killed.state == TrialState.RUNNING  # nobody knows yet
    if kind == "sqlite":  # the heartbeat must go stale: wait past its grace (3 s)
        time.sleep(4)
    # the journal storage needs no wait: the next worker sees that host:pid is gone
    run_worker(spec, storage, objective=lambda t: t.suggest_float("model.alpha", 5.0, 50.0))
    trials = study.get_trials()
    assert trials[0].state == TrialState.FAIL
    retry = [t for t in trials[1:] if t.params == killed.params]
    assert retry and retry[0].state == TrialState.COMPLETE, "the killed trial is retried"
    assert finished_count(trials) == 3  # the failed one counts through its retry
    assert parse_storage(storage).kind == kind


def _children(pid: int) -> list[int]:
    """Pids whose parent is ``pid`` (read from /proc)."""
    out = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry.name))
    return out


@pytest.mark.slow  # a kill fault test
def test_sigterm_to_the_sweep_stops_its_workers(tmp_path):
    script = tmp_path / "sweep_main.py"
    script.write_text(
        textwrap.dedent(
            f"""
            import time
            from vaedmp.sweep.runner import run_sweep
            from vaedmp.sweep.spec import from_dict

            def slow(trial):
                trial.suggest_float("model.alpha", 5.0, 50.0)
                time.sleep(60)
                return 0.0

            if __name__ == "__main__":
                spec = from_dict({{
                    "study": "term", "base": {{"name": "b", "model": {{"family": "vae_dmp"}}}},
                    "space": {{"model.alpha": {{"type": "float", "low": 5.0, "high": 50.0}}}},
                    "n_trials": 4, "sampler": {{"name": "random", "seed": 0}}, "pruner": "none",
                }})
                run_sweep(spec, storage="journal:///{tmp_path}/t.log", workers=2,
                          tracking_uri="sqlite:///{tmp_path}/m.db", objective=slow, verbose=False)
            """
        )
    )
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, env=env)
    try:
        deadline = time.monotonic() + 300  # a forkserver first imports what a trial needs
        workers: list[int] = []
        while len(workers) < 2:  # the two workers: spawned, or forks of the sweep's forkserver
            assert time.monotonic() < deadline, "the workers did not start"
            assert parent.poll() is None
            kids = _children(parent.pid)
            workers = [p for p in kids if "spawn_main" in _cmdline(p)]
            workers += [p for k in kids if "forkserver" in _cmdline(k) for p in _children(k)]
            time.sleep(0.2)
        parent.send_signal(signal.SIGTERM)
        parent.wait(timeout=30)
        deadline = time.monotonic() + 15
        while any(_alive(p) for p in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(_alive(p) for p in workers), "a sweep worker outlived its parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for p in _children(parent.pid):
            os.kill(p, signal.SIGKILL)


def _cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def test_stale_trial_reason_names_the_grace_period(tmp_path):
    """A worker on another host that stopped beating: failed with the grace period in seconds
    (read from the RDB storage inside Optuna's cache wrapper; it read "? s")."""
    from vaedmp.sweep.storage import fail_dead_trials

    grace = 6  # long enough that the first check falls inside it on a loaded machine
    storage = make_storage(
        f"sqlite:///{tmp_path / 'o.db'}", heartbeat_interval=1, grace_period=grace
    )
    study = optuna.create_study(study_name="stale", storage=storage)
    trial = study.ask()
    trial.set_user_attr("worker", "otherhost:4242")
    beat = time.monotonic()
    storage.record_heartbeat(trial._trial_id)
    assert fail_dead_trials(study) == []  # beating within the grace period
    # the storage keeps heartbeats to the second: wait more than one second past the grace
    time.sleep(max(0.0, grace + 1.5 - (time.monotonic() - beat)))
    assert fail_dead_trials(study) == [trial.number]
    failed = study.get_trials()[trial.number]
    assert failed.state == TrialState.FAIL
    assert (
        failed.user_attrs["fail_reason"] == f"worker otherhost:4242 sent no heartbeat for {grace} s"
    )
    assert study.get_trials()[-1].state == TrialState.WAITING  # its retry


def test_a_trial_asked_for_after_the_budget_was_claimed_is_surplus(tmp_path):
    """Workers that raced past the budget check: the trial beyond the first n_trials claiming
    ones fails at once as surplus (the objective never runs) and does not count."""
    from vaedmp.sweep.recovery import Recovering, budget_claimed_before, retry_trial

    study = optuna.create_study(study_name="b", storage=make_storage(f"sqlite:///{tmp_path}/o.db"))
    study.set_user_attr("n_trials", 2)
    first, second = study.ask(), study.ask()
    assert not budget_claimed_before(study, second.number)
    study.tell(first, 1.0)
    study.tell(second, state=TrialState.FAIL)  # failed and retried: claims through its retry
    retry_trial(study, study.get_trials()[1], max_retry=1)
    assert not budget_claimed_before(study, 2)  # the retry (trial 2) runs
    ran = []
    study.optimize(
        Recovering(lambda t: ran.append(t.number) or 0.0, 1), n_trials=3, catch=(Exception,)
    )
    trials = study.get_trials()
    # trial 2 (the retry) ran; trial 3 was surplus: failed before its objective, and stopped
    assert ran == [2] and [t.state for t in trials[2:]] == [TrialState.COMPLETE, TrialState.FAIL]
    assert (
        trials[3].user_attrs["surplus"] is True and "surplus" in trials[3].user_attrs["fail_reason"]
    )
    assert finished_count(trials) == 2


POPPER = """
import sys, time, optuna
from vaedmp.sweep.storage import make_storage
optuna.logging.set_verbosity(optuna.logging.WARNING)
study = optuna.load_study(study_name="queue", storage=make_storage(sys.argv[1]))
while time.time() < float(sys.argv[2]):  # all start at once
    pass
popped = []
while (trial_id := study._pop_waiting_trial_id()) is not None:
    popped.append(trial_id)
print(" ".join(map(str, popped)))
"""


def test_processes_popping_one_sqlite_queue_take_each_trial_once(tmp_path):
    """The race behind a flaky two-worker sweep: workers taking the same WAITING (enqueued or
    retried) trial at the same moment each got it and ran it, and another trial never ran.
    SQLite has no SELECT ... FOR UPDATE; each transaction now holds the write lock from its
    start. Four processes, 80 enqueued trials: every one popped exactly once (the old storage
    popped 94 to 104)."""
    url = f"sqlite:///{tmp_path / 'o.db'}"
    study = optuna.create_study(study_name="queue", storage=make_storage(url))
    for x in range(80):
        study.enqueue_trial({"x": float(x)})
    start = time.time() + 4  # past the start-up of all four
    env = {**os.environ, "PYTHONPATH": str(SRC)}
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", POPPER, url, str(start)], stdout=subprocess.PIPE, env=env
        )
        for _ in range(4)
    ]
    outs = [p.communicate(timeout=120)[0].split() for p in procs]
    assert [p.returncode for p in procs] == [0] * 4
    popped = sorted(int(i) for out in outs for i in out)
    assert popped == sorted(t._trial_id for t in study.get_trials()), popped
    assert {t.state for t in study.get_trials()} == {TrialState.RUNNING}


# ---------------------------------------------------------------------------------- grpc proxy
def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_proxy(storage: str, log: Path, *args: str) -> tuple[subprocess.Popen, str]:
    """``vaedmp sweep proxy --storage STORAGE`` on a free port of 127.0.0.1; (process, grpc URL)
    once it says where it listens. Its output goes to ``log``."""
    port = free_port()
    cmd = [str(Path(sys.executable).parent / "vaedmp"), "sweep", "proxy", "--storage", storage]
    out = open(log, "wb")  # noqa: SIM115 - closed with the process
    proc = subprocess.Popen(
        [*cmd, "--port", str(port), *args], stdout=out, stderr=subprocess.STDOUT
    )
    out.close()
    deadline = time.monotonic() + 60
    while "Optuna storage proxy on grpc://" not in log.read_text():
        assert proc.poll() is None, f"the proxy exited {proc.returncode}: {log.read_text()}"
        assert time.monotonic() < deadline, f"the proxy did not start: {log.read_text()}"
        time.sleep(0.1)
    return proc, f"grpc://127.0.0.1:{port}"


def stop_proxy(proc: subprocess.Popen, sig: int = signal.SIGTERM) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.wait(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)
        raise


def test_grpc_urls_are_parsed_and_bad_ones_name_the_key():
    from vaedmp.errors import ConfigError

    parsed = parse_storage("grpc://127.0.0.1:13000")
    assert (parsed.kind, parsed.url, parsed.path) == ("grpc", "grpc://127.0.0.1:13000", None)
    for bad in (
        "grpc://host",
        "grpc://:13000",
        "grpc://host:0",
        "grpc://host:70000",
        "grpc://h/x:1",
    ):
        with pytest.raises(ConfigError, match=r"'storage'.*grpc://HOST:PORT"):
            parse_storage(bad)


def test_a_heartbeat_the_proxy_does_not_answer_is_logged_not_raised(caplog):
    """The heartbeat thread must survive a proxy that restarts: a lost beat is one warning."""
    from vaedmp.sweep.proxy import HeartbeatGrpcStorage

    storage = HeartbeatGrpcStorage(host="127.0.0.1", port=free_port(), heartbeat_interval=1)
    with caplog.at_level("WARNING", logger="vaedmp.sweep"):
        storage.record_heartbeat(7)
    assert "heartbeat of trial id 7 lost: StatusCode.UNAVAILABLE" in caplog.text
    assert storage.get_heartbeat_interval() == 1 and storage._get_stale_trial_ids(0) == []
    storage.close()


def test_dashboard_refuses_a_grpc_url(capsys):
    from vaedmp.cli import main

    assert main(["sweep", "dashboard", "--storage", "grpc://127.0.0.1:13000"]) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert "'--storage'" in line and "not grpc://" in line


def test_grpc_storage_without_a_proxy_is_a_one_line_error():
    from vaedmp.errors import VaedmpError

    url = f"grpc://127.0.0.1:{free_port()}"
    start = time.monotonic()
    with pytest.raises(VaedmpError, match="no Optuna storage proxy answers within 1 s") as err:
        make_storage(url, connect_timeout=1)
    assert url in str(err.value) and "\n" not in str(err.value)
    assert time.monotonic() - start < 10


@pytest.mark.parametrize("case", ["journal", "grpc", "port in use", "no database", "threads"])
def test_proxy_refuses_bad_input_with_one_line(tmp_path, case):
    import socket

    vaedmp = str(Path(sys.executable).parent / "vaedmp")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen()
    storage = {
        "journal": f"journal:///{tmp_path}/o.log",
        "grpc": "grpc://127.0.0.1:13000",
        "no database": f"postgresql://u@127.0.0.1:{free_port()}/db",
    }.get(case, f"sqlite:///{tmp_path / 'o.db'}")
    port = busy.getsockname()[1] if case == "port in use" else free_port()
    extra = ["--threads", "0"] if case == "threads" else []
    cmd = [vaedmp, "sweep", "proxy", "--storage", storage, "--port", str(port), *extra]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    finally:
        busy.close()
    assert proc.returncode == 2 and proc.stdout == ""
    (line,) = proc.stderr.strip().splitlines()
    expected = {
        "journal": "'--storage'.*an RDB storage",
        "grpc": "'--storage'.*an RDB storage",
        "port in use": f"'--port' = {port}: expected a free port on 127.0.0.1",
        "no database": "cannot connect",
        "threads": "'--threads' = 0",
    }[case]
    assert re.search(expected, line), line


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_proxy_stops_cleanly_on_sigterm_and_sigint(tmp_path, sig):
    proc, url = start_proxy(f"sqlite:///{tmp_path / 'o.db'}", tmp_path / "proxy.log")
    study = optuna.create_study(study_name="up", storage=make_storage(url))
    assert study.study_name in [
        s.study_name for s in optuna.get_all_study_summaries(make_storage(url))
    ]
    start = time.monotonic()
    assert stop_proxy(proc, sig) == 0, (tmp_path / "proxy.log").read_text()
    assert time.monotonic() - start < 10
    port = int(url.rsplit(":", 1)[1])
    import socket

    with socket.socket() as s:  # the port is free again (for a new proxy, as it binds)
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", port))
    assert "Traceback" not in (tmp_path / "proxy.log").read_text()


@pytest.mark.slow  # a fault test: a frozen worker past the grace period (about 18 s)
def test_heartbeats_through_the_proxy_fail_a_stopped_worker_and_retry_its_trial(tmp_path):
    """A worker through the proxy beats while its trial runs (not failed past the grace); once
    it is frozen (SIGSTOP: its process is alive, so only the heartbeat can tell) the proxy fails
    its trial with the reason and enqueues the retry, which another worker runs."""
    grace = 3
    proc, url = start_proxy(
        f"sqlite:///{tmp_path / 'o.db'}", tmp_path / "proxy.log", "--grace", str(grace)
    )
    victim = None
    try:
        spec = mechanics_spec(n_trials=3)
        study = optuna.create_study(study_name="mech", storage=make_storage(url))
        victim = _worker(tmp_path, spec, url, sleep=120, n=1)
        assert victim.stdout.readline().startswith("STARTED")
        time.sleep(grace + 2)  # beyond the grace: still RUNNING, its heartbeats come through
        (first,) = study.get_trials()
        assert first.state == TrialState.RUNNING, first.user_attrs
        os.kill(victim.pid, signal.SIGSTOP)
        deadline = time.monotonic() + 30
        while study.get_trials()[0].state == TrialState.RUNNING:
            assert time.monotonic() < deadline, "the proxy did not fail the frozen worker's trial"
            time.sleep(0.2)
        failed = study.get_trials()[0]
        assert failed.state == TrialState.FAIL
        assert "sent no heartbeat for 3 s" in failed.user_attrs["fail_reason"]
        assert (
            "vaedmp sweep proxy: study 'mech': failed trial(s) [0]"
            in (tmp_path / "proxy.log").read_text()
        )
        run_worker(spec, url, objective=lambda t: t.suggest_float("model.alpha", 5.0, 50.0))
        trials = study.get_trials()
        retry = [t for t in trials[1:] if t.user_attrs.get("retry_of") == 0]
        assert retry and retry[0].params == failed.params
        assert retry[0].state == TrialState.COMPLETE
        assert finished_count(trials) == 3 and len(trials) == 4
    finally:
        if victim is not None:
            os.killpg(victim.pid, signal.SIGKILL)
            victim.wait(10)
        assert stop_proxy(proc) == 0
