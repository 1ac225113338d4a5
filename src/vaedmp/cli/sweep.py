"""``vaedmp sweep``: run a sweep file, show a study's status, start optuna-dashboard.

Forms::

    vaedmp sweep sweeps/humanoid.yaml [--n-trials N] [--storage URL] [--workers K] [--timeout S]
                                      [--ensemble K]
    vaedmp sweep status STUDY [--storage URL] [--json]
    vaedmp sweep dashboard [--storage URL] [--port 8081] [--host 127.0.0.1]
    vaedmp sweep proxy --storage postgresql://... [--host 127.0.0.1] [--port 13000]

``sweep FILE`` and ``sweep status`` share one argparse entry: the first word picks the form
(``run FILE`` is accepted too). Only argparse (and :mod:`vaedmp.cli.flags`, which imports no
more) is imported at module level; the command functions import Optuna, MLflow and torch when
they run.
"""

from __future__ import annotations

import argparse

from vaedmp.cli.flags import add_out_dir

FORMS = ("run", "status", "dashboard", "proxy")
STORAGE_HELP = (
    "sqlite:///optuna.db (default), journal:///path.log (or a path ending in .log) for parallel "
    "workers, postgresql://user:pass@host/db for several machines, grpc://HOST:PORT for many "
    "workers through `vaedmp sweep proxy`"
)
DESCRIPTION = """Hyperparameter sweeps with Optuna, tracked as nested MLflow runs.

Running the same FILE command again continues the same study up to its trial budget; a worker
on another machine joins with the same command and --storage URL."""
FORM_TITLES = {
    "run": "run or continue a sweep file (vaedmp sweep FILE, or vaedmp sweep run FILE)",
    "status": "a study's trials, states, best params and value (vaedmp sweep status STUDY)",
    "dashboard": "optuna-dashboard on the storage (vaedmp sweep dashboard)",
    "proxy": "Optuna's gRPC storage proxy for many workers (vaedmp sweep proxy)",
}


def _run_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Run (or continue) a sweep file.")
    p.add_argument("file", metavar="FILE", help="a sweep file, e.g. sweeps/humanoid.yaml")
    p.add_argument(
        "--n-trials", type=int, default=None, metavar="N", help="total trial budget of the study"
    )
    p.add_argument(
        "--storage",
        default=None,
        metavar="URL",
        help=STORAGE_HELP.replace("(default)", "(default: the file's storage, else this one)"),
    )
    p.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="K",
        help="local worker processes (1 thread each)",
    )
    p.add_argument(
        "--ensemble",
        type=int,
        default=None,
        metavar="K",
        help="each worker trains K trials at a time, as one batched model where their shapes "
        "agree (they differ only in lr, annealing, loss weights, VAE-DMP's alpha and the like)",
    )
    p.add_argument(
        "--timeout",
        type=float,
        default=None,
        metavar="S",
        help="seconds; no trial starts after that",
    )
    p.add_argument(
        "--tracking-uri",
        default=None,
        metavar="URI",
        help="MLflow tracking URI (default: the file's tracking_uri or base.tracking.uri, else "
        "$MLFLOW_TRACKING_URI, else sqlite:///./mlflow.db)",
    )
    add_out_dir(p, "outputs", "checkpoint folder of the trials")  # refuses a file
    p.add_argument(
        "--threads", type=int, default=1, metavar="N", help="torch threads per worker (default 1)"
    )
    p.add_argument(
        "--seed-offset",
        default="0",
        metavar="N|auto",
        help="added to the sampler seed of this command's workers; 'auto': from host and pid "
        "(for workers joining from other machines or containers)",
    )
    return p


def _status_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Trials, states, best params and value.")
    p.add_argument("study", metavar="STUDY", help="the study name (the sweep file's `study:`)")
    p.add_argument("--storage", default=None, metavar="URL", help=STORAGE_HELP)
    p.add_argument("--json", action="store_true", help="print JSON instead of a table")
    return p


def _dashboard_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog=prog, description="Start optuna-dashboard on the storage.")
    p.add_argument("--storage", default=None, metavar="URL", help=STORAGE_HELP)
    p.add_argument("--port", type=int, default=8081, help="HTTP port (default 8081)")
    p.add_argument(
        "--host", default="127.0.0.1", metavar="ADDR", help="bind address (default 127.0.0.1)"
    )
    return p


def _proxy_parser(prog: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog=prog,
        description="Run Optuna's gRPC storage proxy in front of one database: workers use "
        "--storage grpc://HOST:PORT and hold no database connection; the proxy fails (and "
        "retries) the trials of workers whose heartbeat stopped. SIGTERM or Ctrl-C stops it.",
    )
    p.add_argument(
        "--storage",
        default=None,
        metavar="URL",
        help="the database: postgresql://user@host/db (or sqlite:///optuna.db on one machine)",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        metavar="ADDR",
        help="bind address (default 127.0.0.1; a private network address for other machines)",
    )
    p.add_argument("--port", type=int, default=13000, help="gRPC port (default 13000)")
    p.add_argument(
        "--threads",
        type=int,
        default=10,
        metavar="N",
        help="gRPC threads; at most N + 1 database connections (default 10)",
    )
    p.add_argument(
        "--grace",
        type=int,
        default=30,
        metavar="S",
        help="seconds without a heartbeat after which a worker's trial is failed (default 30)",
    )
    p.add_argument(
        "--max-retry",
        type=int,
        default=1,
        metavar="N",
        help="retries of a trial whose worker died (default 1)",
    )
    return p


def form_parsers() -> dict[str, argparse.ArgumentParser]:
    """The parser of each form (``run``, ``status``, ``dashboard``, ``proxy``), with its ``prog``."""
    return {
        "run": _run_parser("vaedmp sweep"),
        "status": _status_parser("vaedmp sweep status"),
        "dashboard": _dashboard_parser("vaedmp sweep dashboard"),
        "proxy": _proxy_parser("vaedmp sweep proxy"),
    }


def sweep_help(forms: dict[str, argparse.ArgumentParser]) -> str:
    """The help of ``vaedmp sweep``: every form's usage, then each form's arguments."""
    usages = [f.format_usage().strip().removeprefix("usage: ") for f in forms.values()]
    lines = ["usage: " + usages[0], *("       " + u for u in usages[1:]), "", DESCRIPTION]
    for form, parser in forms.items():
        fmt = parser._get_formatter()  # argparse's own formatter: the same layout as --help
        fmt.start_section(FORM_TITLES[form])
        fmt.add_arguments([a for a in parser._actions if not isinstance(a, argparse._HelpAction)])
        fmt.end_section()
        lines += ["", fmt.format_help().rstrip()]
    lines += ["", "vaedmp sweep FORM --help shows one form's help."]
    return "\n".join(lines) + "\n"


class SweepParser(argparse.ArgumentParser):
    """The ``sweep`` entry: its help lists the forms and the options of each."""

    def format_help(self) -> str:
        """The forms' usage and arguments (see :func:`sweep_help`)."""
        return sweep_help(self._defaults["_forms"])


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``sweep`` command to the ``vaedmp`` parser."""
    p = subparsers.add_parser(
        "sweep",
        help="Optuna sweeps: run a sweep file | status STUDY | dashboard | proxy",
        description=DESCRIPTION,
        formatter_class=argparse.RawDescriptionHelpFormatter,
        add_help=False,
    )
    p.add_argument("-h", "--help", action="store_true", help="show this help (or a form's help)")
    p.add_argument("target", nargs="?", help="a sweep FILE, or 'status' / 'dashboard' / 'proxy'")
    p.add_argument("rest", nargs=argparse.REMAINDER, help="the form's arguments")
    p.__class__ = SweepParser  # its --help lists every form's options (see sweep_help)
    p.set_defaults(func=main, _parser=p, _forms=form_parsers())


def parse(args: argparse.Namespace) -> tuple[str, argparse.Namespace]:
    """(form, namespace of that form) from the ``sweep`` entry's namespace."""
    target, rest = args.target, list(args.rest or [])
    if target is None:
        args._parser.print_help()
        raise SystemExit(0 if args.help else 2)
    if target in ("status", "dashboard", "proxy"):
        form, argv = target, rest
    elif target == "run":
        form, argv = "run", rest
    else:
        form, argv = "run", [target, *rest]
    if args.help:
        argv = [*argv, "--help"]
    return form, args._forms[form].parse_args(argv)


def main(args: argparse.Namespace) -> int:
    """Run the form of ``sweep`` that the first word picks."""
    form, ns = parse(args)
    if form == "status":
        return cmd_status(ns)
    if form == "dashboard":
        return cmd_dashboard(ns)
    if form == "proxy":
        return cmd_proxy(ns)
    return cmd_run(ns)


def cmd_run(ns: argparse.Namespace) -> int:
    """Run (or continue) a sweep file; exit code 1 when no trial completed."""
    from vaedmp.errors import ConfigError
    from vaedmp.sweep.objective import check_trial_configs
    from vaedmp.sweep.runner import auto_seed_offset, run_sweep
    from vaedmp.sweep.spec import load_spec, located

    if ns.seed_offset == "auto":
        offset = auto_seed_offset()
    elif ns.seed_offset.lstrip("-").isdigit():
        offset = int(ns.seed_offset)
    else:
        raise ConfigError("--seed-offset", ns.seed_offset, "an integer or 'auto'")
    if ns.threads < 1:
        raise ConfigError("--threads", ns.threads, "an integer >= 1 (torch threads per worker)")
    spec = load_spec(ns.file, check=check_trial_configs)
    try:
        result = run_sweep(
            spec,
            storage=ns.storage,
            n_trials=ns.n_trials,
            workers=ns.workers,
            timeout=ns.timeout,
            tracking_uri=ns.tracking_uri,
            threads=ns.threads,
            out_dir=ns.out_dir,
            seed_offset=offset,
            ensemble=ns.ensemble,
        )
    except ConfigError as exc:  # found with the study open: at its line in the file
        options = (
            "storage",
            "tracking_uri",
            "n_trials",
            "workers",
            "timeout",
            "threads",
            "ensemble",
        )
        given = [k for k in options if getattr(ns, k) is not None]
        raise located(exc, ns.file, given) from exc
    return 0 if result.best_numbers else 1


def cmd_status(ns: argparse.Namespace) -> int:
    """Print a study's trials, states and best trial (a table or JSON)."""
    import json

    from vaedmp.sweep.status import format_status, study_status

    status = study_status(ns.storage, ns.study)
    print(json.dumps(status, indent=1, default=str) if ns.json else format_status(status))
    return 0


def cmd_dashboard(ns: argparse.Namespace) -> int:
    """Start optuna-dashboard on the storage and wait for it (Ctrl-C stops it)."""
    from vaedmp.errors import ConfigError
    from vaedmp.sweep.status import start_dashboard
    from vaedmp.sweep.storage import make_storage, parse_storage

    kind = parse_storage(ns.storage).kind
    if kind == "grpc":  # optuna-dashboard reads a database or journal file itself
        raise ConfigError("--storage", ns.storage, "the database URL the proxy serves, not grpc://")
    if kind == "postgresql":  # optuna-dashboard needs Optuna's tables:
        make_storage(ns.storage)  # made here, retried while workers starting now make them too
    proc = start_dashboard(ns.storage, port=ns.port, host=ns.host)
    print(f"optuna-dashboard on http://{ns.host}:{ns.port}/ (Ctrl-C stops it)", flush=True)
    try:
        return proc.wait()
    except KeyboardInterrupt:
        proc.terminate()
        proc.wait(10)
        return 0


def cmd_proxy(ns: argparse.Namespace) -> int:
    """Run the gRPC storage proxy until SIGTERM or SIGINT; exit code 0 after a clean stop."""
    import signal
    import threading

    from vaedmp.sweep.storage import load_proxy

    serve = load_proxy().serve
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        return serve(
            ns.storage,
            host=ns.host,
            port=ns.port,
            threads=ns.threads,
            grace=ns.grace,
            max_retry=ns.max_retry,
            ready=lambda line: print(f"{line} (SIGTERM or Ctrl-C stops it)", flush=True),
            stop=stop,
        )
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
