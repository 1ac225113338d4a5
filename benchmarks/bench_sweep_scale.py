"""Sweep throughput at scale: K workers on one study, PostgreSQL directly vs the gRPC proxy.

For K = 1, 4, 16, 32, 64 worker processes (``tests/sweep_scale_worker.py``: the platform's
``run_worker`` with a stand-in objective that sleeps ``--sleep`` s per trial in 4 steps, one
``trial.report`` a step, median pruner) on a throw-away PostgreSQL server (``.ci/postgres.sh``,
127.0.0.1, max_connections 100), once with the workers on PostgreSQL directly and once through
``vaedmp sweep proxy`` (``--threads 10``). Per row: trials per second (finished trials over the
time from the first trial's start to the last one's end; the workers start together after their
imports), the 95th percentile of one storage call (ask = ``create_new_trial``, tell =
``set_trial_state_values``, report = ``set_trial_intermediate_value``, as the worker sees it)
and the peak of PostgreSQL's connections to the study's database (``pg_stat_activity``,
sampled every 0.2 s). No MLflow here (the load test, ``make test-scale``, has it).

    .venv/bin/python benchmarks/bench_sweep_scale.py [--quick] [--sizes 1 4 16 32 64] [--sleep 2]

A stand-in trial of 2 s (100 times shorter than a real one) keeps 32 workers asking for up to 16
trials/s, more than one proxy process serves on a small machine: the 32- and 64-worker rows show
the proxy's ceiling. A worker that PostgreSQL refuses (too many connections) is counted in its
row's ``failed workers``, with its error printed ("sorry, too many clients already").

Goal: 32 workers through the proxy reach at least 8x the trial throughput of one worker through
the proxy, with at most ``threads + 1 = 11`` database connections at every worker count.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

HERE = Path(__file__).resolve().parent
REPO = HERE.parent
sys.path.insert(0, str(HERE))
sys.path.insert(0, str(REPO / "src"))
from common import print_table, verdict, write_results  # noqa: E402

BIN = Path(sys.executable).parent
THREADS = 10
MAX_CONNECTIONS = THREADS + 1
SPEEDUP = 8.0


def start_postgres(folder: Path) -> str:
    proc = subprocess.run(
        [str(REPO / ".ci" / "postgres.sh"), "start", str(folder)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if proc.returncode != 0:
        sys.exit(f"bench_sweep_scale: .ci/postgres.sh start failed: {proc.stderr[-2000:]}")
    return proc.stdout.strip().splitlines()[-1]


def connect(url: str, db: str):
    import psycopg2

    conn = psycopg2.connect(f"{url.rsplit('/', 1)[0]}/{db}")
    conn.autocommit = True
    return conn


class ConnectionPeak(threading.Thread):
    """Samples the connections to database ``db`` (its own one is not counted) every 0.2 s."""

    def __init__(self, url: str, db: str) -> None:
        super().__init__(daemon=True)
        self.conn, self.db, self.peak = connect(url, "postgres"), db, 0
        self.done = threading.Event()

    def run(self) -> None:
        with self.conn.cursor() as cur:
            while not self.done.wait(0.2):
                cur.execute("SELECT count(*) FROM pg_stat_activity WHERE datname = %s", (self.db,))
                self.peak = max(self.peak, int(cur.fetchone()[0]))

    def stop(self) -> int:
        self.done.set()
        self.join(5)
        self.conn.close()
        return self.peak


def spec(study: str, n_trials: int) -> dict:
    return {
        "study": study,
        "base": {"name": "b", "model": {"family": "vae_dmp"}},
        "space": {"model.alpha": {"type": "float", "low": 5.0, "high": 50.0}},
        "n_trials": n_trials,
        "sampler": {"name": "random", "seed": 0},
        "pruner": {"name": "median", "n_startup_trials": 8, "n_warmup_steps": 1},
        "heartbeat": {"interval": 5, "grace": 30, "max_retry": 1},
    }


def start_proxy(direct: str, log: Path) -> tuple[subprocess.Popen, str]:
    from test_sweep_storage import start_proxy as start

    return start(direct, log, "--threads", str(THREADS))


def run_workers(tmp: Path, k: int, storage: str, sweep: dict, sleep: float) -> tuple[list, list]:
    """Start k workers, let them go together, wait: their storage-call timings, and the first
    error line of every worker that failed."""
    go = tmp / "go"
    procs = []
    for i in range(k):
        config = tmp / f"w{i}.json"
        config.write_text(
            json.dumps(
                {
                    "spec": sweep,
                    "storage": storage,
                    "tracking_uri": None,
                    "sleep": sleep,
                    "steps": 4,
                    "worker_index": i,
                    "go": str(go),
                    "timings": str(tmp / f"w{i}.timings.json"),
                }
            )
        )
        procs.append(
            subprocess.Popen(
                [sys.executable, str(REPO / "tests" / "sweep_scale_worker.py"), str(config)],
                stdout=subprocess.PIPE,
                stderr=open(tmp / f"w{i}.log", "wb"),  # noqa: SIM115 - the child holds it
                text=True,
            )
        )
    for p in procs:
        p.stdout.readline()  # READY, or nothing from a worker that failed at start
    go.touch()
    timings, errors = [], []
    for i, p in enumerate(procs):
        if p.wait(timeout=900) == 0:
            timings.append(json.loads((tmp / f"w{i}.timings.json").read_text()))
            continue
        lines = (tmp / f"w{i}.log").read_text(errors="replace").strip().splitlines()
        known = [x for x in lines if "too many clients" in x or "Error" in x]
        errors.append((known or lines or [f"exit {p.returncode}"])[-1][:200])
    return timings, errors


def measure(root: Path, pg: str, variant: str, k: int, sleep: float, per_worker: int) -> dict:
    """One row: K workers on a new database, directly or through a new proxy."""
    import optuna

    from vaedmp.sweep.storage import make_storage

    db = f"bench_{variant}_{k}"
    with contextlib.closing(connect(pg, "postgres")) as conn, conn.cursor() as cur:
        cur.execute(f"CREATE DATABASE {db}")
    direct = f"{pg.rsplit('/', 1)[0]}/{db}"
    tmp = root / db
    tmp.mkdir()
    proxy, storage = start_proxy(direct, tmp / "proxy.log") if variant == "grpc" else (None, direct)
    n_trials = max(8, per_worker * k)
    study = optuna.create_study(study_name=db, storage=make_storage(direct))
    study.set_user_attr("n_trials", n_trials)  # the study's budget, as prepare_study stores it
    peak = ConnectionPeak(pg, db)
    peak.start()
    try:
        timings, errors = run_workers(tmp, k, storage, spec(db, n_trials), sleep)
    finally:
        connections = peak.stop()
        if proxy is not None:
            proxy.terminate()
            proxy.wait(30)
    if errors:
        print(f"{variant}, {k} workers: {len(errors)} failed, e.g. {errors[0]}", flush=True)
    return row(variant, k, study.get_trials(), timings, connections - 1, len(errors))


def row(variant: str, k: int, trials: list, timings: list, connections: int, failed: int) -> dict:
    """The table row of one run (``connections``: without this process's own one)."""
    done = [t for t in trials if t.datetime_complete is not None and t.state.name != "FAIL"]
    wall = float("nan")
    if done:
        start = min(t.datetime_start for t in done)
        wall = (max(t.datetime_complete for t in done) - start).total_seconds()
    calls = {n: [x for w in timings for x in w.get(n, [])] for n in ("ask", "tell", "report")}
    every = sorted(x for v in calls.values() for x in v)
    return {
        "storage": "PostgreSQL" if variant == "direct" else "gRPC proxy",
        "workers": k,
        "failed workers": failed,
        "trials": len(done),
        "trials/s": len(done) / wall if done else 0.0,
        "p95 call ms": 1e3 * quantile(every, 0.95),
        "p95 ask ms": 1e3 * quantile(sorted(calls["ask"]), 0.95),
        "p95 tell ms": 1e3 * quantile(sorted(calls["tell"]), 0.95),
        "p95 report ms": 1e3 * quantile(sorted(calls["report"]), 0.95),
        "peak connections": connections,
    }


def quantile(values: list[float], q: float) -> float:
    if len(values) < 2:
        return values[0] if values else float("nan")
    return statistics.quantiles(values, n=100, method="inclusive")[int(q * 100) - 1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1, 4, 16, 32, 64])
    ap.add_argument("--sleep", type=float, default=2.0, help="seconds of one stand-in trial")
    ap.add_argument("--per-worker", type=int, default=4, help="trials per worker (budget)")
    ap.add_argument("--variants", nargs="+", default=["direct", "grpc"])
    ap.add_argument("--quick", action="store_true", help="1, 4 and 32 workers, 3 trials each")
    ap.add_argument("--no-write", action="store_true", help="do not append to results/")
    args = ap.parse_args(argv)
    sizes, per_worker = (sorted({1, 4, 32}), 3) if args.quick else (args.sizes, args.per_worker)
    sys.path.insert(0, str(REPO / "tests"))
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as folder:
        root = Path(folder)
        pg = start_postgres(root / "pg")
        try:
            for variant in args.variants:
                for k in sizes:
                    rows.append(measure(root, pg, variant, k, args.sleep, per_worker))
                    print(json.dumps(rows[-1]), flush=True)
        finally:
            subprocess.run(
                [str(REPO / ".ci" / "postgres.sh"), "stop", str(root / "pg")], check=False
            )
    print_table(rows, f"sweep at scale: stand-in trials of {args.sleep:g} s (4 reports each)")
    if not args.no_write:
        write_results("bench_sweep_scale", rows)
    return report(rows)


def report(rows: list[dict]) -> int:
    """The verdict: 32 workers through the proxy vs one worker through it, and connections."""
    grpc = {r["workers"]: r for r in rows if r["storage"] == "gRPC proxy"}
    if 1 not in grpc or 32 not in grpc:
        print("bench_sweep_scale: no 1- and 32-worker proxy rows: no verdict")
        return 0
    ratio = grpc[32]["trials/s"] / grpc[1]["trials/s"]
    peak = max(r["peak connections"] for r in grpc.values())
    direct = {r["workers"]: r for r in rows if r["storage"] == "PostgreSQL"}
    for k, r in sorted(direct.items()):
        print(f"PostgreSQL directly, {k} workers: {r['peak connections']} connections at peak")
    met = (
        ratio >= SPEEDUP
        and peak <= MAX_CONNECTIONS
        and not any(r["failed workers"] for r in grpc.values())
    )
    verdict(
        "sweep_scale",
        f"32 proxy workers {ratio:.1f}x one worker's trials/s, {peak} database connections at "
        f"peak for 1-{max(grpc)} workers",
        f">= {SPEEDUP:g}x and <= {MAX_CONNECTIONS} connections",
        met,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
