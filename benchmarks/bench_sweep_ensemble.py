"""Sweep trials one by one vs K at a time as one batched model (``ensemble: K``), same trials.

The humanoid VAE-DMP of ``bench_sweep.py`` (4-D latent, 100 hidden, 70 steps, l_sub 20, batch
64) on the embedded DeepMimic clips, ``--epochs`` epochs, no pruner; the space is the training
hyper-parameters that keep the model's shape (learning rate, annealing length, encoder KL
weight) and the DMP's alpha. ``--trials`` parameter sets drawn once from seeded RNGs are
enqueued into a fresh study for each row (``n_trials`` = their number), so both rows train the
same trials and nothing else:

1. ``ensemble: 1``: one worker trains them one after another (each through Lightning), the
   reference measured in this run;
2. ``ensemble: K``: one worker trains them K at a time as one batched model.

Both run in this process, with one torch thread, after the one-time imports and the data cache.
Printed: wall time, trials/h, the speed-up, and per trial the relative gap between its objective
values in the two rows. They agree to rounding, which training amplifies the more the higher the
learning rate: for the trial with the largest gap and the one with the smallest learning rate,
the same trial is trained alone with 2 threads instead of 1 (which changes only the order of the
sums) and that gap printed beside it; for the largest gap, both gaps after 2, 4, 8 and all
epochs show how training amplifies them from rounding.

Target: K trials in <= 1.4x the wall time of one (the seeds' target of ``bench_ensemble.py``),
i.e. a speed-up >= K / 1.4 over one by one.

    .venv/bin/python benchmarks/bench_sweep_ensemble.py [--trials 12] [--ensemble 3]
        [--epochs 15] [--out DIR] [--no-write]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import humanoid_sweep_base, print_table, verdict, write_results

SLOWDOWN_TARGET = 1.4  # K trials batched, against one trial


def spec_for(study: str, epochs: int, trials: int, ensemble: int, alpha: bool = True):
    """The sweep: the humanoid VAE-DMP at 70 steps, space lr x anneal_epochs x encoder_kl."""
    from vaedmp.sweep.spec import from_dict

    return from_dict(
        {
            "study": study,
            "base": humanoid_sweep_base(epochs),
            "space": {
                "trainer.lr": {"type": "float", "low": 3e-4, "high": 1e-2, "log": True},
                "trainer.anneal_epochs": {"type": "int", "low": 0, "high": 10},
                "model.encoder_kl": {"type": "float", "low": 0.0, "high": 1.0},
                **(
                    {"model.alpha": {"type": "float", "low": 10.0, "high": 60.0, "log": True}}
                    if alpha
                    else {}
                ),
            },
            "n_trials": trials,
            "sampler": {"name": "random", "seed": 0},
            "pruner": "none",
            "ensemble": ensemble,
        }
    )


def fixed_trials(n: int, seed: int = 0, alpha: bool = True) -> list[dict[str, Any]]:
    """``n`` parameter sets: lr and alpha log-uniform, anneal_epochs and encoder_kl uniform."""
    import numpy as np

    rng = np.random.default_rng(seed)
    lr = np.exp(rng.uniform(np.log(3e-4), np.log(1e-2), n))
    sets = [
        {
            "trainer.lr": float(f"{lr[i]:.3g}"),
            "trainer.anneal_epochs": int(rng.integers(0, 11)),
            "model.encoder_kl": round(float(rng.uniform(0.0, 1.0)), 3),
        }
        for i in range(n)
    ]
    alphas = np.exp(np.random.default_rng(seed + 1).uniform(np.log(10.0), np.log(60.0), n))
    for params, a in zip(sets, alphas if alpha else []):
        params["model.alpha"] = float(f"{a:.3g}")
    return sets


def run_enqueued(out: Path, name: str, spec, trials: list[dict]) -> dict:
    """Enqueue ``trials`` into the fresh study ``name`` and run it with one worker."""
    from vaedmp.sweep.runner import prepare_study, run_sweep

    storage = f"sqlite:///{out / name}.db"
    uri = f"sqlite:///{out / 'mlflow.db'}"
    study, _, _ = prepare_study(spec, storage, uri)
    for params in trials:
        study.enqueue_trial(params)
    t0 = time.perf_counter()
    result = run_sweep(
        spec, storage=storage, workers=1, tracking_uri=uri, out_dir=str(out / name), verbose=False
    )
    wall = time.perf_counter() - t0
    done = study.get_trials()
    ran = sorted(tuple(sorted(t.params.items())) for t in done)
    want = sorted(tuple(sorted(p.items())) for p in trials)
    return {
        "ensemble": spec.ensemble,
        "wall_s": wall,
        "trials_per_h": len(trials) / wall * 3600,
        "exactly_once": ran == want and len(done) == len(trials),
        "states": result.states,
        "values": {t.number: t.value for t in done},
    }


def rounding_check(trials: list[dict], gaps: dict[int, float], epochs: int) -> list[dict]:
    """The largest-gap trial and the smallest-lr trial, each trained alone with 1 and 2 threads.

    Two threads change only the order of the sums in the products; the gap that makes in a
    trial's value is the size rounding alone reaches in it, next to the batched gap.
    """
    import math

    from vaedmp.train.api import train
    from vaedmp.train.config import load_config

    worst = max(gaps, key=gaps.get)
    calm = min(range(len(trials)), key=lambda i: trials[i]["trainer.lr"])
    rows = []
    base = spec_for("check", epochs, 1, 1).base
    for i in dict.fromkeys((worst, calm)):
        values = []
        for threads in (1, 2):
            over = [f"{k}={v}" for k, v in trials[i].items()]
            over += ["tracking.enabled=false", f"trainer.num_threads={threads}"]
            with tempfile.TemporaryDirectory() as tmp:
                result = train(load_config(base, over), progress=False, out_dir=tmp)
            values.append(math.sqrt(result.metrics["val/gen_mse"]))
        rows.append(
            {
                "trial": i,
                "trainer.lr": trials[i]["trainer.lr"],
                "gap batched vs one by one": gaps[i],
                "gap alone, 2 threads vs 1": abs(values[1] - values[0]) / values[0],
            }
        )
    print_table(rows, "rounding: the same trial alone with 2 threads instead of 1")
    return rows


def gap_growth(trials: list[dict], worst: int, k: int, epochs: int) -> list[dict]:
    """How the largest gap grows with the epochs trained: batched (with its batch's other
    trials) vs alone, beside alone with 2 threads vs 1. Rounding starts both near 1e-8; the
    training of a high learning rate amplifies it by orders of magnitude within a few epochs.
    """
    from vaedmp.train.api import train
    from vaedmp.train.config import load_config
    from vaedmp.train.ensemble import train_ensemble

    batch = list(range(worst // k * k, min(worst // k * k + k, len(trials))))
    base = spec_for("growth", epochs, 1, 1).base

    def cfg(i: int, e: int, threads: int = 1):
        over = [f"{key}={v}" for key, v in trials[i].items()]
        over += ["tracking.enabled=false", f"trainer.num_threads={threads}"]
        return load_config(base, [*over, f"trainer.max_epochs={e}"])

    rows = []
    for e in sorted({e for e in (2, 4, 8) if e < epochs} | {epochs}):
        with tempfile.TemporaryDirectory() as tmp:
            alone = train(cfg(worst, e), progress=False, out_dir=tmp).metrics["val/gen_mse"]
            two = train(cfg(worst, e, 2), progress=False, out_dir=tmp).metrics["val/gen_mse"]
            members = train_ensemble([cfg(i, e) for i in batch], out_dir=tmp, threads=1)
        batched = members[batch.index(worst)].metrics["val/gen_mse"]
        rows.append(
            {
                "epochs": e,
                "gap batched vs alone": abs(batched - alone) / alone,
                "gap alone, 2 threads vs 1": abs(two - alone) / alone,
            }
        )
    print_table(rows, f"trial {worst} (batch {batch}): relative gap of val/gen_mse by epochs")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--ensemble", type=int, default=3, help="K: trials per batched model")
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--out", default=None, help="keep the stores here (default: a temp folder)")
    ap.add_argument(
        "--no-alpha",
        action="store_true",
        help="keep alpha at the base's 25 (every member then steps eq. 8 with the fused floats)",
    )
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    import torch

    from vaedmp.data.sources import load_demonstrations
    from vaedmp.sweep.workers import preload

    torch.set_num_threads(1)
    preload()
    load_demonstrations("deepmimic", n_steps=70)  # the data cache, paid once per sweep command
    alpha = not args.no_alpha
    trials = fixed_trials(args.trials, alpha=alpha)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        n = len(trials)
        one = run_enqueued(out, "k1", spec_for("k1", args.epochs, n, 1, alpha), trials)
        many = run_enqueued(out, "kk", spec_for("kk", args.epochs, n, args.ensemble, alpha), trials)
    gaps = {i: abs(many["values"][i] - v) / abs(v) for i, v in one["values"].items()}
    print_table(
        [
            {**trials[i], "value one by one": v, "value batched": many["values"][i], "gap": g}
            for i, (v, g) in enumerate(zip(one["values"].values(), gaps.values()))
        ],
        "objective (val/gen_rmse, rad) per trial",
    )
    rounding = rounding_check(trials, gaps, args.epochs)
    growth = gap_growth(trials, max(gaps, key=gaps.get), args.ensemble, args.epochs)
    speedup = one["wall_s"] / many["wall_s"]
    rows = [
        {
            "setting": f"ensemble {r['ensemble']}",
            "wall_s": round(r["wall_s"], 1),
            "trials_per_h": round(r["trials_per_h"]),
            "states": r["states"],
            "exactly_once": r["exactly_once"],
        }
        for r in (one, many)
    ]
    print_table(rows, f"{n} trials x {args.epochs} epochs, 1 worker, 1 thread")
    print(f"speed-up of ensemble {args.ensemble} over one by one: {speedup:.2f}x")
    ordered = sorted(gaps.values())
    print(
        f"relative gap between a trial's two objective values: median "
        f"{ordered[len(ordered) // 2]:.2e}, largest {ordered[-1]:.2e}"
    )
    if not args.no_write:
        write_results(
            "sweep_ensemble",
            [
                *rows,
                *rounding,
                *growth,
                {"speedup": round(speedup, 3), "value_gaps": list(gaps.values())},
            ],
        )
    target = args.ensemble / SLOWDOWN_TARGET
    verdict(
        "sweep_ensemble",
        f"{speedup:.2f}x faster than one by one with ensemble {args.ensemble}",
        f">= {target:.2f}x: {args.ensemble} trials in <= {SLOWDOWN_TARGET}x one",
        speedup >= target and one["exactly_once"] and many["exactly_once"],
    )


if __name__ == "__main__":
    main()
