"""The versioned ``model.pt`` format against a golden file written by this code.

``tests/data/model_v1.pt`` is a tiny VAE-DMP saved by :func:`write_golden` (regenerate it with
``.venv/bin/python tests/test_train_artifact.py`` only when the format version changes, and keep
the old file for the test of that version).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from conftest import make_demos
from vaedmp.data.datamodule import MotionDataModule
from vaedmp.errors import VaedmpError
from vaedmp.models.base import predict
from vaedmp.models.factory import build_model
from vaedmp.train.artifact import (
    FORMAT_VERSION,
    PAYLOAD_KEYS,
    check_checkpoint,
    load_model,
    load_payload,
    model_payload,
    save_model,
)
from vaedmp.train.config import load_config

GOLDEN = Path(__file__).parent / "data" / "model_v1.pt"
MODEL = {
    "family": "vae_dmp",
    "latent_dim": 2,
    "hidden": 8,
    "h": 1,
    "n_basis": 3,
    "noise_hidden": 8,
    "g_hidden": 4,
}


def _tiny():
    """(config, model, data module) of a small untrained VAE-DMP on 2 synthetic joints."""
    demos = make_demos(n_per_class=2, n_steps=20, n_dims=2, classes=("a", "b"))
    cfg = load_config(
        {
            "name": "golden",
            "model": dict(MODEL),
            "data": {"source": "tiny", "n_steps": None, "l_sub": 5, "val_fraction": 0.0},
        }
    )
    dm = MotionDataModule(**cfg.to_dict()["data"], demos=demos).setup()
    torch.manual_seed(0)
    model = build_model(cfg.family, n_dims=dm.n_dims, n_steps=dm.n_steps, **cfg.model_kwargs)
    return cfg, model.eval(), dm


def write_golden(path: Path = GOLDEN) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    return save_model(path, *_tiny())


def test_golden_file_loads_and_predicts_like_a_rebuilt_model():
    art = load_model(GOLDEN)
    assert art.format_version == 1
    payload = torch.load(GOLDEN, weights_only=True)
    rebuilt = build_model(payload["family"], **payload["config"])
    rebuilt.load_state_dict(payload["state_dict"])
    _, _, dm = _tiny()
    demos = dm.demos.with_statistics(*art.stats)
    a, b = predict(art.model, demos), predict(rebuilt.eval(), demos)
    assert np.array_equal(a.recon, b.recon) and np.array_equal(a.gen, b.gen)
    assert np.isfinite(a.gen).all()
    assert art.classes == ["a", "b"] and art.data["source"] == "tiny"
    assert art.data_hash == dm.demos.content_hash()


def test_a_fresh_payload_has_the_golden_keys_and_version():
    golden = torch.load(GOLDEN, weights_only=True)
    fresh = model_payload(*_tiny())
    assert set(fresh) == set(golden)
    assert fresh["format_version"] == golden["format_version"] == FORMAT_VERSION
    assert set(fresh["stats"]) == set(golden["stats"]) == {"mean", "scale"}
    assert set(fresh["state_dict"]) == set(golden["state_dict"])
    assert set(golden) - {"format_version"} == PAYLOAD_KEYS[FORMAT_VERSION]


def test_unversioned_files_are_read_as_version_1(tmp_path):
    payload = torch.load(GOLDEN, weights_only=True)
    del payload["format_version"]
    torch.save(payload, tmp_path / "old.pt")
    assert load_model(tmp_path / "old.pt").format_version == 1


def test_bad_files_are_one_line_errors_naming_the_file(tmp_path):
    payload = torch.load(GOLDEN, weights_only=True)
    cases = {
        "future.pt": {**payload, "format_version": 99},
        "partial.pt": {k: v for k, v in payload.items() if k != "stats"},
        "list.pt": [1, 2, 3],
    }
    for name, content in cases.items():
        torch.save(content, tmp_path / name)
    (tmp_path / "text.pt").write_text("not a torch file")
    messages = {
        "future.pt": "format_version 99, expected one of 1",
        "partial.pt": "lacks the keys stats",
        "list.pt": "expected a dict",
        "text.pt": "not a model.pt file",
    }
    for name, expected in messages.items():
        with pytest.raises(VaedmpError, match=expected) as err:
            load_payload(tmp_path / name)
        assert str(tmp_path / name) in str(err.value) and "\n" not in str(err.value)


def test_weights_that_do_not_fit_are_named(tmp_path):
    payload = torch.load(GOLDEN, weights_only=True)
    payload["config"] = {**payload["config"], "latent_dim": 3}
    torch.save(payload, tmp_path / "mismatch.pt")
    with pytest.raises(VaedmpError, match="do not fit a vae_dmp model") as err:
        load_model(tmp_path / "mismatch.pt")
    assert "\n" not in str(err.value)


if __name__ == "__main__":
    write_golden()


def test_check_checkpoint_finds_truncated_and_damaged_files(tmp_path):
    sound = tmp_path / "epoch3.ckpt"
    torch.save({"epoch": 3, "state_dict": {"w": torch.arange(5000.0)}}, sound)
    assert check_checkpoint(sound) == sound
    whole = sound.read_bytes()
    last = tmp_path / "last.ckpt"
    flipped = bytearray(whole)
    flipped[len(whole) // 2] ^= 0xFF  # a flipped byte inside the weights: a CRC failure
    cases = {
        "truncated": whole[: len(whole) // 2],
        "empty": b"",
        "damaged": bytes(flipped),
        "not torch": b"epoch: 3\n",
    }
    for case, data in cases.items():
        last.write_bytes(data)
        with pytest.raises(VaedmpError) as ex:
            check_checkpoint(last)
        msg = str(ex.value)
        assert "\n" not in msg and msg.startswith(f"{last}: checkpoint unreadable or truncated")
        assert "copy a sound one of epoch3.ckpt over it" in msg, case
        assert last.read_bytes() == data  # read only
    sound.unlink()
    with pytest.raises(VaedmpError, match="delete it and start a new fit, or resume another run"):
        check_checkpoint(last)
    with pytest.raises(VaedmpError, match="unreadable or truncated"):
        check_checkpoint(tmp_path / "gone.ckpt")
