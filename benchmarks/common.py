"""A tiny shared timing helper for the benchmarks: warm-up, repeats, median, a table, JSON.

Use from a benchmark script in this folder::

    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from common import print_table, time_it, write_results

    t = time_it(lambda: work(), repeats=20, warmup=3)
    rows = [{"case": "closed form", "ms": 1e3 * t}]
    print_table(rows, "my benchmark")
    write_results("my_benchmark", rows)
    verdict("my_benchmark", f"{1e3 * t:.3g} ms", "<= 5 ms", 1e3 * t <= 5)

Every benchmark ends with one :func:`verdict` line per target,
``bench NAME: FIGURE (target TARGET) met`` or ``... NOT met``; ``run_all.py`` (``make bench``)
collects those lines and prints them together at the end.

Printing is the main output; ``write_results`` appends the same figures to
``benchmarks/results/<name>.json`` (a JSON list, one entry a run, with the machine and time).
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import tempfile
import time
from collections.abc import Callable, Sequence
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

RESULTS_DIR = Path(__file__).resolve().parent / "results"


def time_it(fn: Callable[[], Any], repeats: int = 20, warmup: int = 3) -> float:
    """Median wall time of ``fn()`` in seconds over ``repeats`` calls, after ``warmup`` calls.

    Every call is timed on its own with ``time.perf_counter``; if ``fn`` uses an accelerator it
    must synchronise itself before it returns.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    if warmup < 0:
        raise ValueError(f"warmup must be >= 0, got {warmup}")
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def run_timed(cmd: Sequence[str], *, cwd: Path | str, env: dict[str, str] | None = None) -> float:
    """Run ``cmd`` (a command as a user types it) in ``cwd``; its wall seconds.

    Its output is captured; when it fails, the tail of its stderr is printed and the benchmark
    exits naming the command and its exit code.
    """
    import subprocess
    import sys

    t0 = time.perf_counter()
    proc = subprocess.run(list(cmd), cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode:
        sys.stderr.write(proc.stderr[-3000:])
        raise SystemExit(f"{' '.join(cmd)} failed with exit code {proc.returncode}")
    return wall


def _fmt(value: Any) -> str:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return str(value)
    if isinstance(value, int):
        return str(value)
    if value == 0 or 1e-3 <= abs(value) < 1e5:
        return f"{value:.4g}"
    return f"{value:.3e}"


def print_table(rows: Sequence[dict[str, Any]], title: str) -> None:
    """Print ``rows`` (dicts with the same keys, in order of first appearance) as a table."""
    print(f"\n## {title}")
    if not rows:
        print("(no rows)")
        return
    keys: list[str] = []
    for row in rows:
        keys.extend(k for k in row if k not in keys)
    cells = [[_fmt(row.get(k, "")) for k in keys] for row in rows]
    widths = [max(len(k), *(len(c[i]) for c in cells)) for i, k in enumerate(keys)]
    print("| " + " | ".join(k.ljust(w) for k, w in zip(keys, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for c in cells:
        print("| " + " | ".join(v.rjust(w) for v, w in zip(c, widths)) + " |")


VERDICT_PREFIX = "bench "


def verdict(name: str, figure: str, target: str, met: bool) -> str:
    """Print and return the one-line verdict ``bench NAME: FIGURE (target TARGET) met|NOT met``."""
    line = f"{VERDICT_PREFIX}{name}: {figure} (target {target}) {'met' if met else 'NOT met'}"
    print(line, flush=True)
    return line


def machine() -> dict[str, Any]:
    """What the figures were measured on."""
    info: dict[str, Any] = {
        "python": platform.python_version(),
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
    }
    try:
        import torch

        info["torch"] = torch.__version__
        info["torch_threads"] = torch.get_num_threads()
    except ImportError:  # a benchmark without torch
        pass
    return info


def humanoid_sweep_base(epochs: int) -> dict[str, Any]:
    """The sweep benchmarks' base config: humanoid VAE-DMP, 4-D latent, 100 hidden, 70 steps."""
    return {
        "name": "bench",
        "model": {"family": "vae_dmp", "latent_dim": 4, "hidden": 100, "noise_hidden": 100},
        "data": {"source": "deepmimic", "n_steps": 70, "l_sub": 20, "batch_size": 64},
        "trainer": {"max_epochs": epochs},
    }


def write_results(
    name: str, rows: Sequence[dict[str, Any]], results_dir: Path | str | None = None
) -> Path:
    """Append one run's ``rows`` to ``<results_dir>/<name>.json`` (default benchmarks/results).

    The file holds a JSON list; each entry is ``{"time", "machine", "rows"}``. Written atomically
    (a temporary file renamed over the old one). Returns the path.
    """
    folder = Path(results_dir) if results_dir is not None else RESULTS_DIR
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"{name}.json"
    runs: list[Any] = []
    if path.exists():
        try:
            runs = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(
                f"{path}: line {err.lineno}: not a JSON list of runs ({err.msg})"
            ) from err
        if not isinstance(runs, list):
            raise ValueError(f"{path}: expected a JSON list of runs, got {type(runs).__name__}")
    runs.append(
        {
            "time": datetime.now(timezone.utc).isoformat(timespec="seconds"),
            "machine": machine(),
            "rows": [dict(r) for r in rows],
        }
    )
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=f".{name}.", suffix=".json")
    with os.fdopen(fd, "w") as fh:
        json.dump(runs, fh, indent=1, default=float)
    os.replace(tmp, path)
    return path
