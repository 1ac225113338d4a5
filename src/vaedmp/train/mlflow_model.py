"""The MLflow Model of a run: a ``pyfunc`` that generates trajectories from demonstrations.

Every tracked run logs one under the artifact name :data:`PYFUNC_NAME` (``"model"``), so
``mlflow.pyfunc.load_model("runs:/<run id>/model")`` (or ``models:/<name>/<version>`` once
registered) gives a model whose ``predict`` runs the trained network::

    model = mlflow.pyfunc.load_model(f"runs:/{run_id}/model")
    x = model.predict(demos)                               # (N, T, D) radians -> (N, T, D)
    x = model.predict(demos, params={"mode": "reconstruct"})

Input: a numpy array (N, T, D) of joint angles in radians (original units, the run's T and D;
one demonstration as ``x[None]``, (1, T, D)). MLflow checks it against the tensor signature
(float64, (-1, T, D)), so a bare (T, D) array is refused there; only :class:`TrajectoryModel`
called directly takes one. A pandas DataFrame is not accepted, since a (N, T, D) tensor has no
table form. Output: (N, T, D) radians, the movement generated from each demonstration (eps = 0),
or with ``params={"mode": "reconstruct"}`` its reconstruction (the only mode of the plain VAE).

What is stored is safe to load: the model directory holds the run's versioned ``model.pt``
(state_dict, config and normalisation statistics, read with ``torch.load(weights_only=True)``:
:mod:`vaedmp.train.artifact`) and MLmodel names this module as its ``loader_module``: no
pickled code. Loading therefore needs ``vaedmp`` installed (it is in the model's requirements).
"""

from __future__ import annotations

import contextlib
import io
import logging
from pathlib import Path
from typing import Any

import mlflow.pyfunc
import numpy as np

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.models.base import DynamicsModel
from vaedmp.models.base import model_input as as_model_tensor
from vaedmp.train.artifact import MODEL_ARTIFACT, ModelArtifact, load_model

#: the artifact name of the MLflow Model in a run (``runs:/<id>/model``)
PYFUNC_NAME = "model"
#: the module MLmodel names as ``loader_module``: this one
LOADER_MODULE = __name__
MODES = ("generate", "reconstruct")


class TrajectoryModel(mlflow.pyfunc.PythonModel):
    """The pyfunc model of a run: demonstrations (N, T, D) radians in, trajectories out.

    Args:
        artifact: the run's ``model.pt`` read back (:func:`vaedmp.train.artifact.load_model`).
    """

    # the tensor signature is the input schema: MLflow's own check of predict's type hints
    # (and its warning that there are none) is off
    _skip_type_hint_validation = True

    def __init__(self, artifact: ModelArtifact) -> None:
        """Keep the rebuilt model and its training normalisation."""
        self.artifact = artifact

    def predict(self, model_input, params: dict[str, Any] | None = None) -> np.ndarray:  # type: ignore[override]
        """Generate (or reconstruct) a trajectory from each demonstration.

        Args:
            model_input: (N, T, D) or (T, D) joint angles in radians (through
                ``mlflow.pyfunc`` the signature admits (N, T, D) only).
            params: ``{"mode": "generate" | "reconstruct"}`` (default: :func:`default_mode`,
                ``"generate"``, or ``"reconstruct"`` for a model without dynamics).

        Returns:
            (N, T, D) float64 radians ((T, D) for a (T, D) input).

        Raises:
            VaedmpError: a bad mode, shape (no demonstration) or value (NaN, inf), or a
                generate on a model without dynamics.
        """
        import torch

        model = self.artifact.model
        mode = str((params or {}).get("mode", default_mode(model)))
        if mode not in MODES:
            raise VaedmpError(f"mode {mode!r}: expected one of {', '.join(MODES)}")
        mean, scale = self.artifact.stats
        n_steps, n_dims = (int(model.config_dict()[k]) for k in ("n_steps", "n_dims"))
        x = np.asarray(model_input, dtype=np.float64)
        single = x.ndim == 2
        x = x[None] if single else x
        if x.ndim != 3 or x.shape[1:] != (n_steps, n_dims) or len(x) == 0:
            raise VaedmpError(
                f"input of shape {np.shape(model_input)}: expected (N, {n_steps}, {n_dims}) "
                "joint angles in radians, N >= 1"
            )
        if not np.isfinite(x).all():  # the network would answer NaN for every such movement
            raise VaedmpError(
                f"input holds NaN or inf ({int((~np.isfinite(x)).sum())} of {x.size} values): "
                "expected finite joint angles in radians"
            )
        if mode == "generate" and not isinstance(model, DynamicsModel):
            raise VaedmpError(
                f"a {model.family} model has no dynamics: use params={{'mode': 'reconstruct'}}"
            )
        with torch.no_grad():
            xn = as_model_tensor(model, (x - mean) / scale)
            out = model.generate(xn).x if mode == "generate" else model.reconstruct(xn)
        y = out.detach().cpu().double().numpy() * scale + mean
        return y[0] if single else y


def _load_pyfunc(data_path: str) -> TrajectoryModel:
    """MLflow's loader hook: the pyfunc model of the ``model.pt`` in ``data_path``.

    Args:
        data_path: the model directory's data folder (or the file itself).
    """
    path = Path(data_path)
    if path.is_dir():
        path = path / MODEL_ARTIFACT
    return TrajectoryModel(load_model(path))


def default_mode(model: Any) -> str:
    """``"generate"``, or ``"reconstruct"`` for a model without dynamics (the plain VAE)."""
    return "generate" if isinstance(model, DynamicsModel) else "reconstruct"


def signature(n_steps: int, n_dims: int, mode: str = "generate"):
    """The tensor signature (float64 (-1, T, D) in and out) with the ``mode`` param.

    ``mode`` is the param's default (:func:`default_mode` of the model): MLflow fills it in
    where a caller gives none, as when it checks the input example.
    """
    from mlflow.models import ModelSignature
    from mlflow.types.schema import ParamSchema, ParamSpec, Schema, TensorSpec

    spec = TensorSpec(np.dtype(np.float64), (-1, n_steps, n_dims))
    return ModelSignature(
        inputs=Schema([spec]),
        outputs=Schema([spec]),
        params=ParamSchema([ParamSpec("mode", "string", mode)]),
    )


def requirements() -> list[str]:
    """The pip requirements of a logged model: vaedmp, torch, numpy and mlflow as installed.

    Given explicitly: MLflow's own inference would load the model in a subprocess (seconds per
    run).
    """
    from importlib.metadata import PackageNotFoundError, version

    out = []
    for name in ("vaedmp", "torch", "numpy", "mlflow"):
        try:
            out.append(f"{name}=={version(name)}")
        except PackageNotFoundError:
            out.append(name)
    return out


def log_pyfunc(
    client: Any,
    run_id: str,
    model_pt: str | Path,
    input_example: np.ndarray,
    *,
    replace: bool = False,
    mode: str = "generate",
) -> str:
    """Log a run's ``model.pt`` as its MLflow Model ``model``; returns the model id (``m-...``).

    The logged model is created in the run's experiment with the run as its source (so
    ``runs:/<run_id>/model`` resolves to it and ``mlflow.search_logged_models`` finds it), with
    the run's params (to filter models by), :func:`signature`, ``input_example`` and
    :func:`requirements`.

    Args:
        client: the run's ``MlflowClient``.
        run_id: the run.
        model_pt: the run's ``model.pt``.
        input_example: one demonstration, (1, T, D) radians.
        replace: delete the run's earlier models ``model`` first (a resumed run), so that
            ``runs:/<run_id>/model`` names the new one; a model that a registered version
            names is kept (deleting it broke ``models:/NAME/VERSION``), and ``runs:/`` finds
            the newest model of the run.
        mode: the default of the ``mode`` param (:func:`default_mode` of the model).
    """
    from mlflow.models import Model
    from mlflow.tracking._tracking_service.utils import _use_tracking_uri

    run = client.get_run(run_id)
    if replace:
        registered = registered_model_ids(client, run_id)
        for old in run_models(client, run):
            if old.model_id not in registered:
                client.delete_logged_model(old.model_id)
    logged = client.create_logged_model(
        experiment_id=run.info.experiment_id,
        name=PYFUNC_NAME,
        source_run_id=run_id,
        params=dict(run.data.params),
    )
    example = np.asarray(input_example, dtype=np.float64)
    with _use_tracking_uri(client.tracking_uri), _quiet_logging():
        Model.log(  # Model.log reads the process-wide tracking URI
            artifact_path=None,
            name=PYFUNC_NAME,
            flavor=mlflow.pyfunc,
            run_id=run_id,
            model_id=logged.model_id,
            loader_module=LOADER_MODULE,
            data_path=str(model_pt),  # copied to <model>/data/model.pt
            signature=signature(example.shape[1], example.shape[2], mode),
            input_example=example,
            pip_requirements=requirements(),
        )
    return logged.model_id


def run_models(client: Any, run: Any) -> list[Any]:
    """The logged models ``model`` whose source is ``run``, newest first."""
    found = client.search_logged_models(
        experiment_ids=[run.info.experiment_id],
        filter_string=f"name = '{PYFUNC_NAME}' AND source_run_id = '{run.info.run_id}'",
    )
    return sorted(found, key=lambda m: m.creation_timestamp, reverse=True)


def registered_model_ids(client: Any, run_id: str) -> set[str]:
    """The ids of the run's logged models that a registered model version names."""
    ids = set()
    for version in client.search_model_versions(f"run_id = '{run_id}'"):
        source = str(version.source or "")
        model_id = getattr(version, "model_id", None) or (
            source[len("models:/") :] if source.startswith("models:/m-") else None
        )
        if model_id:
            ids.add(model_id)
    return ids


def resolve_model_uri(client: Any, uri: str) -> tuple[str, str]:
    """A model URI -> (source run id, model id).

    ``uri`` is ``models:/NAME/VERSION``, ``models:/NAME/latest``, ``models:/NAME@ALIAS`` or
    ``models:/m-...`` (a logged model's id).

    Raises:
        VaedmpError: an unknown name, version, alias or model id, or a model without a run
            (named, one line).
    """
    ref = uri[len("models:/") :].strip("/")
    try:
        if ref.startswith("m-") and "/" not in ref:
            logged = client.get_logged_model(ref)
            return _source_run(uri, logged.source_run_id), logged.model_id
        if "@" in ref:
            name, alias = ref.split("@", 1)
            version = client.get_model_version_by_alias(name, alias)
        else:
            name, _, number = ref.partition("/")
            if number.lower() == "latest":
                versions = client.search_model_versions(f"name = '{name}'")
                if not versions:
                    raise VaedmpError(f"{uri}: the registered model {name!r} has no versions")
                number = str(max(int(v.version) for v in versions))
            version = client.get_model_version(name, number)
    except VaedmpError:
        raise
    except Exception as exc:  # MlflowException: unknown name / version / id, re-raised
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VaedmpError(f"no MLflow model {uri!r} in the store ({first})") from exc
    source = str(version.source or "")
    model_id = getattr(version, "model_id", None) or (
        source[len("models:/") :] if source.startswith("models:/m-") else None
    )
    if not model_id:
        raise VaedmpError(f"{uri}: registered from {version.source}, not from a vaedmp run")
    return _source_run(uri, version.run_id), model_id


def _source_run(uri: str, run_id: str | None) -> str:
    if not run_id:
        raise VaedmpError(f"{uri}: the model has no source run (its config is a run artifact)")
    return run_id


def download_model_pt(client: Any, model_id: str, dst: str | Path) -> Path:
    """The ``model.pt`` of the logged model ``model_id`` (its ``data/model.pt``) in ``dst``."""
    import mlflow.artifacts

    location = client.get_logged_model(model_id).artifact_location
    Path(dst).mkdir(parents=True, exist_ok=True)
    with _quiet_logging():
        return Path(
            mlflow.artifacts.download_artifacts(
                artifact_uri=f"{location.rstrip('/')}/data/{MODEL_ARTIFACT}",
                dst_path=str(dst),
                tracking_uri=client.tracking_uri,
            )
        )


def check_model_name(name: str) -> str:
    """A name to register models under, checked before any training; returns it.

    MLflow refuses an empty name and one with ``/`` or ``:`` only when it registers, after
    the training; ``@`` it takes, but ``models:/NAME@ALIAS`` would read it as an alias.

    Raises:
        ConfigError: (``--register``) a name the registry or a model URI cannot take.
    """
    bad = [ch for ch in "/:@" if ch in name]
    if not name.strip() or bad or name.strip() in (".", ".."):
        raise ConfigError(
            "--register",
            name,
            "a model name without '/', ':' or '@' (models:/NAME/VERSION and models:/NAME@ALIAS"
            " must find it)",
        )
    return name


def register(tracking_uri: str, model_id: str, name: str) -> int:
    """Register the logged model ``model_id`` as a new version of ``name``; returns the version.

    Raises:
        VaedmpError: the registry refuses (the message of MLflow, one line).
    """
    from mlflow.tracking._tracking_service.utils import _use_tracking_uri

    try:
        with _use_tracking_uri(tracking_uri), _quiet_logging():
            version = mlflow.register_model(f"models:/{model_id}", name, await_registration_for=0)
    except Exception as exc:  # MlflowException (bad name, store error), re-raised
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VaedmpError(f"cannot register model {model_id} as {name!r} ({first})") from exc
    return int(version.version)


@contextlib.contextmanager
def _quiet_logging():
    """MLflow's INFO lines (registration, artifact bars) off while the block runs.

    The registry's "Registered model 'M' already exists. Creating a new version ..." and
    "Created version '2' of model 'M'." are printed to stderr, not logged; the command prints
    its own line for them (``registered model M version 2``).
    """
    logger = logging.getLogger("mlflow")
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        with contextlib.redirect_stderr(io.StringIO()):
            yield
    finally:
        logger.setLevel(level)
