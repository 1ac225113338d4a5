"""build_model(family, **kwargs): one visible match over the model families.

Families: ``"vae_dmp"`` (sec. II-C..E), ``"vae_dmp_single"`` (the same VAEDMP configured for one
movement type: the paper's 120 hidden units unless given, sec. III-A1), ``"ae_dmp"`` (ref. [5]: a
denoising deep autoencoder with one movement's DMP weights as parameters, Fig. 4's "AE-DMP
single"), ``"ae_dmp_twin"`` (an ablation: VAE-DMP without its noise, same MLP_w and l_sub
training), ``"vae"`` (frame-wise, Fig. 6) and ``"joint_dmp"`` (the joint-space baseline). Every module is
imported inside its arm, so importing this module is cheap.

``build_model(model.family, **model.config_dict())`` rebuilds a model with the same config.
"""

from __future__ import annotations

from dataclasses import MISSING, fields
from typing import Any

from vaedmp.errors import ConfigError
from vaedmp.models.base import MovementModel
from vaedmp.models.settings import config_keys_of

FAMILIES: tuple[str, ...] = (
    "vae_dmp",
    "vae_dmp_single",
    "ae_dmp",
    "ae_dmp_twin",
    "vae",
    "joint_dmp",
)

#: hidden units of "VAE-DMP single" (sec. III-A1: "120 rather than 200 hidden units").
SINGLE_HIDDEN = 120


def _config_class(family: str) -> type:
    match family:
        case "vae_dmp" | "vae_dmp_single":
            from vaedmp.models.vae_dmp import VAEDMPConfig

            return VAEDMPConfig
        case "ae_dmp":
            from vaedmp.models.ae_dmp import AEDMPConfig

            return AEDMPConfig
        case "ae_dmp_twin":
            from vaedmp.models.ae_dmp_twin import AEDMPTwinConfig

            return AEDMPTwinConfig
        case "vae":
            from vaedmp.models.vae import VAEConfig

            return VAEConfig
        case "joint_dmp":
            from vaedmp.models.joint_dmp import JointDMPConfig

            return JointDMPConfig
        case _:
            raise ConfigError("family", family, "one of " + ", ".join(repr(f) for f in FAMILIES))


def config_keys(family: str) -> list[str]:
    """The config keys ``build_model(family, ...)`` accepts, positional fields first."""
    return config_keys_of(_config_class(family))


def build_config(family: str, **kwargs: Any) -> Any:
    """The validated config dataclass of ``family`` from its keys (see :func:`build_model`)."""
    cls = _config_class(family)
    if family == "vae_dmp_single":
        kwargs = {"hidden": SINGLE_HIDDEN, "noise_hidden": SINGLE_HIDDEN, **kwargs}
    valid = config_keys(family)
    for key, value in kwargs.items():
        if key not in valid:
            raise ConfigError(key, value, f"a key of the {family!r} model: " + ", ".join(valid))
    for f in fields(cls):
        if f.default is MISSING and f.default_factory is MISSING and f.name not in kwargs:
            raise ConfigError(f.name, None, f"a value (from the data) for the {family!r} model")
    return cls(**kwargs)


def build_model(family: str, **kwargs: Any) -> MovementModel:
    """Build a model of ``family`` from its config keys (see :func:`config_keys`).

    Raises:
        ConfigError: an unknown family (lists the valid ones), an unknown key (names it and
            lists the family's keys), or a bad value (names the key).
    """
    match family:
        case "vae_dmp" | "vae_dmp_single":
            from vaedmp.models.vae_dmp import VAEDMP

            return VAEDMP(build_config(family, **kwargs))
        case "ae_dmp":
            from vaedmp.models.ae_dmp import AEDMP

            return AEDMP(build_config(family, **kwargs))
        case "ae_dmp_twin":
            from vaedmp.models.ae_dmp_twin import AEDMPTwin

            return AEDMPTwin(build_config(family, **kwargs))
        case "vae":
            from vaedmp.models.vae import VAE

            return VAE(build_config(family, **kwargs))
        case "joint_dmp":
            from vaedmp.models.joint_dmp import JointDMP

            return JointDMP(build_config(family, **kwargs))
        case _:
            raise ConfigError("family", family, "one of " + ", ".join(repr(f) for f in FAMILIES))
