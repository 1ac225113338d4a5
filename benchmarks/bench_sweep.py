"""Sweep throughput and what pruning saves, with the real objective (train() per trial).

1. trials per hour with 1 vs 2 workers (one torch thread each) at a fixed budget, no pruning;
2. best value reached over wall-clock time with and without the median pruner, same budget.

    .venv/bin/python benchmarks/bench_sweep.py [--trials 8] [--epochs 15] [--out DIR]

Prints a JSON summary and writes it to DIR/bench_sweep.json (default: a temporary folder).
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path


def spec_for(study: str, epochs: int, trials: int, pruner: str):
    from vaedmp.sweep.spec import from_dict

    return from_dict(
        {
            "study": study,
            "base": {
                "name": "bench",
                "model": {"family": "vae_dmp", "latent_dim": 4, "hidden": 100, "noise_hidden": 100},
                "data": {"source": "deepmimic", "n_steps": 70, "l_sub": 20, "batch_size": 64},
                "trainer": {"max_epochs": epochs},
            },
            "space": {
                "data.l_sub": {"type": "int", "low": 20, "high": 40, "step": 10},
                "model.alpha": {"type": "float", "low": 5.0, "high": 60.0, "log": True},
                "trainer.lr": {"type": "float", "low": 3e-4, "high": 1e-2, "log": True},
            },
            "n_trials": trials,
            "sampler": {"name": "tpe", "seed": 0, "n_startup_trials": 3},
            "pruner": {"name": pruner, "n_startup_trials": 2, "n_warmup_steps": 3}
            if pruner != "none"
            else "none",
        }
    )


def best_curve(storage: str, study: str) -> list[tuple[float, float]]:
    """(seconds since the first trial started, best value so far) at each completed trial."""
    import optuna

    from vaedmp.sweep.storage import make_storage

    s = optuna.load_study(study_name=study, storage=make_storage(storage))
    trials = [t for t in s.get_trials() if t.datetime_complete is not None]
    t0 = min(t.datetime_start for t in trials)
    best, out = float("inf"), []
    for t in sorted(trials, key=lambda t: t.datetime_complete):
        if t.state.name == "COMPLETE":
            best = min(best, t.value)
        out.append(((t.datetime_complete - t0).total_seconds(), best))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=8)
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--out", default=None)
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-sweep-"))
    out.mkdir(parents=True, exist_ok=True)
    os.chdir(out)
    from vaedmp.sweep.runner import run_sweep

    results: dict = {"trials": args.trials, "epochs": args.epochs, "cpus": os.cpu_count()}
    uri = f"sqlite:///{out / 'mlflow.db'}"
    for workers in (1, 2):
        storage = f"journal:///{out}/w{workers}.log"
        t0 = time.perf_counter()
        run_sweep(
            spec_for(f"w{workers}", args.epochs, args.trials, "none"),
            storage=storage,
            workers=workers,
            tracking_uri=uri,
            out_dir=str(out / "outputs"),
            verbose=False,
        )
        wall = time.perf_counter() - t0
        results[f"workers_{workers}"] = {
            "wall_s": round(wall, 1),
            "trials_per_hour": round(args.trials / wall * 3600, 1),
        }
    results["speedup_2_vs_1"] = round(
        results["workers_2"]["trials_per_hour"] / results["workers_1"]["trials_per_hour"], 2
    )
    for pruner in ("none", "median"):
        storage = f"journal:///{out}/p_{pruner}.log"
        t0 = time.perf_counter()
        r = run_sweep(
            spec_for(f"p_{pruner}", args.epochs, args.trials, pruner),
            storage=storage,
            workers=2,
            tracking_uri=uri,
            out_dir=str(out / "outputs"),
            verbose=False,
        )
        wall = time.perf_counter() - t0
        results[f"pruner_{pruner}"] = {
            "wall_s": round(wall, 1),
            "states": r.states,
            "best_value": r.best_values[0] if r.best_values else None,
            "best_curve": best_curve(storage, f"p_{pruner}"),
        }
    text = json.dumps(results, indent=1)
    (out / "bench_sweep.json").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
