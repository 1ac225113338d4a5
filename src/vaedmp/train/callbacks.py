"""Lightning callbacks: the annealing of eq. (21), a NaN/inf guard, an epoch line, and the
MLflow logger that leaves the run's status to :func:`vaedmp.train.api.train`."""

from __future__ import annotations

import math
import sys
import time
from typing import Any

import lightning.pytorch as pl
from lightning.pytorch.loggers import MLFlowLogger

from vaedmp.errors import VaedmpError


def anneal_c(t_a: int, anneal_epochs: int) -> float:
    """The annealing weight of eq. (21): c = min(1, 0.01 + t_a / T_a) (1 when T_a = 0).

    The paper prints ``max``; with ``max`` c would never be below 1, and the text says c grows
    "until c equals 1", so the schedule is the minimum.
    """
    if anneal_epochs <= 0:
        return 1.0
    return min(1.0, 0.01 + t_a / anneal_epochs)


class AnnealingCallback(pl.Callback):
    """Sets ``pl_module.c`` at the start of every training epoch from t_a, the number of epochs
    already trained; logs ``train/anneal_c``; saves t_a in checkpoints."""

    def __init__(self, anneal_epochs: int):
        self.anneal_epochs = int(anneal_epochs)
        self.t_a = 0

    @property
    def c(self) -> float:
        return anneal_c(self.t_a, self.anneal_epochs)

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        pl_module.c = self.c

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        pl_module.log("train/anneal_c", self.c, on_step=False, on_epoch=True)
        self.t_a += 1

    def state_dict(self) -> dict[str, Any]:
        return {"t_a": self.t_a, "anneal_epochs": self.anneal_epochs}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.t_a = int(state_dict["t_a"])


class NonFiniteLossError(VaedmpError):
    """A NaN or inf training loss: the run stops before the bad step changes the weights."""


class NonFiniteGuard(pl.Callback):
    """Stops the run when the training loss is NaN/inf, *before* backward and the optimiser
    step, so the weights and every checkpoint written so far stay good."""

    def __init__(self, checkpoint_dir: str | None = None):
        self.checkpoint_dir = checkpoint_dir

    def on_before_backward(self, trainer: pl.Trainer, pl_module: pl.LightningModule, loss) -> None:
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


class EpochLine(pl.Callback):
    """Prints one line per epoch (when Lightning's progress bar is off)."""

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

    def on_train_epoch_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._t0 = time.perf_counter()

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        epoch = trainer.current_epoch + 1
        if epoch % self.every and epoch != trainer.max_epochs:
            return
        m = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
        means = getattr(pl_module, "epoch_means", None)
        if means is not None:  # this epoch's training means are logged after this hook
            m.update(means("train"))
        parts = [f"{k} {m[k]:.5g}" for k in self.keys if k in m]
        head = f"{self.label} " if self.label else ""
        dt = time.perf_counter() - self._t0
        print(
            f"{head}epoch {epoch}/{trainer.max_epochs}  " + "  ".join(parts) + f"  ({dt:.2f} s)",
            file=self.stream,
            flush=True,
        )


class RunOwnedMLFlowLogger(MLFlowLogger):
    """Lightning's MLFlowLogger for a run that :func:`train` created and will terminate itself
    (with FINISHED, FAILED or KILLED) after the artifacts are logged."""

    def finalize(self, status: str = "success") -> None:  # noqa: D401 - Lightning hook
        return
