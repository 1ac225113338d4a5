"""Overhead of the Rerun recording (issue 6: at most 5 % of the quickstart's wall time).

Trains the quickstart's three models (VAE-DMP, AE-DMP, the joint-space DMP) on the DeepMimic
default set (70 steps) with MLflow and the recording turned off, timing the training; then times
:func:`vaedmp.viz.recording.record_models` (running the three models + writing the recording of
all demonstrations with the ground truth) and :func:`write_recording` alone, and prints both
with the ratio to the training time.

    .venv/bin/python benchmarks/bench_recording.py [--epochs 20] [--repeats 5]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table, time_it, write_results  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=20, help="training epochs of the two networks")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument(
        "--families", default="vae_dmp,ae_dmp,joint_dmp", help="comma-separated model families"
    )
    args = ap.parse_args()

    import torch

    torch.set_num_threads(2)
    from vaedmp.data.sources import load_demonstrations
    from vaedmp.train.api import train
    from vaedmp.viz import recording as R

    demos = load_demonstrations("deepmimic", n_steps=70)
    models, train_s = {}, 0.0
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    for family in families:
        cfg = {
            "model": {"family": family},
            "data": {"source": "deepmimic", "n_steps": 70},
            "trainer": {"max_epochs": args.epochs, "accelerator": "cpu"},
            "tracking": {"enabled": False, "record": False},
        }
        if family == "joint_dmp":
            cfg["trainer"]["grad_clip"] = None
        t0 = time.perf_counter()
        with tempfile.TemporaryDirectory() as tmp:
            res = train(cfg, progress=False, out_dir=tmp)
        train_s += time.perf_counter() - t0
        models[R.FAMILY_NAMES[family]] = res.model

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "quickstart.rrd"
        t_models = time_it(
            lambda: R.record_models(out, demos, models), repeats=args.repeats, warmup=1
        )
        size_mb = out.stat().st_size / 2**20
        tracks = [R.model_track(m, demos, name) for name, m in models.items()]
        t_write = time_it(
            lambda: R.write_recording(out, demos, tracks), repeats=args.repeats, warmup=1
        )

    rows = [
        {
            "case": f"training {len(models)} models ({args.epochs} epochs)",
            "seconds": train_s,
            "ratio %": 100.0,
        },
        {
            "case": "record_models (run + write)",
            "seconds": t_models,
            "ratio %": 100 * t_models / train_s,
        },
        {"case": "write_recording only", "seconds": t_write, "ratio %": 100 * t_write / train_s},
    ]
    title = (
        f"recording overhead: N={demos.n_demos} demos, T={demos.n_steps}, D={demos.n_dims}, "
        f"{len(models) + 1} tracks, {size_mb:.1f} MiB (target <= 5 %)"
    )
    print_table(rows, title)
    write_results("recording", rows)


if __name__ == "__main__":
    main()
