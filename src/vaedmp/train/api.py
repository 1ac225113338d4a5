"""``train(config) -> TrainResult`` and the builders it is made of.

``train`` is the plain-Python entry point that the CLI, the sweeps, the experiments and the
quickstart all call. One run: seed everything, build the data module and the model (n_dims /
n_steps linked from the data), train with Lightning (annealing of eq. 21, NaN/inf guard,
checkpoints in ``<out_dir>/checkpoints/<run_id>/``, whose ``run.lock`` the run holds while it
trains: :mod:`vaedmp.train.run_lock`; ``last.ckpt`` is written at the end of an epoch at most
every ``trainer.checkpoint_every_s`` seconds, and when the fit ends), evaluate on whole
demonstrations in radians, and log to MLflow: params (the flattened resolved config: every key
with its default), per-epoch metrics, the same resolved ``config.yaml``, the data set as a
dataset input, provenance tags (user, git commit), the weights as ``model.pt``
(:mod:`vaedmp.train.artifact`) and as the MLflow Model ``model``
(:mod:`vaedmp.train.mlflow_model`), a figure of reconstructions and the Rerun
recording. Reading a run back is :mod:`vaedmp.train.runs`.
"""

from __future__ import annotations

import contextlib
import dataclasses
import sys
import tempfile
import uuid
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from vaedmp.data.datamodule import MotionDataModule
from vaedmp.data.demos import Demonstrations, one_per_class
from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.models.base import MovementModel
from vaedmp.train import run_lock, tracking
from vaedmp.train.artifact import CONFIG_ARTIFACT, MODEL_ARTIFACT, check_checkpoint, save_model
from vaedmp.train.config import (
    ONE_DEVICE,
    RunConfig,
    TrainerConfig,
    check_model_values,
    flatten_config,
    load_config,
    named_device_count,
    resolved_dict,
)
from vaedmp.train.evaluate import evaluate
from vaedmp.train.runs import TAG_CONVERGED, TAG_CRITERION, converged_word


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
        model_id: the run's MLflow Model (``models:/<model_id>``; None when tracking is off).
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
    model_id: str | None = None


@dataclass(frozen=True)
class RunContext:
    """Where one :func:`train` run goes: its MLflow run, checkpoints and Lightning extras.

    Attributes:
        cfg: the resolved config.
        client: the MLflow client (None when tracking is off).
        run_id: the MLflow run id (a local uuid when tracking is off).
        experiment_id: the MLflow experiment id (None when tracking is off).
        tracking_uri: the MLflow tracking URI (None when tracking is off).
        checkpoint_dir: where ``last.ckpt`` and the epoch checkpoints go.
        resume_from: the ``last.ckpt`` to continue from (None: a new run).
        callbacks: extra Lightning callbacks.
        progress: progress bar or epoch lines (False: quiet).
        demos: an already loaded data set instead of ``cfg.data.source``.
    """

    cfg: RunConfig
    client: Any
    run_id: str
    experiment_id: str | None
    tracking_uri: str | None
    checkpoint_dir: Path
    resume_from: Path | None = None
    callbacks: Sequence[Any] = ()
    progress: bool = True
    demos: Demonstrations | None = None

    @property
    def resumed(self) -> bool:
        """Whether the run continues an earlier one."""
        return self.resume_from is not None


# ---------------------------------------------------------------------------------- building
def build_datamodule(cfg: RunConfig, demos: Demonstrations | None = None) -> MotionDataModule:
    """The config's data module, set up (``demos`` replaces the config's source)."""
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

    Run its ``fit`` inside :func:`~vaedmp.train.callbacks.lightning_output` for :func:`train`'s
    warnings and notices.

    Returns:
        (trainer, the annealing callback).
    """
    import lightning.pytorch as pl

    from vaedmp.train.callbacks import (
        AnnealingCallback,
        EpochCheckpoint,
        EpochLine,
        NonFiniteGuard,
    )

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
        cbs.append(EpochCheckpoint(str(checkpoint_dir), t.checkpoint_every_s))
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
    """The LightningModule around ``model`` with the config's optimiser settings."""
    from vaedmp.train.module import MovementModule

    return MovementModule(
        model,
        lr=cfg.trainer.lr,
        weight_decay=cfg.trainer.weight_decay,
        demos_train=dm.demos_train,
        demos_val=dm.demos_val,
        val_steps=dm.eval_steps("val"),
        stats=dm.stats,
    )


def seed_all(cfg: RunConfig) -> None:
    """Seed Python, numpy and torch and set the config's torch thread count."""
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
        run_name: the MLflow run name (default: :func:`~vaedmp.train.tracking.default_run_name`).
        tags: extra MLflow tags.
        resume: an MLflow run id to continue: the same run and ``last.ckpt``, annealing included.
        progress: Lightning's progress bar on a TTY, else one line per epoch; False: quiet.
        out_dir: checkpoints go to ``<out_dir>/checkpoints/<run_id>/``.
        demos: an already loaded data set instead of ``config.data.source``.
        overrides: ``"section.key=value"`` strings applied on top of ``config``.

    Raises:
        VaedmpError: bad config, bad data, a non-finite loss, an unknown run to resume. On any
            exception from fit the MLflow run ends FAILED (KILLED for a pruned trial) with the
            reason in the tag ``vaedmp.failure``, and the exception is re-raised.
        RunBusyError: ``resume`` of a run that another process is training
            (:mod:`vaedmp.train.run_lock`); the run is left as it is.
    """
    cfg = load_config(config, list(overrides))
    check_device(cfg.trainer)
    if demos is None:  # the model's own value checks, before a run exists (as ``fit`` does)
        check_model_values(cfg)
    # the run is created before the data is loaded, so that a data error is recorded too
    ctx = _open_run(
        cfg,
        tracking_uri=tracking_uri,
        resume=resume,
        parent_run_id=parent_run_id,
        run_name=run_name,
        tags=tags,
        out_dir=Path(out_dir),
        callbacks=callbacks,
        progress=progress,
        demos=demos,
    )
    cl, run_id = ctx.client, ctx.run_id
    try:  # one process per run: a resume of a run still training stops here, untouched
        lock = run_lock.hold(ctx.checkpoint_dir, run_id)
    except BaseException as exc:
        if cl is not None and not ctx.resumed:
            with contextlib.suppress(Exception):
                tracking.terminate(cl, run_id, "FAILED", f"{type(exc).__name__}: {exc}")
        raise
    threads = torch.get_num_threads()
    try:
        try:
            if ctx.resumed and cl is not None:
                cl.update_run(run_id, status="RUNNING")
            result = _train_run(ctx)
        except BaseException as exc:
            if cl is not None:
                reason = f"{type(exc).__name__}: {exc}"
                # never hide the original error behind one from ending the run
                with contextlib.suppress(Exception):
                    tracking.terminate(cl, run_id, tracking.failure_status(exc), reason)
            raise
        finally:
            torch.set_num_threads(threads)
        if cl is not None:
            tracking.terminate(cl, run_id, "FINISHED")
    finally:
        lock.release()  # after the run has ended: no resume can slip in before FINISHED
    return result


def check_device(t: TrainerConfig) -> None:
    """Refuse an accelerator or device this machine lacks, before any run is created.

    Lightning would raise its own traceback (``No supported gpu backend found!``) after the
    MLflow run had started, or, for ``devices`` that resolve to several GPUs, start one process
    per GPU, each opening its own MLflow run (:data:`~vaedmp.train.config.ONE_DEVICE`).

    Raises:
        ConfigError: ``trainer.accelerator`` gpu/cuda without a CUDA device visible to torch
            (a CPU wheel, or no driver), mps without MPS; ``trainer.devices`` "auto" or -1 on
            a machine with several GPUs, a GPU index it lacks, or anything but 1 / "auto" on a
            CPU or MPS device.
    """
    n_gpus = torch.cuda.device_count() if torch.cuda.is_available() else 0
    if t.accelerator in ("gpu", "cuda") and n_gpus == 0:
        raise ConfigError(
            "trainer.accelerator",
            t.accelerator,
            f"a CUDA device, and torch {torch.__version__} sees none (a CPU wheel, or no "
            "driver); use auto or cpu, or install the CUDA wheel as the README says",
        )
    if t.accelerator == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("trainer.accelerator", "mps", "an Apple MPS device (none here)")
    on_gpu = n_gpus > 0 and t.accelerator in ("gpu", "cuda", "auto")  # auto picks CUDA first
    if not on_gpu:
        if t.devices not in (1, "1", "auto"):
            raise ConfigError(
                "trainer.devices",
                t.devices,
                "1 or 'auto' on a CPU or MPS device (-1 and device indices name GPUs)",
            )
        return
    if named_device_count(t.devices) is None and n_gpus > 1:  # 'auto' and -1: every GPU
        raise ConfigError(
            "trainer.devices", t.devices, f"{ONE_DEVICE} (here it means all {n_gpus} GPUs)"
        )
    index = t.devices[0] if isinstance(t.devices, list) else None
    if isinstance(t.devices, str) and "," in t.devices:
        index = int(t.devices.split(",")[0])
    if index is not None and index >= n_gpus:
        raise ConfigError(
            "trainer.devices", t.devices, f"a GPU index below {n_gpus} (the GPUs torch sees)"
        )


def check_resume(cfg: RunConfig, run: Any, uri: str) -> None:
    """Refuse a resume that cannot continue ``run`` as it was, before the run is touched.

    A resumed run continues its own model on its own data from ``last.ckpt``; only the trainer
    (more epochs, another learning rate) and tracking settings may change. Another model or data
    setting (``-c`` of another config, ``--model.hidden 32``) failed to load the checkpoint
    after the run was set RUNNING, so that a FINISHED run ended FAILED (or, where the shapes
    happen to fit, trained another model under the run's old params and config.yaml). A
    FINISHED run that has trained ``trainer.max_epochs`` epochs has nothing left to train: its
    resume logged the final metrics a second time at the same step and replaced its model.

    Args:
        cfg: the config of the resume.
        run: the MLflow run to resume.
        uri: its tracking URI (its ``config.yaml`` is read from there).

    Raises:
        ConfigError: a model or data key other than the run's (naming the key, with the run's
            value), or ``trainer.max_epochs`` not above the epochs a FINISHED run has trained.
    """
    from vaedmp.train.runs import run_config

    run_id = run.info.run_id
    logged, wanted = resolved_dict(run_config(run_id, uri)), resolved_dict(cfg)
    for section in ("model", "data"):
        before, now = logged[section], wanted[section]
        for key in sorted(set(before) | set(now)):
            if before.get(key) != now.get(key):
                raise ConfigError(
                    f"{section}.{key}",
                    now.get(key),
                    f"the value of the resumed run {run_id}, {before.get(key)!r}: a resume "
                    "continues the run's own model on its own data (start a new fit for another)",
                )
    epochs = run.data.metrics.get("convergence/epochs")
    if run.info.status == "FINISHED" and epochs is not None and cfg.trainer.max_epochs <= epochs:
        raise ConfigError(
            "trainer.max_epochs",
            cfg.trainer.max_epochs,
            f"more than the {int(epochs)} epochs the FINISHED run {run_id} has trained (give "
            f"--trainer.max_epochs N > {int(epochs)} to train it on)",
        )


def _open_run(
    cfg: RunConfig,
    *,
    tracking_uri: str | None,
    resume: str | None,
    parent_run_id: str | None,
    run_name: str | None,
    tags: dict[str, str] | None,
    out_dir: Path,
    **extras: Any,
) -> RunContext:
    """The MLflow run (new, or the one to resume) and the checkpoint folder of a run.

    ``extras`` are the other :class:`RunContext` fields (``callbacks``, ``progress``, ``demos``).
    """
    use_mlflow = cfg.tracking.enabled
    uri = tracking.resolve_uri(tracking_uri or cfg.tracking.uri) if use_mlflow else None
    cl = tracking.client(uri) if use_mlflow else None
    exp_id: str | None = None
    ckpt_path: Path | None = None
    if resume is not None:
        if cl is None:
            raise VaedmpError("resume needs MLflow tracking (tracking.enabled is false)")
        run = tracking.get_run(cl, resume)
        run_id, exp_id = run.info.run_id, run.info.experiment_id
        ckpt_dir = Path(
            run.data.tags.get(tracking.TAG_CHECKPOINT_DIR) or out_dir / "checkpoints" / run_id
        )
        ckpt_path = ckpt_dir / "last.ckpt"
        if not ckpt_path.is_file():
            raise VaedmpError(f"cannot resume run {run_id!r}: no checkpoint {ckpt_path}")
        check_checkpoint(ckpt_path)  # before the run is touched: a bad file changes nothing
        check_resume(cfg, run, uri)  # train() sets it RUNNING once it holds the run's lock
    else:
        if cl is not None:
            exp_id = tracking.experiment_id(cl, cfg.tracking.experiment or cfg.name)
            run_tags = {**tracking.provenance_tags(), tracking.TAG_FAMILY: cfg.family}
            run_tags.update(tags or {})
            if parent_run_id:
                run_tags[tracking.PARENT_TAG] = parent_run_id
            name = run_name or tracking.default_run_name(cfg)
            run_id = cl.create_run(exp_id, run_name=name, tags=run_tags).info.run_id
        else:
            run_id = uuid.uuid4().hex
        ckpt_dir = (out_dir / "checkpoints" / run_id).resolve()
    return RunContext(
        cfg=cfg,
        client=cl,
        run_id=run_id,
        experiment_id=exp_id,
        tracking_uri=uri,
        checkpoint_dir=ckpt_dir,
        resume_from=ckpt_path,
        **extras,
    )


def _train_run(ctx: RunContext) -> TrainResult:
    seed_all(ctx.cfg)
    dm = build_datamodule(ctx.cfg, ctx.demos)
    model = build_model_for(ctx.cfg, dm)
    # the model is built, so its config is valid: from here on the config with every default
    ctx = dataclasses.replace(ctx, cfg=load_config(resolved_dict(ctx.cfg)))
    cfg, cl = ctx.cfg, ctx.client
    logger: Any = False
    if cl is not None:
        from vaedmp.train.callbacks import RunOwnedMLFlowLogger

        if not ctx.resumed:
            _log_run_start(ctx, dm)
        logged = _last_logged_step(cl, ctx.run_id) if ctx.resumed else None
        logger = RunOwnedMLFlowLogger(
            tracking_uri=ctx.tracking_uri, run_id=ctx.run_id, logged_through=logged
        )

    from vaedmp.train.callbacks import convergence_record, lightning_output, plateau_callback

    plateau = plateau_callback(cfg, dm, model)
    module = build_module(cfg, model, dm)
    # the Trainer prints its device banners when it is built: quiet from there on
    with lightning_output(ctx.progress):
        trainer, _ = build_trainer(
            cfg,
            logger=logger,
            checkpoint_dir=ctx.checkpoint_dir,
            callbacks=[*ctx.callbacks, *([plateau] if plateau is not None else [])],
            progress=ctx.progress,
            label=cfg.family,
            trainable=model.trainable,
        )
        trainer.fit(
            module,
            train_dataloaders=dm.train_dataloader(),
            val_dataloaders=dm.val_dataloader(),
            ckpt_path=str(ctx.resume_from) if ctx.resume_from is not None else None,
        )
    model = module.model.cpu().eval()
    convergence = convergence_record(plateau, trainer.current_epoch, model.trainable)
    metrics = {k: float(v) for k, v in trainer.callback_metrics.items() if v.numel() == 1}
    metrics.update(evaluate(model, dm.demos_train, "train", dm.eval_steps("train")))
    if dm.demos_val is not None:
        metrics.update(evaluate(model, dm.demos_val, "val", dm.eval_steps("val")))
    model_id = None
    if cl is not None:
        _log_run_end(ctx, metrics, convergence, trainer.global_step)
        model_id = _log_artifacts(ctx, model, dm)
    return TrainResult(
        run_id=ctx.run_id,
        experiment_id=ctx.experiment_id,
        model=model,
        demos=dm.demos,
        datamodule=dm,
        metrics=metrics,
        config=cfg,
        checkpoint_path=ctx.checkpoint_dir / "last.ckpt",
        tracking_uri=ctx.tracking_uri,
        convergence=convergence,
        model_id=model_id,
    )


def _last_logged_step(cl, run_id: str) -> int | None:
    """The last step of the run's per-epoch metrics (Lightning logs ``epoch`` with each of them)."""
    steps = [m.step for m in cl.get_metric_history(run_id, "epoch")]
    return max(steps) if steps else None


def _log_run_start(ctx: RunContext, dm: MotionDataModule) -> None:
    """Params, data tags, the dataset input and the resolved config of a new run."""
    cl, run_id = ctx.client, ctx.run_id
    data_hash = dm.demos.content_hash()
    tracking.log_dataset(cl, run_id, dm.demos.values, dm.demos.name, data_hash, ctx.cfg.data.source)
    params = flatten_config(ctx.cfg)
    params["data.name"] = dm.demos.name
    params["data.hash"] = data_hash
    params["data.n_demos"] = str(dm.demos.n_demos)
    params["data.n_dims"] = str(dm.n_dims)
    params["data.classes"] = ",".join(dm.classes)
    tracking.log_params(cl, run_id, params)
    cl.set_tag(run_id, tracking.TAG_DATA_NAME, dm.demos.name)
    cl.set_tag(run_id, tracking.TAG_DATA_HASH, data_hash)
    cl.set_tag(run_id, tracking.TAG_CHECKPOINT_DIR, str(ctx.checkpoint_dir))
    tracking.log_text(cl, run_id, ctx.cfg.to_yaml(), CONFIG_ARTIFACT)  # resolved: see _train_run


def _log_run_end(
    ctx: RunContext, metrics: dict[str, float], convergence: dict[str, Any], step: int
) -> None:
    """The whole-demonstration errors and the convergence record of a finished run."""
    cl, run_id = ctx.client, ctx.run_id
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
    tracking.log_metrics(cl, run_id, final, step=step)
    cl.set_tag(run_id, TAG_CONVERGED, converged_word(convergence["converged"]))
    if convergence["criterion"]:
        cl.set_tag(run_id, TAG_CRITERION, convergence["criterion"])


# ---------------------------------------------------------------------------------- artifacts
def _log_artifacts(ctx: RunContext, model: MovementModel, dm: MotionDataModule) -> str:
    """``model.pt``, the MLflow Model (its id returned), checkpoint, figure and recording."""
    from vaedmp.train.mlflow_model import default_mode, log_pyfunc

    cl, run_id, cfg = ctx.client, ctx.run_id, ctx.cfg
    data_hash = dm.demos.content_hash()
    with tempfile.TemporaryDirectory(prefix="vaedmp-artifacts-") as tmp:
        tmp_path = Path(tmp)
        model_pt = save_model(tmp_path / MODEL_ARTIFACT, cfg, model, dm)
        tracking.log_file(cl, run_id, model_pt)  # the plain file, as runs before models had it
        model_id = log_pyfunc(
            cl,
            run_id,
            model_pt,
            dm.demos_train.values[:1],
            replace=ctx.resumed,
            mode=default_mode(model),
        )
        last = ctx.checkpoint_dir / "last.ckpt"
        if cfg.tracking.log_checkpoint and last.is_file():
            tracking.log_file(cl, run_id, last, "checkpoints")
        demos = dm.demos_val if dm.demos_val is not None else dm.demos_train
        idx = one_per_class(demos.labels)
        try:
            from vaedmp.viz.plots import reconstruction_figure

            fig = reconstruction_figure(tmp_path / "reconstruction.png", model, demos, idx)
            tracking.log_file(cl, run_id, fig, "figures")
        except VaedmpError:
            raise
        except Exception as exc:  # noqa: BLE001 - a figure never fails a finished training
            cl.set_tag(run_id, "vaedmp.figure_error", f"{type(exc).__name__}: {exc}"[:500])
        if cfg.tracking.record:
            from vaedmp.viz.compare import record_models

            rrd = record_models(
                tmp_path / "recording.rrd",
                demos,
                {cfg.family: model},
                # data_hash: the run's (all its data), not that of the recorded subset
                metadata={"run_id": run_id, "config": cfg.to_dict(), "data_hash": data_hash},
                indices=idx,
            )
            tracking.log_file(cl, run_id, rrd)
    return model_id


__all__ = [
    "RunContext",
    "TrainResult",
    "build_datamodule",
    "build_model_for",
    "build_module",
    "build_trainer",
    "check_resume",
    "seed_all",
    "train",
]
