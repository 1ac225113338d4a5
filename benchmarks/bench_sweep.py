"""Sweep scaling on identical work, worker start-up, and what pruning saves (real ``train()``).

Every sweep below runs the same fixed list of trials: ``--trials`` parameter sets (l_sub cycling
through 20, 30, 40; alpha and lr drawn once, log-uniform, from a seeded RNG), enqueued into a
fresh study (``study.enqueue_trial``) with ``n_trials`` equal to their number, so that the 1- and
2-worker runs do the same trials and nothing else (checked: each set ran exactly once).

1. wall time and trials/h with 1 worker (in this process) and with 2 workers (one torch thread
   each, forks of the forkserver); the speed-up, and per-trial durations (Optuna's
   datetime_start/complete). Both runs start with their one-time imports done: this process
   imported what a trial needs and built the data cache, and the forkserver imported the same
   (both timed and printed first: they are paid once per sweep command, not per worker);
2. per-worker start-up: from the worker's launch to the start of its first trial, forked (the
   2-worker run) and, for reference, spawned workers that import everything themselves (2
   trials x 1 epoch);
3. the pruning comparison on the same enqueued trials (2 workers): no pruner vs the median
   pruner: wall time, trial states, best value and when it was reached.

    .venv/bin/python benchmarks/bench_sweep.py [--trials 12] [--epochs 15] [--out DIR]
        [--no-pruning] [--no-write]

The start-up target, per worker: for 2 workers to reach 1.7x, a worker's start-up s and the
total trial work W must satisfy W/2 + s <= W/1.7, i.e. s <= 0.088 W; the default 12 trials x 15
epochs take W ~ 40 s on a quiet 2-core machine, so s <= 3 s. The forkserver's own one-time
imports (in ``vaedmp sweep`` they overlap the study's set-up) are printed next to it.
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import humanoid_sweep_base, print_table, verdict, write_results

L_SUBS = (20, 30, 40)
STARTUP_TARGET_S = 3.0
SPEEDUP_TARGET = 1.7


def spec_for(study: str, epochs: int, trials: int, pruner: str):
    """The sweep: the humanoid VAE-DMP at 70 steps, space l_sub x alpha x lr."""
    from vaedmp.sweep.spec import from_dict

    return from_dict(
        {
            "study": study,
            "base": humanoid_sweep_base(epochs),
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


def fixed_trials(n: int, seed: int = 0) -> list[dict[str, Any]]:
    """``n`` parameter sets: l_sub cycles through L_SUBS, alpha and lr log-uniform (seeded)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    alpha = np.exp(rng.uniform(np.log(5.0), np.log(60.0), n))
    lr = np.exp(rng.uniform(np.log(3e-4), np.log(1e-2), n))
    return [
        {
            "data.l_sub": L_SUBS[i % len(L_SUBS)],
            "model.alpha": round(float(alpha[i]), 3),
            "trainer.lr": float(f"{lr[i]:.3g}"),
        }
        for i in range(n)
    ]


def _noop(kwargs: dict) -> None:
    """A worker process that does nothing (the forkserver's cold start)."""


def one_time_imports() -> dict[str, float]:
    """Seconds: the forkserver's start (its imports) to its first fork, then this process's
    imports of the same modules and the data cache (so the 1-worker reference pays neither)."""
    from vaedmp.data.sources import load_demonstrations
    from vaedmp.sweep.workers import default_start_method, join_worker, launch_workers, preload

    out = {}
    if default_start_method() == "forkserver":
        procs: list = []
        t0 = time.perf_counter()
        launch_workers(_noop, [{}], "forkserver", procs, [])
        out["forkserver_start_s"] = time.perf_counter() - t0
        join_worker(procs[0], 30)
    t0 = time.perf_counter()
    preload()
    load_demonstrations("deepmimic", n_steps=70)
    out["this_process_s"] = time.perf_counter() - t0
    return out


def run_enqueued(out: Path, name: str, spec, trials: list[dict], workers: int, **kw) -> dict:
    """Enqueue ``trials`` into the fresh study ``name``, run it with ``workers``; the figures."""
    from vaedmp.sweep.runner import prepare_study, run_sweep

    storage = f"journal:///{out}/{name}.log"
    uri = f"sqlite:///{out / 'mlflow.db'}"
    study, _, _ = prepare_study(spec, storage, uri)
    for params in trials:
        study.enqueue_trial(params)
    t0, wall_t0 = time.perf_counter(), time.time()
    result = run_sweep(
        spec,
        storage=storage,
        workers=workers,
        tracking_uri=uri,
        out_dir=str(out / "outputs"),
        verbose=False,
        **kw,
    )
    wall = time.perf_counter() - t0
    done = study.get_trials()
    ran = sorted(tuple(sorted(t.params.items())) for t in done)
    want = sorted(tuple(sorted(p.items())) for p in trials)
    return {
        "workers": workers,
        "wall_s": wall,
        "trials_per_h": len(trials) / wall * 3600,
        "exactly_once": ran == want and len(done) == len(trials),
        "states": result.states,
        "best_value": result.best_values[0] if result.best_values else None,
        "to_first_trial_s": min(t.datetime_start.timestamp() for t in done) - wall_t0,
        "span_s": span(done),
        "startup_s": startup_times(done, result.workers),
        "durations": durations(done),
        "trials": done,
    }


def span(trials: list) -> float:
    """Seconds from the first trial's start to the last trial's end."""
    ends = [t.datetime_complete for t in trials if t.datetime_complete is not None]
    return (max(ends) - min(t.datetime_start for t in trials)).total_seconds()


def startup_times(trials: list, launches: list) -> list[float]:
    """Per worker process: from its launch to the start of its first trial (seconds)."""
    host = socket.gethostname()
    out = []
    for w in launches:
        starts = [
            t.datetime_start.timestamp()
            for t in trials
            if t.user_attrs.get("worker") == f"{host}:{w.pid}"
        ]
        out.append(min(starts) - w.launched if starts else float("nan"))
    return out


def durations(trials: list) -> dict[int, list[float]]:
    """Seconds per finished trial (datetime_complete - datetime_start), by l_sub."""
    out: dict[int, list[float]] = {}
    for t in trials:
        if t.datetime_complete is not None:
            sec = (t.datetime_complete - t.datetime_start).total_seconds()
            out.setdefault(int(t.params["data.l_sub"]), []).append(sec)
    return out


def best_curve(trials: list) -> list[tuple[float, float]]:
    """(seconds since the first trial started, best value so far) at each finished trial."""
    finished = [t for t in trials if t.datetime_complete is not None]
    t0 = min(t.datetime_start for t in finished)
    best, out = float("inf"), []
    for t in sorted(finished, key=lambda t: t.datetime_complete):
        if t.state.name == "COMPLETE":
            best = min(best, t.value)
        out.append((round((t.datetime_complete - t0).total_seconds(), 1), best))
    return out


def scaling(out: Path, args, trials: list[dict]) -> tuple[dict, dict]:
    """The 1- and 2-worker runs on ``trials``."""
    one = run_enqueued(out, "w1", spec_for("w1", args.epochs, len(trials), "none"), trials, 1)
    two = run_enqueued(out, "w2", spec_for("w2", args.epochs, len(trials), "none"), trials, 2)
    return one, two


def spawned(out: Path, trials: list[dict]) -> dict:
    """The start-up reference: 2 spawned workers on 2 short trials (1 epoch)."""
    few = (trials * 2)[:2]
    spec = spec_for("spawned", 1, len(few), "none")
    return run_enqueued(out, "spawned", spec, few, 2, start_method="spawn")


def pruning(out: Path, args, trials: list[dict]) -> dict[str, dict]:
    """The same enqueued trials with 2 workers, without and with the median pruner."""
    runs = {}
    for pruner in ("none", "median"):
        name = f"p_{pruner}"
        spec = spec_for(name, args.epochs, len(trials), pruner)
        runs[pruner] = run_enqueued(out, name, spec, trials, 2)
    return runs


def report(one: dict, two: dict, spawn: dict, pruned: dict, once: dict[str, float]) -> list:
    """Print the tables and the verdicts; the rows for ``write_results``."""
    rows = []
    for r in (one, two):
        rows.append(
            {
                "workers": r["workers"],
                "wall s": round(r["wall_s"], 1),
                "trials span s": round(r["span_s"], 1),
                "trials/h": round(r["trials_per_h"]),
                "first trial after s": round(r["to_first_trial_s"], 2),
                "same trials once": r["exactly_once"],
                **{
                    f"l_sub {k} median s": round(statistics.median(v), 2)
                    for k, v in sorted(r["durations"].items())
                },
            }
        )
    print("one-time, before the runs: " + ", ".join(f"{k} {v:.1f}" for k, v in once.items()))
    print_table(rows, "same enqueued trials, 1 vs 2 workers")
    runs = {
        f"{'forked' if once.get('forkserver_start_s') else 'spawned'} (2-worker run)": two,
        "spawned (reference)": spawn,
        **{f"2 workers, pruner {p}": r for p, r in pruned.items()},
    }
    srows = [
        {"workers": k, "start-up s": ", ".join(f"{x:.2f}" for x in r["startup_s"])}
        for k, r in runs.items()
    ]
    print_table(srows, "per-worker start-up: launch -> first trial start")
    prows = [
        {
            "pruner": p,
            "wall s": round(r["wall_s"], 1),
            "states": r["states"],
            "best value": r["best_value"],
            "best reached at s": next(
                (t for t, b in best_curve(r["trials"]) if b == r["best_value"]), None
            ),
        }
        for p, r in pruned.items()
    ]
    if prows:
        print_table(prows, "pruning on the same enqueued trials (2 workers)")
    return [*rows, *srows, *prows]


def verdicts(one: dict, two: dict, spawn: dict, once: dict[str, float]) -> None:
    """The ``bench sweep_*`` lines."""
    speedup = one["wall_s"] / two["wall_s"]
    same = one["exactly_once"] and two["exactly_once"]
    trials_only = one["span_s"] / two["span_s"]
    verdict(
        "sweep_2_workers",
        f"{speedup:.2f}x ({one['wall_s']:.1f} s -> {two['wall_s']:.1f} s; first trial start to "
        f"last end {trials_only:.2f}x; same trials: {same})",
        f">= {SPEEDUP_TARGET}x on identical trials",
        same and speedup >= SPEEDUP_TARGET,
    )
    worst, ref = max(two["startup_s"]), max(spawn["startup_s"])
    server = once.get("forkserver_start_s")
    verdict(
        "sweep_worker_startup",
        f"{worst:.2f} s per worker (spawned: {ref:.2f} s, {ref / worst:.1f}x; the forkserver's "
        f"one-time start: {f'{server:.1f} s' if server else 'none, no forkserver here'})",
        f"<= {STARTUP_TARGET_S:.0f} s per worker",
        worst <= STARTUP_TARGET_S,
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=12)
    ap.add_argument("--epochs", type=int, default=15)
    ap.add_argument("--out", default=None)
    ap.add_argument("--no-pruning", action="store_true", help="skip the pruning comparison")
    ap.add_argument("--no-write", action="store_true", help="do not append to results/")
    args = ap.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="bench-sweep-")).resolve()
    out.mkdir(parents=True, exist_ok=True)
    os.chdir(out)
    trials = fixed_trials(args.trials)
    once = one_time_imports()
    one, two = scaling(out, args, trials)
    spawn = spawned(out, trials)
    pruned = {} if args.no_pruning else pruning(out, args, trials)
    rows = report(one, two, spawn, pruned, once)
    if not args.no_write:
        write_results("sweep", [*rows, once])
    verdicts(one, two, spawn, once)


if __name__ == "__main__":
    main()
