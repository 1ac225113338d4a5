"""One process per run: an exclusive lock on a run's checkpoint folder while it trains.

MLflow shows a run that is still training as RUNNING, and so too a run whose process died;
only the second may be resumed. Two processes training one run would both write its
``last.ckpt`` and log its metrics at the same steps. :func:`vaedmp.train.api.train` therefore
holds ``<checkpoint_dir>/run.lock`` (:func:`hold`) from before it touches the run until the
run has ended, and a second ``train(resume=RUN)`` meanwhile is refused with the holder's pid,
host and start, before anything of the run changes.

The lock is ``fcntl.flock``: the kernel releases it when the process ends, however it ends
(``kill -9`` included), so a crashed run can be resumed at once. The file stays (removing it
would let two processes lock two different files). On a file system without ``flock``
support the run trains unlocked, as before this lock existed.
"""

from __future__ import annotations

import errno
import os
import socket
import time
from pathlib import Path

from vaedmp.errors import VaedmpError

LOCK_NAME = "run.lock"


class RunBusyError(VaedmpError):
    """The run is being trained by another process (which holds its lock)."""


class RunLock:
    """A held run lock; :meth:`release` (or the end of the process) frees it."""

    def __init__(self, fd: int | None, path: Path):
        self._fd, self.path = fd, path

    def release(self) -> None:
        """Free the lock (closing the descriptor releases the ``flock``); idempotent."""
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def hold(checkpoint_dir: Path, run_id: str) -> RunLock:
    """Take the lock of the run whose checkpoints go to ``checkpoint_dir``.

    Raises:
        RunBusyError: another process holds it (the message names it and the lock file).
        VaedmpError: the folder cannot be created or written (no checkpoint could be either).
    """
    import fcntl

    path = Path(checkpoint_dir) / LOCK_NAME
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as exc:
        raise VaedmpError(
            f"cannot write the checkpoint folder {path.parent} of run {run_id}: "
            f"{exc.strerror or exc}"
        ) from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno not in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
            os.close(fd)  # no flock on this file system: train unlocked
            return RunLock(None, path)
        holder = os.pread(fd, 512, 0).decode(errors="replace").strip() or "another process"
        os.close(fd)
        raise RunBusyError(
            f"run {run_id} is being trained by another process ({holder}; lock {path}): "
            "wait for it to end, or stop it, then resume"
        ) from None
    stamp = time.strftime("%Y-%m-%d %H:%M:%S %Z")
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {socket.gethostname()}, since {stamp}".encode(), 0)
    return RunLock(fd, path)


__all__ = ["LOCK_NAME", "RunBusyError", "RunLock", "hold"]
