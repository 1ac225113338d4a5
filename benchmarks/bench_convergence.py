"""Time to a result: the humanoid 5D model trained to convergence, and ``vaedmp quickstart``.

1. ``train(configs/humanoid_5d.yaml)`` without MLflow: wall seconds until the plateau criterion
   of the config stops it (relative change of the validation loss between two 10-epoch windows
   below 1e-3, ``max_epochs`` 300 as the cap), the epochs it took and whether it converged;
2. ``vaedmp quickstart`` as a user runs it (a fresh output folder, MLflow, recording), wall
   seconds from the command's start to its exit. Target: <= 90 s on 2 cores.

    .venv/bin/python benchmarks/bench_convergence.py [--skip-converge] [--skip-quickstart]
        [--skip-reference] [--repeat N]

The quickstart rows are medians of ``--repeat`` runs (default 3) of the default command (the two
networks side by side in worker processes) and of the reference ``--workers 1`` (every method in
turn in one process), alternated.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import print_table, run_timed, verdict, write_results

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART_TARGET_S = 90.0


def converge(config: Path) -> dict:
    """Wall seconds, epochs and the convergence verdict of one run of ``config``."""
    from vaedmp.train.api import train

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        res = train(config, progress=False, out_dir=tmp, overrides=["tracking.enabled=false"])
        wall = time.perf_counter() - t0
    c = res.convergence
    return {
        "job": f"train {config.name} to convergence",
        "wall s": wall,
        "epochs": c["epochs"],
        "converged": c["converged"],
        "val gen MSE rad^2": res.metrics.get("val/gen_mse", float("nan")),
    }


def quickstart(workers: int | None = None) -> dict:
    """Wall seconds of ``vaedmp quickstart`` in a fresh folder (the command a user runs).

    ``workers``: its ``--workers`` (None: the default, the two networks side by side on 2 cores;
    1: every method in turn in one process, the reference)."""
    exe = Path(sys.executable).with_name("vaedmp")
    extra = [] if workers is None else ["--workers", str(workers)]
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [str(exe), "quickstart", "--out-dir", str(Path(tmp) / "out"), "--quiet", *extra]
        wall = run_timed(cmd, cwd=tmp)
        learned = _learned_runs(Path(tmp) / "out" / "mlflow.db")
    return {
        "job": "vaedmp quickstart" + (f" --workers {workers}" if workers else ""),
        "wall s": wall,
        "epochs": ", ".join(
            f"{name} {e}"
            for name, (e, _) in sorted(learned.items(), key=lambda kv: kv[0] != "VAE-DMP")
        ),
        "converged": all(c for _, c in learned.values()),
    }


def quickstart_rows(repeat: int, reference: bool = True) -> list[dict]:
    """The quickstart's row (median of ``repeat`` runs) and its reference's, runs alternated.

    The reference is ``--workers 1``: the four methods one after another in one process. The
    two settings alternate run by run, so that a change of the machine's speed hits both.
    """
    settings = [None, 1] if reference else [None]
    runs: dict = {w: [] for w in settings}
    for _ in range(max(1, repeat)):
        for w in settings:
            runs[w].append(quickstart(w))
    rows = []
    for w in settings:
        walls = sorted(r["wall s"] for r in runs[w])
        row = {**runs[w][0], "wall s": walls[len(walls) // 2]}
        row["runs s"] = " ".join(f"{r['wall s']:.1f}" for r in runs[w])
        rows.append(row)
    if reference:
        rows[1]["x default"] = rows[1]["wall s"] / rows[0]["wall s"]
    return rows


def _learned_runs(db: Path) -> dict[str, tuple[int, bool]]:
    """{run name: (epochs, converged)} of the quickstart's trained runs, read from its store."""
    import sqlite3

    con = sqlite3.connect(f"file:{db}?mode=ro", uri=True)
    try:
        rows = con.execute(
            "SELECT r.name, m.value, t.value FROM runs r "
            "JOIN latest_metrics m ON m.run_uuid = r.run_uuid AND m.key = 'convergence/epochs' "
            "JOIN tags t ON t.run_uuid = r.run_uuid AND t.key = 'vaedmp.converged' "
            "WHERE t.value != 'unknown' ORDER BY r.start_time"
        ).fetchall()
    finally:
        con.close()
    return {name: (int(epochs), word == "true") for name, epochs, word in rows}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default=str(ROOT / "configs" / "humanoid_5d.yaml"))
    ap.add_argument("--skip-converge", action="store_true")
    ap.add_argument("--skip-quickstart", action="store_true")
    ap.add_argument(
        "--skip-reference", action="store_true", help="no `vaedmp quickstart --workers 1` row"
    )
    ap.add_argument(
        "--repeat", type=int, default=3, help="quickstart runs per setting, alternated (median)"
    )
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    if not args.skip_converge:
        rows.append(converge(Path(args.config)))
    if not args.skip_quickstart:
        rows += quickstart_rows(args.repeat, reference=not args.skip_reference)
    print_table(rows, "time to a result (2-core CPU unless the machine says otherwise)")
    for row in rows:
        if row["job"] == "vaedmp quickstart":
            wall = row["wall s"]
            verdict("quickstart", f"{wall:.0f} s", f"<= {QUICKSTART_TARGET_S:.0f} s", wall <= 90)
        elif row["job"].startswith("vaedmp quickstart"):
            continue  # the reference: its ratio is in the table
        else:
            verdict(
                "converge_humanoid_5d",
                f"{row['wall s']:.0f} s, {row['epochs']} epochs, converged={row['converged']}",
                "converged",
                bool(row["converged"]),
            )
    if not args.no_write:
        write_results("convergence", rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
