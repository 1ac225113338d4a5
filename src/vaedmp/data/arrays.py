"""The user's own demonstrations from array files: ``.npz``, ``.npy``, ``.mat`` and ``.csv``.

Every format gives N demonstrations of T steps and D dimensions (values in the units the models
should report, radians for joint angles). What each format may hold:

``.npz`` (``numpy.savez``; read with ``allow_pickle=False``)
    ``values``: (N, T, D) or (T, D) (one demonstration); when there is no ``values`` key the file
    must hold exactly one array. Optional: ``labels`` (N,) strings, ``joint_names`` (D,) strings,
    ``dt`` (scalar, seconds), ``joint_limits`` (D, 2). Store strings as a string array
    (``np.array(names, dtype=str)``), not as Python objects (those need pickles).

``.npy``
    One array, (N, T, D) or (T, D) (one demonstration).

``.mat`` (MATLAB, read with ``scipy.io.loadmat``)
    The same keys as ``.npz``; names may be a char matrix (one name a row) or a cell array of
    strings.

``.csv`` (one row a time step)::

    # lines starting with '#' are comments
    demo,label,time,q1,q2,q3
    0,reach,0.00,0.10,0.20,0.30
    0,reach,0.01,0.11,0.21,0.31
    1,wave,0.00,0.50,0.40,0.30
    ...

    The first non-comment row is the header: column names, comma-separated (required: a first
    row of numbers only is an error, never taken for the names). The columns named
    ``demo``, ``label`` and ``time`` (any case) are optional and reserved; every other column is a
    dimension (its header is the joint name) and every cell in it must be a number. ``demo``: the
    demonstration id (any string; rows with the same id form one demonstration, in file order;
    without it the whole file is one demonstration). ``label``: the movement type, constant within
    a demonstration. ``time``: seconds, increasing and evenly spaced within a demonstration; ``dt``
    is taken from it. Demonstrations of different lengths need ``n_steps`` (resampling).

Options of :func:`load_arrays` override what the file says: ``dt`` (default: the file's, else
``DEFAULT_DT``), ``labels`` (N names; default: the file's, else the file's stem for all),
``joint_names`` (D names; default the file's, else ``dim0`` ..), ``n_steps`` (resample every
demonstration to this many steps by linear interpolation, keeping its duration).

Shapes: N demonstrations, T steps, D dimensions.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from vaedmp.data.demos import Demonstrations
from vaedmp.errors import DataError, read_text

#: accepted file extensions
ARRAY_EXTENSIONS = (".npz", ".npy", ".mat", ".csv")
#: seconds between steps when neither the file nor the caller gives dt
DEFAULT_DT = 0.01
_RESERVED = ("demo", "label", "time")


def load_arrays(
    path: str | Path,
    *,
    n_steps: int | None = None,
    dt: float | None = None,
    labels: Sequence[str] | None = None,
    joint_names: Sequence[str] | None = None,
) -> Demonstrations:
    """Read the user's demonstrations from a ``.npz``, ``.npy``, ``.mat`` or ``.csv`` file.

    Args:
        path: the file (format by extension, see the module docstring).
        n_steps: resample every demonstration to T = n_steps (linear, duration kept), or None.
        dt: seconds between steps of the file's data (overrides the file's).
        labels: N movement types (overrides the file's).
        joint_names: D names (overrides the file's).

    Returns:
        Demonstrations with values (N, T, D), ``pose`` None.

    Raises:
        DataError: a missing or unreadable file, an unknown extension, a missing key, a wrong
            rank or an empty shape (N < 1, T < 2 or D < 1), NaN/inf values, a CSV without a
            header row, a non-numeric or missing CSV cell, ragged rows, or names/labels of the
            wrong length. The message names the file (and the line for CSV).
    """
    path = Path(path)
    parts = _read_parts(path)
    demos: list[np.ndarray] = parts["values"]  # N arrays of (T_i, D)
    d = demos[0].shape[1]

    file_dt = parts.get("dt")
    step = float(dt) if dt is not None else (float(file_dt) if file_dt is not None else DEFAULT_DT)
    if not (np.isfinite(step) and step > 0):
        raise DataError(f"dt must be a positive number of seconds, got {step!r}", path)

    names = _names_option(joint_names, parts.get("joint_names"), d, "joint names", "D", path)
    if names is None:
        names = [f"dim{j}" for j in range(d)]
    labs = _names_option(labels, parts.get("labels"), len(demos), "labels", "N", path)
    if labs is None:
        labs = [path.stem] * len(demos)

    meta: dict = {
        "path": str(path.resolve()),
        "file_steps": [v.shape[0] for v in demos],
        "file_dt": step,
    }
    if dt is None and file_dt is None:
        meta["dt_assumed"] = True
    values, step = _one_length(demos, n_steps, step, meta, path)

    limits = parts.get("joint_limits")
    if limits is not None:
        limits = np.asarray(limits, dtype=np.float64)
        if limits.shape != (d, 2):
            raise DataError(
                f"joint_limits must have shape (D, 2) = ({d}, 2), got {limits.shape}", path
            )
    sources = parts.get("sources") or [f"{path.name}[{i}]" for i in range(len(demos))]
    return Demonstrations(
        name=path.name,
        values=values,
        dt=step,
        joint_names=names,
        labels=labs,
        sources=sources,
        joint_limits=limits,
        pose=None,
        meta=meta,
    )


def _read_parts(path: Path) -> dict:
    """The parts of an array file, read by its extension (``values``: N arrays of (T_i, D))."""
    if not path.is_file():
        raise DataError("no such file", path)
    ext = path.suffix.lower()
    if ext == ".npz":
        return _read_npz(path)
    if ext == ".npy":
        return {"values": _read_npy(path)}
    if ext == ".mat":
        return _read_mat(path)
    if ext == ".csv":
        return _read_csv(path)
    raise DataError(
        f"unknown array file extension {path.suffix!r}; expected one of {list(ARRAY_EXTENSIONS)}",
        path,
    )


def _one_length(
    demos: list[np.ndarray], n_steps: int | None, step: float, meta: dict, path: Path
) -> tuple[np.ndarray, float]:
    """(N, T, D) values and dt: resampled to ``n_steps`` (durations kept), else as they are.

    Unequal durations after resampling are noted in ``meta["durations"]``.
    """
    lengths = [v.shape[0] for v in demos]
    if n_steps is None:
        if len(set(lengths)) > 1:
            raise DataError(
                f"demonstrations have different lengths {sorted(set(lengths))}; give n_steps to "
                "resample them to one length",
                path,
            )
        return np.stack(demos), step  # (N, T, D)
    if int(n_steps) < 2:
        raise DataError(f"n_steps must be >= 2, got {n_steps}", path)
    n_steps = int(n_steps)
    values = np.stack([_resample(v, n_steps) for v in demos])  # (N, n_steps, D)
    durations = np.array([(n - 1) * step for n in lengths])
    if not np.allclose(durations, durations[0]):
        meta["durations"] = durations.tolist()
    return values, float(durations.mean() / (n_steps - 1))


# ---------------------------------------------------------------------- helpers
def _resample(values: np.ndarray, n_steps: int) -> np.ndarray:
    """(T, D) -> (n_steps, D) by linear interpolation on the normalised time [0, 1]."""
    from vaedmp.data.resample import resample_linear

    return np.asarray(resample_linear(values, n_steps), dtype=np.float64)


def _as_demos(arr: np.ndarray, path: Path, key: str) -> list[np.ndarray]:
    """(N, T, D) or (T, D) numeric array -> N arrays of (T, D) float64."""
    arr = np.asarray(arr)
    if arr.dtype.kind not in "biuf":
        raise DataError(f"{key!r} must be a numeric array, got dtype {arr.dtype}", path)
    if arr.ndim == 2:
        arr = arr[None]
    if arr.ndim != 3:
        raise DataError(
            f"{key!r} has shape {arr.shape}; expected (N demonstrations, T steps, D dims) "
            "or (T, D) for one demonstration",
            path,
        )
    n, t, d = arr.shape
    if n < 1 or t < 2 or d < 1:
        raise DataError(
            f"{key!r} has shape {arr.shape}; expected at least one demonstration (N >= 1) with "
            "at least 2 steps (T >= 2) and one dimension (D >= 1)",
            path,
        )
    bad = ~np.isfinite(arr.astype(np.float64))
    if bad.any():
        i, t_i, j = np.argwhere(bad)[0]
        raise DataError(
            f"{key!r} holds {int(bad.sum())} NaN/inf entries (the first at demonstration {i}, "
            f"step {t_i}, dim {j} of the file's array); expected finite numbers",
            path,
        )
    return [a.astype(np.float64) for a in arr]


def _strings(x: object) -> list[str]:
    """Names from a numpy string array, a MATLAB char matrix or a MATLAB cell array."""
    arr = np.asarray(x)
    if arr.dtype.kind in "US":
        flat = arr.reshape(-1) if arr.ndim else arr.reshape(1)
        return [s.decode() if isinstance(s, bytes) else str(s).strip() for s in flat]
    if arr.dtype.kind == "O":  # a MATLAB cell array: each cell a char array
        out: list[str] = []
        for cell in arr.reshape(-1):
            cell = np.asarray(cell)
            out.append("".join(str(s) for s in cell.reshape(-1)).strip())
        return out
    return [str(v) for v in arr.reshape(-1).tolist()]


def _names_option(given, from_file, n: int, what: str, letter: str, path: Path):
    names = None
    if given is not None:
        names = [str(s) for s in (given.split(",") if isinstance(given, str) else given)]
    elif from_file is not None:
        names = from_file if isinstance(from_file, list) else _strings(from_file)
    if names is not None and len(names) != n:
        raise DataError(f"{len(names)} {what} for {letter} = {n}; expected {n}", path)
    return names


def _scalar(x: object, key: str, path: Path) -> float:
    arr = np.asarray(x)
    if arr.size != 1 or arr.dtype.kind not in "biuf":
        raise DataError(
            f"{key!r} must be one number, got shape {arr.shape} dtype {arr.dtype}", path
        )
    return float(arr.reshape(-1)[0])


_KEYS = ("values", "labels", "joint_names", "dt", "joint_limits")


def _check_keys(keys: list[str], path: Path) -> None:
    """Refuse a key that misspells an optional one (``label``, ``DT``, ``Labels``).

    Left out silently, ``label`` would label every demonstration with the file's stem and
    ``DT`` would leave dt at its default. Other extra arrays are the user's own and are ignored.
    """
    import difflib

    for k in keys:
        if k in _KEYS:
            continue
        close = difflib.get_close_matches(k.lower(), _KEYS[1:], n=1, cutoff=0.75)
        if close:
            raise DataError(
                f"key {k!r} is not one this reader knows: did you mean {close[0]!r}? (known: "
                f"{', '.join(_KEYS)})",
                path,
            )


def _pick_values(keys: list[str], get, path: Path) -> list[np.ndarray]:
    _check_keys(keys, path)
    if "values" in keys:
        return _as_demos(get("values"), path, "values")
    others = [k for k in keys if k not in _KEYS[1:]]
    if len(others) != 1:
        raise DataError(
            f"no 'values' key and {len(others)} candidate arrays {others}; expected a 'values' "
            "array (N, T, D) or a file with exactly one array",
            path,
        )
    return _as_demos(get(others[0]), path, others[0])


def _read_npz(path: Path) -> dict:
    import zipfile

    if not zipfile.is_zipfile(path):
        raise DataError("not a readable .npz file (not a zip archive written by numpy.savez)", path)
    try:
        with np.load(path, allow_pickle=False) as z:
            keys = list(z.files)
            if not keys:
                raise DataError("the .npz file holds no arrays; expected a 'values' array", path)
            return _keyed_parts(keys, lambda k: z[k], path)
    except DataError:
        raise
    except ValueError as exc:
        if "pickle" in str(exc):
            raise DataError(
                "holds Python objects (needs pickles, which are not loaded); store strings as "
                "np.array(names, dtype=str)",
                path,
            ) from exc
        raise DataError(f"not a readable .npz file ({exc})", path) from exc
    except Exception as exc:
        raise DataError(f"not a readable .npz file ({type(exc).__name__}: {exc})", path) from exc


def _keyed_parts(keys: list[str], get, path: Path) -> dict:
    """The parts of a file that maps names to arrays (.npz and .mat alike).

    ``values`` and the optional ``labels``, ``joint_names``, ``dt`` and ``joint_limits``.
    """
    parts: dict = {"values": _pick_values(keys, get, path)}
    for k in ("labels", "joint_names"):
        if k in keys:
            parts[k] = _strings(get(k))
    if "dt" in keys:
        parts["dt"] = _scalar(get("dt"), "dt", path)
    if "joint_limits" in keys:
        parts["joint_limits"] = np.asarray(get("joint_limits"), dtype=np.float64)
    return parts


def _read_npy(path: Path) -> list[np.ndarray]:
    try:
        arr = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise DataError(f"not a readable .npy file ({type(exc).__name__}: {exc})", path) from exc
    return _as_demos(arr, path, "array")


def _read_mat(path: Path) -> dict:
    from scipy.io import loadmat

    try:
        m = loadmat(str(path))
    except Exception as exc:
        raise DataError(f"not a readable .mat file ({type(exc).__name__}: {exc})", path) from exc
    keys = [k for k in m if not k.startswith("__")]
    if not keys:
        raise DataError("the .mat file holds no variables; expected a 'values' array", path)
    return _keyed_parts(keys, lambda k: m[k], path)


def _csv_header(
    rows: list[tuple[int, list[str]]], path: Path
) -> tuple[list[str], dict[str, int], list[int]]:
    """(column names, column of each reserved name, data columns) of a CSV's header row."""
    header_line, header = rows[0]
    header = [h.strip() for h in header]
    if all(_is_number(h) for h in header):
        raise DataError(
            "the first row is all numbers, not a header; expected a header row of column names "
            "(joint names, optionally demo, label, time) before the data",
            path,
            header_line,
        )
    lower = [h.lower() for h in header]
    for h in _RESERVED:
        if lower.count(h) > 1:
            raise DataError(f"column {h!r} appears {lower.count(h)} times", path, header_line)
    if any(not h for h in header):
        raise DataError("the header has an empty column name", path, header_line)
    col = {h: lower.index(h) for h in _RESERVED if h in lower}
    dims = [j for j, h in enumerate(lower) if h not in _RESERVED]
    if not dims:
        raise DataError(
            "no data columns (only demo/label/time); expected joint columns", path, header_line
        )
    if len(rows) < 2:
        raise DataError("no data rows after the header", path, header_line)
    return header, col, dims


def _is_number(cell: str) -> bool:
    """Whether a CSV cell reads as a number (``float`` accepts it: 1, -2.5e-3, nan, inf)."""
    try:
        float(cell)
    except ValueError:
        return False
    return True


def _read_csv(path: Path) -> dict:
    text = read_text(path, "a CSV file", encoding="utf-8-sig")
    rows = [
        (i + 1, row)
        for i, row in enumerate(csv.reader(text.splitlines()))
        if row and any(c.strip() for c in row) and not row[0].lstrip().startswith("#")
    ]
    if not rows:
        raise DataError("empty CSV file; expected a header row of column names", path)
    header, col, dims = _csv_header(rows, path)

    order: list[str] = []  # demonstration ids in file order
    steps: dict[str, list[list[float]]] = {}
    times: dict[str, list[tuple[int, float]]] = {}
    label_of: dict[str, tuple[str, int]] = {}
    for line, row in rows[1:]:
        if len(row) != len(header):
            raise DataError(
                f"{len(row)} cells, the header has {len(header)} columns (ragged rows)", path, line
            )
        demo = row[col["demo"]].strip() if "demo" in col else "0"
        if demo not in steps:
            order.append(demo)
            steps[demo], times[demo] = [], []
        vals = []
        for j in dims:
            cell = row[j].strip()
            try:
                vals.append(float(cell))
            except ValueError:
                raise DataError(
                    f"column {header[j]!r}: {cell!r} is not a number", path, line
                ) from None
            if not math.isfinite(vals[-1]):
                raise DataError(
                    f"column {header[j]!r}: {cell!r} is not a finite number", path, line
                )
        steps[demo].append(vals)
        if "time" in col:
            cell = row[col["time"]].strip()
            try:
                times[demo].append((line, float(cell)))
            except ValueError:
                raise DataError(f"column 'time': {cell!r} is not a number", path, line) from None
        if "label" in col:
            lab = row[col["label"]].strip()
            if demo not in label_of:
                label_of[demo] = (lab, line)
            elif label_of[demo][0] != lab:
                raise DataError(
                    f"demonstration {demo!r} changes label from {label_of[demo][0]!r} "
                    f"(line {label_of[demo][1]}) to {lab!r}; expected one label a demonstration",
                    path,
                    line,
                )
    for demo in order:
        if len(steps[demo]) < 2:
            raise DataError(
                f"demonstration {demo!r} has {len(steps[demo])} row; expected >= 2", path
            )
    parts: dict = {
        "values": [np.asarray(steps[k], dtype=np.float64) for k in order],
        "joint_names": [header[j] for j in dims],
        "sources": [f"{path.name}:demo={k}" for k in order],
    }
    if "label" in col:
        parts["labels"] = [label_of[k][0] for k in order]
    if "time" in col:
        parts["dt"] = _csv_dt(times, order, path)
    return parts


def _csv_dt(times: dict[str, list[tuple[int, float]]], order: list[str], path: Path) -> float:
    """The common step duration of the CSV's ``time`` column; checks increasing, even spacing."""
    dts = []
    for demo in order:
        lines = [ln for ln, _ in times[demo]]
        t = np.array([v for _, v in times[demo]])
        diff = np.diff(t)  # (T - 1,)
        bad = np.flatnonzero(~(diff > 0))
        if bad.size:
            raise DataError(
                f"column 'time' must increase within demonstration {demo!r}",
                path,
                lines[bad[0] + 1],
            )
        step = float(np.median(diff))
        uneven = np.flatnonzero(np.abs(diff - step) > 1e-3 * step + 1e-9)
        if uneven.size:
            raise DataError(
                f"column 'time' is not evenly spaced (step {diff[uneven[0]]:.6g} s, expected "
                f"{step:.6g} s)",
                path,
                lines[uneven[0] + 1],
            )
        dts.append(step)
    if not np.allclose(dts, dts[0], rtol=1e-3):
        raise DataError(
            f"demonstrations have different time steps {sorted(set(np.round(dts, 9)))} s; "
            "expected one dt for the file",
            path,
        )
    return float(np.mean(dts))
