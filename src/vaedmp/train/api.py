"""``train(config) -> TrainResult`` and ``load_run(run_id) -> LoadedRun``: the plain-Python entry
points that the CLI, the sweeps, the experiments and the quickstart all call.

One run: seed everything, build the data module and the model (n_dims / n_steps linked from the
data), train with Lightning (annealing of eq. 21, NaN/inf guard, ``last.ckpt`` every epoch under
``<out_dir>/checkpoints/<run_id>/``), evaluate on whole demonstrations in radians, and log to
MLflow: params (the flattened config), per-epoch metrics, the resolved ``config.yaml``, the
weights as ``model.pt`` ({"family", "config", "state_dict", "stats", "data"}, loadable with
``torch.load(weights_only=True)``), a figure of reconstructions and the Rerun recording.
"""

from __future__ import annotations

import sys
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from vaedmp.data.datamodule import MotionDataModule
from vaedmp.data.demos import Demonstrations
from vaedmp.errors import VaedmpError
from vaedmp.models.base import MovementModel
from vaedmp.train import tracking
from vaedmp.train.config import RunConfig, flatten_config, load_config
from vaedmp.train.evaluate import evaluate

MODEL_ARTIFACT = "model.pt"
CONFIG_ARTIFACT = "config.yaml"


@dataclass
class TrainResult:
    """What :func:`train` returns.

    Attributes:
        run_id: the MLflow run id (a local uuid when tracking is off).
        experiment_id: the MLflow experiment id (None when tracking is off).
        model: the trained MovementModel (eval mode, on the CPU).
        demos: all demonstrations, with the training statistics.
        datamodule: the data module (its splits, loaders and subsets).
        metrics: final metrics: Lightning's last epoch plus ``val/...`` and ``train/...`` whole-
            demonstration errors in original units.
        config: the resolved RunConfig.
        checkpoint_path: ``last.ckpt`` of the run.
        tracking_uri: the MLflow tracking URI used (None when tracking is off).
        convergence: {"converged": True/False/None (not checked), "epochs": epochs trained,
            "criterion": the plateau criterion in words (or None), "change": the last
            relative change (or None)}.
    """

    run_id: str
    experiment_id: str | None
    model: MovementModel
    demos: Demonstrations
    datamodule: MotionDataModule
    metrics: dict[str, float]
    config: RunConfig
    checkpoint_path: Path | None
    tracking_uri: str | None = None
    convergence: dict[str, Any] = field(default_factory=dict)


@dataclass
class LoadedRun:
    """A trained run read back from MLflow."""

    model: MovementModel
    demos: Demonstrations
    config: RunConfig
    run_id: str
    stats: tuple[np.ndarray, np.ndarray] = field(default=(np.zeros(0), np.zeros(0)))
    tracking_uri: str | None = None
    convergence: dict[str, Any] = field(default_factory=dict)

    def datamodule(self, **data_overrides: Any) -> MotionDataModule:
        """The run's data module (same split), optionally with other data settings."""
        kwargs = {**self.config.to_dict()["data"], **data_overrides}
        dm = MotionDataModule(**kwargs).setup()
        return _restat(dm, self.stats)


def _restat(dm: MotionDataModule, stats: tuple[np.ndarray, np.ndarray]) -> MotionDataModule:
    """Use the run's *training* statistics in place of the ones the data module computed."""
    mean, scale = stats
    if len(mean) != dm.n_dims:
        raise VaedmpError(
            f"the data has D={dm.n_dims} dims but the run was trained on D={len(mean)}"
        )
    dm.stats = (mean, scale)
    dm.demos = dm.demos.with_statistics(mean, scale)
    dm.demos_train = dm.demos.subset(dm.train_index)
    dm.demos_val = dm.demos.subset(dm.val_index) if len(dm.val_index) else None
    return dm


# ---------------------------------------------------------------------------------- building
def build_datamodule(cfg: RunConfig, demos: Demonstrations | None = None) -> MotionDataModule:
    return MotionDataModule(**cfg.to_dict()["data"], demos=demos).setup()


def build_model_for(cfg: RunConfig, dm: MotionDataModule) -> MovementModel:
    """The config's model with n_dims and n_steps linked from the data."""
    from vaedmp.models.factory import build_model

    return build_model(cfg.family, n_dims=dm.n_dims, n_steps=dm.n_steps, **cfg.model_kwargs)


def build_trainer(
    cfg: RunConfig,
    *,
    logger: Any = False,
    checkpoint_dir: Path | None = None,
    callbacks: Sequence[Any] = (),
    progress: bool = True,
    epoch_line: bool | None = None,
    label: str = "",
    trainable: bool = True,
):
    """The Lightning Trainer that :func:`train` uses (also the training benchmark's).

    Returns (trainer, annealing callback)."""
    import logging
    import warnings

    import lightning.pytorch as pl
    from lightning.pytorch.callbacks import ModelCheckpoint

    warnings.filterwarnings("ignore", message=".*LeafSpec.*")
    warnings.filterwarnings("ignore", message=".*does not have many workers.*")
    if not progress:
        logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)

    from vaedmp.train.callbacks import AnnealingCallback, EpochLine, NonFiniteGuard

    t = cfg.trainer
    show_bar = bool(progress) and sys.stderr.isatty()
    anneal = AnnealingCallback(t.anneal_epochs)
    cbs: list[Any] = [
        anneal,
        NonFiniteGuard(None if checkpoint_dir is None else str(checkpoint_dir)),
    ]
    if epoch_line is None:
        epoch_line = bool(progress) and not show_bar
    if epoch_line:
        cbs.append(EpochLine(every=max(1, t.max_epochs // 20), label=label))
    if checkpoint_dir is not None:
        cbs.append(
            ModelCheckpoint(
                dirpath=str(checkpoint_dir),
                filename="epoch{epoch}",
                auto_insert_metric_name=False,
                save_last=True,
                save_top_k=1,  # with no monitor: the latest epoch, plus last.ckpt
                every_n_epochs=1,
                save_on_train_epoch_end=True,
            )
        )
    cbs.extend(callbacks)
    limits = {}
    if t.limit_train_batches is not None:
        limits["limit_train_batches"] = t.limit_train_batches
    if t.limit_val_batches is not None:
        limits["limit_val_batches"] = t.limit_val_batches
    trainer = pl.Trainer(
        max_epochs=t.max_epochs,
        max_steps=t.max_steps,
        accelerator=t.accelerator,
        devices=t.devices,
        precision=t.precision,
        deterministic=t.deterministic,
        gradient_clip_val=(t.grad_clip or None) if trainable else None,
        check_val_every_n_epoch=t.check_val_every_n_epoch,
        logger=logger,
        callbacks=cbs,
        enable_checkpointing=checkpoint_dir is not None,
        enable_progress_bar=show_bar,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=1,
        default_root_dir=str(checkpoint_dir) if checkpoint_dir is not None else None,
        **limits,
    )
    return trainer, anneal


def build_module(cfg: RunConfig, model: MovementModel, dm: MotionDataModule):
    from vaedmp.train.module import MovementModule

    return MovementModule(
        model,
        lr=cfg.trainer.lr,
        weight_decay=cfg.trainer.weight_decay,
        demos_train=dm.demos_train,
        demos_val=dm.demos_val,
        stats=dm.stats,
    )


def seed_all(cfg: RunConfig) -> None:
    from lightning.pytorch import seed_everything

    if cfg.trainer.num_threads:
        torch.set_num_threads(cfg.trainer.num_threads)
    seed_everything(cfg.seed, workers=True, verbose=False)


# ---------------------------------------------------------------------------------- train
def train(
    config: RunConfig | dict[str, Any] | str | Path,
    *,
    tracking_uri: str | None = None,
    callbacks: Sequence[Any] = (),
    parent_run_id: str | None = None,
    run_name: str | None = None,
    tags: dict[str, str] | None = None,
    resume: str | None = None,
    progress: bool = True,
    out_dir: str | Path = "outputs",
    demos: Demonstrations | None = None,
    overrides: Sequence[str] = (),
) -> TrainResult:
    """Train one model from a config and track it in MLflow.

    Args:
        config: a RunConfig, a nested dict or a YAML path; None-like with ``resume`` is not
            allowed (the CLI reads the run's own config.yaml for that).
        tracking_uri: MLflow URI (default: config tracking.uri, MLFLOW_TRACKING_URI, or
            ``sqlite:///<cwd>/mlflow.db``).
        callbacks: extra Lightning callbacks (e.g. an Optuna pruning callback).
        parent_run_id: the sweep's parent run (tag ``mlflow.parentRunId``).
        run_name, tags: MLflow run name and extra tags.
        resume: an MLflow run id to continue: the same run and ``last.ckpt``, annealing included.
        progress: Lightning's progress bar on a TTY, else one line per epoch; False: quiet.
        out_dir: checkpoints go to ``<out_dir>/checkpoints/<run_id>/``.
        demos: an already loaded data set instead of ``config.data.source``.
        overrides: ``"section.key=value"`` strings applied on top of ``config``.

    Raises:
        VaedmpError: bad config, bad data, a non-finite loss, an unknown run to resume. On any
            exception from fit the MLflow run ends FAILED (KILLED for a pruned trial) with the
            reason in the tag ``vaedmp.failure``, and the exception is re-raised.
    """
    cfg = load_config(config, list(overrides))
    use_mlflow = cfg.tracking.enabled
    uri = tracking.resolve_uri(tracking_uri or cfg.tracking.uri) if use_mlflow else None
    cl = tracking.client(uri) if use_mlflow else None

    # ---- the run (created before the data so that a data error is recorded too)
    exp_id: str | None = None
    if resume is not None:
        if not use_mlflow:
            raise VaedmpError("resume needs MLflow tracking (tracking.enabled is false)")
        run = tracking.get_run(cl, resume)
        run_id, exp_id = run.info.run_id, run.info.experiment_id
        ckpt_dir = Path(
            run.data.tags.get(tracking.TAG_CHECKPOINT_DIR) or Path(out_dir) / "checkpoints" / run_id
        )
        ckpt_path = ckpt_dir / "last.ckpt"
        if not ckpt_path.is_file():
            raise VaedmpError(f"cannot resume run {run_id!r}: no checkpoint {ckpt_path}")
        cl.update_run(run_id, status="RUNNING")
    else:
        ckpt_path = None
        if use_mlflow:
            exp_id = tracking.experiment_id(cl, cfg.tracking.experiment or cfg.name)
            run_tags = {tracking.TAG_FAMILY: cfg.family, **(tags or {})}
            if parent_run_id:
                run_tags[tracking.PARENT_TAG] = parent_run_id
            run = cl.create_run(exp_id, run_name=run_name, tags=run_tags)
            run_id = run.info.run_id
        else:
            run_id = uuid.uuid4().hex
        ckpt_dir = (Path(out_dir) / "checkpoints" / run_id).resolve()
    threads = torch.get_num_threads()
    try:
        result = _train_run(
            cfg,
            cl,
            run_id,
            exp_id,
            uri,
            ckpt_dir,
            ckpt_path,
            callbacks,
            progress,
            demos,
            resumed=resume is not None,
        )
    except BaseException as exc:
        if cl is not None:
            reason = f"{type(exc).__name__}: {exc}"
            try:
                tracking.terminate(cl, run_id, tracking.failure_status(exc), reason)
            except Exception:  # noqa: BLE001 - never hide the original error
                pass
        raise
    finally:
        torch.set_num_threads(threads)
    if cl is not None:
        tracking.terminate(cl, run_id, "FINISHED")
    return result


def _train_run(
    cfg, cl, run_id, exp_id, uri, ckpt_dir, ckpt_path, callbacks, progress, demos, *, resumed: bool
) -> TrainResult:
    seed_all(cfg)
    dm = build_datamodule(cfg, demos)
    model = build_model_for(cfg, dm)
    data_hash = dm.demos.content_hash()
    logger = False
    if cl is not None:
        from vaedmp.train.callbacks import RunOwnedMLFlowLogger

        if not resumed:
            params = flatten_config(cfg)
            params["data.name"] = dm.demos.name
            params["data.hash"] = data_hash
            params["data.n_demos"] = str(dm.demos.n_demos)
            params["data.n_dims"] = str(dm.n_dims)
            params["data.classes"] = ",".join(dm.classes)
            tracking.log_params(cl, run_id, params)
            cl.set_tag(run_id, tracking.TAG_DATA_NAME, dm.demos.name)
            cl.set_tag(run_id, tracking.TAG_DATA_HASH, data_hash)
            cl.set_tag(run_id, tracking.TAG_CHECKPOINT_DIR, str(ckpt_dir))
            tracking.log_text(cl, run_id, cfg.to_yaml(), CONFIG_ARTIFACT)
        logger = RunOwnedMLFlowLogger(tracking_uri=uri, run_id=run_id)

    plateau = plateau_callback(cfg, dm, model)
    trainer, _ = build_trainer(
        cfg,
        logger=logger,
        checkpoint_dir=ckpt_dir,
        callbacks=[*callbacks, *([plateau] if plateau is not None else [])],
        progress=progress,
        label=cfg.family,
        trainable=model.trainable,
    )
    module = build_module(cfg, model, dm)
    trainer.fit(
        module,
        train_dataloaders=dm.train_dataloader(),
        val_dataloaders=dm.val_dataloader(),
        ckpt_path=str(ckpt_path) if ckpt_path is not None else None,
    )
    model = module.model.cpu().eval()
    convergence = convergence_record(plateau, trainer.current_epoch, model.trainable)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    metrics.update(evaluate(model, dm.demos_train, prefix="train"))
    if dm.demos_val is not None:
        metrics.update(evaluate(model, dm.demos_val, prefix="val"))
    if cl is not None:
        final = {
            k: v
            for k, v in metrics.items()
            if k.startswith(("train/recon", "train/gen", "val/recon", "val/gen"))
        }
        final["convergence/epochs"] = float(convergence["epochs"])
        if convergence["converged"] is not None:
            final["convergence/converged"] = float(convergence["converged"])
        if convergence["change"] is not None:
            final["convergence/rel_change"] = float(convergence["change"])
        tracking.log_metrics(cl, run_id, final, step=trainer.global_step)
        cl.set_tag(run_id, TAG_CONVERGED, _converged_word(convergence["converged"]))
        if convergence["criterion"]:
            cl.set_tag(run_id, TAG_CRITERION, convergence["criterion"])
        _log_artifacts(cl, run_id, cfg, model, dm, ckpt_dir)
    return TrainResult(
        run_id=run_id,
        experiment_id=exp_id,
        model=model,
        demos=dm.demos,
        datamodule=dm,
        metrics=metrics,
        config=cfg,
        checkpoint_path=ckpt_dir / "last.ckpt",
        tracking_uri=uri,
        convergence=convergence,
    )


# ---------------------------------------------------------------------------------- convergence
TAG_CONVERGED = "vaedmp.converged"
TAG_CRITERION = "vaedmp.convergence"


def plateau_callback(cfg: RunConfig, dm: MotionDataModule, model: MovementModel):
    """The :class:`~vaedmp.train.callbacks.PlateauStopping` of ``trainer.plateau_tol`` (None when
    the config asks for a fixed number of epochs or the model is fitted in closed form)."""
    from vaedmp.errors import ConfigError
    from vaedmp.train.callbacks import PlateauStopping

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


def convergence_record(plateau, epochs: int, trainable: bool = True) -> dict[str, Any]:
    """What a run says about its convergence (see :attr:`TrainResult.convergence`)."""
    if plateau is None:
        return {"converged": None, "epochs": int(epochs), "criterion": None, "change": None}
    return {
        "converged": bool(plateau.converged),
        "epochs": int(epochs),
        "criterion": plateau.criterion,
        "change": plateau.last_change,
    }


def _converged_word(converged: bool | None) -> str:
    return "unknown" if converged is None else ("true" if converged else "false")


def run_convergence(run: Any) -> dict[str, Any]:
    """The convergence record of a finished MLflow run (its tags and metrics)."""
    tags, metrics = run.data.tags, run.data.metrics
    word = tags.get(TAG_CONVERGED, "unknown")
    return {
        "converged": None if word == "unknown" else word == "true",
        "epochs": int(metrics.get("convergence/epochs", 0)),
        "criterion": tags.get(TAG_CRITERION),
        "change": metrics.get("convergence/rel_change"),
    }


# ---------------------------------------------------------------------------------- artifacts
def model_payload(cfg: RunConfig, model: MovementModel, dm: MotionDataModule) -> dict[str, Any]:
    """The ``model.pt`` content: plain tensors, strings and numbers (weights_only loadable)."""
    mean, scale = dm.stats
    return {
        "family": cfg.family,
        "config": _plain(model.config_dict()),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "stats": {"mean": torch.as_tensor(mean), "scale": torch.as_tensor(scale)},
        "data": _plain(cfg.to_dict()["data"]),
        "data_hash": dm.demos.content_hash(),
        "classes": list(dm.classes),
    }


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


def _log_artifacts(
    cl, run_id: str, cfg: RunConfig, model: MovementModel, dm: MotionDataModule, ckpt_dir: Path
) -> None:
    with tempfile.TemporaryDirectory(prefix="vaedmp-artifacts-") as tmp:
        tmp_path = Path(tmp)
        pt = tmp_path / MODEL_ARTIFACT
        torch.save(model_payload(cfg, model, dm), pt)
        tracking.log_file(cl, run_id, pt)
        if cfg.tracking.log_checkpoint and (ckpt_dir / "last.ckpt").is_file():
            tracking.log_file(cl, run_id, ckpt_dir / "last.ckpt", "checkpoints")
        demos = dm.demos_val if dm.demos_val is not None else dm.demos_train
        idx = one_per_class(demos)
        try:
            fig = reconstruction_figure(tmp_path / "reconstruction.png", model, demos, idx)
            tracking.log_file(cl, run_id, fig, "figures")
        except VaedmpError:
            raise
        except Exception as exc:  # noqa: BLE001 - a figure never fails a finished training
            cl.set_tag(run_id, "vaedmp.figure_error", f"{type(exc).__name__}: {exc}"[:500])
        if cfg.tracking.record:
            rrd = _record(tmp_path / "recording.rrd", model, demos, idx, cfg, run_id)
            tracking.log_file(cl, run_id, rrd)


def one_per_class(demos: Demonstrations) -> list[int]:
    """Index of the first demonstration of each movement type, in class order."""
    first: dict[str, int] = {}
    for i, c in enumerate(demos.labels):
        first.setdefault(c, i)
    return [first[c] for c in sorted(first)]


def _record(path: Path, model, demos, idx, cfg: RunConfig, run_id: str) -> Path:
    from vaedmp.viz.recording import record_models

    return record_models(
        path,
        demos,
        {cfg.family: model},
        metadata={"run_id": run_id, "config": cfg.to_dict()},
        indices=idx,
    )


def reconstruction_figure(
    path: Path,
    model: MovementModel,
    demos: Demonstrations,
    indices: Sequence[int],
    n_joints: int = 4,
) -> Path:
    """A PNG: rows = one demonstration per class, columns = the most moving joints; ground truth,
    reconstruction and (where the model has dynamics) generation, in radians."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from vaedmp.train.evaluate import predictions

    sub = demos.subset(list(indices))
    pred = predictions(model, sub)
    joints = np.argsort(-sub.values.std(axis=(0, 1)))[: min(n_joints, sub.n_dims)]
    rows, cols = len(indices), len(joints)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.2 * rows), squeeze=False)
    t = sub.times
    for r in range(rows):
        for c, j in enumerate(joints):
            ax = axes[r][c]
            ax.plot(t, sub.values[r, :, j], "k-", lw=1.5, label="ground truth")
            ax.plot(t, pred["recon"][r, :, j], "C0--", lw=1.2, label="reconstruction")
            if "gen" in pred:
                ax.plot(t, pred["gen"][r, :, j], "C1:", lw=1.2, label="generation")
            ax.set_title(f"{sub.labels[r]}: {sub.joint_names[j]}", fontsize=8)
            ax.tick_params(labelsize=7)
    axes[0][0].legend(fontsize=6)
    fig.supxlabel("time (s)", fontsize=8)
    fig.supylabel("rad", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------------------- load
def load_run(
    run_id: str, tracking_uri: str | None = None, *, demos: Demonstrations | None = None
) -> LoadedRun:
    """Rebuild a trained model and its data from an MLflow run.

    Raises:
        VaedmpError: an unknown run id (named), a run without ``model.pt``.
    """
    from vaedmp.models.factory import build_model

    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri)
    run = tracking.get_run(cl, run_id)
    with tempfile.TemporaryDirectory(prefix="vaedmp-load-") as tmp:
        pt = tracking.download(run_id, MODEL_ARTIFACT, uri, tmp)
        payload = torch.load(pt, weights_only=True, map_location="cpu")
        cfg_path = tracking.download(run_id, CONFIG_ARTIFACT, uri, tmp)
        cfg = load_config(cfg_path, check_model_keys=False)
    model = build_model(payload["family"], **payload["config"])
    model.load_state_dict(payload["state_dict"])
    model.eval()
    stats = (payload["stats"]["mean"].numpy(), payload["stats"]["scale"].numpy())
    if demos is None:
        dm = MotionDataModule(**payload["data"]).setup()
        demos = dm.demos
    demos = demos.with_statistics(*stats)
    return LoadedRun(
        model=model,
        demos=demos,
        config=cfg,
        run_id=run_id,
        stats=stats,
        tracking_uri=uri,
        convergence=run_convergence(run),
    )


def run_config(run_id: str, tracking_uri: str | None = None) -> RunConfig:
    """The resolved config.yaml a run logged (for ``fit --resume RUN_ID`` without ``-c``)."""
    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri)
    tracking.get_run(cl, run_id)
    with tempfile.TemporaryDirectory(prefix="vaedmp-cfg-") as tmp:
        return load_config(tracking.download(run_id, CONFIG_ARTIFACT, uri, tmp))


__all__ = [
    "TrainResult",
    "LoadedRun",
    "train",
    "load_run",
    "run_config",
    "build_trainer",
    "build_datamodule",
    "build_model_for",
    "build_module",
    "model_payload",
    "reconstruction_figure",
]
