"""Trained runs read back from MLflow.

``load_run(run_id) -> LoadedRun`` (the model, its data and config), a run's logged config and
its convergence record. ``load_run`` (hence every ``--run`` option) takes a run id or a model URI:
``models:/NAME/VERSION``, ``models:/NAME/latest``, ``models:/NAME@ALIAS`` or ``models:/m-...``.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.data.datamodule import MotionDataModule
from vaedmp.data.demos import Demonstrations
from vaedmp.models.base import MovementModel
from vaedmp.train import tracking
from vaedmp.train.artifact import CONFIG_ARTIFACT, MODEL_ARTIFACT, load_model
from vaedmp.train.config import RunConfig, load_config

TAG_CONVERGED = "vaedmp.converged"
TAG_CRITERION = "vaedmp.convergence"


@dataclass
class LoadedRun:
    """A trained run read back from MLflow.

    Attributes:
        model: the trained model (eval mode, on the CPU).
        demos: the run's data (or the one given to :func:`load_run`) with the training statistics.
        config: the run's resolved config.
        run_id: the MLflow run id.
        stats: (mean (D,), scale (D,)) training normalisation.
        tracking_uri: the MLflow tracking URI it was read from.
        convergence: the run's convergence record (see :func:`run_convergence`).
    """

    model: MovementModel
    demos: Demonstrations
    config: RunConfig
    run_id: str
    stats: tuple[np.ndarray, np.ndarray] = field(default=(np.zeros(0), np.zeros(0)))
    tracking_uri: str | None = None
    convergence: dict[str, Any] = field(default_factory=dict)

    def datamodule(self, overrides: Sequence[str] = ()) -> MotionDataModule:
        """The run's data module (same split), optionally with other data settings.

        ``overrides`` are ``data.KEY=VALUE`` strings, checked as ``fit``'s are (an unknown key
        is a ConfigError naming it; another ``data.source`` drops the run's ``data.options``).
        """
        cfg = load_config(self.config, list(overrides), check_model_keys=False)
        return MotionDataModule(**cfg.to_dict()["data"]).setup().set_statistics(*self.stats)


def converged_word(converged: bool | None) -> str:
    """The ``vaedmp.converged`` tag value: ``"true"``, ``"false"`` or ``"unknown"`` (None)."""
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


def load_run(
    run_id: str, tracking_uri: str | None = None, *, demos: Demonstrations | None = None
) -> LoadedRun:
    """Rebuild a trained model and its data from an MLflow run or a registered model.

    Args:
        run_id: the MLflow run id, or a model URI (``models:/NAME/VERSION``,
            ``models:/NAME/latest``, ``models:/NAME@ALIAS``, ``models:/m-...``): that model's
            ``model.pt``, with the config and data of the run that logged it.
        tracking_uri: the MLflow tracking URI (default: see ``tracking.resolve_uri``).
        demos: the data to attach instead of the run's own source (given the run's statistics).

    Raises:
        VaedmpError: an unknown run id or model (named), a run without ``model.pt`` or with a
            bad one.
    """
    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri, create=False)
    model_id = None
    if run_id.startswith("models:/"):
        from vaedmp.train.mlflow_model import resolve_model_uri

        run_id, model_id = resolve_model_uri(cl, run_id)
    run = tracking.get_run(cl, run_id)
    with tempfile.TemporaryDirectory(prefix="vaedmp-load-") as tmp:
        if model_id is not None:
            from vaedmp.train.mlflow_model import download_model_pt

            model_pt = download_model_pt(cl, model_id, Path(tmp) / "model")
        else:  # the run's own model.pt: every run has one, those from before MLflow Models too
            model_pt = tracking.download(run_id, MODEL_ARTIFACT, uri, tmp)
        artifact = load_model(model_pt)
        cfg_path = tracking.download(run_id, CONFIG_ARTIFACT, uri, tmp)
        cfg = load_config(cfg_path, check_model_keys=False)
    if demos is None:
        demos = MotionDataModule(**artifact.data).setup().demos
    return LoadedRun(
        model=artifact.model,
        demos=demos.with_statistics(*artifact.stats),
        config=cfg,
        run_id=run_id,
        stats=artifact.stats,
        tracking_uri=uri,
        convergence=run_convergence(run),
    )


def run_config(run_id: str, tracking_uri: str | None = None) -> RunConfig:
    """The resolved config.yaml a run logged (for ``fit --resume RUN_ID`` without ``-c``)."""
    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri, create=False)
    tracking.get_run(cl, run_id)
    with tempfile.TemporaryDirectory(prefix="vaedmp-cfg-") as tmp:
        return load_config(tracking.download(run_id, CONFIG_ARTIFACT, uri, tmp))


__all__ = [
    "TAG_CONVERGED",
    "TAG_CRITERION",
    "LoadedRun",
    "converged_word",
    "load_run",
    "run_config",
    "run_convergence",
]
