"""Low-level Rerun helpers shared by every recording, and the check of a written ``.rrd`` file.

Rerun is imported inside the functions (it costs ~0.7 s), so this module is light. Everything
logged is in original units: radians, metres, seconds. Timelines: ``step`` (sequence, 0..T-1)
and ``time`` (duration, seconds = step * dt).

Shapes: T steps, J pose points, Z latent dims, B bones.
"""

from __future__ import annotations

import json
import subprocess
import sys
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.errors import DataError, VaedmpError, check_output_file
from vaedmp.viz.style import Color

#: the first bytes of every Rerun recording file
RRD_MAGIC = b"RRF2"


def rr():
    """The ``rerun`` module, imported on first use."""
    import rerun

    return rerun


def check_rrd_path(path: str | Path, key: str = "path") -> Path:
    """``path`` as a Path where a recording can be written, checked before any work.

    Its name ends in ``.rrd``, it is not a folder and no folder above it is a file (rerun and
    ``mkdir`` would fail there with a traceback, after the models had run); see
    :func:`vaedmp.errors.check_output_file`.

    Args:
        path: the ``.rrd`` file to write.
        key: the option named by the error (``-o/--output`` for ``vaedmp record``).

    Raises:
        ConfigError: the name does not end in ``.rrd`` (naming ``key``).
        DataError: the path is a folder, or lies below a file (naming the path).
    """
    return check_output_file(path, (".rrd",), key)


def open_recording(path: str | Path, application_id: str, blueprint: Any | None):
    """A recording stream that writes to ``path`` (created with its parent folder).

    Returns:
        ``(stream, path)``; close the stream with :func:`close_recording`.
    """
    path = check_rrd_path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    rec = rr().RecordingStream(application_id, recording_id=str(uuid.uuid4()))
    rec.save(path, default_blueprint=blueprint)
    return rec, path


def close_recording(rec) -> None:
    """Flush the stream to its file and disconnect it."""
    rec.flush()
    rec.disconnect()


def panels_blueprint(root):
    """A blueprint of ``root`` with the side panels collapsed and the time panel open."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        root,
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded", timeline="time"),
    )


def timelines(n_steps: int, dt: float) -> list:
    """The ``step`` and ``time`` columns of ``n_steps`` steps ``dt`` seconds apart."""
    steps = np.arange(n_steps)
    return [rr().TimeColumn("step", sequence=steps), rr().TimeColumn("time", duration=steps * dt)]


def send_points3d(rec, entity: str, pts: np.ndarray, times: list) -> None:
    """Send ``pts`` (T, J, 3) as one Points3D per step."""
    t, j, _ = pts.shape
    cols = rr().Points3D.columns(positions=pts.reshape(t * j, 3)).partition([j] * t)
    rec.send_columns(entity, indexes=times, columns=cols)


def send_bones(rec, entity: str, pts: np.ndarray, bones: Sequence[tuple[int, int]], times) -> None:
    """Send ``pts`` (T, J, 3) as LineStrips3D per step, one 2-point strip per bone."""
    if not bones:
        return
    b = np.asarray(bones, dtype=np.int64)  # (B, 2)
    strips = pts[:, b]  # (T, B, 2, 3)
    t, nb = strips.shape[:2]
    cols = rr().LineStrips3D.columns(strips=strips.reshape(t * nb, 2, 3)).partition([nb] * t)
    rec.send_columns(entity, indexes=times, columns=cols)


def log_skeleton(
    rec,
    base: str,
    pts: np.ndarray,
    bones: Sequence[tuple[int, int]],
    color: Color,
    times: list,
    radii: tuple[float, float] = (0.02, 0.012),
    label: str | None = None,
) -> None:
    """A pose per step: ``<base>/points`` and ``<base>/bones`` in one colour.

    Args:
        rec: the recording stream.
        base: the entity path above ``points`` and ``bones``.
        pts: (T, J, 3) joint positions, metres.
        bones: (parent, child) index pairs into J.
        color: RGB of the points and bones.
        times: the columns of :func:`timelines`.
        radii: radius of the points and of the bones, metres.
        label: a text shown in the 3D view (one label for the whole pose, which rerun draws
            at the centre of the points), or None.
    """
    r = rr()
    point_r, bone_r = radii
    labels = {} if label is None else {"labels": [label], "show_labels": True}
    style = r.Points3D.from_fields(colors=[color], radii=[point_r], **labels)
    rec.log(f"{base}/points", style, static=True)
    rec.log(
        f"{base}/bones", r.LineStrips3D.from_fields(colors=[color], radii=[bone_r]), static=True
    )
    send_points3d(rec, f"{base}/points", pts, times)
    send_bones(rec, f"{base}/bones", pts, bones, times)


def send_scalars(rec, entity: str, values: np.ndarray, times: list) -> None:
    """Send ``values`` (T,) as Scalars per step."""
    rec.send_columns(entity, indexes=times, columns=rr().Scalars.columns(scalars=values))


def series_style(rec, entity: str, name: str, color: Color, width: float = 2.0) -> None:
    """The static line style (colour, legend name, width) of a time series."""
    rec.log(entity, rr().SeriesLines(colors=[color], names=[name], widths=[width]), static=True)


def latent_coords(z: np.ndarray) -> np.ndarray:
    """(T, Z) -> (T, 2) or (T, 3): the first components; Z = 1 against normalised time."""
    z = np.asarray(z, dtype=np.float64)
    if z.shape[1] == 1:
        return np.stack([np.linspace(0.0, 1.0, z.shape[0]), z[:, 0]], axis=1)
    return z[:, : min(3, z.shape[1])]


def send_latent(rec, base: str, z: np.ndarray, color: Color, times: list, z_demo=None) -> None:
    """A latent trajectory z (T, Z): static path, optional encoded demonstration, current point.

    Z = 1 is drawn against time (x = step * 1/T); Z = 2 in 2D; Z >= 3 its first 3 dims in 3D.
    """
    r = rr()
    zz = latent_coords(z)  # (T, 2|3)
    strips, points = (
        (r.LineStrips2D, r.Points2D) if zz.shape[1] == 2 else (r.LineStrips3D, r.Points3D)
    )
    rec.log(f"{base}/trajectory", strips([zz], colors=[color], radii=[0.01]), static=True)
    if z_demo is not None:
        zd = latent_coords(z_demo)
        faded = tuple(int(0.5 * c + 0.5 * 255) for c in color)
        rec.log(f"{base}/demo", strips([zd], colors=[faded], radii=[0.006]), static=True)
    rec.log(f"{base}/now", points.from_fields(colors=[color], radii=[0.04]), static=True)
    cols = points.columns(positions=zz)
    rec.send_columns(f"{base}/now", indexes=times, columns=cols)


def log_meta(rec, metadata: Mapping[str, Any]) -> None:
    """Static ``/meta``: a markdown document and the scalar fields as AnyValues."""
    lines = ["# Recording metadata", ""]
    flat: dict[str, Any] = {}
    for k, v in metadata.items():
        if isinstance(v, (dict, list, tuple)):
            text = json.dumps(v, indent=2, sort_keys=True, default=str)
            lines += [f"## {k}", "", "```json", text, "```", ""]
            flat[k] = json.dumps(v, sort_keys=True, default=str)
        else:
            lines.append(f"- **{k}**: `{v}`")
            flat[k] = v if isinstance(v, (int, float, bool, str)) else str(v)
    rec.log("/meta", rr().TextDocument("\n".join(lines), media_type="text/markdown"), static=True)
    if flat:
        rec.log("/meta", rr().AnyValues(**flat), static=True)


def eye_controls(lo: np.ndarray, hi: np.ndarray, up: str, margin: float = 1.15):
    """A 3D view's camera framing the box ``lo``..``hi`` (metres) seen from the front.

    The camera orbits the box's centre; it looks along the horizontal axis normal to the
    direction in which demonstrations are spread (:data:`SPREAD_AXIS`), from slightly above,
    far enough that the box's widest side fills the view with ``margin`` to spare (for a
    vertical field of view of about 45 degrees).

    Args:
        lo: (3,) the box's lower corner.
        hi: (3,) the box's upper corner.
        up: the up axis, ``"y"`` or ``"z"``.
        margin: how much wider than the box the framed region is.

    Returns:
        A ``rerun.blueprint.EyeControls3D``.
    """
    import rerun.blueprint as rrb

    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    centre, size = (lo + hi) / 2.0, np.maximum(hi - lo, 1e-3)
    up_v = np.array([0.0, 1.0, 0.0]) if up == "y" else np.array([0.0, 0.0, 1.0])
    front = np.cross(SPREAD_AXIS[up], up_v)  # horizontal, normal to the spread
    extent = max(float(size @ SPREAD_AXIS[up]), float(size @ up_v))
    depth = float(abs(size @ front))
    dist = margin * extent / (2.0 * np.tan(np.radians(22.5))) + depth / 2.0
    direction = front + 0.3 * up_v
    position = centre + dist * direction / np.linalg.norm(direction)
    return rrb.EyeControls3D(
        position=position.tolist(), look_target=centre.tolist(), eye_up=up_v.tolist()
    )


#: poses of several demonstrations in one view are spread sideways along this axis (per up
#: axis), so that the camera sees them in a row rather than receding into the distance
SPREAD_AXIS = {"y": np.array([1.0, 0.0, 0.0]), "z": np.array([0.0, 1.0, 0.0])}


def up_axis(pose: dict | None) -> str:
    """The up axis of a pose spec's positions: ``"z"`` for the KR5, else ``"y"``."""
    return "z" if pose is not None and pose.get("kind") == "kr5" else "y"


def view_coordinates(rec, pose: dict | None) -> None:
    """Log the right-handed view coordinates of the pose's up axis at ``/``."""
    vc = rr().ViewCoordinates
    coords = vc.RIGHT_HAND_Z_UP if up_axis(pose) == "z" else vc.RIGHT_HAND_Y_UP
    rec.log("/", coords, static=True)


def check_array(name: str, a, shape: tuple[int | None, ...]) -> np.ndarray:
    """``a`` as float64 with the given shape (None = any size); a DataError names the argument."""
    a = np.asarray(a, dtype=np.float64)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise DataError(f"{name} must have shape {want}, got {a.shape}", "recording")
    if not np.all(np.isfinite(a)):
        raise DataError(f"{name} contains NaN/inf values", "recording")
    return a


# ---------------------------------------------------------------------------------------------
# the rerun binary and the check of a written file


def rerun_binary() -> Path:
    """The ``rerun`` executable shipped inside the rerun-sdk wheel.

    Not the Python wrapper, which starts the binary as a child it does not stop.
    """
    import importlib.util

    spec = importlib.util.find_spec("rerun_cli")
    if spec is None or spec.origin is None:
        raise VaedmpError("rerun-sdk is not installed: pip install rerun-sdk")
    exe = Path(spec.origin).parent / ("rerun.exe" if sys.platform.startswith("win") else "rerun")
    if not exe.exists():
        raise VaedmpError(f"the rerun viewer binary is missing at {exe}; reinstall rerun-sdk")
    return exe


def check_rrd(path: str | Path) -> Path:
    """``path`` as a Path if it is an existing Rerun recording, else a DataError naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError("no such recording file; expected an existing .rrd file", path)
    with open(path, "rb") as fh:
        head = fh.read(4)
    if path.suffix != ".rrd" or head != RRD_MAGIC:
        raise DataError(
            f"not a Rerun recording (expected a .rrd file starting with {RRD_MAGIC!r})", path
        )
    return path


def verify_rrd(path: str | Path, timeout: float = 120.0) -> None:
    """Run ``rerun rrd verify`` on ``path``; a failure raises DataError with rerun's message."""
    path = check_rrd(path)
    proc = subprocess.run(
        [str(rerun_binary()), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=timeout,
        stdin=subprocess.DEVNULL,
    )
    if proc.returncode != 0:
        msg = (proc.stderr or proc.stdout).strip().splitlines()
        raise DataError(f"rerun rrd verify failed: {msg[-1] if msg else proc.returncode}", path)
