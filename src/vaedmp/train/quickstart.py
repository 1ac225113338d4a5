"""``vaedmp quickstart``: VAE-DMP, the AE-DMP twin, the joint-space DMP and ProMPs on the clips.

Trains the four methods on the same DeepMimic data and split (several movement types in one
model). The AE-DMP twin (family ``ae_dmp_twin``) is VAE-DMP without its noise -- the same MLP_w,
latent DMP and l_sub training -- so the comparison shows what the variational parts add; the
paper's own baseline AE-DMP [5] (family ``ae_dmp``) holds one movement type per model and is
left to ``configs/ae_dmp.yaml`` and the learning experiment. The quickstart reports the
validation reconstruction and generation errors (radians^2) per method and movement type, logs
every run to MLflow (experiment ``quickstart``), writes a Rerun recording of the four methods
against the ground truth and says how to open both. On 2 or more cores the two networks train
side by side in worker processes while the closed-form methods are fitted here. Progress goes
to the ``vaedmp`` logger; the report is returned for the command to print.
"""

from __future__ import annotations

import contextlib
import logging
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vaedmp.errors import ConfigError

log = logging.getLogger(__name__)

EXPERIMENT = "quickstart"
LATENT_DIM = 5

#: the shared data set: all default DeepMimic movement types, 70 steps, l_sub = 10 (sec. III-A)
DATA: dict[str, Any] = {
    "source": "deepmimic",
    "n_steps": 70,
    "l_sub": 10,
    "stride": 1,
    "batch_size": 64,
    "split": "demo",
    "val_fraction": 0.2,
    "seed": 0,
    "options": {"windows": 3},
}

#: training to convergence (as configs/humanoid_5d.yaml): stop once the validation loss changes
#: by less than 0.1 % between two 10-epoch windows; the epochs are the cap
CONVERGENCE: dict[str, Any] = {
    "plateau_tol": 1e-3,
    "plateau_patience": 10,
    "check_val_every_n_epoch": 2,
}

#: (display name, model section, trainer section); the learned models train to convergence
METHODS: tuple[tuple[str, dict[str, Any], dict[str, Any]], ...] = (
    (
        "VAE-DMP",
        {"family": "vae_dmp", "latent_dim": LATENT_DIM},
        {"lr": 2e-3, "anneal_epochs": 30, **CONVERGENCE},
    ),
    (
        "AE-DMP twin",
        {"family": "ae_dmp_twin", "latent_dim": LATENT_DIM},
        {"lr": 2e-3, "anneal_epochs": 0, **CONVERGENCE},
    ),
    ("DMP", {"family": "joint_dmp"}, {"max_epochs": 1, "anneal_epochs": 0}),
    ("ProMP", {"family": "promp"}, {"max_epochs": 1, "anneal_epochs": 0}),
)
#: the epoch cap of the learned models
DEFAULT_EPOCHS = 150
#: the families fitted in closed form (no network to train)
CLOSED_FORM = ("joint_dmp", "promp")


@dataclass
class QuickstartResult:
    """What :func:`quickstart` returns.

    Attributes:
        metrics: {method: the metrics of its run}.
        report: the result tables, what they mean and how to open MLflow and Rerun (the text
            ``vaedmp quickstart`` prints).
        runs: {method: MLflow run id}.
        tracking_uri: the MLflow tracking URI of the runs.
        recording: the Rerun recording (None when the data has no validation split).
    """

    metrics: dict[str, dict[str, float]]
    report: str
    runs: dict[str, str]
    tracking_uri: str
    recording: Path | None = None


def method_config(name: str, model: dict[str, Any], trainer: dict[str, Any], epochs: int) -> dict:
    """The run config of one quickstart method (``name`` is its display name)."""
    return {
        "name": EXPERIMENT,
        "seed": 0,
        "model": dict(model),
        "data": {**DATA, "options": dict(DATA["options"])},
        "trainer": {
            "max_epochs": epochs,
            "check_val_every_n_epoch": max(1, epochs // 4),
            **trainer,
        },
        "tracking": {"experiment": EXPERIMENT, "record": False, "log_checkpoint": False},
    }


def quickstart(
    epochs: int | None = None,
    tracking_uri: str | None = None,
    out: str | Path = "quickstart_out",
    progress: bool = True,
    workers: int | None = None,
) -> QuickstartResult:
    """Train the four methods, log them to MLflow, write the recording and the report.

    Args:
        epochs: the epoch cap of the two learned models (default :data:`DEFAULT_EPOCHS`); each
            stops earlier once its validation loss has converged (:data:`CONVERGENCE`).
        tracking_uri: MLflow URI (default: SQLite in ``out``).
        out: the output folder (MLflow store, checkpoints, recording).
        progress: Lightning's progress output of every run trained in this process.
        workers: processes for the two networks (default
            :func:`vaedmp.train.parallel.default_workers`: min(2, cores)); with 2 they train side
            by side while this process fits the DMP and the ProMP; 1 trains all here in turn.

    Returns:
        The metrics, run ids and recording, and the report text to print.

    Raises:
        ConfigError: ``epochs`` or ``workers`` below 1, a ``tracking_uri`` that is a plain
            path; checked before any folder, store or run is made.
    """
    from vaedmp.train import tracking
    from vaedmp.train.callbacks import logger_level
    from vaedmp.train.evaluate import results_table
    from vaedmp.train.parallel import default_workers as parallel_workers

    n = parallel_workers() if workers is None else int(workers)
    if n < 1:
        raise ConfigError("workers", workers, "a positive integer")
    n_epochs = DEFAULT_EPOCHS if epochs is None else int(epochs)
    if n_epochs < 1:  # each run would refuse it, after the store was made (or its worker broke)
        raise ConfigError("epochs", epochs, "a positive integer (the epoch cap of the networks)")
    uri = tracking.resolve_uri(tracking_uri) if tracking_uri else None  # a plain path: refused
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    uri = uri or f"sqlite:///{out / 'mlflow.db'}"
    log.info(
        "quickstart: VAE-DMP, the AE-DMP twin (VAE-DMP without noise), a joint-space DMP and "
        "ProMPs on the DeepMimic humanoid clips (to convergence, at most %d epochs, latent "
        "size %d)",
        n_epochs,
        LATENT_DIM,
    )
    t_start = time.perf_counter()
    # the quickstart logs its own progress lines: keep Lightning's start-up notices out of them
    with logger_level("lightning.pytorch", logging.WARNING):
        results, models, runs, demos_val = _train_methods(n_epochs, uri, out, progress, n)
    classes = sorted(set(demos_val.labels)) if demos_val is not None else None
    table = results_table(results, classes, prefix="val")
    lines = [
        table,
        results_table(results, None, prefix="train"),
        "VAE-DMP and the AE-DMP twin (VAE-DMP without its noise, not the paper's AE-DMP [5])\n"
        "encode held-out demonstrations with one shared model; the joint-space DMP is fitted\n"
        "to each demonstration it is shown (one DMP per movement), so its error is imitation of\n"
        "that demonstration, not generalisation from the others. The ProMP (one per movement\n"
        "type) is given only each demonstration's start and goal: its mean through them.",
    ]
    rrd = None
    if demos_val is not None:
        from vaedmp.data.demos import one_per_class
        from vaedmp.viz.compare import record_models

        log.info("writing the Rerun recording (the four methods vs ground truth)")
        rrd = record_models(
            out / "quickstart.rrd",
            demos_val,
            models,
            metadata={"runs": runs, "experiment": EXPERIMENT},
            indices=one_per_class(demos_val.labels),  # one demonstration per type, side by side
        )
        _log_everywhere(uri, runs, rrd, table)
    lines += [
        "",
        f"finished in {time.perf_counter() - t_start:.0f} s",
        f"MLflow:  mlflow ui --backend-store-uri {uri}   (experiment '{EXPERIMENT}')",
    ]
    if rrd is not None:
        lines.append(f"Rerun:   rerun {rrd}")
    return QuickstartResult(
        metrics=results, report="\n".join(lines), runs=runs, tracking_uri=uri, recording=rrd
    )


def _train_methods(n_epochs: int, uri: str, out: Path, progress: bool, workers: int):
    """Train every method of :data:`METHODS`: (metrics, models, run ids, validation demos).

    With ``workers`` > 1 the two networks train side by side in worker processes
    (:mod:`vaedmp.train.parallel`, one torch thread each) while this process fits the closed-form
    DMP and ProMP; with 1 every method trains here, one after another.
    """
    from vaedmp.train.api import train

    results: dict[str, dict[str, float]] = {}
    models: dict[str, Any] = {}
    runs: dict[str, str] = {}
    demos_val = None
    learned = [m for m in METHODS if m[1]["family"] not in CLOSED_FORM] if workers > 1 else []
    here = [m for m in METHODS if m not in learned]
    number = {name: i for i, (name, _, _) in enumerate(METHODS, 1)}
    with contextlib.ExitStack() as stack:
        pool = None
        if learned:
            from vaedmp.train import parallel

            parallel.prepare_store(uri, [EXPERIMENT])
            pool = stack.enter_context(parallel.Pool(min(workers, len(learned)), uri, out))
            for name, model, trainer in learned:
                log.info(
                    "[%d/%d] training %s (%s) in a worker process",
                    number[name],
                    len(METHODS),
                    name,
                    model["family"],
                )
                pool.submit(
                    [(method_config(name, model, trainer, n_epochs), name)], tags=_tags(name)
                )
        for name, model, trainer in here:
            cfg = method_config(name, model, trainer, n_epochs)
            t0 = time.perf_counter()
            log.info("[%d/%d] training %s (%s)", number[name], len(METHODS), name, model["family"])
            res = train(
                cfg,
                tracking_uri=uri,
                run_name=name,
                out_dir=out,
                progress=progress,
                tags=_tags(name),
            )
            results[name], models[name], runs[name] = res.metrics, res.model, res.run_id
            demos_val = res.datamodule.demos_val
            _log_done(name, time.perf_counter() - t0, res.convergence, res.metrics, res.run_id)
        if pool is not None:
            from vaedmp.train.runs import load_run

            for done in pool.finished():
                results[done.role], runs[done.role] = done.metrics, done.run_id
                models[done.role] = load_run(done.run_id, tracking_uri=uri).model
                _log_done(done.role, done.wall, done.convergence, done.metrics, done.run_id)
    order = [name for name, _, _ in METHODS]
    return (
        {k: results[k] for k in order},
        {k: models[k] for k in order},
        {k: runs[k] for k in order},
        demos_val,
    )


def _tags(name: str) -> dict[str, str]:
    return {"vaedmp.quickstart": "1", "vaedmp.method": name}


def _log_done(
    name: str, wall: float, conv: dict[str, Any], metrics: dict[str, float], run_id: str
) -> None:
    log.info(
        "      %s done in %.1f s%s: val recon %.5f, gen %.5f rad^2 (run %s)",
        name,
        wall,
        ""
        if conv.get("converged") is None
        else f" ({'converged' if conv['converged'] else 'not converged'} at epoch "
        f"{conv['epochs']})",
        metrics.get("val/recon_mse", float("nan")),
        metrics.get("val/gen_mse", float("nan")),
        run_id,
    )


def _log_everywhere(uri: str, runs: dict[str, str], rrd: Path, table: str) -> None:
    from vaedmp.train import tracking

    cl = tracking.client(uri)
    for run_id in runs.values():
        tracking.log_file(cl, run_id, rrd)
        tracking.log_text(cl, run_id, table, "quickstart_table.txt")
