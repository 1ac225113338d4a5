"""Errors the platform raises for bad input.

Every error names *where* the problem is (a file, a line, a config key) and *what was expected*, so
the CLI can print it in one line and exit non-zero without a traceback.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any


class VaedmpError(Exception):
    """Base class of every error the CLI reports without a traceback."""


class DataError(VaedmpError):
    """Bad demonstration data: a malformed file, NaN values, wrong shapes, an unknown clip.

    Args:
        message: what is wrong and what was expected.
        path: the file the problem is in, if any.
        line: the 1-based line number in a text file, if known.
    """

    def __init__(self, message: str, path: str | Path | None = None, line: int | None = None):
        self.path = None if path is None else str(path)
        self.line = line
        self.message = message
        where = ""
        if self.path is not None:
            where = self.path if line is None else f"{self.path}:{line}"
            where += ": "
        super().__init__(where + message)


class ConfigError(VaedmpError):
    """A bad configuration value: names the key, the value and what was expected."""

    def __init__(self, key: str, value: object, expected: str):
        self.key = key
        self.value = value
        self.expected = expected
        super().__init__(f"config key {key!r} = {value!r}: expected {expected}")

    def __reduce__(self):
        """Pickle by the three arguments: a worker process's error reaches its parent whole.

        Exception's own pickling passes the one message back to ``__init__``, which takes three
        arguments: the parent of a process pool got a ``BrokenProcessPool`` traceback instead.
        """
        return (type(self), (self.key, self.value, self.expected))


def check_names(key: str, value: Any, example: str) -> list[str] | None:
    """``value`` as a list of names (None stays None), for ``clips``, ``labels`` and the like.

    A lone string is refused, not split into its characters.

    Raises:
        ConfigError: a string, or not a list of strings; ``example`` shows a valid value.
    """
    if value is None:
        return None
    if isinstance(value, (str, bytes)) or not isinstance(value, (list, tuple)):
        raise ConfigError(key, value, f"a list of names, e.g. {example}")
    if not all(isinstance(v, str) for v in value):
        raise ConfigError(key, value, f"a list of names (strings), e.g. {example}")
    return list(value)


def read_text(
    path: str | Path, what: str, *, errors: str = "strict", encoding: str | None = None
) -> str:
    """The text of a file, or a :class:`DataError` naming the file and what it should have been.

    Args:
        path: the file.
        what: what the file is, for the message ("BVH file", "DeepMimic clip", ...).
        errors: how undecodable bytes are handled (:func:`open`'s ``errors``).
        encoding: the text encoding (None: the platform default).

    Raises:
        DataError: the file cannot be read or decoded.
    """
    try:
        return Path(path).read_text(encoding=encoding, errors=errors)
    except OSError as exc:
        raise DataError(f"cannot read {what} ({exc.strerror})", path) from exc
    except UnicodeDecodeError as exc:
        raise DataError(
            f"cannot read {what}: not {encoding or 'text'} ({exc.reason})", path
        ) from exc


def file_in_the_way(path: str | Path) -> Path | None:
    """The existing file that stands where ``path`` or a folder above it must be; None if none.

    ``results.csv/run1``: ``results.csv``. Writing there would fail with ``NotADirectoryError``
    or ``FileExistsError`` after the work was done; commands check their outputs first.
    """
    path = Path(path).expanduser()
    return next((p for p in (path, *path.parents) if p.exists() and not p.is_dir()), None)


def check_output_file(path: str | Path, suffixes: tuple[str, ...], key: str | None = None) -> Path:
    """A file path that can be written, checked before any work so that a bad path costs nothing.

    Its suffix is among ``suffixes``, it is not a folder, and no folder above it is a file (an
    existing file at ``path`` itself is replaced).

    Raises:
        ConfigError: (``key`` given, the option that named the path) a suffix not in ``suffixes``.
        DataError: (naming the path) a suffix not in ``suffixes``, a folder, a file in the way.
    """
    path = Path(path)
    if path.suffix.lower() not in suffixes:
        if key is not None:
            raise ConfigError(key, str(path), "a file name ending in " + " or ".join(suffixes))
        shown = path.suffix or "(none)"
        raise DataError(f"unknown output format {shown!r}; expected one of {list(suffixes)}", path)
    if path.is_dir():
        raise DataError(
            f"it is a folder; expected the name of a {' or '.join(suffixes)} file to write", path
        )
    blocking = file_in_the_way(path.parent)
    if blocking is not None:
        raise DataError(f"cannot write below {blocking}: it is a file, not a folder", path)
    return path
