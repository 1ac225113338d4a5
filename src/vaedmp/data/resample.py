"""Resampling of joint trajectories to a fixed number of steps.

Angles (hinge angles, Euler channels) are interpolated linearly; orientations given as unit
quaternions are interpolated by spherical linear interpolation (slerp), so that an intermediate
orientation stays a rotation and follows the shortest arc between two key frames.

Every function keeps the time span: the first and the last sample of the result sit on the first
and the last time stamp of the input. Resampling a track to its own length gives it back.

Quaternions are in scipy's (x, y, z, w) order throughout this module.

Shapes: T input frames, n output steps, D dimensions.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from vaedmp.errors import DataError


def uniform_grid(t0: float, t1: float, n: int) -> np.ndarray:
    """(n,) time stamps from ``t0`` to ``t1`` inclusive, equally spaced."""
    if n < 2:
        raise DataError(f"need at least 2 output steps, got n = {n}")
    return np.linspace(float(t0), float(t1), int(n))


def _check_times(times: np.ndarray, t: int) -> np.ndarray:
    times = np.asarray(times, dtype=np.float64)
    if times.shape != (t,):
        raise DataError(f"{times.shape[0] if times.ndim else 0} time stamps for {t} frames")
    if t < 2 or np.any(np.diff(times) <= 0):
        raise DataError("time stamps must be strictly increasing and at least 2")
    return times


def _segment(times: np.ndarray, new_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left key-frame index (n,) and fraction in [0, 1] (n,) of each new time stamp."""
    new_times = np.clip(np.asarray(new_times, dtype=np.float64), times[0], times[-1])
    idx = np.searchsorted(times, new_times, side="right") - 1
    idx = np.clip(idx, 0, len(times) - 2)
    frac = (new_times - times[idx]) / (times[idx + 1] - times[idx])
    return idx, frac


def resample_linear_at(values: np.ndarray, times: np.ndarray, new_times: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, D) ``values`` given at ``times`` (T,) onto ``new_times`` (n,).

    New time stamps outside ``[times[0], times[-1]]`` are clamped to the ends. A new time stamp
    equal to an input time stamp reproduces that frame exactly.

    Returns:
        (n, D) values.
    """
    values = np.asarray(values, dtype=np.float64)
    if values.ndim != 2:
        raise DataError(f"values must be (T, D), got shape {values.shape}")
    times = _check_times(times, values.shape[0])
    idx, frac = _segment(times, new_times)
    a, b = values[idx], values[idx + 1]  # (n, D)
    out = a + frac[:, None] * (b - a)
    out[frac == 0.0] = a[frac == 0.0]  # key frames are reproduced bit for bit
    out[frac == 1.0] = b[frac == 1.0]
    return out


def resample_linear(values: np.ndarray, n: int) -> np.ndarray:
    """Resample uniformly sampled (T, D) ``values`` to (n, D) over the same time span."""
    values = np.asarray(values, dtype=np.float64)
    t = values.shape[0]
    return resample_linear_at(values, np.arange(t, dtype=np.float64), uniform_grid(0, t - 1, n))


def resample_quaternions_at(q: np.ndarray, times: np.ndarray, new_times: np.ndarray) -> np.ndarray:
    """Slerp of (T, 4) unit quaternions (x, y, z, w) given at ``times`` (T,) onto ``new_times`` (n,).

    The result is sign-continuous: consecutive output quaternions lie in the same hemisphere.

    Returns:
        (n, 4) unit quaternions (x, y, z, w).
    """
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != 4:
        raise DataError(f"quaternions must be (T, 4), got shape {q.shape}")
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms < 1e-8):
        raise DataError(f"zero quaternion at frame {int(np.argmin(norms))}")
    times = _check_times(times, q.shape[0])
    new_times = np.clip(np.asarray(new_times, dtype=np.float64), times[0], times[-1])
    out = Slerp(times, Rotation.from_quat(q))(new_times).as_quat()  # (n, 4)
    idx, frac = _segment(times, new_times)
    unit = q / norms[:, None]
    out[frac == 0.0] = unit[idx[frac == 0.0]]  # key frames are reproduced exactly
    out[frac == 1.0] = unit[idx[frac == 1.0] + 1]
    return quaternion_continuity(out)


def resample_quaternions(q: np.ndarray, n: int) -> np.ndarray:
    """Slerp uniformly sampled (T, 4) quaternions (x, y, z, w) to (n, 4) over the same span."""
    q = np.asarray(q, dtype=np.float64)
    t = q.shape[0]
    return resample_quaternions_at(q, np.arange(t, dtype=np.float64), uniform_grid(0, t - 1, n))


def quaternion_continuity(q: np.ndarray) -> np.ndarray:
    """Flip the sign of quaternions (T, 4) so that each lies in the hemisphere of the previous."""
    q = np.array(q, dtype=np.float64)
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def rotvec_continuity(r: np.ndarray) -> np.ndarray:
    """Make a (T, 3) track of rotation vectors continuous.

    A rotation vector ``theta * u`` describes the same rotation as ``(theta - 2 pi) * u``; scipy
    returns angles in [0, pi], so a track whose angle passes pi jumps. Each frame takes the
    equivalent vector nearest to the previous frame's, so a joint (or the root) that keeps turning
    gets angles beyond pi.
    """
    r = np.array(r, dtype=np.float64)
    for i in range(1, len(r)):
        theta = np.linalg.norm(r[i])
        if theta < 1e-12:
            continue
        u = r[i] / theta
        k = np.round((r[i - 1] @ u - theta) / (2 * np.pi))  # nearest of (theta + 2 pi k) u
        r[i] = (theta + 2 * np.pi * k) * u
    return r


def euler_twin_map(axes: str) -> tuple[np.ndarray, np.ndarray] | None:
    """``(sign, offset)`` (3,) with ``sign * e + offset`` the twin of Euler triples about ``axes``.

    ``axes`` names the three rotation axes in product order (``"zxy"``: ``R = R_z(a) R_x(b)
    R_y(c)``). Three distinct axes (Tait-Bryan) have the twin
    ``(a + pi, pi - b, c + pi)``; a repeated outer axis (proper Euler, ``"zxz"``) has
    ``(a + pi, -b, c + pi)``. Both describe the same rotation as ``(a, b, c)``. Any other axis
    sequence has no twin (None).
    """
    axes = axes.lower()
    if len(axes) != 3 or any(a not in "xyz" for a in axes) or axes[0] == axes[1] == axes[2]:
        return None
    sign = np.array([1.0, -1.0, 1.0])
    if len(set(axes)) == 3:
        return sign, np.array([np.pi, np.pi, np.pi])
    if axes[0] == axes[2]:
        return sign, np.array([np.pi, 0.0, np.pi])
    return None


def _wrap(x: np.ndarray) -> np.ndarray:
    """Angles wrapped into [-pi, pi)."""
    return (x + np.pi) % (2 * np.pi) - np.pi


def _nearest_turn(x: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """``x + 2 pi k`` (elementwise integer k) nearest to ``ref``."""
    return x + 2 * np.pi * np.round((ref - x) / (2 * np.pi))


def euler_continuity(
    angles: np.ndarray, sign: np.ndarray, offset: np.ndarray, max_step: float = np.pi / 2
) -> np.ndarray:
    """Make (T, G, 3) Euler triples (radians) continuous in time, each still the same rotation.

    Every rotation has two Euler triples (the triple and its twin ``sign * e + offset``, see
    :func:`euler_twin_map`; ``sign``/``offset`` are (G, 3), one row a triple), each up to 2 pi per
    angle. Frame by frame, each triple becomes the one of these equivalents nearest (Euclidean) to
    the previous frame's choice; the first frame is kept. This removes both the 2 pi wraps and the
    flips to the twin that exporters make (e.g. when a middle angle passes +-pi/2), so that a
    linear interpolation of the channels between two frames passes near the rotations between them.

    Where even the nearest equivalent steps by more than ``max_step`` in some angle, the rotation
    itself jumps (a glitch of the recording, e.g. a bone that reverses in one frame): no choice
    makes it continuous, and the triple restarts from the frame's own values wrapped into
    [-pi, pi) (or their twin, whichever is nearer the previous frame) instead of carrying whole
    turns picked across the jump into the rest of the track.

    Returns:
        (T, G, 3) continuous triples.
    """
    e = np.asarray(angles, dtype=np.float64)
    if e.ndim != 3 or e.shape[2] != 3:
        raise DataError(f"Euler triples must be (T, G, 3), got shape {e.shape}")
    twin = e * sign + offset  # (T, G, 3)
    out = np.empty_like(e)
    out[0] = e[0]
    for t in range(1, e.shape[0]):
        prev = out[t - 1]
        a, b = _nearest_turn(e[t], prev), _nearest_turn(twin[t], prev)
        use_twin = np.sum((b - prev) ** 2, axis=1) < np.sum((a - prev) ** 2, axis=1)
        best = np.where(use_twin[:, None], b, a)  # (G, 3)
        jump = np.abs(best - prev).max(axis=1) > max_step  # the rotation itself jumps
        if jump.any():  # restart in [-pi, pi): the triple or its twin, whichever is nearer
            we, wt = _wrap(e[t]), _wrap(twin[t])
            use_twin = np.sum((wt - prev) ** 2, axis=1) < np.sum((we - prev) ** 2, axis=1)
            best[jump] = np.where(use_twin[:, None], wt, we)[jump]
        out[t] = best
    return out
