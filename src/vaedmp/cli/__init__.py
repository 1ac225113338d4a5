"""The ``vaedmp`` command: the top layer, above every library layer.

Each command group lives in a light module of this package that builds its argparse parser;
heavy imports (torch, lightning, mlflow, rerun) happen inside the command functions, so
``vaedmp --help`` and ``vaedmp <cmd> --help`` answer fast. A command function parses, calls the
plain functions of the layers below and prints; it returns an exit code.
:class:`vaedmp.errors.VaedmpError` is printed as one line, exit code 2, no traceback. Progress
lines of the library go to the ``vaedmp`` logger, which :func:`main` shows on stderr. While a
command runs, :func:`vaedmp.progress.quiet_output` keeps Lightning's banners, MLflow's database
set-up lines, artifact download bars and known-harmless warnings off stderr (other log records
and warnings still show).
"""

from __future__ import annotations

import argparse
import logging
import sys

LOGGER_NAME = "vaedmp"


def build_parser() -> argparse.ArgumentParser:
    """The ``vaedmp`` parser with every command group, in the order the help lists them."""
    from vaedmp import __version__
    from vaedmp.cli import data, experiments, sweep, train, viz

    parser = argparse.ArgumentParser(
        prog="vaedmp",
        description="Dynamic Movement Primitives in the latent space of time-dependent VAEs.",
    )
    parser.add_argument("--version", action="version", version=f"vaedmp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    data.register(sub)  # data list | show | fetch-cmu
    train.register(sub)  # fit | validate | test | predict | quickstart
    experiments.register(sub)  # experiment | generate | report
    sweep.register(sub)  # sweep (run | status | dashboard)
    viz.register(sub)  # record | view
    return parser


class _StderrHandler(logging.StreamHandler):
    """A handler that writes to whatever ``sys.stderr`` is at the time of each record."""

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property
    def stream(self):
        """The current ``sys.stderr`` (pytest's capture, a redirected stream)."""
        return sys.stderr

    @stream.setter
    def stream(self, value) -> None:
        pass


def show_progress_lines() -> None:
    """Show the ``vaedmp`` logger's INFO lines on stderr as plain messages (once a process)."""
    logger = logging.getLogger(LOGGER_NAME)
    if any(isinstance(h, _StderrHandler) for h in logger.handlers):
        return
    handler = _StderrHandler()
    handler.setLevel(logging.INFO)
    handler.setFormatter(logging.Formatter("%(message)s"))
    logger.addHandler(handler)
    if logger.level == logging.NOTSET:
        logger.setLevel(logging.INFO)


#: options whose value is a list of numbers that may start with a minus sign
NUMBER_LIST_OPTIONS = ("--goal",)


def attach_negative_values(argv: list[str]) -> list[str]:
    """``--goal -0.3,1.1`` -> ``--goal=-0.3,1.1``.

    argparse reads a token that starts with ``-`` as an option unless it is one plain negative
    number, so a comma-separated list of numbers starting with a negative one would be refused
    ("expected one argument"); a KR5 goal often starts with a negative q1.
    """
    out: list[str] = []
    i = 0
    while i < len(argv):
        a = argv[i]
        nxt = argv[i + 1] if i + 1 < len(argv) else ""
        if a in NUMBER_LIST_OPTIONS and len(nxt) > 1 and nxt[0] == "-" and nxt[1] in "0123456789.":
            out.append(f"{a}={nxt}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the ``vaedmp`` command on ``argv`` (default ``sys.argv[1:]``); the exit code."""
    from vaedmp.errors import VaedmpError
    from vaedmp.progress import quiet_output

    parser = build_parser()
    args = parser.parse_args(attach_negative_values(sys.argv[1:] if argv is None else argv))
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    show_progress_lines()
    try:
        with quiet_output():
            code = args.func(args)
    except VaedmpError as exc:
        print(f"vaedmp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vaedmp {args.command}: interrupted", file=sys.stderr)
        return 130
    except SystemExit as exc:  # Lightning's on a SIGTERM is a SystemExit without a code: 0
        if type(exc).__name__ != "SIGTERMException":
            raise
        print(f"vaedmp {args.command}: terminated (SIGTERM)", file=sys.stderr)
        return 143
    except BrokenPipeError:  # `vaedmp data show ... | head`: the reader went away
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(code or 0)
