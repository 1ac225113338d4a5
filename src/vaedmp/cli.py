"""The ``vaedmp`` command.

Each command group lives in a light ``cli`` module that only builds its argparse parser; heavy
imports (torch, lightning, mlflow, rerun) happen inside the command functions, so ``vaedmp --help``
and ``vaedmp <cmd> --help`` answer fast. A command function takes the parsed namespace and returns
an exit code. :class:`vaedmp.errors.VaedmpError` is printed as one line, exit code 2, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys

# (module with ``register(subparsers)``) in the order the help lists them
COMMAND_MODULES = (
    "vaedmp.data.cli",  # data list | show | fetch-cmu
    "vaedmp.train.cli",  # fit | validate | test | predict | quickstart
    "vaedmp.experiments.cli",  # experiment | generate | report
    "vaedmp.sweep.cli",  # sweep (run | status | dashboard)
    "vaedmp.viz.cli",  # record | view
)


def build_parser() -> argparse.ArgumentParser:
    from vaedmp import __version__

    parser = argparse.ArgumentParser(
        prog="vaedmp",
        description="Dynamic Movement Primitives in the latent space of time-dependent VAEs.",
    )
    parser.add_argument("--version", action="version", version=f"vaedmp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # the group is not part of this installation
                continue
            raise
        module.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    from vaedmp.errors import VaedmpError

    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        code = args.func(args)
    except VaedmpError as exc:
        print(f"vaedmp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"vaedmp {args.command}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:  # `vaedmp data show ... | head`: the reader went away
        import os

        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 0
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
