"""Latent DMP rollout, forward + backward: the closed form (eq. 9) vs the step loop (eq. 8).

B = 64 subsequences, Z = 5, K = 50, float32, CPU; 10 and 70 steps (dt of a 70-step demonstration);
with all the machine's threads and with one. Timed, twice: (a) the rollout from a given
forcing term and a squared-error loss, backward to z0, z_dot0, goal, f and eps; (b) the same with
the forcing term f = (g - z0) Phi w computed inside (backward to w too), the work common to both
paths. The basis Phi of the subsequences' steps is computed once (no gradient, same for both).
Targets: closed form >= 3x at 10 steps, >= 8x at 70.

    .venv/bin/python benchmarks/bench_rollout.py [--repeats 50]
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table, time_it, write_results

from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    forcing,
    rollout,
    rollout_reference,
)

B, Z, K = 64, 5, 50
DT = 1.0 / 69


def make_step(fn, n_steps: int, with_forcing: bool):
    cfg = DMPConfig(n_basis=K)
    g = torch.Generator().manual_seed(0)
    z0 = torch.randn(B, Z, generator=g).requires_grad_(True)
    zd0 = torch.randn(B, Z, generator=g).requires_grad_(True)
    goal = torch.randn(B, Z, generator=g).requires_grad_(True)
    w = torch.randn(B, K, Z, generator=g).requires_grad_(True)
    eps = torch.randn(B, n_steps - 1, Z, generator=g).requires_grad_(True)
    t0 = torch.randint(0, 70 - n_steps + 1, (B,), generator=g)
    steps = t0[:, None] + torch.arange(n_steps - 1)  # (B, T-1) absolute steps of subsequences
    target = torch.randn(B, n_steps, Z, generator=g)

    # the basis depends on the step indices only (no gradient): the same for both paths
    phi = basis_matrix(canonical_time(70, 70)[steps], cfg)  # (B, T-1, K)

    f_leaf = torch.randn(B, n_steps - 1, Z, generator=g).requires_grad_(True)

    def step() -> None:
        f = (goal - z0)[:, None] * forcing(phi, w) if with_forcing else f_leaf  # (B, T-1, Z)
        z, _ = fn(cfg, DT, z0, zd0, goal, f, eps)
        loss = ((z - target) ** 2).mean()
        loss.backward()
        for t in (z0, zd0, goal, w, eps, f_leaf):
            t.grad = None

    return step


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    args = parser.parse_args(argv)
    rows = []
    all_threads = os.cpu_count() or 1
    for threads in sorted({all_threads, 1}, reverse=True):
        torch.set_num_threads(threads)
        for n, with_forcing in [(10, False), (70, False), (10, True), (70, True)]:
            closed = make_step(rollout, n, with_forcing)
            loop = make_step(rollout_reference, n, with_forcing)
            t_closed = time_it(closed, repeats=args.repeats, warmup=5)
            t_loop = time_it(loop, repeats=args.repeats, warmup=5)
            target = 3.0 if n == 10 else 8.0
            rows.append(
                {
                    "threads": threads,
                    "timed": "f, rollout, loss" if with_forcing else "rollout, loss",
                    "steps": n,
                    "closed form ms": 1e3 * t_closed,
                    "step loop ms": 1e3 * t_loop,
                    "speed-up": t_loop / t_closed,
                    "target": target,
                    "met": t_loop / t_closed >= target,
                }
            )
    print_table(rows, f"latent rollout fwd+bwd, B={B} Z={Z} K={K} float32 CPU (median)")
    write_results("bench_rollout", rows)
    return rows


if __name__ == "__main__":
    main()
