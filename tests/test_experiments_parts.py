"""Fast tests of the experiments' measuring parts (no training): PCA reference, batched decoder
Jacobian, latent grid, silhouette, line deviation, prior density, window scaling, tables."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vaedmp.experiments import common as C
from vaedmp.experiments.goal_changing import line_deviation
from vaedmp.experiments.latent import silhouette, spacing_cv
from vaedmp.experiments.learning import pca_errors
from vaedmp.experiments.postures import prior_density
from vaedmp.experiments.smoothness import decoder_jacobian_norms, latent_grid
from vaedmp.experiments.switching import window_for


def test_pca_reference_is_exact_at_full_rank_and_decreases():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 10, 6)) @ rng.normal(size=(6, 6))
    x -= x.reshape(-1, 6).mean(0)
    errs = [pca_errors(x, d, np.ones(6)).mean() for d in range(1, 7)]
    assert all(a >= b - 1e-12 for a, b in zip(errs, errs[1:]))
    assert errs[-1] < 1e-20
    # scale maps to original units: errors scale with its square
    np.testing.assert_allclose(pca_errors(x, 2, 2 * np.ones(6)), 4 * pca_errors(x, 2, np.ones(6)))


class _Linear(torch.nn.Module):
    """A decoder x = tanh(z) A: its Jacobian is known in closed form."""

    def __init__(self, a):
        super().__init__()
        self.a = torch.nn.Parameter(torch.as_tensor(a, dtype=torch.float64))

    def decode(self, z):
        return torch.tanh(z) @ self.a


def test_decoder_jacobian_matches_closed_form():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(2, 5))
    m = _Linear(a)
    pts, extent = latent_grid(rng.normal(size=(3, 7, 2)), 11)
    assert pts.shape == (121, 2) and extent[0] < extent[1] and extent[2] < extent[3]
    scale = np.array([1.0, 2.0, 1.0, 0.5, 1.0])
    out = decoder_jacobian_norms(m, pts, scale)
    jac = (1 - np.tanh(pts) ** 2)[:, :, None] * a[None] * scale  # (P, 2, 5) = dx/dz transposed
    np.testing.assert_allclose(out["frobenius"], np.linalg.norm(jac, axis=(1, 2)), rtol=1e-10)
    np.testing.assert_allclose(out["spectral"], np.linalg.norm(jac, ord=2, axis=(1, 2)), rtol=1e-10)


def test_silhouette_separates_clusters_and_spacing():
    rng = np.random.default_rng(2)
    near = rng.normal(size=(4, 10, 2)) * 0.05
    far = near + np.array([5.0, 0.0])
    z = np.concatenate([near, far])
    labels = ["a"] * 4 + ["b"] * 4
    assert silhouette(z, labels) > 0.9
    assert silhouette(rng.normal(size=(8, 10, 2)), labels) < 0.2
    even = np.linspace(0, 1, 10)[None, :, None] * np.ones((1, 1, 2))
    uneven = (np.linspace(0, 1, 10) ** 3)[None, :, None] * np.ones((1, 1, 2))
    assert spacing_cv(even) < 1e-9 < spacing_cv(uneven)


def test_line_deviation():
    p0, p1 = np.zeros(3), np.array([1.0, 0, 0])
    path = np.array([[0.0, 0, 0], [0.5, 0.2, 0], [1.0, 0, 0.1], [2.0, 0, 0]])
    np.testing.assert_allclose(line_deviation(path, p0, p1), [0, 0.2, 0.1, 1.0])


def test_prior_density_and_window():
    assert prior_density(np.zeros((1, 2)))[0] == pytest.approx(1 / (2 * np.pi))
    assert prior_density(np.ones((1, 2)))[0] < prior_density(np.zeros((1, 2)))[0]
    assert window_for(70) == (20, 38)
    s, e = window_for(24)
    assert 0 <= s < e <= 23


def test_tables_and_modes(tmp_path):
    t = C.markdown_table(["a", "b"], [[1, C.pm(0.5, 0.25)]])
    assert t.splitlines()[1] == "|---|---|" and "0.5000 ± 0.2500" in t
    assert C.fmt(float("nan")) == "-"
    with pytest.raises(Exception, match="mode"):
        C.check_mode("huge")
    r = C.ExperimentResult(
        name="x",
        title="X",
        tables={"t": t},
        figures={},
        metrics={"m": 1.0},
        claim="c",
        measured="m",
        mode="reduced",
    )
    r.save(tmp_path)
    assert C.ExperimentResult.load(tmp_path) == r


def test_run_config_is_valid_for_every_family():
    from vaedmp.train.config import load_config

    for family in ("vae_dmp", "vae_dmp_single", "ae_dmp", "joint_dmp"):
        cfg = C.run_config("t", "reduced", family=family, data={"source": "deepmimic"})
        load_config(cfg)  # validates model keys too
