"""Trajectory export for a controller (npz or csv, written atomically) and joint-limit checks."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.errors import DataError, check_output_file

EXPORT_SUFFIXES = (".npz", ".csv")


def limit_violations(x: np.ndarray, limits: np.ndarray | None) -> dict[str, Any]:
    """Count joint-limit violations of trajectories in original units.

    Args:
        x: (N, T, D) or (T, D) trajectories.
        limits: (D, 2) lower/upper bounds, or None (no limits: nothing violated).

    Returns:
        {"steps": number of (trajectory, step) pairs with any joint outside, "values": number of
        (trajectory, step, joint) entries outside, "per_joint": (D,) list of counts,
        "max_excess": the largest distance beyond a limit (0 if none)}.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    d = x.shape[-1]
    if limits is None:
        return {"steps": 0, "values": 0, "per_joint": [0] * d, "max_excess": 0.0}
    lo, hi = np.asarray(limits)[:, 0], np.asarray(limits)[:, 1]
    excess = np.maximum(lo - x, 0.0) + np.maximum(x - hi, 0.0)  # (N, T, D)
    out = excess > 0
    return {
        "steps": int(out.any(-1).sum()),
        "values": int(out.sum()),
        "per_joint": out.sum((0, 1)).astype(int).tolist(),
        "max_excess": float(excess.max()) if excess.size else 0.0,
    }


def check_output_path(path: str | Path, suffixes: tuple[str, ...] = EXPORT_SUFFIXES) -> Path:
    """A file path that can be written, checked before any work (:func:`check_output_file`).

    Raises:
        DataError: naming the path and what was expected.
    """
    return check_output_file(path, suffixes)


def check_export_path(path: str | Path) -> Path:
    """The trajectory export path: .npz or .csv (see :func:`check_output_path`)."""
    return check_output_path(path, EXPORT_SUFFIXES)


def _npz_bytes(
    times: np.ndarray,
    x: np.ndarray,
    joint_names: list[str],
    labels: list[str],
    meta: dict[str, Any] | None,
) -> bytes:
    buf = io.BytesIO()
    np.savez(
        buf,
        times=times,
        x=x,
        joint_names=np.array(joint_names, dtype=str),
        labels=np.array(labels, dtype=str),
        meta=np.array(json.dumps(meta or {})),
    )
    return buf.getvalue()


def _csv_bytes(
    times: np.ndarray, x: np.ndarray, joint_names: list[str], labels: list[str]
) -> bytes:
    sio = io.StringIO()
    writer = csv.writer(sio, lineterminator="\n")
    writer.writerow(["trajectory", "label", "step", "time", *joint_names])
    for m in range(x.shape[0]):
        for t in range(x.shape[1]):
            writer.writerow(
                [m, labels[m], t, repr(float(times[t]))] + [repr(float(v)) for v in x[m, t]]
            )
    return sio.getvalue().encode()


def export_trajectories(
    path: str | Path,
    times: np.ndarray,
    x: np.ndarray,
    joint_names: list[str],
    *,
    labels: list[str] | None = None,
    meta: dict[str, Any] | None = None,
) -> Path:
    """Write joint trajectories with their time stamps, atomically (nothing written on error).

    ``.npz``: arrays ``times`` (T,), ``x`` (M, T, D), ``joint_names`` (D,), ``labels`` (M,) and a
    JSON ``meta`` string. ``.csv``: one row per (trajectory, step) with columns
    ``trajectory,label,step,time,<joint names...>``; values in original units (radians).

    Args:
        path: output file (.npz or .csv).
        times: (T,) seconds.
        x: (M, T, D) or (T, D) trajectories in original units.
        joint_names: D names.
        labels: M trajectory names (default "0", "1", ...).
        meta: JSON-serialisable details stored with the npz.

    Returns:
        The path written.
    """
    from vaedmp.data.demos import atomic_write_bytes

    path = check_export_path(path)
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    times = np.asarray(times, dtype=np.float64)
    if x.ndim != 3 or times.shape != (x.shape[1],) or len(joint_names) != x.shape[2]:
        raise DataError(
            f"trajectories must be (M, T, D) with T time stamps and D joint names; got x "
            f"{x.shape}, times {times.shape}, {len(joint_names)} names",
            path,
        )
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(times))):
        raise DataError("trajectories contain NaN or inf; nothing written", path)
    labels = [str(i) for i in range(x.shape[0])] if labels is None else [str(s) for s in labels]
    if len(labels) != x.shape[0]:
        raise DataError(f"{len(labels)} labels for {x.shape[0]} trajectories", path)
    if path.suffix.lower() == ".npz":
        data = _npz_bytes(times, x, joint_names, labels, meta)
    else:
        data = _csv_bytes(times, x, joint_names, labels)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, data)
    return path


def read_trajectories(path: str | Path) -> dict[str, Any]:
    """Read back a file written by :func:`export_trajectories` (or by ``vaedmp predict``).

    Returns:
        {"times", "x", "joint_names", "labels", "meta"} (``meta`` is {} for csv).
    """
    path = check_export_path(path)
    if not path.is_file():
        raise DataError("no such file", path)
    if path.suffix.lower() == ".npz":
        with np.load(path, allow_pickle=False) as z:
            keys = set(z.files)
            missing = {"x", "joint_names", "labels"} - keys
            if missing or not keys & {"times", "t"}:
                raise DataError(
                    f"not a trajectory file: lacks {sorted(missing) or ['times']}; expected "
                    "the output of vaedmp generate or vaedmp predict",
                    path,
                )
            meta = json.loads(str(z["meta"])) if "meta" in keys else {}
            if "run_id" in keys:  # a vaedmp predict file
                meta = {"run_id": str(z["run_id"]), "mode": str(z["mode"]), **meta}
            return {
                "times": z["times"] if "times" in keys else z["t"],
                "x": z["x"],
                "joint_names": [str(s) for s in z["joint_names"]],
                "labels": [str(s) for s in z["labels"]],
                "meta": meta,
            }
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if len(rows) < 2 or rows[0][:4] != ["trajectory", "label", "step", "time"]:
        raise DataError(
            "not a trajectory file: expected the header trajectory,label,step,time,<joints> "
            "and at least one row (the CSV of vaedmp generate)",
            path,
        )
    header, body = rows[0], rows[1:]
    names = header[4:]
    m = max(int(r[0]) for r in body) + 1
    t = max(int(r[2]) for r in body) + 1
    x = np.zeros((m, t, len(names)))
    times = np.zeros(t)
    labels = [""] * m
    for r in body:
        i, s = int(r[0]), int(r[2])
        labels[i] = r[1]
        times[s] = float(r[3])
        x[i, s] = [float(v) for v in r[4:]]
    return {"times": times, "x": x, "joint_names": names, "labels": labels, "meta": {}}
