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
import functools
import json
import re
import types
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Union, get_args, get_origin, get_type_hints

import yaml

from vaedmp.errors import ConfigError
from vaedmp.train import yaml_io

SECTIONS = ("name", "seed", "model", "data", "trainer", "tracking")
LINKED_MODEL_KEYS = ("n_dims", "n_steps")

#: the values of :data:`vaedmp.data.datamodule.Split` (that module imports torch)
Split = Literal["demo", "time", "leave_one_out"]
Accelerator = Literal["auto", "cpu", "gpu", "cuda", "mps"]
PlateauMonitor = Literal["auto", "train/loss", "val/loss"]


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
        devices: Lightning's devices.
        precision: Lightning's precision (``"32-true"``, ``"bf16-mixed"``, 16, ...).
        deterministic: Lightning's deterministic flag.
        limit_train_batches: Lightning's limit, a batch count or a fraction (None: all).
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
    devices: Any = 1
    precision: str | int = "32-true"
    deterministic: bool = True
    limit_train_batches: int | float | None = None
    limit_val_batches: int | float | None = None
    plateau_tol: float | None = None
    plateau_patience: int = 10
    plateau_monitor: PlateauMonitor = "auto"
    min_epochs: int = 0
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
        grad_clip, tol = self.grad_clip, self.plateau_tol
        require(grad_clip is None or grad_clip >= 0, "trainer.grad_clip", grad_clip, "null or >= 0")
        require(tol is None or tol > 0, "trainer.plateau_tol", tol, "null or a number > 0")
        for key in ("limit_train_batches", "limit_val_batches"):
            v = getattr(self, key)
            require(v is None or v >= 0, f"trainer.{key}", v, "null, a batch count or a fraction")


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


# ---------------------------------------------------------------------------------- validation
_INT = re.compile(r"^[-+]?[0-9]+$")
_FLOAT = re.compile(r"^[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?$")


def require(ok: bool, key: str, value: Any, expected: str) -> None:
    """Raise ``ConfigError(key, value, expected)`` unless ``ok``."""
    if not ok:
        raise ConfigError(key, value, expected)


def require_at_least(obj: Any, prefix: str = "", **minimums: int) -> None:
    """Check integer fields of ``obj`` against their minimum (a field that is None passes)."""
    for name, minimum in minimums.items():
        value = getattr(obj, name)
        require(value is None or value >= minimum, prefix + name, value, f"an integer >= {minimum}")


def check_fields(obj: Any, prefix: str = "") -> None:
    """Check every field of the dataclass instance ``obj`` against its declared type.

    A string given for a number field (``"1e-3"`` from a dict, a quoted YAML value) is converted
    to that number; any other mismatch raises ConfigError with the dotted key
    (``prefix + name``) and the expected type. See :func:`convert`.
    """
    hints = _type_hints(type(obj))
    for f in fields(obj):
        value = getattr(obj, f.name)
        converted = convert(prefix + f.name, value, hints[f.name])
        if converted is not value:
            setattr(obj, f.name, converted)


@functools.cache
def _type_hints(cls: type) -> dict[str, Any]:
    return get_type_hints(cls)


def convert(key: str, value: Any, hint: Any) -> Any:
    """``value`` as the declared type ``hint``, or ConfigError naming ``key`` and the type.

    Handles ``Any``, ``bool``, ``int`` (bools are not ints), ``float`` (ints are kept), ``str``,
    ``Literal[...]``, unions with None, ``list[...]``, ``dict[...]`` (the container only) and
    classes (an instance). Only number fields convert: a string that reads as an int for
    ``int``, as a number for ``float``.
    """
    origin = get_origin(hint)
    if hint is Any:
        return value
    if origin is Literal:
        choices = get_args(hint)
        require(value in choices, key, value, "one of " + ", ".join(repr(c) for c in choices))
        return value
    if origin in (Union, types.UnionType):
        return _convert_union(key, value, get_args(hint))
    if origin in (list, dict):
        require(isinstance(value, origin), key, value, "a list" if origin is list else "a mapping")
        return value
    if hint is bool:
        require(isinstance(value, bool), key, value, "true or false")
    elif hint in (int, float):
        return _convert_number(key, value, hint)
    elif hint is str:
        require(isinstance(value, str), key, value, "a string")
    elif isinstance(hint, type):
        require(isinstance(value, hint), key, value, f"a {hint.__name__}")
    return value


def _convert_union(key: str, value: Any, arms: tuple[Any, ...]) -> Any:
    if value is None and type(None) in arms:
        return None
    expected = []
    for arm in arms:
        if arm is type(None):
            expected.append("null")
            continue
        try:
            return convert(key, value, arm)
        except ConfigError as exc:
            expected.append(exc.expected)
    raise ConfigError(key, value, " or ".join(expected))


def _convert_number(key: str, value: Any, hint: type) -> int | float:
    expected = "an integer" if hint is int else "a number"
    if isinstance(value, str):
        text = value.strip()
        if hint is int and _INT.match(text):
            return int(text)
        if hint is float and _FLOAT.match(text):
            return float(text)
    ok = isinstance(value, (int, float) if hint is float else int) and not isinstance(value, bool)
    require(ok, key, value, expected)
    return value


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
        raw, _ = yaml_io.read_yaml(config, "config file")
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


def check_model_config(model: dict[str, Any]) -> None:
    """Check the model keys against the family's config fields (imports the model factory)."""
    from vaedmp.models import factory

    family = model.get("family")
    try:
        valid = list(factory.config_keys(family))
    except ConfigError as exc:
        raise ConfigError("model.family", family, exc.expected) from exc
    valid_set = set(valid) - set(LINKED_MODEL_KEYS)
    for key in model:
        if key != "family" and key not in valid_set:
            raise ConfigError(
                f"model.{key}", model[key], f"a key of {family}: {', '.join(sorted(valid_set))}"
            )


#: n_dims stand-in of :func:`check_model_values` (no model check depends on the joint count)
_PLACEHOLDER_DIMS = 1
#: n_steps stand-in of :func:`check_model_values` when ``data.n_steps`` is None (the file's own):
#: enough steps for every step-dependent check to pass, so that only the model's own keys fail
_PLACEHOLDER_STEPS = 10_000


def check_model_values(cfg: RunConfig) -> None:
    """Check the model's keys and values without the data: the family's config is built.

    ``models.factory.build_config`` runs the family's own checks; ``n_dims`` and ``n_steps``,
    linked from the data, get ``data.n_steps`` where it is set and stand-ins otherwise.

    Raises:
        ConfigError: an unknown key or a bad value, naming the dotted key (``model.latent_dim``;
            ``data.n_steps`` when the data's length is what fails).
    """
    from vaedmp.models import factory

    check_model_config(cfg.model)
    n_steps = cfg.data.n_steps if cfg.data.n_steps is not None else _PLACEHOLDER_STEPS
    try:
        factory.build_config(
            cfg.family, n_dims=_PLACEHOLDER_DIMS, n_steps=n_steps, **cfg.model_kwargs
        )
    except ConfigError as exc:
        key = "data.n_steps" if exc.key == "n_steps" else f"model.{exc.key}"
        value = cfg.model.get(exc.key, exc.value)
        raise ConfigError(key, value, exc.expected) from exc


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
