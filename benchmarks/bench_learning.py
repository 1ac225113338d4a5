"""The learning experiment (Fig. 4) end to end, with its seeds trained as ensembles and without.

    .venv/bin/python benchmarks/bench_learning.py [--mode full|reduced] [--no-write]

Runs ``vaedmp experiment learning --mode MODE`` twice as a user does, each in a fresh folder
with its own MLflow store: once as it is (runs that differ only in their seed, or in a loss
weight, train as one batched ensemble: ``train_all``) and once with ``VAEDMP_ENSEMBLES=0``
(every run on its own; the same two worker processes, one torch thread each). Both settings
train the same runs to the same plateau criterion. Prints the wall time of each, the speed-up,
the epochs the runs used, and how far the page's numbers of the two runs lie apart (a member of
an ensemble equals its run alone to float tolerance step by step, but hundreds of epochs may
carry the rounding further). Target: the ensembles make the experiment >= 2x faster.

Full mode takes about 35 min on 2 cores (both settings); ``--mode reduced`` is a smoke run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, verdict, write_results

TARGET = 2.0


def learning(mode: str, ensembles: bool) -> dict:
    """Wall seconds and the page's result of one ``vaedmp experiment learning`` run."""
    exe = Path(sys.executable).with_name("vaedmp")
    env = {**os.environ, "VAEDMP_ENSEMBLES": "1" if ensembles else "0"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reports"
        cmd = [str(exe), "experiment", "learning", "--mode", mode, "--out-dir", str(out)]
        cmd += ["--tracking-uri", f"sqlite:///{tmp}/mlflow.db"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode:
            sys.stderr.write(proc.stderr[-3000:])
            raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
        result = json.loads((out / "learning" / "result.json").read_text())
    return {"wall": wall, "result": result}


def relative_gap(a: dict[str, float], b: dict[str, float]) -> tuple[float, str]:
    """The largest |a - b| / |b| over the metrics both hold, and its key."""
    gaps = {k: abs(a[k] - b[k]) / abs(b[k]) for k in a.keys() & b.keys() if b[k]}
    key = max(gaps, key=gaps.__getitem__)
    return gaps[key], key


def epochs_used(result: dict) -> str:
    epochs = [c["epochs"] for c in result["convergence"].values()]
    converged = sum(c["converged"] is True for c in result["convergence"].values())
    return f"{min(epochs)}-{max(epochs)} ({converged}/{len(epochs)} converged)"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", choices=["full", "reduced"], default="full")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    on = learning(args.mode, ensembles=True)
    off = learning(args.mode, ensembles=False)
    speedup = off["wall"] / on["wall"]
    rows = [
        {
            "setting": name,
            "wall s": run["wall"],
            "runs": len(run["result"]["runs"]),
            "epochs": epochs_used(run["result"]),
            "x ensembles": run["wall"] / on["wall"],
        }
        for name, run in (("ensembles (default)", on), ("VAEDMP_ENSEMBLES=0", off))
    ]
    print_table(rows, f"vaedmp experiment learning --mode {args.mode}, 2 workers, 1 thread each")
    gap, key = relative_gap(on["result"]["metrics"], off["result"]["metrics"])
    print(f"\nlargest relative gap between the two pages' metrics: {gap:.3g} ({key})")
    if not args.no_write:
        write_results("learning", [*rows, {"largest relative metric gap": gap, "metric": key}])
    verdict(
        "learning",
        f"{speedup:.2f}x faster end to end with ensembles ({args.mode} mode)",
        f">= {TARGET:g}x",
        speedup >= TARGET,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
