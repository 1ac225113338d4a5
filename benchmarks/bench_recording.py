"""Overhead of the Rerun recordings (issue 6: at most 5 % of the quickstart's wall time).

Runs the real quickstart (``vaedmp.train.quickstart.quickstart``: VAE-DMP, the AE-DMP twin and the
joint-space DMP on the DeepMimic clips, MLflow, one recording per training run and the
quickstart's comparison recording) and times every call of
:func:`vaedmp.viz.compare.record_models` inside it (running the models and writing the file),
then prints the recordings' share of the quickstart's wall time measured in the same run. It also
times writing the whole data set (every demonstration, all methods) once more, as an upper bound.

    .venv/bin/python benchmarks/bench_recording.py [--epochs N] [--repeats 3]
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import print_table, time_it, verdict, write_results


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--epochs", type=int, default=None, help="quickstart epochs (its default)")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from vaedmp.train import quickstart as qs
    from vaedmp.viz import compare as R

    calls: list[float] = []
    captured: dict = {}
    original = R.record_models

    def timed(path, demos, models, **kwargs):  # measures the real function; changes nothing
        t0 = time.perf_counter()
        out = original(path, demos, models, **kwargs)
        calls.append(time.perf_counter() - t0)
        captured.update(demos=demos, models=dict(models))
        return out

    R.record_models = timed
    try:
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            with contextlib.redirect_stdout(io.StringIO()):
                qs.quickstart(epochs=args.epochs, out=tmp, progress=False)
            wall = time.perf_counter() - t0
            rec_s = sum(calls)
            demos, models = captured["demos"], captured["models"]
            full = time_it(
                lambda: original(Path(tmp) / "all.rrd", demos, models),
                repeats=args.repeats,
                warmup=0,
            )
            size_mb = (Path(tmp) / "all.rrd").stat().st_size / 2**20
    finally:
        R.record_models = original

    rows = [
        {"case": "vaedmp quickstart (wall)", "seconds": wall, "ratio %": 100.0},
        {
            "case": f"its {len(calls)} recordings (record_models)",
            "seconds": rec_s,
            "ratio %": 100 * rec_s / wall,
        },
        {
            "case": f"all {demos.n_demos} val demos x {len(models)} methods",
            "seconds": full,
            "ratio %": 100 * full / wall,
        },
    ]
    title = (
        f"recording overhead in the quickstart (target <= 5 %); full recording {size_mb:.1f} MiB"
    )
    print_table(rows, title)
    write_results("recording", rows)
    share = 100 * rec_s / wall
    verdict("recording_share", f"{share:.1f} % of the quickstart", "<= 5 %", share <= 5.0)


if __name__ == "__main__":
    main()
