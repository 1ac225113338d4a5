"""The ``model.pt`` artifact of a run: a versioned, ``torch.load(weights_only=True)`` format.

A payload is a dict of plain tensors, strings and numbers:

* ``format_version``: :data:`FORMAT_VERSION` (files written before the key existed hold the same
  keys and are read as version 1);
* ``family`` and ``config``: the model, as ``build_model(family, **config)`` rebuilds it;
* ``state_dict``: the weights (CPU tensors);
* ``stats``: ``{"mean": (D,), "scale": (D,)}``, the training normalisation;
* ``data``: the data section of the run config, ``data_hash`` and ``classes``: what it was
  trained on.
"""

from __future__ import annotations

import pickle
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from vaedmp.errors import VaedmpError
from vaedmp.models.base import MovementModel

if TYPE_CHECKING:
    from vaedmp.data.datamodule import MotionDataModule
    from vaedmp.train.config import RunConfig

MODEL_ARTIFACT = "model.pt"
CONFIG_ARTIFACT = "config.yaml"

FORMAT_VERSION = 1
#: the top-level keys of a payload, per format version (``format_version`` itself aside)
PAYLOAD_KEYS: dict[int, frozenset[str]] = {
    1: frozenset({"family", "config", "state_dict", "stats", "data", "data_hash", "classes"}),
}


@dataclass(frozen=True)
class ModelArtifact:
    """A ``model.pt`` read back: the rebuilt model (eval mode, CPU) and what it was trained on.

    Attributes:
        model: the model with its trained weights.
        stats: (mean (D,), scale (D,)) training normalisation.
        data: the data section of the run config.
        data_hash: content hash of the training data set.
        classes: the movement types of the training data.
        format_version: the version the file was written in.
    """

    model: MovementModel
    stats: tuple[np.ndarray, np.ndarray]
    data: dict[str, Any]
    data_hash: str
    classes: list[str]
    format_version: int


def model_payload(cfg: RunConfig, model: MovementModel, dm: MotionDataModule) -> dict[str, Any]:
    """The ``model.pt`` content of a trained model in the current format version."""
    mean, scale = dm.stats
    return {
        "format_version": FORMAT_VERSION,
        "family": cfg.family,
        "config": _plain(model.config_dict()),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
        "stats": {"mean": torch.as_tensor(mean), "scale": torch.as_tensor(scale)},
        "data": _plain(cfg.to_dict()["data"]),
        "data_hash": dm.demos.content_hash(),
        "classes": list(dm.classes),
    }


def save_model(
    path: str | Path, cfg: RunConfig, model: MovementModel, dm: MotionDataModule
) -> Path:
    """Write :func:`model_payload` to ``path``; returns the path."""
    path = Path(path)
    torch.save(model_payload(cfg, model, dm), path)
    return path


def load_payload(path: str | Path) -> dict[str, Any]:
    """Read and check a ``model.pt``: a dict with the keys of its format version.

    Raises:
        VaedmpError: the file is not a weights-only torch file, its ``format_version`` is not
            one this code reads, or keys of its version are missing (one line, naming the file).
    """
    try:
        payload = torch.load(path, weights_only=True, map_location="cpu")
    except (OSError, EOFError, RuntimeError, ValueError, pickle.UnpicklingError) as exc:
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise VaedmpError(f"{path}: not a model.pt file ({reason})") from exc
    except zipfile.BadZipFile as exc:
        raise VaedmpError(f"{path}: not a model.pt file ({exc})") from exc
    if not isinstance(payload, dict):
        raise VaedmpError(
            f"{path}: not a model.pt file (expected a dict, got {type(payload).__name__})"
        )
    version = payload.get("format_version", 1)  # files from before the key are version 1
    if version not in PAYLOAD_KEYS:
        known = ", ".join(str(v) for v in sorted(PAYLOAD_KEYS))
        raise VaedmpError(f"{path}: model.pt format_version {version!r}, expected one of {known}")
    missing = sorted(PAYLOAD_KEYS[version] - set(payload))
    if missing:
        raise VaedmpError(
            f"{path}: model.pt (format_version {version}) lacks the keys {', '.join(missing)}"
        )
    return payload


def load_model(path: str | Path) -> ModelArtifact:
    """Rebuild the model of a ``model.pt`` (see :func:`load_payload` for what is checked).

    Raises:
        VaedmpError: a bad file (see :func:`load_payload`) or weights that do not fit the model
            its config describes.
    """
    from vaedmp.models.factory import build_model

    payload = load_payload(path)
    model = build_model(payload["family"], **payload["config"])
    try:
        model.load_state_dict(payload["state_dict"])
    except RuntimeError as exc:
        first = str(exc).strip().splitlines()[0]
        raise VaedmpError(
            f"{path}: the weights do not fit a {payload['family']} model ({first})"
        ) from exc
    model.eval()
    stats = (payload["stats"]["mean"].numpy(), payload["stats"]["scale"].numpy())
    return ModelArtifact(
        model=model,
        stats=stats,
        data=dict(payload["data"]),
        data_hash=str(payload["data_hash"]),
        classes=list(payload["classes"]),
        format_version=int(payload.get("format_version", 1)),
    )


def check_checkpoint(path: str | Path) -> Path:
    """Check that a Lightning checkpoint (``last.ckpt``) is a whole, readable torch file.

    ``torch.save`` writes a zip archive; a truncated or damaged file lacks its central directory
    or fails a member's CRC. Every byte is read, nothing is written.

    Args:
        path: the checkpoint.

    Returns:
        The path.

    Raises:
        VaedmpError: the file cannot be read, is not a zip archive or fails a CRC (one line,
            naming the file and what to do).
    """
    path = Path(path)
    bad: str | None = None
    try:
        with zipfile.ZipFile(path) as archive:
            member = archive.testzip()
        if member is not None:
            bad = f"member {member!r} fails its CRC check"
    except OSError as exc:
        bad = exc.strerror or type(exc).__name__
    except (zipfile.BadZipFile, EOFError, ValueError) as exc:
        bad = str(exc) or type(exc).__name__
    if bad is None:
        return path
    others = sorted(p.name for p in path.parent.glob("*.ckpt") if p != path)
    instead = f"copy a sound one of {', '.join(others)} over it" if others else "resume another run"
    raise VaedmpError(
        f"{path}: checkpoint unreadable or truncated ({bad}); delete it and start a new fit, "
        f"or {instead}"
    )


def _plain(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _plain(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_plain(v) for v in value]
    if isinstance(value, np.generic):
        return value.item()
    return value


__all__ = [
    "CONFIG_ARTIFACT",
    "FORMAT_VERSION",
    "MODEL_ARTIFACT",
    "PAYLOAD_KEYS",
    "ModelArtifact",
    "check_checkpoint",
    "load_model",
    "load_payload",
    "model_payload",
    "save_model",
]
