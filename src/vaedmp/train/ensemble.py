"""Ensembles: K runs of one model shape trained in one process as one batched model.

``train_ensemble([cfg_seed0, cfg_seed1, cfg_seed2])`` trains the members side by side: their
parameters are stacked along a leading K axis and one ``torch.func.vmap`` of the family's own
``loss`` computes all K losses in one batched forward and backward. On a CPU these models are
small, and K of them batched make fewer, larger operations than K runs one after another.

Each member stays what :func:`vaedmp.train.api.train` would have made of its config: its own
MLflow run (params, per-epoch metrics, convergence record, ``model.pt``, the MLflow Model,
figure), its own data split and batch order (its seed), its own random draws (a torch random
state per member, swapped in while its batch noise is drawn, so the draws are those of training
it alone), its own annealing, gradient clipping (the norm over its own gradients), AdamW step
(:class:`StackedAdamW`: elementwise, with a learning rate and weight decay per member) and
plateau criterion. A member that has converged (or reached its ``max_epochs``) is finished at
that epoch and leaves the stack (:meth:`_Stack.keep`), so that the others go on without
computing it. The result equals training each member alone to float
tolerance (``tests/test_train_ensemble.py``).

What members may differ in: :data:`FREE_KEYS` (seed, learning rate, weight decay, annealing,
clipping, epochs, the plateau settings, and the loss weights and scales the models keep as
buffers: ``encoder_kl``, ``w_scale``, ``eps_scale``), and for VAE-DMP the DMP's ``alpha``
(:data:`ALPHA_FREE_FAMILIES`: each member computes eq. 8 with its own); everything else --
family, model sizes, the other DMP constants, data -- must be equal (:func:`shape_key`).
Ensembles train on the CPU, in 32-bit precision, without ``limit_*_batches`` or
``max_steps`` (:func:`unsupported`); they write no ``last.ckpt`` (an interrupted ensemble is
trained again; the experiments rerun unfinished runs anyway), so their runs cannot be continued
with ``--resume``.

Shapes: K members, B batch, L steps, D joints, N demonstrations of the data set.
"""

from __future__ import annotations

import contextlib
import copy
import json
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from vaedmp.data.batch import Batch
from vaedmp.dmp import core
from vaedmp.errors import VaedmpError
from vaedmp.train import tracking
from vaedmp.train.api import (
    RunContext,
    TrainResult,
    _log_artifacts,
    _log_run_end,
    _log_run_start,
    _open_run,
    build_datamodule,
    build_model_for,
    seed_all,
)
from vaedmp.train.callbacks import (
    NonFiniteLossError,
    PlateauStopping,
    anneal_c,
    convergence_record,
    plateau_callback,
)
from vaedmp.train.config import RunConfig, load_config, resolved_dict
from vaedmp.train.evaluate import evaluate
from vaedmp.train.module import EVAL_NAMES
from vaedmp.train.stacked_optim import StackedAdamW, clip_member_grads

#: the config keys in which the members of one ensemble may differ
FREE_KEYS = (
    "seed",
    "data.seed",
    "trainer.lr",
    "trainer.weight_decay",
    "trainer.anneal_epochs",
    "trainer.grad_clip",
    "trainer.max_epochs",
    "trainer.min_epochs",
    "trainer.plateau_tol",
    "trainer.plateau_patience",
    "trainer.plateau_monitor",
    "trainer.checkpoint_every_s",  # ensembles write no checkpoints
    # loss weights and scales the models keep as buffers (components.register_scalar)
    "model.encoder_kl",
    "model.w_scale",
    "model.eps_scale",
)
#: the families whose members may also differ in ``model.alpha``: their training loss runs the
#: DMP step by step (eq. 8), which takes one alpha per member (:func:`vaedmp.dmp.core.with_alpha`);
#: the others' losses use the closed forms, whose operators are cached by the value of alpha
ALPHA_FREE_FAMILIES = ("vae_dmp",)
#: keys that say nothing about the training itself (names, tracking)
_IGNORED = ("name", "tracking")
#: a member's epoch metrics go to MLflow at most this often (and always before its run ends)
FLUSH_SECONDS = 5.0


def shape_key(config: RunConfig | Mapping[str, Any]) -> str:
    """What members of one ensemble share: the resolved config without :data:`FREE_KEYS`.

    For the :data:`ALPHA_FREE_FAMILIES` ``model.alpha`` is left out too. Two configs with the
    same key train as one batched model.
    """
    cfg = load_config(dict(config) if isinstance(config, Mapping) else config)
    d = cfg.to_dict()
    free = (*FREE_KEYS, "model.alpha") if cfg.family in ALPHA_FREE_FAMILIES else FREE_KEYS
    for key in (*free, *_IGNORED):
        section, _, name = key.rpartition(".")
        (d.get(section) or {} if section else d).pop(name, None)
    return json.dumps(d, sort_keys=True, default=str)


def unsupported(config: RunConfig | Mapping[str, Any]) -> str | None:
    """Why a config cannot be an ensemble member (None: it can)."""
    cfg = load_config(dict(config) if isinstance(config, Mapping) else config)
    t = cfg.trainer
    if cfg.family in ("joint_dmp", "joint_dmp_rhythmic"):
        return "the joint-space DMP is fitted in closed form"
    if cfg.family == "promp":
        return "the ProMP is fitted in closed form"
    if t.accelerator not in ("cpu", "auto") or str(t.devices) not in ("auto", "1"):
        return "ensembles train on one CPU device"
    if str(t.precision) not in ("32", "32-true"):
        return "ensembles train in 32-bit precision"
    if t.limit_train_batches is not None or t.limit_val_batches is not None:
        return "limit_train_batches / limit_val_batches are not supported"
    if t.max_steps not in (None, -1):
        return "max_steps is not supported"
    return None


# ---------------------------------------------------------------------------------- members
class _LossCall(nn.Module):
    """``model.loss`` as a module call, so that ``torch.func.functional_call`` can run it."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, fields: dict[str, Tensor], c: Tensor, noise: dict[str, Tensor]):
        return self.model.loss(Batch(**fields), c, noise=noise)


@dataclass
class Member:
    """One run of an ensemble: its context, data, own model copy, random state and record."""

    ctx: RunContext
    dm: Any
    model: Any
    plateau: PlateauStopping | None
    rng: Tensor
    active: bool = True
    epochs: int = 0
    steps: int = 0
    failure: BaseException | None = None
    last: dict[str, float] = field(default_factory=dict)
    wall: float = 0.0
    finished: bool = False
    #: epoch metrics not yet sent to MLflow (:meth:`flush`), and when they last were
    pending: list = field(default_factory=list)
    flushed_at: float = field(default_factory=time.perf_counter)
    #: the member's training batches (its own split and seeded order), made once
    loader: Any = None
    #: called after each validation epoch with (epoch, metrics), 0-based like Lightning's
    #: ``current_epoch``; an exception it raises (a sweep's ``TrialPruned``) ends the member
    on_epoch: Callable[[int, dict[str, float]], None] | None = None

    @property
    def cfg(self) -> RunConfig:
        return self.ctx.cfg

    def log(self, metrics: dict[str, float]) -> None:
        """Keep this epoch's metrics (stamped now, at the member's step), sent in batches.

        They go to MLflow every :data:`FLUSH_SECONDS`: one MLflow call per epoch costs about
        10-20 ms on SQLite, a sizeable share of an epoch of the small single-movement models.
        """
        if self.ctx.client is None:
            return
        self.pending += tracking.metric_items(metrics, self.steps)
        if time.perf_counter() - self.flushed_at >= FLUSH_SECONDS:
            self.flush()

    def flush(self) -> None:
        """Send the kept epoch metrics to MLflow (before the run ends, however it ends)."""
        if self.ctx.client is not None and self.pending:
            tracking.log_items(self.ctx.client, self.ctx.run_id, self.pending)
        self.pending = []
        self.flushed_at = time.perf_counter()

    def draw(self, fn) -> Any:
        """Run ``fn()`` with this member's torch random state (kept for the next draw)."""
        outer = torch.get_rng_state()
        torch.set_rng_state(self.rng)
        try:
            return fn()
        finally:
            self.rng = torch.get_rng_state()
            torch.set_rng_state(outer)


def _open_member(
    config: Mapping[str, Any] | RunConfig,
    *,
    tracking_uri: str | None,
    run_name: str | None,
    tags: Mapping[str, str] | None,
    out_dir: Path,
    demos: Any = None,
    parent_run_id: str | None = None,
) -> Member:
    """The MLflow run, data and initial model of one member, as :func:`train` makes them."""
    cfg = load_config(dict(config) if isinstance(config, Mapping) else config)
    reason = unsupported(cfg)
    if reason:
        raise VaedmpError(f"cannot train {cfg.name!r} in an ensemble: {reason}")
    ctx = _open_run(
        cfg,
        tracking_uri=tracking_uri,
        resume=None,
        parent_run_id=parent_run_id,
        run_name=run_name,
        tags=dict(tags or {}),
        out_dir=out_dir,
        progress=False,
        demos=demos,
    )
    try:
        outer = torch.get_rng_state()
        seed_all(cfg)
        dm = build_datamodule(cfg, demos)
        model = build_model_for(cfg, dm)
        rng = torch.get_rng_state()  # where a run alone starts its first training step
        torch.set_rng_state(outer)
        ctx = replace(ctx, cfg=load_config(resolved_dict(cfg)))
        if ctx.client is not None:
            _log_run_start(ctx, dm)
        plateau = plateau_callback(ctx.cfg, dm, model)
    except BaseException as exc:
        _fail(ctx, exc)
        raise
    return Member(
        ctx=ctx,
        dm=dm,
        model=model.train(),
        plateau=plateau,
        rng=rng,
        loader=dm.train_dataloader(),
    )


def _fail(ctx: RunContext, exc: BaseException) -> None:
    if ctx.client is not None:
        with contextlib.suppress(Exception):
            reason = f"{type(exc).__name__}: {exc}"
            tracking.terminate(ctx.client, ctx.run_id, tracking.failure_status(exc), reason)


def _check_alike(members: Sequence[Member]) -> None:
    keys = {shape_key(m.cfg) for m in members}
    if len(keys) > 1:
        raise VaedmpError(
            "ensemble members must differ only in " + ", ".join(FREE_KEYS) + " (and "
            f"model.alpha for {', '.join(ALPHA_FREE_FAMILIES)}); "
            f"{members[0].cfg.name!r} and others differ elsewhere"
        )
    lengths = {len(m.dm.train_dataloader()) for m in members}
    if len(lengths) > 1:
        raise VaedmpError(
            f"ensemble members have different numbers of training batches {sorted(lengths)} "
            "(their data splits differ in size); train them one by one"
        )


# ---------------------------------------------------------------------------------- training
class _Stack:
    """The members' parameters and buffers stacked along K, and the batched loss over them."""

    def __init__(self, members: Sequence[Member]):
        self.members = list(members)
        self.call = _LossCall(copy.deepcopy(members[0].model)).train()
        wrapped = [_LossCall(m.model) for m in members]
        self.params = {
            name: torch.stack([dict(w.named_parameters())[name].detach() for w in wrapped])
            .clone()
            .requires_grad_(True)
            for name, _ in self.call.named_parameters()
        }
        self.buffers = {
            name: torch.stack([dict(w.named_buffers())[name] for w in wrapped])
            for name, _ in self.call.named_buffers()
        }
        self.tables = torch.stack([m.dm.values for m in members])  # (K, N, T, D)
        # one alpha per member where they differ (ALPHA_FREE_FAMILIES); else member 0's float,
        # so that an ensemble of seeds computes exactly as its runs alone
        alphas = [float(m.model.dmp.alpha) for m in members if hasattr(m.model, "dmp")]
        self.alpha = torch.tensor(alphas, dtype=torch.float64) if len(set(alphas)) > 1 else None
        dims = (0, 0, 0, 0, 0, None if self.alpha is None else 0)
        self._loss = torch.func.vmap(self._one, in_dims=dims)

    def _one(self, params, buffers, fields, c, noise, alpha):
        if alpha is None:
            return torch.func.functional_call(self.call, (params, buffers), (fields, c, noise))
        model = self.call.model
        dmp = model.dmp
        model.dmp = core.with_alpha(dmp, alpha)  # this member's alpha, a 0-dim tensor
        try:
            return torch.func.functional_call(self.call, (params, buffers), (fields, c, noise))
        finally:
            model.dmp = dmp

    def loss(self, batches: Sequence[Batch], c: Tensor, training: bool):
        """(K,) losses and {term: (K,)} of every member on its own batch and noise draws."""
        self.call.train(training)
        noises = [
            m.draw(lambda m=m, b=b: m.model.train(training).draw_noise(b))
            for m, b in zip(self.members, batches)
        ]
        fields = {
            k: torch.stack([getattr(b, k) for b in batches])
            for k in ("x", "t", "x_start", "x_goal", "demo", "demo_index", "label")
        }
        fields["table"] = self.tables
        noise = {k: torch.stack([n[k] for n in noises]) for k in noises[0]}
        return self._loss(self.params, self.buffers, fields, c, noise, self.alpha)

    @torch.no_grad()
    def keep(self, rows: Sequence[int]) -> None:
        """Keep only the members at positions ``rows`` (in this order) in the stack."""
        idx = torch.tensor(list(rows), dtype=torch.long)
        self.members = [self.members[i] for i in rows]
        self.params = {
            name: p.detach()[idx].clone().requires_grad_(True) for name, p in self.params.items()
        }
        self.buffers = {name: b[idx] for name, b in self.buffers.items()}
        self.tables = self.tables[idx]
        if self.alpha is not None:
            self.alpha = self.alpha[idx]

    @torch.no_grad()
    def export(self, k: int, model: nn.Module) -> nn.Module:
        """Member k's current parameters copied into ``model`` (its own module)."""
        for name, p in _LossCall(model).named_parameters():
            p.copy_(self.params[name][k])
        return model


def _sum_terms(sums: dict[str, Tensor], loss: Tensor, terms: Mapping[str, Tensor], n: int):
    """Add a step's (K,) loss and terms, weighted by the batch size, to the epoch sums."""
    for name, value in {"loss": loss.detach(), **terms}.items():
        if name in EVAL_NAMES:
            name = f"batch_{name}"
        sums[name] = sums.get(name, 0.0) + value.detach() * n


def _fit(members: Sequence[Member], stack: _Stack) -> None:
    """Train every member until it converges, reaches its max_epochs or fails.

    The stack holds the active members only: one that is done leaves it at the end of the
    epoch (parameters, buffers, optimiser state and clipping norm alike).
    """
    opt = StackedAdamW(
        list(stack.params.values()),
        lr=torch.tensor([m.cfg.trainer.lr for m in members]),
        weight_decay=torch.tensor([m.cfg.trainer.weight_decay for m in members]),
    )
    clip = torch.tensor([m.cfg.trainer.grad_clip or math.inf for m in members])
    t0 = time.perf_counter()
    epoch = 0
    while stack.members:
        live = stack.members
        for m in live:
            m.loader.sampler.set_epoch(epoch)
        c = torch.tensor([anneal_c(epoch, m.cfg.trainer.anneal_epochs) for m in live])
        sums: dict[str, Tensor] = {}
        count = 0
        for batches in zip(*(m.loader for m in live)):
            loss, terms = stack.loss(batches, c, training=True)
            _check_finite(live, loss, terms, epoch)
            loss.sum().backward()
            clip_member_grads(opt.params, clip)
            opt.step()
            opt.zero_grad()
            _sum_terms(sums, loss, terms, len(batches[0]))
            count += len(batches[0])
        epoch += 1
        means = {f"train/{k}": v / count for k, v in sums.items()}
        _end_epoch(live, stack, epoch, means, c, len(live[0].loader))
        for k, m in enumerate(live):
            if m.active and m.epochs >= m.cfg.trainer.max_epochs:
                _retire(m, stack, k)
            if not m.active and not m.wall:
                m.wall = time.perf_counter() - t0
        rows = [k for k, m in enumerate(live) if m.active]
        if len(rows) < len(live):
            stack.keep(rows)
            opt.keep(rows, list(stack.params.values()))
            clip = clip[rows]


def _check_finite(members, loss: Tensor, terms: Mapping[str, Tensor], epoch: int) -> None:
    """Fail (and retire) the active members whose loss is NaN/inf, before their step."""
    bad = ~torch.isfinite(loss.detach())
    for k in torch.nonzero(bad).flatten().tolist():
        m = members[k]
        if not m.active:
            continue
        names = [n for n, v in terms.items() if not bool(torch.isfinite(v[k]))]
        msg = f"training loss is {float(loss[k])} at epoch {epoch}, step {m.steps}"
        if names:
            msg += f" (non-finite terms: {', '.join(names)})"
        m.failure = NonFiniteLossError(msg + "; stopped before the optimiser step")
        m.active = False


def _end_epoch(members, stack: _Stack, epoch: int, means, c: Tensor, steps: int) -> None:
    """Per active member: validation when due, the epoch's metrics, the plateau decision."""
    for k, m in enumerate(members):
        if not m.active:
            continue
        m.epochs, m.steps = epoch, m.steps + steps
        metrics = {name: float(v[k]) for name, v in means.items()}
        metrics["train/anneal_c"] = float(c[k])
        every = m.cfg.trainer.check_val_every_n_epoch
        if m.dm.val_dataloader() is not None and epoch % every == 0:
            metrics.update(_validate(m, stack, k))
        metrics["epoch"] = float(epoch - 1)
        m.last = metrics
        m.log(metrics)
        if m.on_epoch is not None and any(name.startswith("val/") for name in metrics):
            try:
                m.on_epoch(epoch - 1, metrics)
            except Exception as exc:  # noqa: BLE001 - a pruned trial: it ends, the others go on
                m.failure = exc
                m.active = False
                continue
        if m.plateau is not None:
            value = metrics.get(m.plateau.monitor)
            if value is not None:
                m.plateau.record(epoch, value)
            if m.plateau.check(epoch):
                _retire(m, stack, k)


@torch.no_grad()
def _validate(m: Member, stack: _Stack, k: int) -> dict[str, float]:
    """Member k's validation loss at c = 1 (its own noise draws) and whole-demo errors."""
    sums: dict[str, Tensor] = {}
    count = 0
    model = stack.export(k, m.model).eval()
    for batch in m.dm.val_dataloader():
        noise = m.draw(lambda batch=batch: model.draw_noise(batch))
        loss, terms = model.loss(batch, 1.0, noise=noise)
        for name, value in {"loss": loss, **terms}.items():
            if name in EVAL_NAMES:
                name = f"batch_{name}"
            sums[name] = sums.get(name, 0.0) + value * len(batch)
        count += len(batch)
    metrics = {f"val/{name}": float(v) / count for name, v in sums.items()}
    metrics.update(evaluate(model, m.dm.demos_val, "val", m.dm.eval_steps("val")))
    model.train()
    return metrics


def _retire(m: Member, stack: _Stack, k: int) -> None:
    """Member k is done: its parameters go into its own model; the others train on."""
    stack.export(k, m.model)
    m.active = False


def _finish(m: Member) -> TrainResult:
    """What :func:`train` does after ``fit`` for one member: evaluation, MLflow, the result."""
    model = m.model.cpu().eval()
    convergence = convergence_record(m.plateau, m.epochs, True)
    metrics = dict(m.last)
    metrics.update(evaluate(model, m.dm.demos_train, "train", m.dm.eval_steps("train")))
    if m.dm.demos_val is not None:
        metrics.update(evaluate(model, m.dm.demos_val, "val", m.dm.eval_steps("val")))
    model_id = None
    ctx = m.ctx
    m.flush()
    if ctx.client is not None:
        _log_run_end(ctx, metrics, convergence, m.steps)
        model_id = _log_artifacts(ctx, model, m.dm)
        tracking.terminate(ctx.client, ctx.run_id, "FINISHED")
    m.finished = True
    return TrainResult(
        run_id=ctx.run_id,
        experiment_id=ctx.experiment_id,
        model=model,
        demos=m.dm.demos,
        datamodule=m.dm,
        metrics=metrics,
        config=ctx.cfg,
        checkpoint_path=None,
        tracking_uri=ctx.tracking_uri,
        convergence=convergence,
        model_id=model_id,
    )


def train_ensemble(
    configs: Sequence[RunConfig | Mapping[str, Any]],
    *,
    tracking_uri: str | None = None,
    run_names: Sequence[str | None] | None = None,
    tags: Sequence[Mapping[str, str] | None] | None = None,
    out_dir: str | Path = "outputs",
    threads: int | None = None,
    demos: Any = None,
) -> list[TrainResult]:
    """Train the runs of ``configs`` as one batched model; one :class:`TrainResult` each.

    Args:
        configs: run configs that differ only in :data:`FREE_KEYS` (e.g. seeds).
        tracking_uri: the MLflow store (as for :func:`vaedmp.train.api.train`).
        run_names: an MLflow run name per member (default: the usual name).
        tags: extra MLflow tags per member.
        out_dir: as for :func:`train` (ensembles write no checkpoints there).
        threads: torch threads for the batched model (default: the first config's
            ``trainer.num_threads``).
        demos: an already loaded data set instead of the configs' ``data.source``.

    Raises:
        VaedmpError: configs that cannot form an ensemble (the message says why); a member's
            NaN/inf loss (:class:`NonFiniteLossError`), raised after the other members have
            finished and been logged. Every member's MLflow run ends FINISHED or FAILED.
    """
    outcomes = train_members(
        configs,
        tracking_uri=tracking_uri,
        run_names=run_names,
        tags=tags,
        out_dir=out_dir,
        threads=threads,
        demos=demos,
    )
    for outcome in outcomes:
        if isinstance(outcome, BaseException):
            raise outcome
    return outcomes  # type: ignore[return-value]


def train_members(
    configs: Sequence[RunConfig | Mapping[str, Any]],
    *,
    tracking_uri: str | None = None,
    run_names: Sequence[str | None] | None = None,
    tags: Sequence[Mapping[str, str] | None] | None = None,
    out_dir: str | Path = "outputs",
    threads: int | None = None,
    demos: Any = None,
    parent_run_id: str | None = None,
    on_epoch: Sequence[Callable[[int, dict[str, float]], None] | None] | None = None,
) -> list[TrainResult | BaseException]:
    """:func:`train_ensemble` with an outcome per member: its result, or why it ended early.

    A member whose loss turned NaN/inf, or whose ``on_epoch`` hook raised (a sweep's pruner),
    ends at that epoch with its MLflow run FAILED (KILLED for a pruned trial); its exception is
    its outcome, and the others train on. ``parent_run_id`` nests every member's run under one
    MLflow run (a sweep's parent run); ``on_epoch`` gives a hook per member, called after each of
    its validation epochs with (0-based epoch, the epoch's metrics).

    Raises:
        VaedmpError: configs that cannot form an ensemble. An exception outside the members'
            own training (an interrupt, SIGTERM) ends every unfinished member's run and is raised.
    """
    if not configs:
        raise VaedmpError("train_ensemble needs at least one config")
    n = len(configs)
    names = list(run_names or [None] * n)
    extra = list(tags or [None] * n)
    hooks = list(on_epoch or [None] * n)
    if len(names) != n or len(extra) != n or len(hooks) != n:
        raise VaedmpError("train_ensemble: run_names, tags and on_epoch need one entry per config")
    previous = torch.get_num_threads()
    members: list[Member] = []
    try:
        for cfg, name, tag, hook in zip(configs, names, extra, hooks):
            member = _open_member(
                cfg,
                tracking_uri=tracking_uri,
                run_name=name,
                tags=tag,
                out_dir=Path(out_dir),
                demos=demos,
                parent_run_id=parent_run_id,
            )
            member.on_epoch = hook
            members.append(member)
        _check_alike(members)
        torch.set_num_threads(threads or members[0].cfg.trainer.num_threads or previous)
        _fit(members, _Stack(members))
        outcomes = [m.failure if m.failure is not None else _finish(m) for m in members]
    except BaseException as exc:
        for m in members:
            if not m.finished:
                with contextlib.suppress(Exception):
                    m.flush()
                _fail(m.ctx, m.failure or exc)
        raise
    finally:
        torch.set_num_threads(previous)
    for m in members:
        if m.failure is not None:
            with contextlib.suppress(Exception):
                m.flush()
            _fail(m.ctx, m.failure)
    return outcomes


__all__ = [
    "ALPHA_FREE_FAMILIES",
    "FREE_KEYS",
    "shape_key",
    "train_ensemble",
    "train_members",
    "unsupported",
]
