"""The checks of the run configuration: declared types, minimums, and the model's own keys.

:func:`check_fields` checks every field of a config dataclass against its declared type
(converting only a string given for a number field); :func:`check_model_config` and
:func:`check_model_values` check a ``model`` section against the family's config dataclass;
:func:`resolved_model` fills a ``model`` section with every key's default and
:func:`model_help` describes each family's keys (``vaedmp fit --help-model``).

Nothing here imports torch at module level; the model checks import the model factory (and so
torch) when they run. :mod:`vaedmp.train.config` re-exports the names.
"""

from __future__ import annotations

import functools
import re
import types
from dataclasses import fields
from typing import TYPE_CHECKING, Any, Literal, Union, get_args, get_origin, get_type_hints

from vaedmp.errors import ConfigError

if TYPE_CHECKING:
    from vaedmp.train.config import RunConfig

#: the model keys linked from the data (``models.factory.DATA_LINKED``; that module imports torch)
LINKED_MODEL_KEYS = ("n_dims", "n_steps")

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
        built = factory.build_config(
            cfg.family, n_dims=_PLACEHOLDER_DIMS, n_steps=n_steps, **cfg.model_kwargs
        )
    except ConfigError as exc:
        key = "data.n_steps" if exc.key == "n_steps" else f"model.{exc.key}"
        value = cfg.model.get(exc.key, exc.value)
        raise ConfigError(key, value, exc.expected) from exc
    _check_init_frames(built, cfg.data.l_sub)
    _check_min_l_sub(cfg.family, built, cfg.data.l_sub)


def _check_min_l_sub(family: str, model_config: Any, l_sub: int) -> None:
    """Subsequences shorter than the family's ``min_l_sub`` fail its first training step.

    The AE-DMP families take their DMP path's initial velocity from the first two frames of
    every subsequence; one-frame ones failed after the MLflow run was created, with a message
    that named no config key.

    Raises:
        ConfigError: ``data.l_sub`` below the model config's ``min_l_sub``.
    """
    need = getattr(model_config, "min_l_sub", 1)
    if int(l_sub) < need:
        raise ConfigError(
            "data.l_sub",
            l_sub,
            f"at least {need} for {family} (its DMP path takes the initial velocity from the "
            "first two frames of every training subsequence)",
        )


def _check_init_frames(model_config: Any, l_sub: int) -> None:
    """The encoder of the initial velocity reads the first ``init_frames`` frames of each subsequence.

    Training batches are subsequences of ``data.l_sub`` frames, so more frames than that fail
    the first training step (after the MLflow run was created).

    Raises:
        ConfigError: ``model.init_frames`` above ``data.l_sub`` with ``init_velocity: encoder``.
    """
    if getattr(model_config, "init_velocity", None) != "encoder":
        return
    if model_config.init_frames > l_sub:
        raise ConfigError(
            "model.init_frames",
            model_config.init_frames,
            f"at most data.l_sub = {l_sub} with init_velocity 'encoder' (it reads the first "
            "init_frames frames of every training subsequence)",
        )


# ---------------------------------------------------------------------------------- model keys
def resolved_model(model: dict[str, Any]) -> dict[str, Any]:
    """A ``model`` section with every key of its family: the given values over the defaults.

    ``family`` first, then the family's keys in ``models.factory.config_keys`` order; the
    data-linked ``n_dims`` and ``n_steps`` are left out (``data.n_steps`` and the data's joints
    give them). Keys that are not the family's are kept at the end (:func:`check_model_config`
    rejects them).
    """
    from vaedmp.models import factory

    family = model.get("family")
    try:
        defaults = factory.model_defaults(family)
    except ConfigError as exc:
        raise ConfigError("model.family", family, exc.expected) from exc
    out: dict[str, Any] = {"family": family, **defaults}
    out.update({k: v for k, v in model.items() if k != "family"})
    return out


def model_help(family: str | None = None) -> str:
    """Each family's model keys (or ``family``'s): type, default and one line of meaning.

    Raises:
        ConfigError: an unknown family (``model.family``, lists the valid ones).
    """
    from vaedmp.models import factory

    families = factory.FAMILIES if family in (None, "all") else (family,)
    blocks = []
    for fam in families:
        try:
            infos = [f for f in factory.family_fields(fam) if not f.linked]
        except ConfigError as exc:
            raise ConfigError("model.family", fam, exc.expected) from exc
        width = max(len(f.name) for f in infos)
        type_width = max(len(f.type) for f in infos)
        default_width = max(len(_yaml_scalar(f.default)) for f in infos)
        lines = [f"model.family: {fam} -- {factory.family_summary(fam)}"]
        for f in infos:
            lines.append(
                f"  {f.name:<{width}}  {f.type:<{type_width}}  "
                f"{_yaml_scalar(f.default):<{default_width}}  {f.meaning}".rstrip()
            )
        blocks.append("\n".join(lines))
    linked = ", ".join(LINKED_MODEL_KEYS)
    return "\n\n".join(blocks) + f"\n\n{linked}: linked from the data, never set in model.\n"


def _yaml_scalar(value: Any) -> str:
    """``value`` as a YAML config writes it (null, true, 0.001)."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)
