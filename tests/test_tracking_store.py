"""First use of a new SQLite tracking store by several processes at once (real MLflow, real files).

Without the lock in ``tracking.client`` the processes migrate the same new file together and all
but one crash (``duplicate column name: step``, ``table _alembic_tmp_tags already exists``).
"""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time

import pytest

from vaedmp.train import tracking

# One process: wait at a file barrier (every process has imported MLflow and is ready), then
# create the store, an experiment and a run, log three steps of a metric and an artifact.
WORKER = textwrap.dedent(
    """
    import pathlib, sys, time
    import mlflow  # imported before the barrier, so that the processes start together
    from vaedmp.train import tracking

    uri, barrier, i, n = sys.argv[1], pathlib.Path(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4])
    (barrier / f"ready-{i}").touch()
    deadline = time.time() + 300
    while len(list(barrier.glob("ready-*"))) < n:
        if time.time() > deadline:
            sys.exit("barrier timeout")
        time.sleep(0.01)
    cl = tracking.client(uri)
    eid = tracking.experiment_id(cl, "concurrent")
    run_id = cl.create_run(eid, run_name=f"proc-{i}").info.run_id
    for step in range(3):
        tracking.log_metrics(cl, run_id, {"loss": i + step / 10}, step=step)
    tracking.log_text(cl, run_id, f"process {i}", "who.txt")
    tracking.terminate(cl, run_id, "FINISHED")
    print("RUN", i, run_id)
    """
)


def test_sqlite_path():
    assert tracking.sqlite_path("sqlite:////a/b/mlflow.db") == tracking.Path("/a/b/mlflow.db")
    assert tracking.sqlite_path("sqlite:///rel.db?timeout=30") == tracking.Path("rel.db")
    assert tracking.sqlite_path("sqlite:///:memory:") is None
    assert tracking.sqlite_path("http://127.0.0.1:5000") is None
    assert tracking.sqlite_path("postgresql://u@h/db") is None


def test_store_lock_excludes_another_process(tmp_path):
    """While this process holds the lock, another process's store_lock waits for it."""
    db = tmp_path / "sub" / "mlflow.db"
    code = (
        "import sys, time; from pathlib import Path; from vaedmp.train import tracking\n"
        "print('waiting', flush=True)\n"
        "with tracking.store_lock(Path(sys.argv[1])): print(time.time(), flush=True)\n"
    )
    with tracking.store_lock(db):
        assert (tmp_path / "sub" / "mlflow.db.lock").is_file()  # beside the database
        proc = subprocess.Popen(
            [sys.executable, "-c", code, str(db)], stdout=subprocess.PIPE, text=True
        )
        assert proc.stdout.readline().strip() == "waiting"
        time.sleep(1.0)
        released = time.time()
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0
    assert float(out.strip()) >= released  # it got the lock only after this process let go


@pytest.mark.slow
def test_three_processes_on_a_new_sqlite_store(tmp_path):
    """3 processes start together on a new mlflow.db: all succeed and all 3 runs are there."""
    n = 3
    db = tmp_path / "mlflow.db"
    uri = f"sqlite:///{db}"
    barrier = tmp_path / "barrier"
    barrier.mkdir()
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", WORKER, uri, str(barrier), str(i), str(n)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            cwd=tmp_path,
        )
        for i in range(n)
    ]
    results = [p.communicate(timeout=600) for p in procs]
    for p, (_, err) in zip(procs, results, strict=True):
        assert p.returncode == 0, err[-2000:]
    run_ids = {
        line.split()[2] for out, _ in results for line in out.splitlines() if line.startswith("RUN")
    }
    assert len(run_ids) == n
    assert (tmp_path / "mlflow.db.lock").is_file()

    cl = tracking.client(uri)
    exp = cl.get_experiment_by_name("concurrent")
    runs = cl.search_runs([exp.experiment_id])
    assert {r.info.run_id for r in runs} == run_ids
    for r in runs:
        assert r.info.status == "FINISHED"
        history = cl.get_metric_history(r.info.run_id, "loss")
        assert sorted(m.step for m in history) == [0, 1, 2]
        who = tracking.download(r.info.run_id, "who.txt", uri, tmp_path / r.info.run_id)
        assert who.read_text() == f"process {r.data.tags['mlflow.runName'].split('-')[1]}"


def test_an_empty_tracking_uri_is_refused_not_taken_for_the_default(tmp_path, capsys, monkeypatch):
    """``--tracking-uri ''`` (an unset shell variable) fell back to ./mlflow.db unsaid."""
    from vaedmp.cli import main
    from vaedmp.errors import ConfigError

    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)  # mlflow.set_tracking_uri sets it
    for empty in ("", "  "):
        with pytest.raises(ConfigError) as err:
            tracking.resolve_uri(empty)
        assert err.value.key == "--tracking-uri"
    assert tracking.resolve_uri(None).endswith("mlflow.db")  # left out: the default
    argv = ["experiment", "smoothness", "--mode", "reduced", "--tracking-uri", ""]
    assert main([*argv, "--out-dir", str(tmp_path / "reports")]) == 2
    err_lines = capsys.readouterr().err.strip().splitlines()
    assert len(err_lines) == 1 and "config key '--tracking-uri' = ''" in err_lines[0]
    assert list(tmp_path.iterdir()) == []  # no store, no report folder


def test_workers_finalizing_one_study_at_once_all_set_the_same_new_tag(tmp_path):
    """Two sweep workers ending one study both tag its best run; MLflow's SQL store looks for
    the tag, then inserts it, so the second insert failed on the primary key (in CI a stack
    worker exited 1 with ``UniqueViolation ... optuna.best_trial``; here, with plain
    ``client.set_tag``, 41 of 160 such calls failed). ``sweep.tracking._set_tag`` sets it again."""
    import threading

    from mlflow.exceptions import MlflowException

    from vaedmp.sweep.tracking import _set_tag
    from vaedmp.train import tracking

    cl = tracking.client(f"sqlite:///{tmp_path / 'm.db'}")
    exp = cl.create_experiment("race")
    failures: list[str] = []
    for _ in range(20):
        rid = cl.create_run(exp).info.run_id
        start = threading.Barrier(8)

        def tag(i: int, rid=rid, start=start) -> None:
            start.wait()
            try:
                _set_tag(cl, rid, "optuna.best_trial", str(i))
            except MlflowException as exc:  # what the worker died of
                failures.append(f"{type(exc).__name__}: {exc}"[:200])

        threads = [threading.Thread(target=tag, args=(i,)) for i in range(8)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert cl.get_run(rid).data.tags["optuna.best_trial"] in {str(i) for i in range(8)}
    assert failures == []
