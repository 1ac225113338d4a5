"""Joint-space DMP: fit + rollout of 200 demonstrations x 50 joints x 70 steps in one batched call
(vaedmp.dmp.joint) vs movement_primitives' DMP looping over the demonstrations (imitate, then
open_loop, its defaults: RK4 with int_dt = 0.001), on the same smooth rest-to-rest trajectories.

Both use K = 50 basis functions per joint, alpha = 25, beta = 6.25 and the same ridge coefficient;
the reproduction MSE is taken against the demonstrations over the 70 steps. vaedmp is timed
with 1 and with 2 torch threads (torch.set_num_threads before each), movement_primitives before
and after those (the faster of its two medians), all in the same run. Target, for each thread
count: >= 20x faster at equal or lower error.

    .venv/bin/python benchmarks/bench_joint_dmp.py [--n 200] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table, time_it, verdict, write_results

from vaedmp.dmp.core import DMPConfig
from vaedmp.dmp.joint import fit_weights, rollout_joint

T, D, K = 70, 50, 50
THREADS = (1, 2)
REG = 1e-6


def demos(n: int, seed: int = 0) -> np.ndarray:
    """(N, T, D) rest-to-rest movements: minimum jerk plus a bump, float64."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0.0, 1.0, T)[None, :, None]
    y0 = rng.normal(size=(n, 1, D))
    delta = rng.uniform(-1.5, 1.5, size=(n, 1, D))
    bump = rng.normal(scale=0.5, size=(n, 1, D))
    freq = rng.uniform(0.0, 2.0, size=(n, 1, D))
    min_jerk = 10 * s**3 - 15 * s**4 + 6 * s**5
    return y0 + delta * min_jerk + bump * np.sin(math.pi * s) ** 3 * np.cos(2 * math.pi * freq * s)


def ours(y: torch.Tensor) -> torch.Tensor:
    cfg = DMPConfig(n_basis=K, alpha=25.0)
    return rollout_joint(fit_weights(y, cfg, reg=REG), cfg)


def theirs(y: np.ndarray) -> tuple[np.ndarray, int]:
    from movement_primitives.dmp import DMP

    n = y.shape[0]
    times = np.linspace(0.0, 1.0, T)
    out = np.empty_like(y)
    n_out = 0
    for i in range(n):
        dmp = DMP(n_dims=D, execution_time=1.0, dt=1.0 / (T - 1), n_weights_per_dim=K)
        dmp.imitate(times, y[i], regularization_coefficient=REG)
        _, y_hat = dmp.open_loop()
        n_out = y_hat.shape[0]  # np.arange(0, 1 + dt, dt) may give T + 1 samples
        out[i] = y_hat[:T]
    return out, n_out


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--n", type=int, default=200, help="demonstrations")
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args(argv)
    y_np = demos(args.n)
    y = torch.from_numpy(y_np)

    y_theirs, n_out = theirs(y_np[:1])  # warm-up (imports, cython)
    repeats_theirs = max(1, args.repeats // 2)
    t_before = time_it(lambda: theirs(y_np), repeats=repeats_theirs, warmup=0)
    y_theirs, n_out = theirs(y_np)
    mse_theirs = float(((y_theirs - y_np) ** 2).mean())

    ours_by_threads = {}
    for threads in THREADS:
        torch.set_num_threads(threads)
        t_ours = time_it(lambda: ours(y), repeats=args.repeats * 4, warmup=2)
        ours_by_threads[threads] = (t_ours, float(((ours(y) - y) ** 2).mean()))
    # timed before and after ours; the faster of the two (the ratio errs on their side)
    t_theirs = min(t_before, time_it(lambda: theirs(y_np), repeats=repeats_theirs, warmup=0))
    rows = []
    for threads, (t_ours, mse_ours) in ours_by_threads.items():
        rows.append(
            {
                "torch threads": threads,
                "N x D x T": f"{args.n} x {D} x {T}",
                "vaedmp ms": 1e3 * t_ours,
                "movement_primitives ms": 1e3 * t_theirs,
                "speed-up": t_theirs / t_ours,
                "vaedmp MSE": mse_ours,
                "movement_primitives MSE": mse_theirs,
                "met (>=20x, <= MSE)": t_theirs / t_ours >= 20 and mse_ours <= mse_theirs,
            }
        )
    print_table(rows, f"joint-space DMP fit + rollout (median wall time; {os.cpu_count()} CPUs)")
    print(f"movement_primitives open_loop returned {n_out} samples for {T} time stamps")
    write_results("bench_joint_dmp", rows)
    for row in rows:
        n = row["torch threads"]
        verdict(
            f"joint_dmp_{n}thread{'s' if n > 1 else ''}",
            f"{row['speed-up']:.3g}x movement_primitives, MSE {row['vaedmp MSE']:.2e} vs "
            f"{row['movement_primitives MSE']:.2e}",
            ">= 20x at equal or lower MSE",
            bool(row["met (>=20x, <= MSE)"]),
        )
    return rows


if __name__ == "__main__":
    main()
