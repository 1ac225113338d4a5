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
list/dict): ``trainer.max_epochs=5``, ``data.options.classes=[walk, run]``. Files and overrides
are read by :mod:`vaedmp.train.yaml_io` (unquoted ``1e-3`` is a float, quoted ``"1e3"`` a
string); every field is then checked against its declared type (:func:`check_fields`), which
converts only a string given for a number field.

This module imports no torch: the CLI's ``--print_config`` path stays light (only the model-key
check imports the model factory).
"""

from __future__ import annotations

import copy
import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal

import yaml

from vaedmp.errors import ConfigError
from vaedmp.train import yaml_io
from vaedmp.train.config_check import (
    LINKED_MODEL_KEYS,
    check_fields,
    check_model_config,
    check_model_values,
    convert,
    model_help,
    require,
    require_at_least,
    resolved_model,
)

__all__ = [
    "LINKED_MODEL_KEYS",
    "ONE_DEVICE",
    "SECTIONS",
    "DataConfig",
    "RunConfig",
    "TrackingConfig",
    "TrainerConfig",
    "check_fields",
    "check_model_config",
    "check_model_values",
    "convert",
    "flatten_config",
    "from_dict",
    "load_config",
    "merge_configs",
    "model_help",
    "named_device_count",
    "parse_override",
    "require",
    "require_at_least",
    "resolved_dict",
    "resolved_model",
    "resolved_yaml",
]

SECTIONS = ("name", "seed", "model", "data", "trainer", "tracking")

#: the values of :data:`vaedmp.data.datamodule.Split` (that module imports torch)
Split = Literal["demo", "time", "leave_one_out"]
Accelerator = Literal["auto", "cpu", "gpu", "cuda", "mps"]
PlateauMonitor = Literal["auto", "train/loss", "val/loss"]
#: Lightning's precision values (its ``transformer-engine`` ones need a package not installed)
Precision = Literal[
    "32-true", "16-mixed", "bf16-mixed", "16-true", "bf16-true", "64-true",
    "32", "16", "bf16", "64", 32, 16, 64,
]  # fmt: skip


@dataclass
class DataConfig:
    """Keyword arguments of :class:`vaedmp.data.datamodule.MotionDataModule`."""

    source: str = "deepmimic"
    n_steps: int | None = 70
    l_sub: int = 10
    stride: int = 1
    batch_size: int = 64
    split: Split = "demo"
    val_fraction: float = 0.2
    seed: int = 0
    options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_fields(self, "data.")
        require_at_least(self, "data.", l_sub=1, stride=1, batch_size=1, n_steps=2)
        require(bool(self.source), "data.source", self.source, "'deepmimic', 'kuka' or a file path")
        require(
            0 <= self.val_fraction < 1, "data.val_fraction", self.val_fraction, "a number in [0, 1)"
        )


@dataclass
class TrainerConfig:
    """Optimisation and Lightning Trainer settings.

    Attributes:
        max_epochs: training epochs.
        max_steps: optimiser steps limit (-1: none).
        lr: Adam's learning rate.
        weight_decay: Adam's (decoupled, AdamW) weight decay.
        grad_clip: gradient norm clip (None or 0: off).
        anneal_epochs: T_a of eq. (21): c = min(1, 0.01 + t_a / T_a); 0 turns annealing off.
        check_val_every_n_epoch: validation (and the whole-demonstration metrics) frequency.
        accelerator: passed to the Lightning Trainer, as are ``devices``, ``precision`` and
            ``deterministic``.
        devices: Lightning's devices, resolving to one device: 1, ``"auto"``, or one device
            index (``[1]`` or ``"1,"``: GPU 1). Several (2, ``[0, 1]``, or ``"auto"`` / -1 on a
            machine with several GPUs) are refused (:data:`ONE_DEVICE` says why).
        precision: Lightning's precision (``"32-true"``, ``"bf16-mixed"``, 16, ...).
        deterministic: Lightning's deterministic flag.
        limit_train_batches: Lightning's limit, a batch count (an int) or a fraction (a float in
            [0, 1]; None: all).
        limit_val_batches: the same for validation.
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
        checkpoint_every_s: ``last.ckpt`` (and ``epoch<N>.ckpt``) is written at the end of the
            first epoch, then at the end of the first epoch that finishes this many seconds or
            more after the last write, and always when the fit ends (done, stopped by an error,
            Ctrl-C or SIGTERM); 0: every epoch. Only a kill -9 loses epochs, at most this many
            seconds of them (see :class:`vaedmp.train.callbacks.EpochCheckpoint`).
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
    accelerator: Accelerator = "auto"
    devices: int | str | list[int] = 1
    precision: Precision = "32-true"
    deterministic: bool = True
    limit_train_batches: int | float | None = None
    limit_val_batches: int | float | None = None
    plateau_tol: float | None = None
    plateau_patience: int = 10
    plateau_monitor: PlateauMonitor = "auto"
    min_epochs: int = 0
    checkpoint_every_s: float = 10.0
    num_threads: int | None = 1

    def __post_init__(self) -> None:
        check_fields(self, "trainer.")
        require_at_least(
            self,
            "trainer.",
            max_epochs=1,
            max_steps=-1,
            anneal_epochs=0,
            check_val_every_n_epoch=1,
            num_threads=1,
            plateau_patience=1,
            min_epochs=0,
        )
        require(self.lr > 0, "trainer.lr", self.lr, "a positive number")
        require(self.weight_decay >= 0, "trainer.weight_decay", self.weight_decay, "a number >= 0")
        every = self.checkpoint_every_s
        require(every >= 0, "trainer.checkpoint_every_s", every, "a number of seconds >= 0")
        grad_clip, tol = self.grad_clip, self.plateau_tol
        require(grad_clip is None or grad_clip >= 0, "trainer.grad_clip", grad_clip, "null or >= 0")
        require(tol is None or tol > 0, "trainer.plateau_tol", tol, "null or a number > 0")
        for key in ("limit_train_batches", "limit_val_batches"):
            v = getattr(self, key)
            ok = v is None or (isinstance(v, int) and v >= 0) or 0 <= v <= 1
            require(
                ok, f"trainer.{key}", v, "null, a batch count (int >= 0) or a fraction in [0, 1]"
            )
        require(
            _valid_devices(self.devices),
            "trainer.devices",
            self.devices,
            "a count >= 1 (or -1: all), 'auto', or a list of device indices such as [0, 1]",
        )
        count = named_device_count(self.devices)
        require(count in (None, 1), "trainer.devices", self.devices, ONE_DEVICE)


#: what ``trainer.devices`` must resolve to, and why (see :func:`named_device_count`)
ONE_DEVICE = (
    "one device (1, 'auto', or one index such as [1]): with several, Lightning starts a process "
    "per device and each would open its own MLflow run; these models are small, so train "
    "several runs side by side instead (a sweep's --workers, an experiment's workers)"
)


def named_device_count(devices: int | str | list[int]) -> int | None:
    """How many devices a valid ``trainer.devices`` value names; None for ``"auto"`` and -1.

    Those two depend on the machine (every GPU, for a GPU accelerator):
    :func:`vaedmp.train.api.check_device` resolves them before a run starts.
    """
    if isinstance(devices, list):
        return len(devices)
    if isinstance(devices, str):
        if devices.strip() in ("auto", "-1"):
            return None
        if "," in devices:
            return len([p for p in devices.split(",") if p.strip()])
        return int(devices)
    return None if devices == -1 else devices


def _valid_devices(devices: int | str | list[int]) -> bool:
    """Whether ``devices`` is a value Lightning's Trainer takes (checked before any run starts)."""
    if isinstance(devices, str):
        parts = [p.strip() for p in devices.split(",") if p.strip()]
        return (
            devices == "auto"
            or devices.strip() == "-1"
            or (bool(parts) and all(p.isdigit() for p in parts))
        )
    if isinstance(devices, list):
        return bool(devices) and all(isinstance(d, int) and d >= 0 for d in devices)
    return devices >= 1 or devices == -1


@dataclass
class TrackingConfig:
    """MLflow settings.

    Attributes:
        enabled: False trains without MLflow (benchmarks, notebooks).
        uri: tracking URI; None: MLFLOW_TRACKING_URI or ``sqlite:///<cwd>/mlflow.db``.
        experiment: experiment name; None: the config's ``name``.
        record: log a Rerun recording of the models vs ground truth.
        log_checkpoint: also log Lightning's last.ckpt (optimizer state included) as an artifact;
            the weights themselves are always logged as ``model.pt``.
    """

    enabled: bool = True
    uri: str | None = None
    experiment: str | None = None
    record: bool = True
    log_checkpoint: bool = True

    def __post_init__(self) -> None:
        check_fields(self, "tracking.")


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
        require(
            isinstance(self.model, dict) and "family" in self.model,
            "model.family",
            None,
            "a model family (vae_dmp, ae_dmp, ...)",
        )
        check_fields(self)
        require(bool(self.name), "name", self.name, "a non-empty experiment name")
        for key in LINKED_MODEL_KEYS:
            if key in self.model:
                raise ConfigError(
                    f"model.{key}", self.model[key], "nothing: it is linked from the data"
                )

    @property
    def family(self) -> str:
        """The model family (``model.family``)."""
        return str(self.model["family"])

    @property
    def model_kwargs(self) -> dict[str, Any]:
        """The model keys but ``family``: the keyword arguments of ``build_model``."""
        return {k: v for k, v in self.model.items() if k != "family"}

    def to_dict(self) -> dict[str, Any]:
        """The config as a nested dict (a deep copy)."""
        return copy.deepcopy(asdict(self))

    def to_yaml(self) -> str:
        """The config as YAML text (what :func:`load_config` reads back)."""
        return yaml.safe_dump(self.to_dict(), sort_keys=False, default_flow_style=False)

    def save(self, path: str | Path) -> Path:
        """Write :meth:`to_yaml` to ``path`` (parent folders created); returns the path."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(self.to_yaml())
        return path


# ---------------------------------------------------------------------------------- loading
def load_config(
    config: str | Path | dict[str, Any] | RunConfig | Sequence[str | Path | dict[str, Any]],
    overrides: list[str] | tuple[str, ...] = (),
    *,
    check_model_keys: bool = True,
) -> RunConfig:
    """A validated :class:`RunConfig` from YAML files, dicts or a RunConfig, plus overrides.

    Several configs (``vaedmp fit -c base.yaml -c over.yaml``) merge in order, the later
    winning key by key (:func:`merge_configs`); the overrides apply last.

    Args:
        config: path of a YAML file, a nested dict, a RunConfig, or a list of them.
        overrides: ``"section.key=value"`` strings (value parsed as YAML).
        check_model_keys: check the model keys against ``models.factory.config_keys(family)``
            (imports the model factory, hence torch).

    Raises:
        DataError: an unreadable file or invalid YAML (with the line).
        ConfigError: an unknown section or key (the dotted key), a bad value.
    """
    sources = list(config) if isinstance(config, (list, tuple)) else [config]
    if not sources:
        raise ConfigError("config", None, "at least one config file")
    raw: dict[str, Any] = {}
    where: str | None = None
    for source in sources:
        one = _read_source(source)
        if where is None and isinstance(source, (str, Path)):
            where = str(source)  # the name defaults to the first file's stem
        raw = merge_configs(raw, one) if raw else one
    _drop_options_of_another_source(raw, overrides)
    for item in overrides:
        _apply_override(raw, item)
    cfg = from_dict(raw, where=where)
    if check_model_keys:
        check_model_config(cfg.model)
    return cfg


def _read_source(source: str | Path | dict[str, Any] | RunConfig) -> dict[str, Any]:
    if isinstance(source, RunConfig):
        return source.to_dict()
    if isinstance(source, dict):
        return copy.deepcopy(source)
    raw, _ = yaml_io.read_yaml(source, "config file")
    return raw


def merge_configs(base: dict[str, Any], later: dict[str, Any]) -> dict[str, Any]:
    """``later`` merged into ``base`` (new dicts): sections merge key by key, ``later`` wins.

    Nested mappings (``data.options``) merge the same way; lists and scalars are replaced; an
    empty section (``trainer:``) sets nothing. Two rules follow LightningCLI's: a later
    ``model.family`` other than the earlier one replaces the whole ``model`` section (the
    earlier keys belong to another family), and a later ``data.source`` other than the earlier
    one drops the earlier ``data.options`` (they belong to the other source's reader).
    """
    out = copy.deepcopy(base)
    for key, value in later.items():
        value = copy.deepcopy(value)
        old = out.get(key)
        if key in SECTIONS and key not in ("name", "seed") and value is None:
            continue
        if not (isinstance(old, dict) and isinstance(value, dict)):
            out[key] = value
            continue
        if key == "model" and "family" in value and value["family"] != old.get("family"):
            out[key] = value
            continue
        if key == "data" and "source" in value and value["source"] != old.get("source"):
            old.pop("options", None)
        out[key] = _deep_merge(old, value)
    return out


def _deep_merge(base: dict[str, Any], later: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for key, value in later.items():
        old = out.get(key)
        out[key] = (
            _deep_merge(old, value) if isinstance(old, dict) and isinstance(value, dict) else value
        )
    return out


def resolved_dict(cfg: RunConfig) -> dict[str, Any]:
    """The config with every key of every section: its value or its default.

    ``model`` holds every key of the chosen family with the family's default where the config
    sets none (:func:`~vaedmp.train.config_check.resolved_model`); the data-linked ``n_dims``
    and ``n_steps`` are left out (``data.n_steps`` holds the length, the data the joints). The
    result is plain JSON/YAML data and :func:`load_config` reads it back to an equal config,
    whatever later versions change in the defaults. Imports the model factory (torch).
    """
    out = cfg.to_dict()
    out["model"] = resolved_model(out["model"])
    return out


def resolved_yaml(cfg: RunConfig) -> str:
    """:func:`resolved_dict` as YAML text (``--print_config``, the run's ``config.yaml``)."""
    return yaml.safe_dump(resolved_dict(cfg), sort_keys=False, default_flow_style=False)


def _drop_options_of_another_source(
    raw: dict[str, Any], overrides: list[str] | tuple[str, ...]
) -> None:
    """Drop ``data.options`` when the overrides switch to another data source.

    ``--data.source other`` on a config written for another source: the config's
    ``data.options`` belong to the old source's reader (e.g. DeepMimic clips), so they are
    dropped before the overrides apply (options given in the overrides are kept).
    """
    data = raw.get("data")
    if not isinstance(data, dict):
        return
    sources = [value for key, value in map(parse_override, overrides) if key == ["data", "source"]]
    if sources and sources[-1] != data.get("source"):
        data.pop("options", None)


def parse_override(item: str) -> tuple[list[str], Any]:
    """Split an override into its dotted key and its YAML value.

    ``"trainer.lr=1e-3"`` -> (["trainer", "lr"], 0.001); ``'data.options.classes=["1e3"]'``
    keeps the quoted string.
    """
    if "=" not in item:
        raise ConfigError(item, None, "an override of the form section.key=value")
    key, _, text = item.partition("=")
    parts = key.strip().split(".")
    if not all(parts) or parts[0] not in SECTIONS:
        raise ConfigError(key, text, f"a dotted key starting with one of {', '.join(SECTIONS)}")
    try:
        value = yaml_io.loads(text) if text.strip() else None
    except yaml.YAMLError as exc:
        raise ConfigError(key, text, f"a YAML value ({exc})") from exc
    return parts, value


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
