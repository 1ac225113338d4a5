"""Run every benchmark in turn (`make bench`); each prints its own figures and ratios.

    .venv/bin/python benchmarks/run_all.py [--quick] [--only NAME ...]

``--quick`` passes smaller sizes where a benchmark takes them (for a smoke run). At the end it
prints every benchmark's ``bench NAME: ... met|NOT met`` lines together.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
from common import VERDICT_PREFIX  # noqa: E402

# (script, full-size arguments, quick arguments)
BENCHMARKS = [
    ("bench_rollout.py", [], ["--repeats", "10"]),
    ("bench_joint_dmp.py", [], ["--n", "20", "--repeats", "2"]),
    ("bench_training.py", [], ["--epochs", "1", "--rounds", "1", "--no-write"]),
    ("bench_ensemble.py", [], ["--epochs", "1", "--members", "2", "--no-write"]),
    ("bench_convergence.py", [], ["--skip-converge", "--no-write"]),
    ("bench_recording.py", [], ["--epochs", "2", "--repeats", "1"]),
    ("bench_sweep.py", [], ["--trials", "2", "--epochs", "2"]),
    ("bench_sweep_ensemble.py", [], ["--trials", "3", "--epochs", "2", "--no-write"]),
    ("bench_sweep_scale.py", [], ["--quick", "--no-write"]),
    ("bench_learning.py", [], ["--mode", "reduced", "--no-write"]),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--only", nargs="*", default=None, help="names such as rollout sweep")
    args = ap.parse_args(argv)
    failed: list[str] = []
    verdicts: list[str] = []
    for script, full, quick in BENCHMARKS:
        name = script.removeprefix("bench_").removesuffix(".py")
        if args.only and name not in args.only:
            continue
        print(f"\n===== {script}", flush=True)
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            [sys.executable, str(HERE / script), *(quick if args.quick else full)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert proc.stdout is not None
        for line in proc.stdout:  # echoed as it comes; the verdict lines also kept
            print(line, end="", flush=True)
            if line.startswith(VERDICT_PREFIX):
                verdicts.append(line.rstrip("\n"))
        code = proc.wait()
        print(f"===== {script}: exit {code} in {time.perf_counter() - t0:.0f} s", flush=True)
        if code:
            failed.append(script)
    print("\n===== verdicts")
    print("\n".join(verdicts) if verdicts else "(no verdict lines)")
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
