"""Lightning callbacks of a training run, and Lightning's output scoped to a call.

The annealing of eq. (21), a NaN/inf guard, the plateau criterion of training to convergence, an
epoch line, the MLflow logger that leaves the run's status to :func:`vaedmp.train.api.train`,
and :func:`lightning_output` (warning filters and logger levels for the duration of a fit).
"""

from __future__ import annotations

import copy
import logging
import math
import os
import shutil
import sys
import time
import warnings
from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import lightning.pytorch as pl
import torch
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import MLFlowLogger

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.progress import quiet_output, timing

if TYPE_CHECKING:
    from vaedmp.data.datamodule import MotionDataModule
    from vaedmp.models.base import MovementModel
    from vaedmp.train.config import RunConfig


#: Lightning's logger of start-up notices (GPU available, ...), quiet when progress is off
_RANK_ZERO_LOGGER = "lightning.pytorch.utilities.rank_zero"


@contextmanager
def logger_level(name: str, level: int | None) -> Iterator[None]:
    """The ``logging`` logger ``name`` at ``level`` for the duration (None: unchanged)."""
    log = logging.getLogger(name)
    before = log.level
    if level is not None:
        log.setLevel(level)
    try:
        yield
    finally:
        log.setLevel(before)


@contextmanager
def lightning_output(progress: bool = True) -> Iterator[None]:
    """Lightning's harmless warnings and banners filtered (its info notices off without ``progress``).

    Wrap ``trainer.fit`` / ``validate`` / ``test`` in it: the filters of
    :func:`vaedmp.progress.quiet_output` (Lightning's device banners and tips, MLflow's database
    set-up lines, the known-harmless warnings such as a ``validation_step`` without a
    validation loader) and the logger level are restored on exit, so nothing changes for the
    rest of the process; other warnings still show.
    """
    with quiet_output(), logger_level(_RANK_ZERO_LOGGER, None if progress else logging.WARNING):
        yield


def anneal_c(t_a: int, anneal_epochs: int) -> float:
    """The annealing weight of eq. (21): c = min(1, 0.01 + t_a / T_a) (1 when T_a = 0).

    The paper prints ``max``; with ``max`` c would never be below 1, and the text says c grows
    "until c equals 1", so the schedule is the minimum.
    """
    if anneal_epochs <= 0:
        return 1.0
    return min(1.0, 0.01 + t_a / anneal_epochs)


class AnnealingCallback(pl.Callback):
    """The annealing of eq. (21): ``pl_module.c`` set at the start of every training epoch.

    c comes from t_a, the number of epochs already trained; the module logs it as
    ``train/anneal_c`` with its epoch means, and t_a is saved in checkpoints.
    """

    def __init__(self, anneal_epochs: int):
        self.anneal_epochs = int(anneal_epochs)
        self.t_a = 0

    @property
    def c(self) -> float:
        """The annealing weight of the current epoch."""
        return anneal_c(self.t_a, self.anneal_epochs)

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Set the module's annealing weight for this epoch."""
        pl_module.c = self.c

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Count the epoch."""
        self.t_a += 1

    def state_dict(self) -> dict[str, Any]:
        """The epochs trained so far (and the schedule length), for checkpoints."""
        return {"t_a": self.t_a, "anneal_epochs": self.anneal_epochs}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Continue the schedule of a checkpoint."""
        self.t_a = int(state_dict["t_a"])


class NonFiniteLossError(VaedmpError):
    """A NaN or inf training loss: the run stops before the bad step changes the weights."""


class NonFiniteGuard(pl.Callback):
    """Stops the run when the training loss is NaN/inf, *before* backward and the optimiser step.

    The weights and every checkpoint written so far stay good.
    """

    def __init__(self, checkpoint_dir: str | None = None):
        self.checkpoint_dir = checkpoint_dir

    def on_before_backward(self, trainer: pl.Trainer, pl_module: pl.LightningModule, loss) -> None:
        """Raise :class:`NonFiniteLossError` (naming the bad loss terms) on a NaN/inf loss."""
        value = float(loss.detach())
        if math.isfinite(value):
            return
        terms = getattr(pl_module, "last_terms", {}) or {}
        bad = [k for k, v in terms.items() if not math.isfinite(float(v))]
        where = f"epoch {trainer.current_epoch}, step {trainer.global_step}"
        msg = f"training loss is {value} at {where}"
        if bad:
            msg += f" (non-finite terms: {', '.join(bad)})"
        msg += "; stopped before the optimiser step (lower trainer.lr or raise trainer.grad_clip)"
        if self.checkpoint_dir:
            msg += f"; the last good checkpoint is in {self.checkpoint_dir}"
        raise NonFiniteLossError(msg)


def plateau_change(history: list[tuple[int, float]], epoch: int, patience: int) -> float | None:
    """Relative change of a monitored loss between two adjacent windows of ``patience`` epochs.

    With A the values of epochs (epoch - 2p, epoch - p] and B those of (epoch - p, epoch]
    (``history`` holds (epoch, value) pairs, epochs counted from 1; a window may hold fewer
    points than epochs when the monitor is a validation loss computed every few epochs)::

        change = (mean(A) - mean(B)) / max(|mean(A)|, 1e-12)

    Positive: the loss still falls. None while a window is empty. Window means rather than single
    epochs, because the VAE-DMP loss is a Monte Carlo estimate that jitters from epoch to epoch.
    """
    a = [v for e, v in history if epoch - 2 * patience < e <= epoch - patience]
    b = [v for e, v in history if epoch - patience < e <= epoch]
    if not a or not b:
        return None
    mean_a, mean_b = sum(a) / len(a), sum(b) / len(b)
    return (mean_a - mean_b) / max(abs(mean_a), 1e-12)


class PlateauStopping(pl.Callback):
    """Training to convergence: stop when the monitored loss has stopped falling.

    The run has converged at the first epoch e >= ``start`` (the end of annealing plus two
    windows, and at least ``min_epochs``) whose :func:`plateau_change` is below ``tol``;
    ``max_epochs`` of the Trainer is the cap. A run that reaches the cap first has *not*
    converged. The state (history, decision) is saved in checkpoints, so a resumed run decides
    as an uninterrupted one would.

    Args:
        monitor: ``"train/loss"`` (the epoch mean of the training loss) or a validation metric
            such as ``"val/loss"`` (read after each validation).
        tol: relative change below which the loss counts as flat (e.g. 1e-3).
        patience: window length in epochs.
        start: first epoch at which the criterion is checked.
    """

    def __init__(self, monitor: str, tol: float, patience: int, start: int):
        self.monitor = monitor
        self.tol = float(tol)
        self.patience = int(patience)
        self.start = max(int(start), 2 * self.patience)
        self.history: list[tuple[int, float]] = []
        self.converged = False
        self.converged_epoch: int | None = None
        self.last_change: float | None = None

    @property
    def criterion(self) -> str:
        """The criterion in words (the ``vaedmp.convergence`` tag)."""
        return (
            f"relative change of {self.monitor} between two {self.patience}-epoch windows "
            f"< {self.tol:g}, checked from epoch {self.start}"
        )

    def record(self, epoch: int, value: float) -> None:
        """Keep the monitored value of ``epoch`` (1-based; non-finite values are skipped)."""
        if math.isfinite(value):
            self.history = [(e, v) for e, v in self.history if e != epoch] + [(epoch, value)]

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Record a validation monitor's value for this epoch."""
        if self.monitor.startswith("train/") or trainer.sanity_checking:
            return
        value = trainer.callback_metrics.get(self.monitor)
        if value is not None:
            self.record(trainer.current_epoch + 1, float(value))

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Record a training monitor's epoch mean, then decide (and stop) once past ``start``."""
        epoch = trainer.current_epoch + 1
        if self.monitor.startswith("train/"):
            means = pl_module.epoch_means("train") if hasattr(pl_module, "epoch_means") else {}
            value = means.get(self.monitor, trainer.callback_metrics.get(self.monitor))
            if value is not None:
                self.record(epoch, float(value))
        if self.check(epoch):
            trainer.should_stop = True

    def check(self, epoch: int) -> bool:
        """Decide at the end of training epoch ``epoch`` (1-based): True when it converged now.

        The one decision of the criterion, for the Trainer and for the batched ensembles alike.
        """
        if self.converged or epoch < self.start:
            return False
        change = plateau_change(self.history, epoch, self.patience)
        self.last_change = change
        if change is not None and change < self.tol:
            self.converged = True
            self.converged_epoch = epoch
            return True
        return False

    def state_dict(self) -> dict[str, Any]:
        """The history and the decision, for checkpoints."""
        return {
            "history": [list(p) for p in self.history],
            "converged": self.converged,
            "converged_epoch": self.converged_epoch,
        }

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        """Continue from a checkpoint's history and decision."""
        self.history = [(int(e), float(v)) for e, v in state_dict.get("history", [])]
        self.converged = bool(state_dict.get("converged", False))
        self.converged_epoch = state_dict.get("converged_epoch")


def plateau_callback(
    cfg: RunConfig, dm: MotionDataModule, model: MovementModel
) -> PlateauStopping | None:
    """The plateau criterion of ``trainer.plateau_tol``, or None.

    Returns:
        A :class:`~vaedmp.train.callbacks.PlateauStopping`; None when the config asks for a
        fixed number of epochs or the model is fitted in closed form.

    Raises:
        ConfigError: ``trainer.plateau_monitor`` is ``val/loss`` but the data has no validation
            split.
    """
    t = cfg.trainer
    if t.plateau_tol is None or not model.trainable:
        return None
    has_val = dm.demos_val is not None and dm.val_dataloader() is not None
    monitor = t.plateau_monitor
    if monitor == "auto":
        monitor = "val/loss" if has_val else "train/loss"
    if monitor == "val/loss" and not has_val:
        raise ConfigError(
            "trainer.plateau_monitor",
            monitor,
            "train/loss or auto (the data has no validation split)",
        )
    start = max(t.min_epochs, t.anneal_epochs + 2 * t.plateau_patience)
    return PlateauStopping(monitor, t.plateau_tol, t.plateau_patience, start)


def convergence_record(
    plateau: PlateauStopping | None, epochs: int, trainable: bool = True
) -> dict[str, Any]:
    """What a run says about its convergence (see :attr:`vaedmp.train.api.TrainResult.convergence`)."""
    if plateau is None:
        return {"converged": None, "epochs": int(epochs), "criterion": None, "change": None}
    return {
        "converged": bool(plateau.converged),
        "epochs": int(epochs),
        "criterion": plateau.criterion,
        "change": plateau.last_change,
    }


class EpochLine(pl.Callback):
    """Prints one line every ``every`` epochs (when Lightning's progress bar is off).

    The line: epoch k of n, the epoch's metrics, its seconds, the run's elapsed time and the
    remaining time at the mean pace so far (``epoch 3/10  train/loss 1.2  (0.10 s; elapsed 1s,
    remaining ~2s)``).
    """

    def __init__(
        self,
        every: int = 1,
        keys: tuple[str, ...] = ("train/loss", "val/loss", "val/recon_mse", "val/gen_mse"),
        stream=None,
        label: str = "",
    ):
        self.every = max(1, int(every))
        self.keys = keys
        self.stream = stream or sys.stderr
        self.label = label
        self._t0 = time.perf_counter()
        self._start: float | None = None
        self._first_epoch = 0

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Start the run's clock (a resumed run counts from its first new epoch)."""
        self._start = time.perf_counter()
        self._first_epoch = trainer.current_epoch

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Start the epoch's clock."""
        self._t0 = time.perf_counter()

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Write the line of every ``every``-th epoch and of the last one."""
        epoch = trainer.current_epoch + 1
        if epoch % self.every and epoch != trainer.max_epochs:
            return
        m = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        means = getattr(pl_module, "epoch_means", None)
        if means is not None:  # this epoch's training means are logged after this hook
            m.update(means("train"))
        parts = [f"{k} {m[k]:.5g}" for k in self.keys if k in m]
        head = f"{self.label} " if self.label else ""
        now = time.perf_counter()
        dt = now - self._t0
        done, total = epoch - self._first_epoch, trainer.max_epochs - self._first_epoch
        pace = timing(now - (self._start if self._start is not None else self._t0), done, total)
        print(
            f"{head}epoch {epoch}/{trainer.max_epochs}  "
            + "  ".join(parts)
            + f"  ({dt:.2f} s; {pace})",
            file=self.stream,
            flush=True,
        )


class EpochCheckpoint(ModelCheckpoint):
    """``epoch<N>.ckpt`` and ``last.ckpt`` at the end of an epoch, at most every ``every_s`` seconds.

    When it writes: at the end of the first epoch (of a run, and of a resumed one), then at the
    end of the first epoch that finishes ``every_s`` seconds or more after the last write (0:
    every epoch). The end of every other epoch is kept in memory (:meth:`_snapshot`, a copy of
    the state a write would have stored, about 2 ms for the humanoid model), and written when the
    fit ends, normally or by an exception (a NaN loss, Ctrl-C, a SIGTERM): so the last finished
    epoch is always on disk then, and a resume continues from it exactly. Only a kill -9 or a
    power loss loses epochs, at most ``every_s`` seconds of them: the resume trains them again,
    to the same numbers. Writing every epoch cost the humanoid model 12 ms an epoch of 24 steps
    of 6.3 ms (8 %), and 2.4 MB of disk writes six times a second.

    Lightning's ``save_last=True`` serialises the whole training state twice per write; here the
    epoch file is written once and ``last.ckpt`` is an atomic byte copy of it (a temporary file
    renamed over the old one), so the two stay independent files: a damaged ``last.ckpt`` can
    be replaced by a sound epoch file (the resume error says so).

    The folder belongs to one run (``train.run_lock``), so a file already there is always
    overwritten (``enable_version_counter=False``). With Lightning's version counter, a run
    resumed from its first epoch's ``last.ckpt`` (a copy of ``epoch0.ckpt``, serialised before
    ``last.ckpt`` was known) wrote every later epoch to ``last-v1.ckpt`` and left ``last.ckpt``
    at epoch 0, where the next resume would have started.
    """

    def __init__(self, dirpath: str, every_s: float = 0.0):
        super().__init__(
            dirpath=dirpath,
            filename="epoch{epoch}",
            auto_insert_metric_name=False,
            save_last="link",  # see _link_checkpoint: a copy, not a link
            save_top_k=1,  # with no monitor: the latest epoch, plus last.ckpt
            every_n_epochs=1,
            save_on_train_epoch_end=True,
            enable_version_counter=False,
        )
        self.every_s = float(every_s)
        self._written_at: float | None = None  # monotonic time of the last write in this fit
        self._pending: tuple[dict[str, Any], str, int] | None = None  # (state, file, step)

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Write this epoch's checkpoint if it is due, else keep it in memory."""
        if self._should_skip_saving_checkpoint(trainer):
            return
        due = self._written_at is None or time.monotonic() - self._written_at >= self.every_s
        if due:
            self._pending = None
            super().on_train_epoch_end(trainer, pl_module)
            self._written_at = time.monotonic()
        else:
            self._pending = self._snapshot(trainer)

    def on_train_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        """Write the last finished epoch if it is only in memory."""
        self._write_pending(trainer)
        super().on_train_end(trainer, pl_module)

    def on_exception(
        self, trainer: pl.Trainer, pl_module: pl.LightningModule, exception: BaseException
    ) -> None:
        """Write the last finished epoch if it is only in memory (the error itself propagates)."""
        try:
            self._write_pending(trainer)
        except OSError as exc:  # a full disk: the fit's own error matters more than this one
            warnings.warn(
                f"the last finished epoch's checkpoint was not written: {exc}", stacklevel=1
            )

    def _snapshot(self, trainer: pl.Trainer) -> tuple[dict[str, Any], str, int]:
        """The checkpoint this epoch's write would store, copied (the training goes on)."""
        step = trainer.global_step
        path = self.format_checkpoint_name({"epoch": trainer.current_epoch, "step": step})
        state = _copied(trainer._checkpoint_connector.dump_checkpoint(self.save_weights_only))
        # as a write would have recorded it: this file is the latest, last.ckpt its copy
        mine = state.get("callbacks", {}).get(self.state_key)
        if mine is not None:
            mine.update(best_model_path=path, last_model_path=self._last_path())
        return state, path, step

    def _last_path(self) -> str:
        return self.format_checkpoint_name({}, self.CHECKPOINT_NAME_LAST)

    def _write_pending(self, trainer: pl.Trainer) -> None:
        """Write the epoch :meth:`_snapshot` kept, as a due write would have written it."""
        if self._pending is None:
            return
        state, path, step = self._pending
        self._pending = None
        trainer.strategy.save_checkpoint(state, path)
        previous = self.best_model_path
        self.best_model_path = self._last_checkpoint_saved = path
        self._last_global_step_saved = step
        last = self.last_model_path = self._last_path()
        self._link_checkpoint(trainer, path, last)
        if previous and os.path.abspath(previous) != os.path.abspath(path):
            self._remove_checkpoint(trainer, previous)
        self._written_at = time.monotonic()

    @staticmethod
    def _link_checkpoint(trainer: pl.Trainer, filepath: str, linkpath: str) -> None:
        """Copy ``filepath`` to ``linkpath`` atomically (Lightning would symlink it)."""
        if trainer.is_global_zero and os.path.abspath(filepath) != os.path.abspath(linkpath):
            tmp = f"{linkpath}.tmp"
            shutil.copyfile(filepath, tmp)
            os.replace(tmp, linkpath)
        trainer.strategy.barrier()


def _copied(obj: Any) -> Any:
    """A copy of a checkpoint's nested dicts, lists and tuples whose tensors are cloned."""
    if isinstance(obj, (int, float, str, bytes, bool, type(None))):
        return obj
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    if isinstance(obj, dict):
        out = copy.copy(obj)
        for k, v in obj.items():
            out[k] = _copied(v)
        return out
    if type(obj) in (list, tuple):
        return type(obj)(_copied(v) for v in obj)
    return copy.deepcopy(obj)


class RunOwnedMLFlowLogger(MLFlowLogger):
    """Lightning's MLFlowLogger for a run that :func:`train` created and terminates itself.

    :func:`train` ends the run (FINISHED, FAILED or KILLED) after the artifacts are logged.
    A resumed run passes ``logged_through``, the last step its metrics reached before the
    interruption: the epochs after its checkpoint are trained again (to the same numbers) and
    not logged twice.
    """

    def __init__(self, *args: Any, logged_through: int | None = None, **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.logged_through = logged_through

    def log_metrics(self, metrics: dict[str, float], step: int | None = None) -> None:
        """Log, unless the run has these metrics at ``step`` already (see ``logged_through``)."""
        if self.logged_through is not None and step is not None and step <= self.logged_through:
            return
        super().log_metrics(metrics, step)

    def finalize(self, status: str = "success") -> None:
        """Leave the run open: :func:`train` sets its status."""
        return
