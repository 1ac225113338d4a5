"""One flag vocabulary for every command, and the old spellings kept for one release.

Every command writes a file with ``-o/--output`` and a folder with ``--out-dir``. An old spelling
(``--out``, ``--dest``, ``data show``'s ``-o/--option``) is a hidden alias of the new flag: same
``dest``, no line in the help, and one deprecation line on stderr when a command line uses it.
Only argparse and sys are imported, so ``vaedmp --help`` stays fast.
"""

from __future__ import annotations

import argparse
import sys

WARNED = "_deprecated_flags_warned"


class DeprecatedAlias(argparse.Action):
    """An old spelling of ``new``: stores (or appends) like it and says once that it is deprecated.

    Args:
        option_strings: the old spellings, e.g. ``["--out"]``.
        dest: the new flag's destination.
        new: the new spelling named in the deprecation line, e.g. ``"--out-dir"``.
        append: append the value to a list (an alias of an ``action="append"`` flag).
        **kwargs: the rest of argparse's keywords (``metavar``, ``type``).
    """

    def __init__(self, option_strings, dest, *, new: str, append: bool = False, **kwargs):
        kwargs.setdefault("default", argparse.SUPPRESS)  # the new flag's default stays
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)
        self.new = new
        self.append = append

    def __call__(self, parser, namespace, values, option_string=None):
        """Store the value under the new flag's dest; print the deprecation line once a flag."""
        warned = getattr(namespace, WARNED, set())
        if option_string not in warned:
            print(
                f"{parser.prog}: warning: {option_string} is deprecated and goes in the next "
                f"release; use {self.new}",
                file=sys.stderr,
            )
            warned.add(option_string)
            setattr(namespace, WARNED, warned)
        if self.append:
            items = list(getattr(namespace, self.dest, None) or [])
            items.append(values)
            values = items
        setattr(namespace, self.dest, values)


def add_deprecated(
    parser: argparse.ArgumentParser,
    *old: str,
    new: str,
    dest: str,
    append: bool = False,
    **kwargs,
) -> None:
    """Add ``old`` as hidden, deprecated spellings of the flag ``new`` (which stores to ``dest``).

    Call it after adding the new flag, so that the new flag's default is the one that holds.
    ``kwargs`` go to argparse (the new flag's ``type``, so that both spellings are checked alike).
    """
    parser.add_argument(*old, dest=dest, action=DeprecatedAlias, new=new, append=append, **kwargs)


def folder(value: str) -> str:
    """An ``--out-dir`` value: a folder, or a path where one can be made (checked before any work).

    Refused: an existing file, or a path below one (``results.csv/run1``); otherwise the command
    would train first and fail with a traceback when it writes.
    """
    from pathlib import Path

    from vaedmp.errors import file_in_the_way

    blocking = file_in_the_way(value)
    if blocking is not None:
        what = (
            "is a file"
            if blocking == Path(value).expanduser()
            else f"lies under the file {blocking}"
        )
        raise argparse.ArgumentTypeError(f"{value!r} {what}; expected a folder")
    return value


def add_out_dir(
    parser: argparse.ArgumentParser,
    default: str | None,
    help: str,
    *,
    old: tuple[str, ...] = (),
) -> None:
    """Add ``--out-dir DIR`` (dest ``out_dir``, checked by :func:`folder`) and its old spellings."""
    parser.add_argument("--out-dir", default=default, metavar="DIR", help=help, type=folder)
    if old:
        add_deprecated(parser, *old, new="--out-dir", dest="out_dir", type=folder)


def add_run(parser: argparse.ArgumentParser, what: str = "") -> None:
    """Add the required ``--run RUN`` (an MLflow run id or ``models:/NAME/VERSION``).

    Args:
        parser: the command's parser.
        what: what the run is, for the help text (e.g. "of the trained model").
    """
    parser.add_argument(
        "--run",
        required=True,
        metavar="RUN",
        help=f"MLflow run id{' ' + what if what else ''}, or a registered model models:/NAME/VERSION",
    )
