"""Latent DMP rollout, forward + backward: the closed forms (eq. 9) vs the step loop (eq. 8).

B = 64 rollouts, Z = 5, K = 50, float32, CPU, dt of a 70-step demonstration.

1. Short rollouts (10 and 70 steps), with all the machine's threads and with one, timed twice:
   (a) the rollout from a given forcing term and noise and a squared-error loss, backward to
   z0, z_dot0, goal, f and eps; (b) the same with the forcing term f = (g - z0) Phi w computed
   inside (backward to w too). Targets: closed form (``method="auto"``) >= 3x the step loop at
   10 steps and >= 8x at 70 (the worst of the four cases each).
2. The curve over T = 10 .. 10000, one thread, (a) only: ``auto`` (what the models get),
   ``dense`` (the single folded product, skipped above DENSE_MAX_T: its (T+2, 2T) operator grows
   as T^2) and ``steps``, timed in interleaved rounds (one call of each per round, medians).
   Targets: auto <= 30 ms at T = 3000; auto <= 1.1 x min(step loop, dense) at every T.
   ``--chunks`` adds the chunked rollout for several chunk lengths C (the crossover behind
   ``vaedmp.dmp.core.rollout_method``).

    .venv/bin/python benchmarks/bench_rollout.py [--repeats 50] [--max-t 10000] [--chunks]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table, time_it, verdict, write_results

from vaedmp.dmp.core import (
    DMPConfig,
    basis_matrix,
    canonical_time,
    forcing,
    rollout,
    rollout_method,
)

B, Z, K = 64, 5, 50
DT = 1.0 / 69
CURVE_T = (10, 30, 70, 100, 300, 1000, 3000, 10000)
DENSE_MAX_T = 3000  # the dense operator at T = 10000 alone is 10002 x 20000 floats (0.8 GB)
CHUNKS = (8, 16, 32, 64, 128)


def make_step(n_steps: int, with_forcing: bool, **method) -> Callable[[], None]:
    """One forward + backward of a T = n_steps rollout and a squared-error loss."""
    cfg = DMPConfig(n_basis=K)
    g = torch.Generator().manual_seed(0)
    z0 = torch.randn(B, Z, generator=g).requires_grad_(True)
    zd0 = torch.randn(B, Z, generator=g).requires_grad_(True)
    goal = torch.randn(B, Z, generator=g).requires_grad_(True)
    w = torch.randn(B, K, Z, generator=g).requires_grad_(True)
    eps = torch.randn(B, n_steps - 1, Z, generator=g).requires_grad_(True)
    target = torch.randn(B, n_steps, Z, generator=g)
    f_leaf = torch.randn(B, n_steps - 1, Z, generator=g).requires_grad_(True)
    phi = None
    if with_forcing:  # subsequences of a 70-step demonstration: the basis of their steps
        t0 = torch.randint(0, 70 - n_steps + 1, (B,), generator=g)
        steps = t0[:, None] + torch.arange(n_steps - 1)  # (B, T-1) absolute steps
        phi = basis_matrix(canonical_time(70, 70)[steps], cfg)  # (B, T-1, K), no gradient

    def step() -> None:
        f = f_leaf if phi is None else (goal - z0)[:, None] * forcing(phi, w)  # (B, T-1, Z)
        z, _ = rollout(cfg, DT, z0, zd0, goal, f, eps, **method)
        loss = ((z - target) ** 2).mean()
        loss.backward()
        for t in (z0, zd0, goal, w, eps, f_leaf):
            t.grad = None

    return step


def short_rows(repeats: int) -> list[dict]:
    """Part 1: closed form vs step loop at 10 and 70 steps, all threads and one."""
    rows = []
    for threads in sorted({os.cpu_count() or 1, 1}, reverse=True):
        torch.set_num_threads(threads)
        for n, with_forcing in [(10, False), (70, False), (10, True), (70, True)]:
            closed = make_step(n, with_forcing)
            loop = make_step(n, with_forcing, method="steps")
            t_closed = time_it(closed, repeats=repeats, warmup=5)
            t_loop = time_it(loop, repeats=repeats, warmup=5)
            # the targets are the rollout's: the forcing term f = Phi w (work both paths share)
            # is timed too, to show how much it dilutes the ratio, and has no target
            target = None if with_forcing else (3.0 if n == 10 else 8.0)
            rows.append(
                {
                    "threads": threads,
                    "timed": "f, rollout, loss" if with_forcing else "rollout, loss",
                    "steps": n,
                    "closed form ms": 1e3 * t_closed,
                    "step loop ms": 1e3 * t_loop,
                    "speed-up": t_loop / t_closed,
                    "target": "" if target is None else target,
                    "met": "" if target is None else t_loop / t_closed >= target,
                }
            )
    return rows


def interleaved(steps: dict[str, Callable[[], None]], rounds: int) -> dict[str, float]:
    """Median seconds of every callable, timed one call each per round.

    The closed forms get one warm-up call first (their operators are built and cached); the
    step loop has nothing to warm up.
    """
    for name, fn in steps.items():
        if name != "steps":
            fn()
    times: dict[str, list[float]] = {name: [] for name in steps}
    for _ in range(rounds):
        for name, fn in steps.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    return {name: statistics.median(ts) for name, ts in times.items()}


def curve_rows(max_t: int, repeats: int, chunks: bool) -> list[dict]:
    """Part 2: auto / dense / steps (and chunked C) fwd+bwd over T, one thread."""
    torch.set_num_threads(1)
    rows = []
    for n in [t for t in CURVE_T if t <= max_t]:
        steps = {"auto": make_step(n, False), "steps": make_step(n, False, method="steps")}
        if n <= DENSE_MAX_T:
            steps["dense"] = make_step(n, False, method="dense")
        if chunks:
            for c in CHUNKS:
                steps[f"C={c}"] = make_step(n, False, method="chunked", chunk=c)
        rounds = max(3, min(repeats, int(3000 / n)))
        t = interleaved(steps, rounds)
        method, chunk = rollout_method(n)
        best_other = min(t["steps"], t.get("dense", float("inf")))
        row = {
            "T": n,
            "auto": method if chunk is None else f"{method} C={chunk}",
            "auto ms": 1e3 * t["auto"],
            "dense ms": 1e3 * t["dense"] if "dense" in t else f"skipped (T > {DENSE_MAX_T})",
            "step loop ms": 1e3 * t["steps"],
            "auto / min(other)": t["auto"] / best_other,
            "rounds": rounds,
        }
        row.update({f"{k} ms": 1e3 * v for k, v in t.items() if k.startswith("C=")})
        rows.append(row)
        print(f"T = {n}: " + ", ".join(f"{k} {1e3 * v:.4g} ms" for k, v in t.items()), flush=True)
    return rows


def main(argv: list[str] | None = None) -> list[dict]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=50)
    parser.add_argument("--max-t", type=int, default=max(CURVE_T), help="longest T of the curve")
    parser.add_argument("--chunks", action="store_true", help="also time chunk lengths C")
    args = parser.parse_args(argv)
    short = short_rows(args.repeats)
    print_table(short, f"latent rollout fwd+bwd, short T, B={B} Z={Z} K={K} float32 CPU (median)")
    curve = curve_rows(args.max_t, args.repeats, args.chunks)
    print_table(curve, f"rollout fwd+bwd over T, B={B} Z={Z} float32, 1 thread (median)")
    write_results("bench_rollout", short + curve)
    for n in (10, 70):
        worst = min(r["speed-up"] for r in short if r["steps"] == n and r["target"] != "")
        target = 3.0 if n == 10 else 8.0
        verdict(f"rollout_T{n}_closed_vs_loop", f"{worst:.3g}x", f">= {target:g}x", worst >= target)
    long = [r for r in curve if r["T"] == 3000]
    if long:
        ms = long[0]["auto ms"]
        verdict("rollout_T3000", f"{ms:.3g} ms", "<= 30 ms", ms <= 30.0)
    worst_row = max(curve, key=lambda r: r["auto / min(other)"])
    ratio = worst_row["auto / min(other)"]
    verdict(
        "rollout_never_slower",
        f"worst auto / min(step loop, dense) {ratio:.3g} at T = {worst_row['T']}",
        "<= 1.1 at every T",
        ratio <= 1.1,
    )
    return short + curve


if __name__ == "__main__":
    main()
