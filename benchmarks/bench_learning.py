"""The learning experiment (Fig. 4) end to end, with its seeds trained as ensembles and without.

    .venv/bin/python benchmarks/bench_learning.py [--mode full|reduced] [--no-write]

Runs ``vaedmp experiment learning --mode MODE`` twice as a user does, each in a fresh folder
with its own MLflow store: once as it is (runs that differ only in their seed, or in a loss
weight, train as one batched ensemble: ``train_all``) and once with ``VAEDMP_ENSEMBLES=0``
(every run on its own; the same two worker processes, one torch thread each). Both settings
train the same runs to the same plateau criterion. Prints the wall time of each, the speed-up,
the epochs the runs used, how far the page's numbers of the two runs lie apart (median and
largest relative gap; a member of an ensemble equals its run alone to float tolerance step by
step, but hundreds of epochs may carry the rounding further) and whether the page reaches the
same verdicts. Target: the ensembles make the experiment >= 2x faster.

Full mode takes about 35 min on 2 cores (both settings); ``--mode reduced`` is a smoke run.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, run_timed, verdict, write_results

TARGET = 2.0


def learning(mode: str, ensembles: bool) -> dict:
    """Wall seconds and the page's result of one ``vaedmp experiment learning`` run."""
    exe = Path(sys.executable).with_name("vaedmp")
    env = {**os.environ, "VAEDMP_ENSEMBLES": "1" if ensembles else "0"}
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "reports"
        cmd = [str(exe), "experiment", "learning", "--mode", mode, "--out-dir", str(out)]
        cmd += ["--tracking-uri", f"sqlite:///{tmp}/mlflow.db"]
        wall = run_timed(cmd, cwd=tmp, env=env)
        result = json.loads((out / "learning" / "result.json").read_text())
    return {"wall": wall, "result": result}


def relative_gaps(a: dict[str, float], b: dict[str, float]) -> dict[str, float]:
    """|a - b| / |b| for each metric both hold (and b is not 0)."""
    return {k: abs(a[k] - b[k]) / abs(b[k]) for k in sorted(a.keys() & b.keys()) if b[k]}


def gap_row(name: str, gaps: dict[str, float]) -> dict:
    """Median and largest gap of ``gaps``, with the key of the largest."""
    key = max(gaps, key=gaps.__getitem__)
    return {
        "metrics": name,
        "n": len(gaps),
        "median gap": statistics.median(gaps.values()),
        "largest gap": gaps[key],
        "where": key,
    }


def verdicts(result: dict) -> list[str]:
    """The page's verdicts on the paper's claims, in order (its bold words)."""
    return re.findall(r"\*\*([^*]+)\*\*", result["measured"])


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
    gaps = relative_gaps(on["result"]["metrics"], off["result"]["metrics"])
    means = {k: g for k, g in gaps.items() if k.count("/") == 1}  # mean over movement types
    gap_rows = [gap_row("means over movement types", means), gap_row("every metric", gaps)]
    print_table(gap_rows, "relative gaps |ensembles - alone| / alone between the two pages")
    said = {name: verdicts(run["result"]) for name, run in (("ensembles", on), ("alone", off))}
    for name, words in said.items():
        print(f"verdicts on the page, {name}: {', '.join(words)}")
    print(f"same verdicts: {said['ensembles'] == said['alone']}")
    if not args.no_write:
        kept = {
            f"metrics {k}": {m: run["result"]["metrics"][m] for m in means}
            for k, run in (("ensembles", on), ("alone", off))
        }
        write_results("learning", [*rows, *gap_rows, {**said, **kept}])
    verdict(
        "learning",
        f"{speedup:.2f}x faster end to end with ensembles ({args.mode} mode)",
        f">= {TARGET:g}x",
        speedup >= TARGET,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
