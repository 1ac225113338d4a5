"""Progress of long commands, and the library chatter kept off their output.

:class:`Progress` is the one reporter of ``vaedmp experiment``, ``vaedmp report`` and
``vaedmp sweep`` (and of the epoch lines of a training run): step k of n, the best value so far
where there is one, elapsed and remaining time. On a terminal (stderr a TTY) it draws a bar on
stderr; otherwise each step is one line on the ``vaedmp.progress`` logger, which the ``vaedmp``
command shows on stderr. Results stay on stdout.

:func:`quiet_output` keeps known chatter off stderr for the duration of a command or a call:
Lightning's start-up banners and tips, MLflow's database set-up lines, MLflow's artifact
download bars and a few known-harmless library warnings. Each one is matched by its logger
name and message (or warning text), so every other log record and warning still shows.
Nothing here is installed at import time.

This module imports nothing of ``vaedmp`` but :mod:`vaedmp.errors`, so any layer may use it.
"""

from __future__ import annotations

import logging
import os
import re
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import IO

from vaedmp.errors import VaedmpError

LOGGER_NAME = "vaedmp.progress"

#: {logger name: message patterns}: start-up and set-up lines that tell a user nothing
QUIET_LOG_MESSAGES: dict[str, tuple[str, ...]] = {
    # Lightning's Trainer: device banners and the advertisement for its cloud logger
    "lightning.pytorch.utilities.rank_zero": (
        r"^(GPU|TPU|HPU) available: ",
        r"^💡 Tip: .*litlogger",
    ),
    "lightning.fabric.utilities.rank_zero": (r"^(GPU|TPU|HPU) available: ",),
    # MLflow creating or upgrading a SQL store, and alembic's migration context lines
    "mlflow.store.db.utils": (
        r"^Creating initial MLflow database tables",
        r"^Updating database tables",
    ),
    "alembic.runtime.migration": (
        r"^Context impl \w+Impl\.?$",
        r"^Will assume (non-)?transactional DDL\.?$",
        r"^Running upgrade ",
    ),
}
#: (message pattern, module pattern) of library warnings that say nothing about these models;
#: matplotlib attributes its warnings to the caller's module, hence no module there
HARMLESS_WARNINGS: tuple[tuple[str, str], ...] = (
    (r"You defined a `validation_step` but have no `val_dataloader`", r"lightning\."),
    (r".*does not have many workers", r"lightning\."),
    (r".*LeafSpec", ""),
    (r"Attempting to set identical (low and high|bottom == top|left == right) [xyz]lims", ""),
    # the closed-form models (joint-space DMP, ProMP) have no optimiser by design
    # (train.module.MovementModule.configure_optimizers returns None for them)
    (r"`LightningModule.configure_optimizers` returned `None`", r"lightning\."),
    # each run has its own checkpoint folder: it holds the run's lock file from the start
    # (train.run_lock) and, on a resume, the run's own earlier checkpoints
    (r"Checkpoint directory .* exists and is not empty", r"lightning\."),
    # MLflow's SQL store configuring its mappers with a loader strategy SQLAlchemy 2.1 deprecates
    # (shown where warnings are on "default", as in the training workers)
    (r"The ``noload`` loader strategy is deprecated", r"mlflow\."),
)
#: MLflow's switch of its artifact upload/download progress bars
ARTIFACT_BAR_ENV = "MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"


class _DropMessages(logging.Filter):
    """Drops the records whose message matches one of ``patterns``."""

    def __init__(self, patterns: tuple[str, ...]) -> None:
        super().__init__()
        self.patterns = [re.compile(p) for p in patterns]

    def filter(self, record: logging.LogRecord) -> bool:
        """False (drop) for a matching message, True for every other record."""
        try:
            text = record.getMessage()
        except (TypeError, ValueError):  # a malformed record: let its handler report it
            return True
        return not any(p.search(text) for p in self.patterns)


def install_quiet_filters() -> Callable[[], None]:
    """Add the log filters of :data:`QUIET_LOG_MESSAGES` and turn artifact bars off.

    For a worker process, whose whole life is one call; elsewhere use :func:`quiet_output`.

    Returns:
        A function that removes the filters and restores the environment variable.
    """
    added = []
    for name, patterns in QUIET_LOG_MESSAGES.items():
        log = logging.getLogger(name)
        f = _DropMessages(patterns)
        log.addFilter(f)
        added.append((log, f))
    before = os.environ.get(ARTIFACT_BAR_ENV)
    os.environ[ARTIFACT_BAR_ENV] = "false"

    def undo() -> None:
        for log, f in added:
            log.removeFilter(f)
        if before is None:
            os.environ.pop(ARTIFACT_BAR_ENV, None)
        else:
            os.environ[ARTIFACT_BAR_ENV] = before

    return undo


def ignore_harmless_warnings() -> None:
    """Add ``ignore`` filters for :data:`HARMLESS_WARNINGS` (inside ``catch_warnings``)."""
    for message, module in HARMLESS_WARNINGS:
        warnings.filterwarnings("ignore", message=message, module=module)


@contextmanager
def quiet_output() -> Iterator[None]:
    """The known chatter off stderr for the duration; everything else still shows.

    The log filters, the warning filters and ``MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR`` are
    restored on exit.
    """
    undo = install_quiet_filters()
    try:
        with warnings.catch_warnings():
            ignore_harmless_warnings()
            yield
    finally:
        undo()


def duration(seconds: float) -> str:
    """``42s``, ``3m05s`` or ``1h02m``: a short wall time."""
    s = max(0, round(seconds))
    if s < 60:
        return f"{s}s"
    if s < 3600:
        return f"{s // 60}m{s % 60:02d}s"
    return f"{s // 3600}h{s % 3600 // 60:02d}m"


def timing(elapsed: float, k: int, n: int) -> str:
    """``elapsed 1m10s, remaining ~2m20s``: the remaining time at the mean pace so far."""
    text = f"elapsed {duration(elapsed)}"
    if n > k > 0:
        return text + f", remaining ~{duration(elapsed / k * (n - k))}"
    if k >= n:
        return text + ", remaining 0s"
    return text + ", remaining unknown"


class Progress:
    """Step k of n with elapsed and remaining time: a bar on a terminal, else one line a step.

    Args:
        total: the number of steps.
        label: what is counted (``training runs``, ``report``, ``sweep 'humanoid'``).
        stream: where the bar goes (default ``sys.stderr``).
        bar: draw a bar (default: when ``stream`` is a TTY and the ``vaedmp.progress`` logger
            shows INFO, i.e. under the ``vaedmp`` command); else lines go to the logger.
        minimize: the best value is the smallest (False: the largest).
        log: the logger of the lines (default ``vaedmp.progress``).
    """

    def __init__(
        self,
        total: int,
        label: str,
        *,
        stream: IO[str] | None = None,
        bar: bool | None = None,
        minimize: bool = True,
        log: logging.Logger | None = None,
    ) -> None:
        if int(total) < 0:
            raise VaedmpError(f"progress of {label!r}: total {total} is negative")
        self.total = int(total)
        self.label = label
        self.log = log or logging.getLogger(LOGGER_NAME)
        self.stream = stream or sys.stderr
        if bar is None:
            tty = getattr(self.stream, "isatty", lambda: False)()
            bar = bool(tty) and self.log.isEnabledFor(logging.INFO)
        self.bar = bar
        self.minimize = minimize
        self.k = 0
        self.best: float | None = None
        self.t0 = time.perf_counter()

    @property
    def elapsed(self) -> float:
        """Seconds since the reporter was made."""
        return time.perf_counter() - self.t0

    def offer(self, value: float | None) -> None:
        """Take ``value`` as a candidate for the best so far (None and NaN are ignored)."""
        if value is None or value != value:
            return
        v = float(value)
        if self.best is None or (v < self.best if self.minimize else v > self.best):
            self.best = v

    def text(self, what: str = "") -> str:
        """The line of the current step: ``label k/n (p%) what; best ...; elapsed ..., remaining``."""
        pct = 100 * self.k // self.total if self.total else 100
        parts = [f"{self.label} {self.k}/{self.total} ({pct}%)" + (f" {what}" if what else "")]
        if self.best is not None:
            parts.append(f"best {self.best:.6g}")
        parts.append(timing(self.elapsed, self.k, self.total))
        return "; ".join(parts)

    def step(self, what: str = "", value: float | None = None, n: int = 1) -> str:
        """Count ``n`` finished steps (``value``: the step's result, for the best so far).

        Returns:
            The text shown for this step.
        """
        self.k = min(self.total, self.k + int(n)) if self.total else self.k + int(n)
        self.offer(value)
        line = self.text(what)
        if self.bar:
            self._draw(line)
        else:
            self.log.info("%s", line)
        return line

    def _draw(self, line: str, width: int = 24) -> None:
        done = width * self.k // self.total if self.total else width
        bar = "#" * done + "." * (width - done)
        end = "\n" if self.k >= self.total else ""
        self.stream.write(f"\r[{bar}] {line}\x1b[K{end}")
        self.stream.flush()
