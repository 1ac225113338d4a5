"""MovementModule: the one thin LightningModule around any :class:`MovementModel`.

Training minimises ``model.loss(batch, c)`` with the annealing weight c of eq. (21) set by
:class:`~vaedmp.train.callbacks.AnnealingCallback`. Validation logs the loss on validation
subsequences (at c = 1, the objective itself) and, at the end of the epoch, the two evaluation
paths on whole validation demonstrations in original units (``val/recon_mse``, ``val/gen_mse``,
per movement type ``val/recon_mse/<class>``). Models fitted in closed form (``trainable =
False``, the joint-space DMP) are fitted in ``on_fit_start`` and take no optimiser step.

Logging is per epoch only: per-step logging costs ~0.4 ms a step, and the training epoch's
metrics go to the loggers in one call (:meth:`MovementModule.log_epoch`).
"""

from __future__ import annotations

from typing import Any

import lightning.pytorch as pl
import numpy as np
import torch

from vaedmp.data.batch import Batch
from vaedmp.data.demos import Demonstrations
from vaedmp.models.base import MovementModel, model_input
from vaedmp.train.evaluate import evaluate

#: names of the whole-demonstration metrics; a loss term with one of them is logged as batch_<name>
EVAL_NAMES = frozenset({"recon_mse", "gen_mse", "recon_sd", "gen_sd"})


class MovementModule(pl.LightningModule):
    """Lightning wrapper: steps, optimiser, ``train/...`` and ``val/...`` logging.

    Args:
        model: the MovementModel (a plain nn.Module, usable without Lightning).
        lr, weight_decay: AdamW settings.
        demos_train: all training demonstrations (normalised with the training statistics);
            the closed-form fit of a non-trainable model uses them.
        demos_val: whole validation demonstrations for the end-of-epoch metrics (None: skip).
        val_steps: the steps of ``demos_val`` that count (a split by time), None: all.
        stats: (mean, scale) of the training data, kept for the checkpoint.
    """

    def __init__(
        self,
        model: MovementModel,
        *,
        lr: float = 1e-3,
        weight_decay: float = 0.0,
        demos_train: Demonstrations | None = None,
        demos_val: Demonstrations | None = None,
        val_steps: slice | None = None,
        stats: tuple[np.ndarray, np.ndarray] | None = None,
    ):
        super().__init__()
        self.model = model
        self.lr = float(lr)
        self.weight_decay = float(weight_decay)
        self.demos_train = demos_train
        self.demos_val = demos_val
        self.val_steps = val_steps
        self.stats = stats
        self.c = 1.0  # eq. (21), set each epoch by AnnealingCallback
        self.last_terms: dict[str, Any] = {}
        self._sums: dict[str, dict[str, tuple[Any, int]]] = {}
        self.automatic_optimization = bool(model.trainable)

    # ------------------------------------------------------------------ training
    def transfer_batch_to_device(self, batch: Any, device: torch.device, dataloader_idx: int):
        """A :class:`Batch` moves field by field; one already on ``device`` stays as it is.

        Lightning's generic walk over a dataclass costs about 1 ms a step on the CPU.
        """
        if isinstance(batch, Batch):
            return batch if batch.x.device == device else batch.to(device)
        return super().transfer_batch_to_device(batch, device, dataloader_idx)

    def on_fit_start(self) -> None:
        """Fit a closed-form model (``trainable = False``) to all training demonstrations."""
        if not self.model.trainable:
            if self.demos_train is None:
                raise ValueError("a closed-form model needs demos_train")
            x = model_input(self.model, self.demos_train.normalised())  # (N, T, D)
            if self.model.fit_per_type:  # one fit per movement type (the ProMP)
                self.model.fit_closed_form(x, labels=list(self.demos_train.labels))
            else:
                self.model.fit_closed_form(x)

    def training_step(self, batch: Batch, batch_idx: int):
        """The loss at the current annealing weight (None for a closed-form model: no step)."""
        b = len(batch)
        if not self.model.trainable:  # closed form: evaluate the loss, take no step
            with torch.no_grad():
                loss, terms = self.model.loss(batch, self.c)
            self._accumulate("train", loss, terms, b)
            return None
        loss, terms = self.model.loss(batch, self.c)
        self.last_terms = terms
        self._accumulate("train", loss, terms, b)
        return loss

    def validation_step(self, batch: Batch, batch_idx: int) -> None:
        """Accumulate the loss at c = 1 on validation subsequences."""
        loss, terms = self.model.loss(batch, 1.0)
        self._accumulate("val", loss, terms, len(batch))

    def on_train_epoch_start(self) -> None:
        """Reset the training sums."""
        self._sums["train"] = {}

    def on_train_epoch_end(self) -> None:
        """Log the epoch means of the training loss and its terms, and the annealing weight c."""
        self.log_epoch({**self.epoch_means("train"), "train/anneal_c": float(self.c)})

    def log_epoch(self, metrics: dict[str, float]) -> None:
        """Log epoch metrics as ``self.log_dict(metrics, on_epoch=True)`` would, without its cost.

        They go to ``trainer.callback_metrics`` and, in one call, to the loggers, as float32
        values at the step Lightning gives epoch metrics (the epoch's last batch) and with its
        ``epoch`` key. Lightning's result collection took about 0.5 ms a key (13 keys: 6.5 ms
        an epoch, 4 % of the humanoid model's).
        """
        trainer = self.trainer
        values = {k: torch.tensor(v, dtype=torch.float32) for k, v in metrics.items()}
        trainer.callback_metrics.update(values)
        step = trainer.fit_loop.epoch_loop._batches_that_stepped - 1
        row = {**values, "epoch": trainer.current_epoch}
        trainer._logger_connector.log_metrics(row, step=step)  # Lightning's path to the loggers

    def on_validation_epoch_start(self) -> None:
        """Reset the validation sums."""
        self._sums["val"] = {}

    def on_validation_epoch_end(self) -> None:
        """Log the validation means and the whole-demonstration errors of ``demos_val``."""
        if self.trainer.sanity_checking:
            return
        metrics = self.epoch_means("val")
        if self.demos_val is not None:
            metrics.update(evaluate(self.model, self.demos_val, "val", self.val_steps))
        self.log_dict(metrics, on_step=False, on_epoch=True)

    # ------------------------------------------------------------------ epoch means
    # The loss and its terms are summed here (detached tensor adds, no host sync) and logged
    # once per epoch: one self.log call per term and step cost ~0.4 ms each (measured).
    def _accumulate(self, prefix: str, loss, terms: dict[str, Any], batch_size: int) -> None:
        sums = self._sums.setdefault(prefix, {})
        items = {"loss": loss, **{k: v for k, v in terms.items() if k != "loss"}}
        for name, value in items.items():
            if name in EVAL_NAMES:  # keep the whole-demonstration metric names unambiguous
                name = f"batch_{name}"
            v = value.detach() if isinstance(value, torch.Tensor) else torch.tensor(float(value))
            total, count = sums.get(name, (0.0, 0))
            sums[name] = (total + v * batch_size, count + batch_size)

    def epoch_means(self, prefix: str) -> dict[str, float]:
        """The batch-size weighted means of the loss and its terms so far in this epoch."""
        return {
            f"{prefix}/{k}": float(total) / count
            for k, (total, count) in self._sums.get(prefix, {}).items()
            if count
        }

    # ------------------------------------------------------------------ checkpoints
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Keep the random states, so that a resumed run samples what an uninterrupted one would."""
        import random

        checkpoint["vaedmp_rng"] = {
            "torch": torch.get_rng_state(),
            "numpy": np.random.get_state()[1].tolist(),
            "numpy_pos": int(np.random.get_state()[2]),
            "python": repr(random.getstate()),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        """Restore the random states :meth:`on_save_checkpoint` kept."""
        import ast
        import random

        rng = checkpoint.get("vaedmp_rng")
        if not rng:
            return
        torch.set_rng_state(rng["torch"])
        np.random.set_state(
            ("MT19937", np.array(rng["numpy"], dtype=np.uint32), rng["numpy_pos"], 0, 0.0)
        )
        random.setstate(ast.literal_eval(rng["python"]))

    def configure_optimizers(self):
        """AdamW over the trainable parameters (None for a closed-form model).

        Torch's fused kernel where it has one (:func:`~vaedmp.train.stacked_optim.adamw`).
        """
        from vaedmp.train.stacked_optim import adamw

        params = [p for p in self.model.parameters() if p.requires_grad]
        if not self.model.trainable or not params:
            return None
        return adamw(params, lr=self.lr, weight_decay=self.weight_decay)
