"""BVH reader: the hierarchy comes from the file (any joint names, any channel order per joint).

Handles ``ROOT``/``JOINT``/``End Site`` blocks (end sites become joints ``<parent>_end`` without
channels), 6-channel roots and 3-channel joints (any subset of ``X/Y/Zposition`` and
``X/Y/Zrotation`` in any order), braces on their own lines or not. Every error names the file and
the line.

Shapes: F frames, C channels, J joints.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from vaedmp.data.mocap import MocapClip, Skeleton, channel_kind
from vaedmp.errors import DataError, read_text


class _Tokens:
    """Whitespace tokens of the HIERARCHY section with their 1-based line numbers."""

    def __init__(self, lines: list[str], path: Path):
        self.path = path
        self.items: list[tuple[str, int]] = []
        self.end_line = len(lines)
        for i, line in enumerate(lines, start=1):
            if line.strip().upper().startswith("MOTION"):
                self.end_line = i
                self.items.append(("MOTION", i))
                break
            for tok in line.replace("{", " { ").replace("}", " } ").split():
                self.items.append((tok, i))
        self.pos = 0

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.items):
            raise DataError(f"unexpected end of file: expected {what}", self.path, self.end_line)
        tok = self.items[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok.upper() != word.upper():
            raise DataError(f"expected {word!r}, got {tok!r}", self.path, line)
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        try:
            return float(tok)
        except ValueError:
            raise DataError(f"expected a number ({what}), got {tok!r}", self.path, line) from None


def _read_channels(toks: _Tokens, name: str, line: int, path: Path) -> list[str]:
    """The channel names after ``CHANNELS`` in joint ``name`` (a count, then the names)."""
    n = toks.number(f"channel count of {name}")
    if n != int(n) or n < 0:
        raise DataError(f"bad channel count {n}", path, line)
    out = []
    for _ in range(int(n)):
        ch, ch_line = toks.next(f"channel name of {name}")
        if channel_kind(ch) is None or ch.lower()[1:] not in ("position", "rotation"):
            raise DataError(
                f"unknown channel {ch!r} in joint {name!r}; expected Xposition, "
                "Yposition, Zposition, Xrotation, Yrotation or Zrotation",
                path,
                ch_line,
            )
        out.append(ch)
    return out


def read_bvh(path: str | Path) -> MocapClip:
    """Read a BVH file.

    Returns:
        MocapClip with the file's skeleton (offsets in file units), frames (F, C) as in the file
        (angles in degrees), frame_time in seconds.

    Raises:
        DataError: naming the file and line, for unbalanced braces, unknown channel names, a
            non-numeric token, a frame line with the wrong number of values, fewer frames than
            ``Frames:`` announces.
    """
    path = Path(path)
    lines = read_text(path, "BVH file", errors="replace").splitlines()
    toks = _Tokens(lines, path)
    toks.expect("HIERARCHY")
    names: list[str] = []
    parents: list[int] = []
    offsets: list[list[float]] = []
    channels: list[list[str]] = []

    def joint(parent: int, keyword_line: int, end_site: bool, name: str) -> None:
        line = toks.expect("{")
        index = len(names)
        names.append(name)
        parents.append(parent)
        channels.append([])
        tok, line = toks.next("OFFSET")
        if tok.upper() != "OFFSET":
            raise DataError(f"expected OFFSET in joint {name!r}, got {tok!r}", path, line)
        offsets.append([toks.number(f"OFFSET of {name}") for _ in range(3)])
        while True:
            tok, line = toks.next(f"'}}' closing joint {name!r} opened on line {keyword_line}")
            key = tok.upper()
            if key == "}":
                return
            if key == "MOTION":
                raise DataError(
                    f"unbalanced braces: joint {name!r} (line {keyword_line}) not closed before "
                    "MOTION",
                    path,
                    line,
                )
            if key == "CHANNELS" and not end_site:
                channels[index].extend(_read_channels(toks, name, line, path))
            elif key == "JOINT" and not end_site:
                child, _ = toks.next("joint name")
                joint(index, line, False, child)
            elif key == "END":
                toks.expect("Site")
                joint(index, line, True, f"{name}_end")
            else:
                raise DataError(
                    f"unexpected {tok!r} in joint {name!r}; expected CHANNELS, JOINT, End Site "
                    "or '}'",
                    path,
                    line,
                )

    line = toks.expect("ROOT")
    root_name, _ = toks.next("root name")
    joint(-1, line, False, root_name)
    tok, line = toks.next("MOTION")
    if tok.upper() == "}":
        raise DataError("unbalanced braces: '}' after the root joint was closed", path, line)
    if tok.upper() == "ROOT":
        raise DataError("more than one ROOT is not supported", path, line)
    if tok.upper() != "MOTION":
        raise DataError(f"expected MOTION after the hierarchy, got {tok!r}", path, line)
    skeleton = Skeleton(names, parents, np.array(offsets), channels)
    frames, frame_time = _read_motion(lines, line, len(skeleton.channel_names), path)
    return MocapClip(skeleton, frames, frame_time, str(path), "deg")


def _header(lines: list[str], i: int, key: str, path: Path) -> tuple[str, int]:
    while i < len(lines) and not lines[i].strip():
        i += 1
    if i >= len(lines):
        raise DataError(f"truncated MOTION section: expected '{key}'", path, len(lines))
    text = lines[i].strip()
    if not text.lower().startswith(key.lower()):
        raise DataError(f"expected '{key} ...', got {text[:40]!r}", path, i + 1)
    return text[len(key) :].strip(), i + 1


def _read_motion(
    lines: list[str], motion_line: int, n_channels: int, path: Path
) -> tuple[np.ndarray, float]:
    value, frames_line = _header(lines, motion_line, "Frames:", path)
    try:
        n_frames = int(value)
    except ValueError:
        raise DataError(f"Frames: expected an integer, got {value!r}", path, frames_line) from None
    value, i = _header(lines, frames_line, "Frame Time:", path)
    try:
        frame_time = float(value)
    except ValueError:
        raise DataError(f"Frame Time: expected seconds, got {value!r}", path, i) from None
    if not frame_time > 0:
        raise DataError(f"Frame Time must be > 0 s, got {frame_time}", path, i)
    if n_frames < 0:
        raise DataError(f"'Frames: {n_frames}': expected a count >= 0", path, frames_line)
    rows = [(j + 1, parts) for j in range(i, len(lines)) if (parts := lines[j].split())]
    if len(rows) > n_frames:
        raise DataError(f"more frame lines than 'Frames: {n_frames}'", path, rows[n_frames][0])
    if len(rows) < n_frames:  # checked before anything the size of n_frames is allocated
        raise DataError(
            f"truncated MOTION section: 'Frames: {n_frames}' (line {frames_line}) but only "
            f"{len(rows)} frame lines",
            path,
            len(lines),
        )
    frames = np.empty((n_frames, n_channels))
    for k, (no, parts) in enumerate(rows):
        frames[k] = _frame_values(parts, k, n_channels, path, no)
    return frames, frame_time


def _frame_values(parts: list[str], k: int, n_channels: int, path: Path, no: int) -> list[float]:
    """The values of frame ``k`` (0-based) on line ``no``: one finite number per channel."""
    if len(parts) != n_channels:
        raise DataError(
            f"frame {k}: expected {n_channels} values (one per channel), got {len(parts)}",
            path,
            no,
        )
    try:
        values = [float(v) for v in parts]
    except ValueError:
        bad = next(v for v in parts if not _is_float(v))
        raise DataError(f"frame {k}: non-numeric value {bad!r}", path, no) from None
    bad_col = next((c for c, v in enumerate(values) if not np.isfinite(v)), None)
    if bad_col is not None:
        raise DataError(
            f"frame {k}: value {parts[bad_col]!r} in column {bad_col + 1} is not finite; "
            "expected a number",
            path,
            no,
        )
    return values


def _is_float(v: str) -> bool:
    try:
        float(v)
    except ValueError:
        return False
    return True
