"""The one YAML reader of run configs and sweep files: typed scalars, errors with file and line.

PyYAML follows YAML 1.1, where a float needs a dot: ``lr: 1e-3`` would be the string ``"1e-3"``.
:class:`Loader` adds YAML 1.2's scientific notation without a dot (``1e-3``, ``5E+2``) to the
float resolver, so unquoted numbers are numbers while a quoted scalar (``"1e3"``) stays a string;
no value is converted after loading.

Errors name the file and the 1-based line: :func:`read_yaml` for unreadable files and invalid
YAML, :func:`line_of` for the line of a dotted key (``sampler.name``) whose value was rejected.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import yaml

from vaedmp.errors import DataError, read_text

#: YAML 1.2 floats in scientific notation that YAML 1.1 misses: no dot, or no exponent sign.
_SCIENTIFIC = re.compile(r"^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$")


class Loader(yaml.SafeLoader):
    """``yaml.SafeLoader`` reading ``1e-3`` as a float and refusing a key written twice.

    Unquoted ``1e-3`` and ``5E+2`` are floats (YAML 1.2). PyYAML keeps the last of two equal keys without a word: a second ``trainer:`` section would
    silently replace the first, and the line reported for a bad value would be the first one's.
    Keys merged in with ``<<:`` may be overridden, as YAML means them to be.
    """

    yaml_implicit_resolvers = {
        key: list(value) for key, value in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }

    def construct_mapping(self, node, deep=False):
        """The mapping of ``node``; a ConstructorError at the second of two equal keys."""
        if isinstance(node, yaml.MappingNode):
            first: dict[Any, int] = {}
            for key_node, _ in node.value:
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                if not isinstance(key, (str, int, float, bool)) and key is not None:
                    continue  # a complex key: left to PyYAML
                if key in first:
                    raise yaml.constructor.ConstructorError(
                        None,
                        None,
                        f"key {key!r} is written twice in one mapping (first at line "
                        f"{first[key]}); write it once",
                        key_node.start_mark,
                    )
                first[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


Loader.add_implicit_resolver("tag:yaml.org,2002:float", _SCIENTIFIC, list("-+0123456789."))


def loads(text: str) -> Any:
    """Parse YAML text with :class:`Loader` (raises ``yaml.YAMLError``)."""
    return yaml.load(text, Loader=Loader)  # a SafeLoader: builds plain Python values only


def read_yaml(path: str | Path, what: str = "config file") -> tuple[dict[str, Any], str]:
    """Read a YAML mapping from a file.

    Args:
        path: the file.
        what: what the file is, for the messages ("config file", "sweep file").

    Returns:
        (the mapping, empty for an empty file; the file's text, for :func:`line_of`).

    Raises:
        DataError: an unreadable file, invalid YAML (with the line) or a document that is not a
            mapping (line 1).
    """
    path = Path(path)
    text = read_text(path, f"the {what}")
    try:
        raw = loads(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        problem = getattr(exc, "problem", None) or str(exc)
        raise DataError(f"invalid YAML: {problem}", path, line) from exc
    if raw is None:
        return {}, text
    if not isinstance(raw, dict):
        raise DataError(f"a {what} must be a YAML mapping, got {type(raw).__name__}", path, 1)
    return raw, text


def line_of(text: str, dotted: str) -> int | None:
    """The 1-based line of a dotted key in YAML text, None where it is not found.

    Follows the indentation of block mappings (``space.data.l_sub.high``: the ``high:`` line
    under ``data.l_sub:`` under ``space:``); a key inside a flow mapping gives the flow
    mapping's line, a key that is not written gives the line of its deepest written parent.
    """
    parts = str(dotted).split(".")
    lines = text.splitlines()
    start, indent, found, k = 0, -1, None, 0
    while k < len(parts):
        hit = _next_key(lines, start, indent, parts, k)
        if hit is None:
            return found
        i, indent, k = hit
        start, found = i + 1, i + 1
    return found


def _next_key(
    lines: list[str], start: int, indent: int, parts: list[str], k: int
) -> tuple[int, int, int] | None:
    """(line index, indentation, parts used) of the next key ``parts[k:j]`` in the block."""
    for i in range(start, len(lines)):
        line = lines[i]
        stripped = line.lstrip()
        if not stripped or stripped.startswith("#"):
            continue
        ind = len(line) - len(stripped)
        if ind <= indent:
            return None  # left the block of the previous key
        for j in range(len(parts), k, -1):  # longest dotted name first: "data.l_sub:"
            if stripped.startswith(".".join(parts[k:j]) + ":"):
                return i, ind, j
    return None
