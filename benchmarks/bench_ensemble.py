"""Ensembles: K seeds of one model trained as one batched model vs one after another.

configs/humanoid_5d.yaml (VAE-DMP 5D, 200 hidden, K = 50, l_sub = 10, batch 64) for a fixed
number of epochs (no plateau stop, no MLflow), seeds 0 .. K-1:

1. one seed alone with :func:`vaedmp.train.api.train` (the reference, measured in this run);
2. the K seeds one after another (K x the reference, measured);
3. the K seeds as one ensemble (:func:`vaedmp.train.ensemble.train_ensemble`), with 1 thread
   and with every core;
4. the floor: one plain model doing the K members' arithmetic (batch K x 64 for K x the epochs:
   the ensemble's steps and work, without vmap), which tells how far below K x one seed a
   batched ensemble can go on this machine at all.

Then why the floor lies where it does (``--no-diagnosis`` skips it): one model's training step
(loss, backward, fused AdamW) on one thread at batch B and K x B, timed and profiled. The part of
a step that grows with the batch is arithmetic, which batching members together does not make
cheaper; only the part that does not grow (per-operation overhead) is shared. It prints the two
step times, the share of the step spent in matrix products, the rate they run at (torch's
profiler counts their floating-point operations) and, beside it, the rate of one large 2048^3
product in the same process: how well those products use the core.

Target: K = 3 seeds in <= 1.4x the wall time of one seed.

    .venv/bin/python benchmarks/bench_ensemble.py [--epochs 4] [--members 3] [--repeat 3]

Every row runs ``--repeat`` times, the rows alternated round by round; the table shows the
medians (and each round), and the ratio is of medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, time_it, verdict, write_results

ROOT = Path(__file__).resolve().parents[1]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "humanoid_5d.yaml"))
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--members", type=int, default=3)
    ap.add_argument(
        "--repeat", type=int, default=3, help="rounds of every row, alternated; medians shown"
    )
    ap.add_argument("--no-write", action="store_true")
    ap.add_argument("--no-diagnosis", action="store_true", help="skip the step profile")
    args = ap.parse_args(argv)

    from vaedmp.train.api import train
    from vaedmp.train.config import load_config
    from vaedmp.train.ensemble import train_ensemble

    over = [
        f"trainer.max_epochs={args.epochs}",
        "trainer.plateau_tol=null",
        "tracking.enabled=false",
    ]
    configs = []
    for seed in range(args.members):
        cfg = load_config(args.config, [*over, f"seed={seed}", f"data.seed={seed}"])
        configs.append(cfg)
    k = args.members
    thread_counts = sorted({1, os.cpu_count() or 1})
    with tempfile.TemporaryDirectory() as tmp:
        floor_cfg = _floor_config(args, over)

        runs = {
            ("1 seed, train()", 1): lambda: train(configs[0], progress=False, out_dir=tmp),
            (f"{k} seeds one after another", 1): lambda: [
                train(cfg, progress=False, out_dir=tmp) for cfg in configs
            ],
            **{
                (f"{k} seeds, one ensemble", n): (
                    lambda n=n: train_ensemble(configs, out_dir=tmp, threads=n)
                )
                for n in thread_counts
            },
            (f"floor: 1 model, batch {k} x {configs[0].data.batch_size}, {k} x the epochs", 1): (
                lambda: train(floor_cfg, progress=False, out_dir=tmp)
            ),
        }
        walls: dict[tuple[str, int], list[float]] = {key: [] for key in runs}
        for _ in range(args.repeat):  # rounds alternate the rows, so that drift hits them alike
            for key, fn in runs.items():
                walls[key].append(time_it(fn, repeats=1, warmup=0))
    median = {key: statistics.median(v) for key, v in walls.items()}
    one = median[("1 seed, train()", 1)]
    rows = [
        {
            "run": run,
            "threads": threads,
            "wall s": median[(run, threads)],
            "x one seed": median[(run, threads)] / one,
            "rounds (s)": " / ".join(f"{w:.2f}" for w in walls[(run, threads)]),
        }
        for run, threads in runs
    ]
    best = min(median[(f"{k} seeds, one ensemble", n)] for n in thread_counts)
    title = f"{Path(args.config).stem}, {args.epochs} epochs per seed, median of {args.repeat}"
    print_table(rows, title)
    ratio = best / one
    verdict(f"ensemble_{args.members}_seeds", f"{ratio:.2f}x one seed", "<= 1.4x", ratio <= 1.4)
    if not args.no_diagnosis:
        diagnosis = _diagnose(args.config, configs[0].data.batch_size, k)
        print_table(diagnosis, f"why: one model's step, 1 thread, batch B and {k} B")
        rows += diagnosis
    if not args.no_write:
        write_results("ensemble", rows)
    return 0


PRODUCTS = ("aten::mm", "aten::addmm", "aten::bmm")


def _diagnose(config: str, batch: int, k: int, steps: int = 20, rounds: int = 5) -> list[dict]:
    """One model's training step at batch B and K B: time, matrix products' share and rate."""
    import torch
    from torch.profiler import profile

    from vaedmp.train.api import build_datamodule, build_model_for, seed_all
    from vaedmp.train.config import load_config
    from vaedmp.train.stacked_optim import adamw

    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        a = torch.randn(2048, 2048)
        peak = 2 * 2048**3 / time_it(lambda: a @ a, repeats=3, warmup=1) / 1e9
        steps_of = {}
        for size in (batch, k * batch):
            cfg = load_config(config, [f"data.batch_size={size}", "tracking.enabled=false"])
            seed_all(cfg)
            torch.set_num_threads(1)
            dm = build_datamodule(cfg)
            model = build_model_for(cfg, dm).train()
            opt = adamw(model.parameters(), lr=1e-4, weight_decay=0.0)
            fixed = next(iter(dm.train_dataloader()))

            def step(model=model, opt=opt, fixed=fixed) -> None:
                loss, _ = model.loss(fixed, 1.0)
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()

            steps_of[size] = step
        times = {size: [] for size in steps_of}
        for _ in range(rounds):  # alternated, so that drift hits both sizes alike
            for size, step in steps_of.items():
                times[size].append(time_it(step, repeats=steps, warmup=3) * 1e3)
        rows = []
        for size, step in steps_of.items():
            with profile(with_flops=True) as prof:
                for _ in range(steps):
                    step()
            events = prof.key_averages()
            total = sum(e.self_cpu_time_total for e in events)
            mm = [e for e in events if e.key in PRODUCTS]
            mm_us = sum(e.self_cpu_time_total for e in mm)
            flops = sum(e.flops for e in mm)
            rows.append(
                {
                    "batch": size,
                    "ms/step (median)": statistics.median(times[size]),
                    "x batch B": statistics.median(times[size]) / statistics.median(times[batch]),
                    "products' share of the step": f"{100 * mm_us / total:.0f} %",
                    "products GFLOP/s": flops / (mm_us * 1e-6) / 1e9 if mm_us else 0.0,
                    "2048^3 product GFLOP/s": peak,
                }
            )
        return rows
    finally:
        torch.set_num_threads(previous)


def _floor_config(args, over: list[str]):
    """The arithmetic floor: ONE model doing the K members' work, batch K x B for K x the epochs.

    A step of the ensemble processes K batches of B windows; one plain model at batch K B does the
    same arithmetic per step with no vmap and no per-member bookkeeping, and K times the epochs
    give it the ensemble's number of steps. No batched ensemble of K can be much cheaper.
    """
    from vaedmp.train.config import load_config

    base = load_config(args.config, over)
    k = args.members
    return load_config(
        args.config,
        [
            *over,
            f"trainer.max_epochs={args.epochs * k}",
            f"data.batch_size={base.data.batch_size * k}",
        ],
    )


if __name__ == "__main__":
    sys.exit(main())
