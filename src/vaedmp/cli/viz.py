"""``vaedmp record`` and ``vaedmp view``: write a comparison recording, open it in Rerun.

This module builds the parsers and holds the viewer's process handling; rerun, torch and mlflow
are imported inside the functions so that ``vaedmp --help`` answers fast.

- ``vaedmp record --run RUN_ID [--compare RUN_ID ...] [--tracking-uri URI] [--demos 0,3] -o f.rrd``
  loads the runs (``train.runs.load_run``), writes :func:`vaedmp.viz.compare.record_runs`'s
  recording (the first run's data is the ground truth), then checks it with ``rerun rrd verify``.
- ``vaedmp view FILE.rrd`` opens the desktop viewer (the ``rerun`` binary shipped with
  rerun-sdk, exec'd in place of this process); ``vaedmp view --web FILE.rrd [--port 9090]`` serves
  the web viewer on 127.0.0.1 from its own process group and stops the whole group on Ctrl-C or
  SIGTERM, so no viewer process outlives the command.
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

from vaedmp.errors import ConfigError


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``record`` and ``view`` commands to the ``vaedmp`` parser."""
    p = subparsers.add_parser(
        "record",
        help="write a Rerun recording comparing trained runs with the ground truth",
        description="Load the MLflow runs, run each model on the first run's demonstrations and "
        "write a .rrd recording (poses, latent trajectories, joint angles, per-step error) with a "
        "ready-to-compare blueprint.",
    )
    p.add_argument(
        "--run",
        required=True,
        metavar="RUN_ID",
        help="MLflow run id or models:/NAME/VERSION (its data is the ground truth)",
    )
    p.add_argument(
        "--compare",
        nargs="*",
        default=[],
        metavar="RUN",
        help="more runs (ids or models:/NAME/VERSION) to compare with the first",
    )
    p.add_argument(
        "--tracking-uri", default=None, help="MLflow tracking URI (default: the project's)"
    )
    p.add_argument(
        "--demos", default=None, metavar="I,J", help="demonstration indices to record (default all)"
    )
    p.add_argument(
        "--joints", default=None, metavar="NAME,NAME", help="joints shown in the time series"
    )
    p.add_argument(
        "-o", "--output", required=True, metavar="FILE.rrd", help="the recording to write"
    )
    p.add_argument("--no-verify", action="store_true", help="skip `rerun rrd verify` on the output")
    p.set_defaults(func=cmd_record)

    p = subparsers.add_parser(
        "view",
        help="open a .rrd recording in the Rerun viewer (desktop or web)",
        description="Open FILE.rrd in the desktop viewer, or with --web serve the web viewer on "
        "127.0.0.1 until Ctrl-C.",
    )
    p.add_argument("file", metavar="FILE.rrd", help="the recording")
    p.add_argument(
        "--web", action="store_true", help="serve the web viewer instead of the desktop app"
    )
    p.add_argument("--port", type=int, default=9090, help="web viewer HTTP port (default 9090)")
    p.add_argument(
        "--grpc-port",
        type=int,
        default=9876,
        help="the web viewer's data (gRPC) port (default 9876)",
    )
    p.set_defaults(func=cmd_view)


# ---------------------------------------------------------------------------------------------
# record


def _indices(text: str | None) -> list[int] | None:
    if text is None:
        return None
    try:
        out = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(
            "--demos", text, "comma-separated demonstration indices, e.g. 0,3,5"
        ) from None
    if not out:
        raise ConfigError("--demos", text, "at least one demonstration index")
    return out


def record(
    run_ids: Sequence[str],
    output: str | Path,
    *,
    tracking_uri: str | None = None,
    indices: Sequence[int] | None = None,
    joints: Sequence[str] | None = None,
    verify: bool = True,
) -> Path:
    """Write a comparison recording of MLflow runs; the first run's data is the ground truth.

    Checks ``output`` first (a ``.rrd`` name, not a folder, not below a file), so that a bad
    path costs no run loading; then loads each run, writes
    :func:`vaedmp.viz.compare.record_runs`'s recording and, with ``verify``, checks it with
    ``rerun rrd verify``.

    Returns:
        The recording's path.
    """
    from vaedmp.train.runs import load_run
    from vaedmp.viz.compare import record_runs
    from vaedmp.viz.rerun_io import check_rrd_path, verify_rrd

    if not run_ids:
        raise ConfigError("--run", None, "at least one MLflow run id")
    check_rrd_path(output, "--output")
    runs = [load_run(r, tracking_uri=tracking_uri) for r in run_ids]
    path = record_runs(runs, output, indices=indices, joints=joints, tracking_uri=tracking_uri)
    if verify:
        verify_rrd(path)
    return path


def cmd_record(args: argparse.Namespace) -> int:
    """Write (and verify) the comparison recording of ``--run`` and ``--compare``."""
    joints = (
        None if args.joints is None else [j.strip() for j in args.joints.split(",") if j.strip()]
    )
    path = record(
        [args.run, *args.compare],
        args.output,
        tracking_uri=args.tracking_uri,
        indices=_indices(args.demos),
        joints=joints,
        verify=not args.no_verify,
    )
    print(f"wrote {path}  (open it with: vaedmp view {path})")
    return 0


# ---------------------------------------------------------------------------------------------
# view


def _check_port(name: str, port: int) -> int:
    if not 1 <= int(port) <= 65535:
        raise ConfigError(name, port, "a TCP port in 1..65535")
    return int(port)


def start_web_viewer(path: str | Path, port: int = 9090, grpc_port: int = 9876) -> subprocess.Popen:
    """Start ``rerun --serve-web FILE`` bound to 127.0.0.1 in its own process group (session).

    Returns:
        The process; stop it with :func:`stop_process_group`.
    """
    from vaedmp.viz.rerun_io import check_rrd, rerun_binary

    path = check_rrd(path)
    cmd = [
        str(rerun_binary()),
        "--serve-web",
        str(path),
        "--bind",
        "127.0.0.1",
        "--web-viewer-port",
        str(_check_port("--port", port)),
        "--port",
        str(_check_port("--grpc-port", grpc_port)),
    ]
    return subprocess.Popen(cmd, start_new_session=True, stdin=subprocess.DEVNULL)


def stop_process_group(proc: subprocess.Popen, timeout: float = 5.0) -> None:
    """SIGTERM the process's whole group, SIGKILL it after ``timeout`` seconds, reap the leader."""
    try:
        pgid = os.getpgid(proc.pid)
    except ProcessLookupError:
        proc.wait()
        return
    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(pgid, sig)
        except ProcessLookupError:
            break
        try:
            proc.wait(timeout=timeout)
            # the leader is gone; make sure nothing else of its group lingers
            os.killpg(pgid, signal.SIGKILL)
        except ProcessLookupError:
            break
        except subprocess.TimeoutExpired:
            continue
        break
    proc.wait()


def serve_web(path: str | Path, port: int = 9090, grpc_port: int = 9876) -> int:
    """Serve the web viewer until the viewer exits, Ctrl-C or SIGTERM; then stop its group."""
    proc = start_web_viewer(path, port, grpc_port)

    def _terminate(signum, frame):  # SIGTERM -> the same clean path as Ctrl-C
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        print(
            f"serving {path} at http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc_port}%2Fproxy"
            f"  (viewer pid {proc.pid}; Ctrl-C to stop)",
            flush=True,
        )
        return proc.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        stop_process_group(proc)
        signal.signal(signal.SIGTERM, previous)


def cmd_view(args: argparse.Namespace) -> int:
    """Open the recording in the desktop viewer (exec) or serve the web viewer."""
    from vaedmp.viz.rerun_io import check_rrd, rerun_binary

    path = check_rrd(args.file)
    if args.web:
        return serve_web(path, args.port, args.grpc_port)
    exe = str(rerun_binary())
    sys.stdout.flush()
    os.execv(exe, [exe, str(path)])
    return 0  # not reached: execv replaces this process
