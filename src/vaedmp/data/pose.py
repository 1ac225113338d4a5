"""Pose specs: from a (T, D) slice of values to 3D joint positions and bones, whatever the source.

``Demonstrations.pose`` is a JSON-serialisable dict with a ``"kind"``:

- ``"deepmimic"``: the DeepMimic humanoid (:func:`vaedmp.data.deepmimic.humanoid_fk`), fixed root;
  optional keys ``include_root`` and ``joint_names`` (the value layout).
- ``"skeleton"``: a BVH / ASF hierarchy (:func:`vaedmp.data.mocap.skeleton_fk`), the spec holds the
  skeleton itself.
- ``"kr5"``: the KUKA KR5 arm (:func:`vaedmp.data.kuka.kr5_fk`).

The readers are imported inside the functions, so this module is light.

Shapes: T steps, D dimensions, J points.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vaedmp.errors import DataError

POSE_KINDS = ("deepmimic", "skeleton", "kr5")


def _kind(pose: dict[str, Any] | None) -> str:
    if pose is None:
        raise DataError(
            "this data set has no pose spec (pose is None), so it cannot be drawn as a skeleton; "
            f"expected a dict with 'kind' in {list(POSE_KINDS)}",
            "pose",
        )
    if not isinstance(pose, dict) or "kind" not in pose:
        raise DataError(f"a pose spec must be a dict with a 'kind' key, got {pose!r:.80}", "pose")
    kind = pose["kind"]
    if kind not in POSE_KINDS:
        raise DataError(f"unknown pose kind {kind!r}; expected one of {list(POSE_KINDS)}", "pose")
    return kind


def joint_positions(pose: dict[str, Any] | None, values: np.ndarray) -> np.ndarray:
    """3D positions of the pose's points for each step.

    Args:
        pose: the pose spec (``Demonstrations.pose``).
        values: (T, D) values in original units (radians), or (D,) for one step.

    Returns:
        (T, J, 3) positions in metres (the skeleton's own units for ``"skeleton"``).
    """
    kind = _kind(pose)
    values = np.asarray(values, dtype=np.float64)
    if values.ndim == 1:
        values = values[None]  # (1, D)
    if values.ndim != 2:
        raise DataError(f"pose values must be (T, D), got shape {values.shape}", "pose")
    if kind == "deepmimic":
        from vaedmp.data.deepmimic import humanoid_fk

        return np.asarray(
            humanoid_fk(
                values,
                include_root=bool(pose.get("include_root", False)),
                joint_names=pose.get("joint_names"),
            )
        )
    if kind == "skeleton":
        from vaedmp.data.mocap import skeleton_fk

        return np.asarray(skeleton_fk(pose, values))
    from vaedmp.data.kuka import kr5_fk

    return kr5_fk(values)


def bones(pose: dict[str, Any] | None) -> list[tuple[int, int]]:
    """(parent, child) index pairs into the J points of :func:`joint_positions`."""
    kind = _kind(pose)
    if kind == "deepmimic":
        from vaedmp.data.deepmimic import HUMANOID_BONES

        return [tuple(b) for b in HUMANOID_BONES]
    if kind == "skeleton":
        from vaedmp.data.mocap import skeleton_bones

        return [tuple(b) for b in skeleton_bones(pose)]
    from vaedmp.data.kuka import KR5_BONES

    return list(KR5_BONES)


def point_names(pose: dict[str, Any] | None) -> list[str]:
    """The J names of the points of :func:`joint_positions`."""
    kind = _kind(pose)
    if kind == "deepmimic":
        from vaedmp.data.deepmimic import HUMANOID_POINTS

        return list(HUMANOID_POINTS)
    if kind == "skeleton":
        from vaedmp.data import mocap

        names = getattr(mocap, "skeleton_point_names", None)
        if names is not None:
            return list(names(pose))
        for key in ("point_names", "joints", "names"):
            if key in pose:
                return [str(j["name"]) if isinstance(j, dict) else str(j) for j in pose[key]]
        raise DataError("the skeleton pose spec names no points", "pose")
    from vaedmp.data.kuka import KR5_POINTS

    return list(KR5_POINTS)
