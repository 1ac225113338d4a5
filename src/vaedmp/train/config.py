"""The run configuration: one YAML file a person can open and edit.

Sections::

    name: humanoid_5d          # the MLflow experiment (unless tracking.experiment is set)
    seed: 0
    model:   {family: vae_dmp, latent_dim: 5, ...}      # build_model(family, **kwargs)
    data:    {source: deepmimic, n_steps: 70, l_sub: 10, ...}   # MotionDataModule kwargs
    trainer: {max_epochs: 200, lr: 1e-3, anneal_epochs: 50, ...}
    tracking: {uri: null, experiment: null, record: true, log_checkpoint: true}

``n_dims`` and ``n_steps`` of the model are linked from the data, never written in ``model``.
Overrides are ``"section.key=value"`` strings whose value is parsed as a YAML scalar (or flow
list/dict): ``trainer.max_epochs=5``, ``data.options.classes=[walk, run]``.

This module imports no torch: the CLI's ``--print_config`` path stays light (only the model-key
check imports the model factory).
"""

from __future__ import annotations

import copy
import json
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import yaml

from vaedmp.errors import ConfigError, DataError

SECTIONS = ("name", "seed", "model", "data", "trainer", "tracking")
LINKED_MODEL_KEYS = ("n_dims", "n_steps")


@dataclass
class DataConfig:
    """Keyword arguments of :class:`vaedmp.data.datamodule.MotionDataModule`."""

    source: str = "deepmimic"
    n_steps: int | None = 70
    l_sub: int = 10
    stride: int = 1
    batch_size: int = 64
    split: str = "demo"
    val_fraction: float = 0.2
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        _check_int("data.l_sub", self.l_sub, 1)
        _check_int("data.stride", self.stride, 1)
        _check_int("data.batch_size", self.batch_size, 1)
        _check_int("data.seed", self.seed, None)
        if self.n_steps is not None:
            _check_int("data.n_steps", self.n_steps, 2)
        if not isinstance(self.source, str) or not self.source:
            raise ConfigError("data.source", self.source, "'deepmimic', 'kuka' or a file path")
        if self.split not in ("demo", "time", "leave_one_out"):
            raise ConfigError("data.split", self.split, "'demo', 'time' or 'leave_one_out'")
        if not _is_number(self.val_fraction) or not 0 <= self.val_fraction < 1:
            raise ConfigError("data.val_fraction", self.val_fraction, "a number in [0, 1)")
        if not isinstance(self.options, dict):
            raise ConfigError("data.options", self.options, "a mapping of loader options")


@dataclass
class TrainerConfig:
    """Optimisation and Lightning Trainer settings.

    Attributes:
        max_epochs: training epochs.
        max_steps: optimiser steps limit (-1: none).
        lr, weight_decay: Adam's learning rate and (decoupled, AdamW) weight decay.
        grad_clip: gradient norm clip (None or 0: off).
        anneal_epochs: T_a of eq. (21): c = min(1, 0.01 + t_a / T_a); 0 turns annealing off.
        check_val_every_n_epoch: validation (and the whole-demonstration metrics) frequency.
        accelerator, devices, precision, deterministic: passed to the Lightning Trainer.
        limit_train_batches, limit_val_batches: Lightning's limits (None: all).
        plateau_tol: training to convergence: stop once the relative change of the monitored
            loss between two adjacent ``plateau_patience``-epoch windows is below this (e.g.
            1e-3); ``max_epochs`` is the cap. None: train ``max_epochs`` (no convergence check;
            the run records converged = unknown). See
            :class:`vaedmp.train.callbacks.PlateauStopping`.
        plateau_patience: the window length in epochs.
        plateau_monitor: ``"auto"`` (the validation loss where there is a validation split,
            else the training loss), ``"train/loss"`` or ``"val/loss"``.
        min_epochs: no convergence decision before this epoch (nor before the annealing of
            eq. 21 has ended and two windows have passed after it).
        num_threads: torch CPU threads during training (None: leave torch's setting). The default
            1 is the fastest for these small models: measured on 2 cores with other processes
            busy, a VAE-DMP step took 8 ms with 1 thread and 1.5 s with 2 (thread sync latency
            of many tiny matrix products).
    """

    max_epochs: int = 100
    max_steps: int = -1
    lr: float = 1e-3
    weight_decay: float = 0.0
    grad_clip: float | None = 10.0
    anneal_epochs: int = 20
    check_val_every_n_epoch: int = 1
    accelerator: str = "auto"
    devices: Any = 1
    precision: str = "32-true"
    deterministic: bool = True
    limit_train_batches: Any = None
    limit_val_batches: Any = None
    plateau_tol: float | None = None
    plateau_patience: int = 10
    plateau_monitor: str = "auto"
    min_epochs: int = 0
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        _check_int("trainer.max_epochs", self.max_epochs, 1)
        _check_int("trainer.max_steps", self.max_steps, -1)
        _check_int("trainer.anneal_epochs", self.anneal_epochs, 0)
        _check_int("trainer.check_val_every_n_epoch", self.check_val_every_n_epoch, 1)
        if not _is_number(self.lr) or not self.lr > 0:
            raise ConfigError("trainer.lr", self.lr, "a positive number")
        if not _is_number(self.weight_decay) or self.weight_decay < 0:
            raise ConfigError("trainer.weight_decay", self.weight_decay, "a number >= 0")
        if self.grad_clip is not None and (not _is_number(self.grad_clip) or self.grad_clip < 0):
            raise ConfigError("trainer.grad_clip", self.grad_clip, "null or a number >= 0")
        if self.accelerator not in ("auto", "cpu", "gpu", "cuda", "mps"):
            raise ConfigError(
                "trainer.accelerator", self.accelerator, "auto, cpu, gpu, cuda or mps"
            )
        if not isinstance(self.deterministic, bool):
            raise ConfigError("trainer.deterministic", self.deterministic, "true or false")
        if self.num_threads is not None:
            _check_int("trainer.num_threads", self.num_threads, 1)
        if self.plateau_tol is not None and (
            not _is_number(self.plateau_tol) or not self.plateau_tol > 0
        ):
            raise ConfigError("trainer.plateau_tol", self.plateau_tol, "null or a number > 0")
        _check_int("trainer.plateau_patience", self.plateau_patience, 1)
        _check_int("trainer.min_epochs", self.min_epochs, 0)
        if self.plateau_monitor not in ("auto", "train/loss", "val/loss"):
            raise ConfigError(
                "trainer.plateau_monitor", self.plateau_monitor, "auto, train/loss or val/loss"
            )
        for key in ("limit_train_batches", "limit_val_batches"):
            v = getattr(self, key)
            if v is not None and (not _is_number(v) or v < 0):
                raise ConfigError(f"trainer.{key}", v, "null, a batch count or a fraction")


@dataclass
class TrackingConfig:
    """MLflow settings.

    Attributes:
        enabled: False trains without MLflow (benchmarks, notebooks).
        uri: tracking URI; None: MLFLOW_TRACKING_URI or ``sqlite:///<cwd>/mlflow.db``.
        experiment: experiment name; None: the config's ``name``.
        record: log a Rerun recording of the models vs ground truth (when vaedmp.viz is there).
        log_checkpoint: also log Lightning's last.ckpt (optimizer state included) as an artifact;
            the weights themselves are always logged as ``model.pt``.
    """

    enabled: bool = True
    uri: str | None = None
    experiment: str | None = None
    record: bool = True
    log_checkpoint: bool = True

    def __post_init__(self) -> None:
        for key in ("enabled", "record", "log_checkpoint"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"tracking.{key}", getattr(self, key), "true or false")
        if self.uri is not None and not isinstance(self.uri, str):
            raise ConfigError("tracking.uri", self.uri, "null or a tracking URI string")


@dataclass
class RunConfig:
    """The whole resolved configuration of one training run."""

    name: str = "vaedmp"
    seed: int = 0
    model: dict[str, Any] = field(default_factory=lambda: {"family": "vae_dmp"})
    data: DataConfig = field(default_factory=DataConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    tracking: TrackingConfig = field(default_factory=TrackingConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ConfigError("name", self.name, "a non-empty experiment name")
        _check_int("seed", self.seed, None)
        if not isinstance(self.model, dict) or "family" not in self.model:
            raise ConfigError("model.family", None, "a model family (vae_dmp, ae_dmp, ...)")
        for key in LINKED_MODEL_KEYS:
            if key in self.model:
                raise ConfigError(
                    f"model.{key}", self.model[key], "nothing: it is linked from the data"
                )

    @property
    def family(self) -> str:
        return str(self.model["family"])

    @property
    def model_kwargs(self) -> dict[str, Any]:
        return {k: v for k, v in self.model.items() if k != "family"}

    def to_dict(self) -> dict[str, Any]:
        return copy.deepcopy(asdict(self))

    def to_yaml(self) -> str:
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def save(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_yaml())
        return path


# ---------------------------------------------------------------------------------- loading
def load_config(
    config: str | Path | dict[str, Any] | RunConfig,
    overrides: list[str] | tuple[str, ...] = (),
    *,
    check_model_keys: bool = True,
) -> RunConfig:
    """A validated :class:`RunConfig` from a YAML file, a dict or a RunConfig, plus overrides.

    Args:
        config: path of a YAML file, a nested dict, or a RunConfig.
        overrides: ``"section.key=value"`` strings (value parsed as YAML).
        check_model_keys: check the model keys against ``models.factory.config_keys(family)``
            (imports the model factory, hence torch).

    Raises:
        DataError: an unreadable file or invalid YAML (with the line).
        ConfigError: an unknown section or key (the dotted key), a bad value.
    """
    where: str | None = None
    if isinstance(config, RunConfig):
        raw = config.to_dict()
    elif isinstance(config, dict):
        raw = copy.deepcopy(config)
    else:
        where = str(config)
        raw = _read_yaml(Path(config))
    _drop_options_of_another_source(raw, overrides)
    for item in overrides:
        _apply_override(raw, item)
    cfg = from_dict(raw, where=where)
    if check_model_keys:
        check_model_config(cfg.model)
    return cfg


def _drop_options_of_another_source(
    raw: dict[str, Any], overrides: list[str] | tuple[str, ...]
) -> None:
    """``--data.source other`` on a config written for another source: the config's
    ``data.options`` belong to the old source's reader (e.g. DeepMimic clips), so they are
    dropped before the overrides apply (options given in the overrides are kept)."""
    data = raw.get("data")
    if not isinstance(data, dict):
        return
    sources = [value for key, value in map(parse_override, overrides) if key == ["data", "source"]]
    if sources and sources[-1] != data.get("source"):
        data.pop("options", None)


def _read_yaml(path: Path) -> dict[str, Any]:
    try:
        text = path.read_text()
    except OSError as exc:
        raise DataError(f"cannot read the config file ({exc.strerror})", path) from exc
    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = None if mark is None else mark.line + 1
        problem = getattr(exc, "problem", None) or str(exc)
        raise DataError(f"invalid YAML: {problem}", path, line) from exc
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise DataError(f"a config file must be a YAML mapping, got {type(raw).__name__}", path, 1)
    return raw


def parse_override(item: str) -> tuple[list[str], Any]:
    """``"trainer.lr=1e-3"`` -> (["trainer", "lr"], 0.001)."""
    if "=" not in item:
        raise ConfigError(item, None, "an override of the form section.key=value")
    key, _, text = item.partition("=")
    parts = [p for p in key.strip().split(".")]
    if not all(parts) or parts[0] not in SECTIONS:
        raise ConfigError(key, text, f"a dotted key starting with one of {', '.join(SECTIONS)}")
    try:
        value = yaml.safe_load(text) if text.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(key, text, f"a YAML value ({exc})") from exc
    if isinstance(value, str) and _looks_float(value):  # YAML 1.1 reads "1e-3" as a string
        value = float(value)
    return parts, value


def _looks_float(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True


def _apply_override(raw: dict[str, Any], item: str) -> None:
    parts, value = parse_override(item)
    node = raw
    for i, p in enumerate(parts[:-1]):
        child = node.get(p)
        if child is None:
            child = node[p] = {}
        if not isinstance(child, dict):
            raise ConfigError(".".join(parts[: i + 1]), child, "a mapping to set a key in")
        node = child
    node[parts[-1]] = value


def from_dict(raw: dict[str, Any], *, where: str | None = None) -> RunConfig:
    """A RunConfig from a nested dict; unknown keys raise ConfigError with the dotted key."""
    unknown = sorted(set(raw) - set(SECTIONS))
    if unknown:
        raise ConfigError(unknown[0], raw[unknown[0]], f"one of the sections {', '.join(SECTIONS)}")
    raw = {k: _fix_floats(v) for k, v in raw.items()}
    kwargs: dict[str, Any] = {}
    if "name" in raw:
        kwargs["name"] = raw["name"]
    elif where is not None:
        kwargs["name"] = Path(where).stem
    if "seed" in raw:
        kwargs["seed"] = raw["seed"]
    model = raw.get("model") or {"family": "vae_dmp"}
    if not isinstance(model, dict):
        raise ConfigError("model", model, "a mapping with a 'family' key")
    kwargs["model"] = dict(model)
    for section, cls in (
        ("data", DataConfig),
        ("trainer", TrainerConfig),
        ("tracking", TrackingConfig),
    ):
        value = raw.get(section) or {}
        if not isinstance(value, dict):
            raise ConfigError(section, value, "a mapping")
        names = {f.name for f in fields(cls)}
        bad = sorted(set(value) - names)
        if bad:
            raise ConfigError(
                f"{section}.{bad[0]}", value[bad[0]], f"one of {', '.join(sorted(names))}"
            )
        kwargs[section] = cls(**value)
    return RunConfig(**kwargs)


def _fix_floats(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _fix_floats(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_fix_floats(v) for v in value]
    if isinstance(value, str) and _looks_float(value) and any(c in value for c in ".eE"):
        if value.strip().lower() not in ("inf", "-inf", "nan", "infinity"):
            return float(value)
    return value


def check_model_config(model: dict[str, Any]) -> None:
    """Check the model keys against the family's config fields (imports the model factory)."""
    from vaedmp.models import factory

    family = model.get("family")
    try:
        valid = list(factory.config_keys(family))
    except ConfigError as exc:
        raise ConfigError("model.family", family, exc.expected) from exc
    except Exception as exc:  # noqa: BLE001 - an unknown family, whatever the factory raises
        raise ConfigError("model.family", family, f"a known model family ({exc})") from exc
    valid_set = set(valid) - set(LINKED_MODEL_KEYS)
    for key in model:
        if key != "family" and key not in valid_set:
            raise ConfigError(
                f"model.{key}", model[key], f"a key of {family}: {', '.join(sorted(valid_set))}"
            )


def flatten_config(config: RunConfig | dict[str, Any], prefix: str = "") -> dict[str, str]:
    """Nested config -> {"model.latent_dim": "5", ...} (MLflow params: strings, lists as JSON)."""
    raw = config.to_dict() if isinstance(config, RunConfig) else config
    out: dict[str, str] = {}
    for key, value in raw.items():
        dotted = f"{prefix}{key}"
        if isinstance(value, dict) and value:
            out.update(flatten_config(value, dotted + "."))
        elif isinstance(value, (list, tuple, dict)):
            out[dotted] = json.dumps(value)
        else:
            out[dotted] = str(value)
    return out


def _check_int(key: str, value: Any, minimum: int | None) -> None:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(key, value, "an integer" + ("" if minimum is None else f" >= {minimum}"))
    if minimum is not None and value < minimum:
        raise ConfigError(key, value, f"an integer >= {minimum}")


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)
