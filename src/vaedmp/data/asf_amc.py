"""CMU's native format: ASF (skeleton) and AMC (motion), read into a :class:`MocapClip`.

ASF sections: ``:units`` (mass, length, angle), ``:root`` (order, axis, position, orientation),
``:bonedata`` (``begin``/``end`` blocks with id, name, direction, length, axis, dof, limits) and
``:hierarchy`` (``parent child ...`` lines). AMC: optional ``#`` comments and ``:FULLY-SPECIFIED``
/ ``:DEGREES`` keywords, then per frame a frame-number line followed by ``bone v1 v2 ...`` lines.

Conversion to the BVH-style skeleton of :mod:`vaedmp.data.mocap`: each ASF bone becomes a joint at
the bone's *start* (its parent's end); its offset is the parent bone's vector ``length *
direction`` (zero below the root); bones without children get an end site ``<bone>_end``. The
bone's rotation is ``C @ M @ C^T`` with ``C`` its ``axis`` frame; Acclaim applies the dof
rotations in the listed order (``rx ry rz`` means ``M = Rz @ Ry @ Rx``), so the channels are
stored reversed (``rz ry rx``) and the AMC values reordered to match. Lengths: CMU's ``length
0.45`` means file units of 1/0.45 inch, ``scale_to_metres = 0.0254 / 0.45``.

Shapes: F frames, C channels.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vaedmp.data.mocap import MocapClip, Skeleton, _axis_rotations
from vaedmp.errors import DataError, read_text

CMU_FRAME_TIME = 1.0 / 120.0
_DOFS = ("tx", "ty", "tz", "rx", "ry", "rz")


def _axis_frame(angles_deg: list[float], order: str, angle_unit: str) -> np.ndarray:
    """C (3, 3) of an ASF ``axis`` line: rotations applied in ``order`` (XYZ: C = Rz Ry Rx)."""
    a = np.asarray(angles_deg, dtype=np.float64)
    if angle_unit == "deg":
        a = np.deg2rad(a)
    c = np.eye(3)
    for ch, ang in zip(order.lower(), a):
        c = _axis_rotations(np.array([ang]), "xyz".index(ch))[0] @ c
    return c


def _axis_order(order: str, path: Path, line: int) -> str:
    """An ``axis`` line's rotation order: a permutation of XYZ."""
    if sorted(order.upper()) != ["X", "Y", "Z"]:
        raise DataError(f"axis order {order!r}: expected a permutation of XYZ", path, line)
    return order


def _lines(path: Path, what: str) -> list[str]:
    return read_text(path, f"{what} file", errors="replace").splitlines()


def _floats(parts: list[str], n: int, what: str, path: Path, line: int) -> list[float]:
    if len(parts) != n:
        raise DataError(f"{what}: expected {n} numbers, got {len(parts)}", path, line)
    try:
        return [float(v) for v in parts]
    except ValueError:
        raise DataError(f"{what}: expected numbers, got {' '.join(parts)!r}", path, line) from None


_ASF_SECTIONS = ("version", "name", "documentation", "units", "root", "bonedata", "hierarchy")


class _AsfParser:
    """The state of reading an ASF file line by line (one method per section)."""

    def __init__(self, path: Path):
        self.path = path
        self.section: str | None = None
        self.length_unit, self.angle_unit = 1.0, "deg"
        self.root_order = ["tx", "ty", "tz", "rx", "ry", "rz"]
        self.root_axis, self.root_orientation = "XYZ", [0.0, 0.0, 0.0]
        self.bones: dict[str, dict] = {}
        self.children: dict[str, list[str]] = {}
        self.parent: dict[str, str] = {}
        self.current: dict | None = None
        self.pending_limits = 0

    def line(self, text: str, no: int) -> None:
        parts = text.split()
        key = parts[0].lower()
        if self.pending_limits and not (key == "limits" or key.startswith("(")):
            raise DataError(
                f"bone {self.current['name']!r}: {self.pending_limits} more limits line(s) "
                "expected, one per dof",
                self.path,
                no,
            )
        if key.startswith(":"):
            self.section = key[1:]
            if self.section not in _ASF_SECTIONS:
                raise DataError(f"unknown ASF section {parts[0]!r}", self.path, no)
        elif self.section == "units":
            self.units(key, parts, no)
        elif self.section == "root":
            self.root(key, parts, no)
        elif self.section == "bonedata":
            self.bonedata(key, parts, text, no)
        elif self.section == "hierarchy":
            self.hierarchy(key, parts, no)

    def units(self, key: str, parts: list[str], no: int) -> None:
        if key == "length":
            self.length_unit = _floats(parts[1:], 1, "length unit", self.path, no)[0]
        elif key == "angle":
            unit = parts[1].lower() if len(parts) > 1 else ""
            if unit not in ("deg", "degree", "degrees", "rad", "radian", "radians"):
                raise DataError(
                    f"units angle: {' '.join(parts[1:]) or '(none)'!r}; expected deg or rad",
                    self.path,
                    no,
                )
            self.angle_unit = unit[:3]

    def root(self, key: str, parts: list[str], no: int) -> None:
        if key == "order":
            self.root_order = [p.lower() for p in parts[1:]]
            bad = [p for p in self.root_order if p not in _DOFS]
            if bad:
                raise DataError(
                    f"root order: unknown dof {bad[0]!r}; expected {_DOFS}", self.path, no
                )
        elif key == "axis":
            self.root_axis = _axis_order(parts[1] if len(parts) > 1 else "XYZ", self.path, no)
        elif key == "orientation":
            self.root_orientation = _floats(parts[1:], 3, "root orientation", self.path, no)

    def bonedata(self, key: str, parts: list[str], text: str, no: int) -> None:
        path, current = self.path, self.current
        if key == "begin":
            self.current = {"line": no, "dof": [], "limits": [], "axis": ([0, 0, 0], "XYZ")}
        elif current is None:
            raise DataError(f"{parts[0]!r} outside a begin ... end block", path, no)
        elif key == "end":
            self.end_bone(current, no)
        elif key == "id":
            pass
        elif key == "name":
            current["name"] = parts[1]
        elif key == "direction":
            current["direction"] = _floats(parts[1:], 3, "direction", path, no)
        elif key == "length":
            current["length"] = _floats(parts[1:], 1, "length", path, no)[0]
        elif key == "axis":
            current["axis"] = (
                _floats(parts[1:4], 3, "axis", path, no),
                _axis_order(parts[4] if len(parts) > 4 else "XYZ", path, no),
            )
        elif key == "dof":
            dof = [p.lower() for p in parts[1:]]
            bad = [p for p in dof if p not in _DOFS]
            if bad:
                raise DataError(
                    f"bone {current['name']!r}: unsupported dof {bad[0]!r}; expected "
                    "rx, ry, rz (or tx, ty, tz)",
                    path,
                    no,
                )
            current["dof"] = dof
            self.pending_limits = len(dof)
        elif key == "limits" or key.startswith("("):
            body = text[len("limits") :] if key == "limits" else text
            nums = body.replace("(", " ").replace(")", " ").split()
            lo, hi = (float(v) for v in _check_limit(nums, path, no))
            current["limits"].append((lo, hi))
            self.pending_limits -= 1
        else:
            raise DataError(f"unknown bone keyword {parts[0]!r}", path, no)

    def end_bone(self, current: dict, no: int) -> None:
        for req in ("name", "direction", "length"):
            if req not in current:
                raise DataError(f"bone block without {req!r}", self.path, current["line"])
        if len(current["limits"]) != len(current["dof"]):
            raise DataError(
                f"bone {current['name']!r}: {len(current['dof'])} dof but "
                f"{len(current['limits'])} limits",
                self.path,
                no,
            )
        self.bones[current["name"]] = current
        self.current = None

    def hierarchy(self, key: str, parts: list[str], no: int) -> None:
        if key in ("begin", "end"):
            return
        if parts[0] != "root" and parts[0] not in self.bones:
            raise DataError(f"hierarchy: unknown bone {parts[0]!r}", self.path, no)
        for child in parts[1:]:
            if child not in self.bones:
                raise DataError(f"hierarchy: unknown bone {child!r}", self.path, no)
            if child in self.parent:
                raise DataError(
                    f"hierarchy: bone {child!r} has a second parent {parts[0]!r} (its first: "
                    f"{self.parent[child]!r}); a skeleton is a tree",
                    self.path,
                    no,
                )
            self.parent[child] = parts[0]
            self.children.setdefault(parts[0], []).append(child)

    def check_tree(self) -> None:
        """Every bone of ``:bonedata`` hangs below the root (no orphans, no loops)."""
        reached, todo = set(), ["root"]
        while todo:
            kids = self.children.get(todo.pop(), [])
            reached.update(kids)
            todo.extend(kids)
        for name, bone in self.bones.items():
            if name not in reached:
                raise DataError(
                    f"bone {name!r} is not below the root in ':hierarchy' (missing there, or in "
                    "a loop)",
                    self.path,
                    bone["line"],
                )


def _reversed_rotations(dof: list[str]) -> list[str]:
    """Channel order of ASF dofs: translations, then the rotations reversed (see the module)."""
    t = [d for d in dof if d.startswith("t")]
    r = [d for d in dof if d.startswith("r")]
    return t + r[::-1]


def read_asf(path: str | Path) -> Skeleton:
    """Read an ASF skeleton.

    Returns:
        Skeleton (see the module docstring for the conversion); ``limits`` in the ASF's angle unit
        (``angle_unit``), ``units`` and ``scale_to_metres`` from ``:units``, ``dof_order`` the
        AMC value order of each bone.

    Raises:
        DataError (file and line): unknown sections or keywords, bad numbers, fewer limits lines
        than dofs, an unknown angle unit or axis order, a bone in the hierarchy that was never
        defined, a bone not below the root (or with two parents), no hierarchy below the root.
    """
    path = Path(path)
    lines = _lines(path, "ASF")
    asf = _AsfParser(path)
    for no, raw in enumerate(lines, start=1):
        text = raw.split("#", 1)[0].strip()
        if text:
            asf.line(text, no)
    if asf.current is not None:
        raise DataError("truncated ASF: bone block without 'end'", path, asf.current["line"])
    if "root" not in asf.children:
        raise DataError("no ':hierarchy' below 'root'", path, len(lines))
    asf.check_tree()
    return _asf_skeleton(asf)


def _asf_skeleton(asf: _AsfParser) -> Skeleton:
    """The BVH-style skeleton of a parsed ASF: a joint at each bone's start, end sites at leaves."""
    bones, children, angle_unit = asf.bones, asf.children, asf.angle_unit
    names, parents, offsets, channels, pre, limits = [], [], [], [], [], []

    def joint(name: str, parent: int, offset, chs: list[str], frame, lim) -> None:
        names.append(name)
        parents.append(parent)
        offsets.append(offset)
        channels.append(chs)
        pre.append(frame)
        limits.append(lim)

    root_frame = _axis_frame(asf.root_orientation, asf.root_axis, angle_unit)
    joint("root", -1, [0.0, 0.0, 0.0], _reversed_rotations(asf.root_order), root_frame, None)
    index = {"root": 0}

    def add(bone: str, parent: str) -> None:
        b = bones[bone]
        pb = bones.get(parent)
        off = [0.0, 0.0, 0.0] if pb is None else list(np.asarray(pb["direction"]) * pb["length"])
        index[bone] = len(names)
        chs = _reversed_rotations(b["dof"])
        lim = dict(zip(b["dof"], b["limits"]))
        frame = _axis_frame(b["axis"][0], b["axis"][1], angle_unit)
        joint(bone, index[parent], off, chs, frame, [lim[c] for c in chs])
        kids = children.get(bone, [])
        for kid in kids:
            add(kid, bone)
        if not kids:
            end = list(np.asarray(b["direction"]) * b["length"])
            joint(f"{bone}_end", index[bone], end, [], None, None)

    for kid in children["root"]:
        add(kid, "root")
    length_unit = asf.length_unit
    return Skeleton(
        names,
        parents,
        np.array(offsets),
        channels,
        pre_rotations=pre,
        limits=limits,
        units=f"inches/{length_unit:g}" if length_unit != 1.0 else "inches",
        scale_to_metres=0.0254 / length_unit if length_unit > 0 else None,
        angle_unit=angle_unit,
        dof_order={"root": asf.root_order, **{b: v["dof"] for b, v in bones.items()}},
        source=str(asf.path),
    )


def _check_limit(nums: list[str], path: Path, line: int) -> list[str]:
    if len(nums) != 2:
        raise DataError(f"limits: expected '(lower upper)', got {' '.join(nums)!r}", path, line)
    for v in nums:
        try:
            float(v)
        except ValueError:
            raise DataError(f"limits: {v!r} is not a number", path, line) from None
    return nums


def _amc_bone_values(
    parts: list[str], dof_order: dict[str, list[str]], path: Path, no: int, frame: str = "?"
) -> tuple[list[str], list[float]]:
    """The dofs and values of an AMC ``bone v1 v2 ...`` line, checked against the skeleton."""
    bone, vals = parts[0], parts[1:]
    if bone not in dof_order:
        raise DataError(f"unknown bone {bone!r} (not in the ASF skeleton)", path, no)
    dofs = dof_order[bone]
    if len(vals) != len(dofs):
        raise DataError(
            f"bone {bone!r}: expected {len(dofs)} values ({' '.join(dofs)}), got {len(vals)}",
            path,
            no,
        )
    try:
        nums = [float(v) for v in vals]
    except ValueError:
        raise DataError(
            f"bone {bone!r}: non-numeric value in {' '.join(vals)!r}", path, no
        ) from None
    bad = [v for v, x in zip(vals, nums) if not np.isfinite(x)]
    if bad:
        raise DataError(
            f"frame {frame}, bone {bone!r}: value {bad[0]!r} is not finite; expected a number",
            path,
            no,
        )
    return dofs, nums


def read_amc(path: str | Path, skeleton: Skeleton, frame_time: float = CMU_FRAME_TIME) -> MocapClip:
    """Read an AMC motion for ``skeleton`` (from :func:`read_asf`).

    Every frame must give every bone that has dofs, with one value per dof (bones without dofs
    may be omitted). Values are reordered into the skeleton's channel order.

    Raises:
        DataError (file and line): an unknown bone, a wrong number of values for a bone's dofs, a
            non-numeric value, a frame that lacks bones (a truncated file), no frames.
    """
    path = Path(path)
    lines = _lines(path, "AMC")
    dof_order = skeleton.dof_order or {}
    if not dof_order:
        raise DataError("read_amc needs a skeleton from read_asf", path)
    angle_unit = skeleton.angle_unit
    # column of each (bone, dof) in the channel vector
    col = {
        key: k
        for k, key in enumerate(
            (name, ch) for name, chs in zip(skeleton.names, skeleton.channels) for ch in chs
        )
    }
    n_channels = len(col)
    needed = {b for b, d in dof_order.items() if d}
    frames: list[np.ndarray] = []
    seen: set[str] = set()
    frame_line, frame_no = 0, "?"
    current: np.ndarray | None = None

    def close(no: int) -> None:
        missing = sorted(needed - seen)
        if missing:
            raise DataError(
                f"frame {len(frames) + 1} (line {frame_line}) lacks bone(s) {missing[:5]}: "
                "truncated or incomplete AMC file",
                path,
                no,
            )
        frames.append(current)

    for no, raw in enumerate(lines, start=1):
        text = raw.strip()
        if not text or text.startswith("#"):
            continue
        if text.startswith(":"):
            if text.upper().startswith(":RADIANS"):
                angle_unit = "rad"
            continue
        parts = text.split()
        if len(parts) == 1 and parts[0].isdigit():
            if current is not None:
                close(no)
            current = np.zeros(n_channels)
            seen = set()
            frame_line, frame_no = no, parts[0]
            continue
        bone = parts[0]
        if current is None:
            raise DataError(f"expected a frame number before bone {bone!r}", path, no)
        dofs, nums = _amc_bone_values(parts, dof_order, path, no, frame_no)
        for d, v in zip(dofs, nums):
            current[col[(bone, d)]] = v
        seen.add(bone)
    if current is None:
        raise DataError("no frames in AMC file", path, len(lines))
    close(len(lines))
    return MocapClip(
        skeleton,
        np.stack(frames),
        float(frame_time),
        str(path),
        angle_unit,
        {"asf": skeleton.source},
    )
