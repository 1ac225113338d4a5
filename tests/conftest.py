"""Shared fixtures: a tiny synthetic multi-class data set, a SQLite MLflow store in tmp_path,
and a per-session data cache directory (nothing is written to the user's ~/.cache)."""

from __future__ import annotations

import os

import numpy as np
import pytest


@pytest.fixture(autouse=True, scope="session")
def _session_cache_dir(tmp_path_factory):
    """VAEDMP_CACHE_DIR points at a temporary folder for the whole session."""
    old = os.environ.get("VAEDMP_CACHE_DIR")
    os.environ["VAEDMP_CACHE_DIR"] = str(tmp_path_factory.mktemp("vaedmp-cache"))
    yield
    if old is None:
        os.environ.pop("VAEDMP_CACHE_DIR", None)
    else:
        os.environ["VAEDMP_CACHE_DIR"] = old


def make_demos(
    n_per_class: int = 3, n_steps: int = 20, n_dims: int = 4, classes=("a", "b", "c"), seed: int = 0
):
    """Smooth synthetic demonstrations: per class a sinusoid pattern, per demo a small phase and
    amplitude change. values (N, T, D) in radians."""
    from vaedmp.data.demos import Demonstrations

    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, n_steps)
    values, labels = [], []
    for k, c in enumerate(classes):
        freq = 1.0 + k
        for _ in range(n_per_class):
            phase = rng.uniform(-0.3, 0.3)
            amp = rng.uniform(0.8, 1.2)
            cols = [
                amp * np.sin(2 * np.pi * freq * t + phase + j) * (0.3 + 0.1 * j) + 0.2 * k
                for j in range(n_dims)
            ]
            values.append(np.stack(cols, axis=1))
            labels.append(c)
    return Demonstrations(
        name="tiny",
        values=np.stack(values),
        dt=1.0 / (n_steps - 1),
        joint_names=[f"j{j}" for j in range(n_dims)],
        labels=labels,
    )


@pytest.fixture
def tiny_demos():
    """Demonstrations: 3 classes x 3 demos, T = 20 steps, D = 4 joints."""
    return make_demos()


@pytest.fixture
def mlflow_uri(tmp_path, monkeypatch):
    """A sqlite:/// tracking URI in tmp_path (artifacts under tmp_path too)."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    return f"sqlite:///{tmp_path / 'mlflow.db'}"
