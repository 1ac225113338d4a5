"""The one container for a set of demonstrations, whatever their source.

``Demonstrations`` holds ``values`` of shape (N, T, D) in the *original* units (radians for joint
angles), the step duration ``dt``, names, labels, limits and what is needed to draw a pose. Models
never see the original units: they train on :meth:`Demonstrations.normalised` (per-joint zero mean,
the paper's preprocessing) and every output is mapped back with :meth:`Demonstrations.to_original`.

Shapes: N demonstrations, T steps, D dimensions (joints).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from vaedmp.errors import DataError


@dataclass
class Demonstrations:
    """A validated set of N demonstrations of T steps and D dimensions.

    Attributes:
        name: data set name (a built-in source name or the file it came from).
        values: (N, T, D) float64, original units (radians for joint angles, metres otherwise).
        dt: seconds between two steps.
        joint_names: D names, one per dimension.
        labels: N movement types (class names), one per demonstration.
        sources: N provenance strings (clip, file, subject, window offset).
        joint_limits: (D, 2) lower/upper bounds in original units, or None where unknown.
        pose: JSON-serialisable description of how to draw a pose from a (T, D) slice of ``values``
            (see :mod:`vaedmp.data.pose`), or None.
        mean: (D,) per-joint offset removed by :meth:`normalised` (defaults to the data mean).
        scale: (D,) per-joint divisor applied by :meth:`normalised` (defaults to ones: zero mean
            only, as in the paper).
        extras: named arrays that travel with the data (e.g. the KR5's end-effector paths).
            Those listed in ``meta["per_demo_extras"]`` have one row per demonstration and are
            sliced by :meth:`subset`; the others (test goals, ...) are kept whole.
        meta: JSON-serialisable free-form metadata (source options, test goals, ...).
    """

    name: str
    values: np.ndarray
    dt: float
    joint_names: list[str]
    labels: list[str]
    sources: list[str] = field(default_factory=list)
    joint_limits: np.ndarray | None = None
    pose: dict[str, Any] | None = None
    mean: np.ndarray | None = None
    scale: np.ndarray | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        where = self.name
        values = np.asarray(self.values, dtype=np.float64)
        if values.ndim != 3:
            raise DataError(
                f"values must have rank 3 (N demonstrations, T steps, D dims), got shape {values.shape}",
                where,
            )
        n, t, d = values.shape
        if n < 1 or t < 2 or d < 1:
            raise DataError(f"values need N >= 1, T >= 2, D >= 1, got shape {values.shape}", where)
        bad = ~np.isfinite(values)
        if bad.any():
            i, j, k = (int(v) for v in np.argwhere(bad)[0])
            raise DataError(
                f"values contain {int(bad.sum())} NaN/inf entries (first at demonstration {i}, "
                f"step {j}, dim {k}); expected finite numbers",
                where,
            )
        self.values = values
        if not (np.isfinite(self.dt) and self.dt > 0):
            raise DataError(f"dt must be a positive number of seconds, got {self.dt!r}", where)
        self.dt = float(self.dt)
        self.joint_names = [str(s) for s in self.joint_names]
        if len(self.joint_names) != d:
            raise DataError(f"{len(self.joint_names)} joint names for D = {d} dimensions", where)
        self.labels = [str(s) for s in self.labels]
        if len(self.labels) != n:
            raise DataError(f"{len(self.labels)} labels for N = {n} demonstrations", where)
        if not self.sources:
            self.sources = [f"{self.name}[{i}]" for i in range(n)]
        self.sources = [str(s) for s in self.sources]
        if len(self.sources) != n:
            raise DataError(f"{len(self.sources)} sources for N = {n} demonstrations", where)
        if self.joint_limits is not None:
            lim = np.asarray(self.joint_limits, dtype=np.float64)
            if lim.shape != (d, 2) or not np.all(lim[:, 0] <= lim[:, 1]):
                raise DataError(
                    f"joint_limits must be (D, 2) = ({d}, 2) with lower <= upper", where
                )
            self.joint_limits = lim
        self.mean = (
            values.reshape(-1, d).mean(0) if self.mean is None else np.asarray(self.mean, float)
        )
        self.scale = np.ones(d) if self.scale is None else np.asarray(self.scale, float)
        if self.mean.shape != (d,) or self.scale.shape != (d,) or np.any(self.scale <= 0):
            raise DataError("mean and scale must be (D,) with a positive scale", where)
        self.extras = {k: np.asarray(v) for k, v in self.extras.items()}

    # ------------------------------------------------------------------ shape and classes
    @property
    def n_demos(self) -> int:
        """N, the number of demonstrations."""
        return self.values.shape[0]

    @property
    def n_steps(self) -> int:
        """T, the steps of every demonstration."""
        return self.values.shape[1]

    @property
    def n_dims(self) -> int:
        """D, the joint dimensions."""
        return self.values.shape[2]

    @property
    def classes(self) -> list[str]:
        """Sorted distinct movement types."""
        return sorted(set(self.labels))

    @property
    def label_index(self) -> np.ndarray:
        """(N,) int index of each demonstration's label in :attr:`classes`."""
        lookup = {c: i for i, c in enumerate(self.classes)}
        return np.array([lookup[c] for c in self.labels], dtype=np.int64)

    @property
    def times(self) -> np.ndarray:
        """(T,) time stamps in seconds from 0."""
        return np.arange(self.n_steps) * self.dt

    # ------------------------------------------------------------------ normalisation
    def normalised(self) -> np.ndarray:
        """(N, T, D) values with the per-joint mean removed (and divided by ``scale``)."""
        return (self.values - self.mean) / self.scale

    def to_original(self, x: np.ndarray) -> np.ndarray:
        """Map normalised values (..., D) back to original units (radians)."""
        return np.asarray(x) * self.scale + self.mean

    def to_normalised(self, x: np.ndarray) -> np.ndarray:
        """Map original-unit values (..., D) to the normalised space the models use."""
        return (np.asarray(x) - self.mean) / self.scale

    # ------------------------------------------------------------------ selection
    def subset(self, index: np.ndarray | list[int]) -> Demonstrations:
        """The demonstrations at ``index``; normalisation statistics are kept, not recomputed."""
        idx = np.asarray(index, dtype=np.int64)
        per_demo = set(self.meta.get("per_demo_extras", ()))
        return replace(
            self,
            values=self.values[idx],
            labels=[self.labels[i] for i in idx],
            sources=[self.sources[i] for i in idx],
            extras={k: v[idx] if k in per_demo else v for k, v in self.extras.items()},
        )

    def select(self, labels: list[str]) -> Demonstrations:
        """The demonstrations whose label is in ``labels``; unknown labels raise DataError."""
        unknown = sorted(set(labels) - set(self.labels))
        if unknown:
            raise DataError(
                f"unknown movement type(s) {unknown}; this data set has {self.classes}", self.name
            )
        return self.subset([i for i, c in enumerate(self.labels) if c in labels])

    def with_statistics(self, mean: np.ndarray, scale: np.ndarray) -> Demonstrations:
        """A copy that uses another data set's normalisation statistics."""
        return replace(self, mean=np.asarray(mean, float), scale=np.asarray(scale, float))

    # ------------------------------------------------------------------ identity and storage
    def content_hash(self) -> str:
        """A short sha256 of values, dt, names and labels: the data set's identity in MLflow."""
        h = hashlib.sha256()
        h.update(np.ascontiguousarray(self.values).tobytes())
        h.update(json.dumps([self.dt, self.joint_names, self.labels, self.sources]).encode())
        return h.hexdigest()[:16]

    def summary(self) -> str:
        """A human-readable multi-line description (shape, dt, labels, joint ranges)."""
        n, t, d = self.values.shape
        lines = [
            f"data set   {self.name}",
            f"shape      N={n} demonstrations x T={t} steps x D={d} dims",
            f"dt         {self.dt:.6g} s  (duration {self.dt * (t - 1):.3f} s)"
            + (
                "; assumed: neither the file nor the options give dt"
                if self.meta.get("dt_assumed")
                else ""
            ),
            f"hash       {self.content_hash()}",
        ]
        counts = {c: self.labels.count(c) for c in self.classes}
        lines.append("labels     " + ", ".join(f"{c} ({k})" for c, k in counts.items()))
        for key, why in (("dropped_constant", "never move"), ("dropped_joints", "drop_joints")):
            left_out = self.meta.get(key) or []
            if left_out:
                shown = ", ".join(left_out[:12]) + (", ..." if len(left_out) > 12 else "")
                lines.append(f"left out   {len(left_out)} ({why}): {shown}")
        lo, hi = self.values.min((0, 1)), self.values.max((0, 1))
        lines.append(f"{'joint':<28}{'min':>10}{'max':>10}{'limits':>22}")
        for j, name in enumerate(self.joint_names):
            lim = ""
            if self.joint_limits is not None:
                lim = f"[{self.joint_limits[j, 0]:.3f}, {self.joint_limits[j, 1]:.3f}]"
            lines.append(f"{name:<28}{lo[j]:>10.4f}{hi[j]:>10.4f}{lim:>22}")
        return "\n".join(lines)

    def to_npz_bytes(self) -> bytes:
        """The data set as an .npz archive (arrays plus a JSON header), as bytes."""
        header = {
            "name": self.name,
            "dt": self.dt,
            "joint_names": self.joint_names,
            "labels": self.labels,
            "sources": self.sources,
            "pose": self.pose,
            "meta": self.meta,
            "extras": sorted(self.extras),
        }
        arrays = {
            "values": self.values,
            "mean": self.mean,
            "scale": self.scale,
            "header": np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
        }
        if self.joint_limits is not None:
            arrays["joint_limits"] = self.joint_limits
        for k, v in self.extras.items():
            arrays[f"extra__{k}"] = v
        buf = io.BytesIO()
        np.savez(buf, **arrays)
        return buf.getvalue()

    def save(self, path: str | Path) -> Path:
        """Write the whole container to one ``.npz`` file, atomically (temp file + rename)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_bytes(path, self.to_npz_bytes())
        return path

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        """Read a container written by :meth:`save` (no pickles)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                header = json.loads(bytes(z["header"]).decode())
                extras = {k: z[f"extra__{k}"] for k in header["extras"]}
                return cls(
                    name=header["name"],
                    values=z["values"],
                    dt=header["dt"],
                    joint_names=header["joint_names"],
                    labels=header["labels"],
                    sources=header["sources"],
                    joint_limits=z.get("joint_limits"),
                    pose=header["pose"],
                    mean=z["mean"],
                    scale=z["scale"],
                    extras=extras,
                    meta=header["meta"],
                )
        except DataError:
            raise
        except Exception as exc:
            raise DataError(f"not a vaedmp demonstrations file ({exc})", path) from exc


@contextlib.contextmanager
def atomic_file(path: Path, suffix: str = "") -> Iterator[BinaryIO]:
    """A binary file handle whose content replaces ``path`` only when the block succeeds.

    The bytes go to a temp file beside ``path`` (``.<name>.<random><suffix>``), are synced and
    renamed over ``path``: readers see the old file or the whole new one, and a failed block
    leaves no temp file. The file gets the mode a new file gets under the umask (``mkstemp``
    alone would make it 0600, unreadable for the others sharing a data folder).
    """
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix, dir=path.parent)
    try:
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see either the old file or the whole new one."""
    with atomic_file(path) as fh:
        fh.write(data)


def most_moving_joints(values: np.ndarray, n: int) -> list[int]:
    """The indices of the ``n`` joints (last axis) that vary most over everything else.

    The one rule for "which joints to show" in figures and recordings: the variance of each
    joint over all demonstrations and steps, largest first (ties keep the lower index first).

    Args:
        values: (..., D) joint values.
        n: how many joints; at most D are returned.

    Returns:
        Joint indices, ordered by decreasing variance.
    """
    var = np.asarray(values, dtype=np.float64).reshape(-1, np.shape(values)[-1]).var(axis=0)
    return np.argsort(-var, kind="stable")[: max(0, min(int(n), var.shape[0]))].tolist()


def one_per_class(labels: Sequence[str]) -> list[int]:
    """The index of the first demonstration of each movement type, in class order.

    Args:
        labels: (N,) the movement type of every demonstration (``Demonstrations.labels``).

    Returns:
        One index per distinct label, ordered by label.
    """
    first: dict[str, int] = {}
    for i, c in enumerate(labels):
        first.setdefault(c, i)
    return [first[c] for c in sorted(first)]
