"""The distributed sweep against a real PostgreSQL server (Debian's `postgresql`), started on
127.0.0.1 by ``.ci/postgres.sh`` and stopped afterwards: two worker processes on one study,
real ``train`` trials, nested MLflow runs. Run with ``pytest -m postgres``."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
import yaml
from mlflow.tracking import MlflowClient

from vaedmp.cli import main

pytestmark = pytest.mark.postgres
REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / ".ci" / "postgres.sh"


def _installed() -> bool:
    if any(Path("/usr/lib/postgresql").glob("*/bin/initdb")):
        return True
    return shutil.which("initdb") is not None and shutil.which("pg_ctl") is not None


@pytest.fixture(scope="module")
def postgres_url(tmp_path_factory):
    if not _installed() and os.environ.get("CI") != "true":
        pytest.skip(
            "PostgreSQL (initdb/pg_ctl) is not installed and CI is not true: "
            "apt-get install postgresql, or run with CI=true to let .ci/postgres.sh install it"
        )
    pgdir = tmp_path_factory.mktemp("pg")
    proc = subprocess.run(
        [str(SCRIPT), "start", str(pgdir)], capture_output=True, text=True, timeout=600
    )
    if proc.returncode != 0:
        pytest.fail(f".ci/postgres.sh start failed ({proc.returncode}): {proc.stderr[-2000:]}")
    url = proc.stdout.strip().splitlines()[-1]
    assert url.startswith("postgresql://") and "@127.0.0.1:" in url
    yield url
    subprocess.run([str(SCRIPT), "stop", str(pgdir)], capture_output=True, timeout=120)


def test_two_workers_on_postgres(postgres_url, sweep_base, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec = {
        "study": "pg-tiny",
        "base": sweep_base(max_epochs=2),
        "space": {
            "data.l_sub": {"type": "int", "low": 10, "high": 20, "step": 5},
            "trainer.lr": {"type": "float", "low": 1e-4, "high": 1e-2, "log": True},
        },
        "n_trials": 4,
        "sampler": {"name": "tpe", "seed": 0},
        "pruner": "none",
    }
    path = tmp_path / "pg.yaml"
    path.write_text(yaml.safe_dump(spec))
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    code = main(
        ["sweep", str(path), "--storage", postgres_url, "--workers", "2", "--tracking-uri", uri]
    )
    assert code == 0
    storage = postgres_url.replace("postgresql://", "postgresql+psycopg2://", 1)
    study = optuna.load_study(study_name="pg-tiny", storage=storage)
    trials = study.get_trials()
    assert len(trials) == 4 and all(t.state.name == "COMPLETE" for t in trials)
    assert len({t.user_attrs["worker"] for t in trials}) == 2  # both workers ran trials
    client = MlflowClient(uri)
    parent = study.user_attrs["mlflow_parent_run_id"]
    children = client.search_runs(
        [study.user_attrs["mlflow_experiment_id"]],
        filter_string=f"tags.mlflow.parentRunId = '{parent}'",
    )
    assert len(children) == 4
    best = [r for r in children if r.data.tags.get("optuna.best_trial") == "true"]
    assert [int(r.data.tags["optuna.trial_number"]) for r in best] == [study.best_trial.number]
    assert main(["sweep", "status", "pg-tiny", "--storage", postgres_url]) == 0


def test_killed_sweep_on_postgres_finishes_when_rerun(postgres_url, sweep_base, tmp_path):
    """kill -9 of the sweep's process group mid-trial, rerun: every trial accounted for."""
    import signal

    from test_sweep_recovery import killed_sweep_finishes

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    killed_sweep_finishes(tmp_path, sweep_base(max_epochs=6), postgres_url, uri, signal.SIGKILL)


RACE_SCRIPT = """
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[3])
import optuna
from vaedmp.sweep.storage import make_storage
print("READY", flush=True)
go = Path(sys.argv[2])
while not go.exists():
    time.sleep(0.001)
study = optuna.create_study(study_name="race", storage=make_storage(sys.argv[1]), load_if_exists=True)
print("OK", study.study_name, flush=True)
"""


def test_two_processes_create_the_storage_of_a_new_database_together(postgres_url, tmp_path):
    """Two bare workers on a new database create Optuna's schema at the same moment (a file
    barrier): both succeed (one lost with `type "studydirection" already exists` before), in
    each of 3 rounds on a fresh database."""
    import psycopg2

    server = postgres_url.rsplit("/", 1)[0]
    admin = psycopg2.connect(f"{server}/postgres")
    admin.autocommit = True
    script = tmp_path / "race.py"
    script.write_text(RACE_SCRIPT)
    try:
        for n in range(3):
            with admin.cursor() as cur:
                cur.execute(f"CREATE DATABASE race{n}")
            go = tmp_path / f"go{n}"
            cmd = [sys.executable, str(script), f"{server}/race{n}", str(go), str(REPO / "src")]
            procs = [
                subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
                for _ in range(2)
            ]
            for p in procs:
                assert p.stdout.readline().strip() == "READY", p.stderr.read()[-2000:]
            go.touch()  # the barrier: both create the storage now
            for p in procs:
                out, err = p.communicate(timeout=120)
                assert p.returncode == 0 and "OK race" in out, f"round {n}: {err[-2000:]}"
    finally:
        admin.close()
