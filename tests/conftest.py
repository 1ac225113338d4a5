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


def asf_text(name: str, documentation: str, bonedata: str, hierarchy: str) -> str:
    """An Acclaim ASF skeleton file: the units and root header around the bones and hierarchy.

    ``bonedata`` is the ``begin ... end`` blocks of ``:bonedata``, ``hierarchy`` the lines after
    ``:hierarchy``; both end with a newline.
    """
    return (
        f":version 1.10\n:name {name}\n:units\n  mass 1.0\n  length 0.45\n  angle deg\n"
        f":documentation\n  {documentation}\n"
        ":root\n  order TX TY TZ RX RY RZ\n  axis XYZ\n  position 0 0 0\n  orientation 0 0 0\n"
        f":bonedata\n{bonedata}:hierarchy\n{hierarchy}"
    )


# ---------------------------------------------------------------------------------- tiny runs
def tiny_model() -> dict:
    """The tiny VAE-DMP of ``configs/tiny.yaml`` (its model section, a fresh copy)."""
    from pathlib import Path

    import yaml

    path = Path(__file__).parents[1] / "configs" / "tiny.yaml"
    return dict(yaml.safe_load(path.read_text())["model"])


def tiny_run_config(
    epochs: int = 2,
    model: dict | None = None,
    *,
    name: str = "test",
    source: str = "tiny",
    val_fraction: float = 0.34,
    anneal_epochs: int = 4,
    **trainer,
) -> dict:
    """A run config of the tiny model on ``tiny_demos``-sized data (subsequences of 5 steps)."""
    return {
        "name": name,
        "seed": 0,
        "model": dict(model or tiny_model()),
        "data": {
            "source": source,
            "n_steps": None,
            "l_sub": 5,
            "stride": 3,
            "batch_size": 16,
            "val_fraction": val_fraction,
        },
        "trainer": {"max_epochs": epochs, "lr": 3e-3, "anneal_epochs": anneal_epochs, **trainer},
        "tracking": {"record": False},
    }


@pytest.fixture
def train_tiny(tiny_demos, mlflow_uri, tmp_path):
    """``train(config, **kwargs)`` on ``tiny_demos``, tracked in ``mlflow_uri``, quiet, in tmp_path."""
    from vaedmp.train.api import train

    def run(config, **kwargs):
        options = {
            "demos": tiny_demos,
            "tracking_uri": mlflow_uri,
            "out_dir": tmp_path,
            "progress": False,
        }
        return train(config, **{**options, **kwargs})

    return run


# ---------------------------------------------------------------------------------- sweeps
@pytest.fixture(scope="session")
def sweep_base():
    """``make(max_epochs=3)``: the base config of the real sweeps, a fresh dict each call.

    The tiny model of ``configs/tiny.yaml`` on the DeepMimic clips at 30 steps with l_sub 10, so
    that a sweep over ``data.l_sub`` in (10, 20, 40) has one impossible value.
    """

    def make(max_epochs: int = 3) -> dict:
        return {
            "name": "tiny",
            "seed": 0,
            "model": tiny_model(),
            "data": {"source": "deepmimic", "n_steps": 30, "l_sub": 10, "batch_size": 256},
            "trainer": {"max_epochs": max_epochs},
        }

    return make


# ---------------------------------------------------------------------------------- models
@pytest.fixture
def one_thread():
    """Tiny networks: one torch thread is several times faster than two on a busy 2-core machine.

    Model test modules turn it on with ``pytestmark = pytest.mark.usefixtures("one_thread")``.
    """
    import torch

    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def make_sinusoids(n_steps: int = 30, n_dims: int = 4):
    """(6, T, D) zero-mean smooth demonstrations of 3 movement types (frequency and phase)."""
    import torch

    s = torch.linspace(0, 1, n_steps)
    demos = []
    for k, freq in enumerate((1.0, 1.5, 0.5)):
        for j in range(2):
            dims = [
                torch.sin(2 * np.pi * freq * s + 0.3 * j + d * (k + 1)) * (0.5 + 0.2 * d)
                for d in range(n_dims)
            ]
            demos.append(torch.stack(dims, -1))
    x = torch.stack(demos)
    return x - x.mean(dim=(0, 1))


@pytest.fixture
def sinusoids():
    """``sinusoids(n_steps=30, n_dims=4)``: (6, T, D) demonstrations of 3 movement types."""
    return make_sinusoids


def make_random_batch(demos, b: int = 32, l_sub: int = 8, gen=None):
    """A Batch of ``b`` random subsequences of ``l_sub`` steps of ``demos`` (N, T, D).

    The demonstrations repeat in the batch; the label of demonstration i is i // 2 (the movement
    type of :func:`make_sinusoids`).
    """
    import torch

    from vaedmp.data.batch import Batch

    n, t_len, _ = demos.shape
    idx = torch.randint(0, n, (b,), generator=gen)
    t = torch.randint(0, t_len - l_sub + 1, (b,), generator=gen)[:, None] + torch.arange(l_sub)
    d = demos[idx]  # (B, T, D)
    x = d[torch.arange(b)[:, None], t]  # (B, L, D)
    return Batch(x=x, t=t, x_start=d[:, 0], x_goal=d[:, -1], demo=d, demo_index=idx, label=idx // 2)


@pytest.fixture
def random_batch():
    """``random_batch(demos, b=32, l_sub=8, gen=None)``: see :func:`make_random_batch`."""
    return make_random_batch


def tiny_model_config(family: str = "vae_dmp", **keys):
    """The model section of ``configs/tiny.yaml`` as ``family``'s config, with ``keys`` on top.

    Keys of the tiny VAE-DMP that ``family`` does not have are left out, so the AE-DMP twin gets
    the same latent DMP and MLP_w sizes. ``n_dims`` and ``n_steps`` must be given.
    """
    from vaedmp.models.factory import build_config, config_keys

    valid = set(config_keys(family))
    tiny = {k: v for k, v in tiny_model().items() if k != "family" and k in valid}
    return build_config(family, **{**tiny, **keys})


@pytest.fixture
def tiny_config():
    """``tiny_config(family="vae_dmp", **keys)``: see :func:`tiny_model_config`."""
    return tiny_model_config


def mechanics_spec(n_trials=6, **changes):
    """A sweep spec of the cheap mechanics tests (a quadratic in model.alpha, random sampler, no
    pruner, short heartbeats); ``changes`` replace its top-level keys."""
    from vaedmp.sweep.spec import from_dict

    d = {
        "study": "mech",
        "base": {"name": "b", "model": {"family": "vae_dmp"}},
        "space": {"model.alpha": {"type": "float", "low": 5.0, "high": 50.0}},
        "n_trials": n_trials,
        "sampler": {"name": "random", "seed": 0},
        "pruner": "none",
        "heartbeat": {"interval": 1, "grace": 3, "max_retry": 1},
    }
    d.update(changes)
    return from_dict(d)
