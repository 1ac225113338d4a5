"""Run every benchmark in turn (`make bench`); each prints its own figures and ratios.

    .venv/bin/python benchmarks/run_all.py [--quick] [--only NAME ...]

``--quick`` passes smaller sizes where a benchmark takes them (for a smoke run).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent

# (script, full-size arguments, quick arguments)
BENCHMARKS = [
    ("bench_rollout.py", [], ["--repeats", "10"]),
    ("bench_joint_dmp.py", [], ["--n", "20", "--repeats", "2"]),
    ("bench_training.py", [], ["--epochs", "1", "--no-write"]),
    ("bench_recording.py", [], ["--epochs", "2", "--repeats", "1"]),
    ("bench_sweep.py", [], ["--trials", "2", "--epochs", "2"]),
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="small sizes (smoke run)")
    ap.add_argument("--only", nargs="*", default=None, help="names such as rollout sweep")
    args = ap.parse_args(argv)
    failed = []
    for script, full, quick in BENCHMARKS:
        name = script.removeprefix("bench_").removesuffix(".py")
        if args.only and name not in args.only:
            continue
        print(f"\n===== {script}", flush=True)
        t0 = time.perf_counter()
        code = subprocess.call(
            [sys.executable, str(HERE / script), *(quick if args.quick else full)]
        )
        print(f"===== {script}: exit {code} in {time.perf_counter() - t0:.0f} s", flush=True)
        if code:
            failed.append(script)
    if failed:
        print(f"failed: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
