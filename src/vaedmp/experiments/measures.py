"""Measures of the latent space that several experiments take.

Used by latent, smoothness, postures and ablations: encodings, the separation and spacing of
latent trajectories, dx/dz on a grid.
"""

from __future__ import annotations

import numpy as np


def encoded(model, demos) -> np.ndarray:
    """(N, T, Z) latent means of every frame of the demonstrations (after the transition g).

    By :func:`vaedmp.models.base.encode_demos` (None for a joint-space model).
    """
    from vaedmp.models.base import encode_demos

    return encode_demos(model, demos)


def silhouette(z: np.ndarray, labels: list[str]) -> float:
    """Silhouette score of latent frames (N, T, Z) labelled by their demonstration's movement."""
    from sklearn.metrics import silhouette_score

    n, t, zd = z.shape
    lab = np.repeat(np.asarray(labels), t)
    if len(set(labels)) < 2:
        return float("nan")
    return float(silhouette_score(z.reshape(-1, zd), lab))


def spacing_cv(z: np.ndarray) -> float:
    """Mean coefficient of variation of the step lengths along each latent trajectory.

    Uneven spacing gives large values; evenly spaced steps give 0.
    """
    steps = np.linalg.norm(np.diff(z, axis=1), axis=-1)  # (N, T-1)
    return float(np.mean(steps.std(1) / (steps.mean(1) + 1e-12)))


def decoder_jacobian_norms(model, grid: np.ndarray, scale: np.ndarray) -> dict[str, np.ndarray]:
    """Norms of dx/dz at latent points, batched.

    Args:
        model: a MovementModel with ``decode`` (..., Z) -> (..., D).
        grid: (P, Z) latent points.
        scale: (D,) the data's normalisation scale (dx in original units = scale * dx_norm).

    Returns:
        {"frobenius": (P,), "spectral": (P,)} in original units per latent unit.
    """
    import torch
    from torch.func import jacrev, vmap

    from vaedmp.models.base import model_input

    z = model_input(model, grid)  # (P, Z)
    s = model_input(model, scale)  # (D,)

    def dec(zi):  # (Z,) -> (D,)
        return model.decode(zi[None])[0] * s

    with torch.no_grad():
        jac = torch.cat([vmap(jacrev(dec))(chunk) for chunk in z.split(4096)])  # (P, D, Z)
    fro = torch.linalg.matrix_norm(jac, ord="fro")
    spec = torch.linalg.matrix_norm(jac, ord=2)
    return {"frobenius": to_numpy(fro), "spectral": to_numpy(spec)}


def latent_grid(z: np.ndarray, n: int, margin: float = 0.15) -> tuple[np.ndarray, tuple]:
    """An n x n grid over the bounding box of latent points z (..., 2), widened by ``margin``.

    Returns:
        (n*n, 2) points (row-major over z2, then z1) and the extent (z1_min, z1_max, z2_min,
        z2_max).
    """
    flat = z.reshape(-1, 2)
    lo, hi = flat.min(0), flat.max(0)
    pad = margin * (hi - lo)
    lo, hi = lo - pad, hi + pad
    g1, g2 = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    zz1, zz2 = np.meshgrid(g1, g2)  # (n, n) rows along z2
    return np.stack([zz1.ravel(), zz2.ravel()], -1), (lo[0], hi[0], lo[1], hi[1])


def dxdz_ratios(model, demos, n: int) -> dict[str, float]:
    """The max/min ratios of ||dx/dz||_F (Fig. 8) of a 2D latent space.

    Args:
        model: a model with a 2D latent space.
        demos: its demonstrations (their encodings span the grid).
        n: the grid is n x n over the encodings' bounding box (see :func:`latent_grid`).

    Returns:
        ``grid_ratio``, ``grid_min``, ``grid_max`` on the grid, ``demo_ratio`` on the encoded
        demonstrations and ``unit_disk_ratio`` on the grid points within |z| <= 1 (NaN if none).
    """
    z = encoded(model, demos)
    pts, _ = latent_grid(z, n)
    grid = decoder_jacobian_norms(model, pts, demos.scale)["frobenius"]
    on = decoder_jacobian_norms(model, z.reshape(-1, 2), demos.scale)["frobenius"]
    inner = grid[np.linalg.norm(pts, axis=-1) <= 1.0]
    return {
        "grid_ratio": float(grid.max() / max(grid.min(), 1e-12)),
        "grid_min": float(grid.min()),
        "grid_max": float(grid.max()),
        "demo_ratio": float(on.max() / max(on.min(), 1e-12)),
        "unit_disk_ratio": float(inner.max() / max(inner.min(), 1e-12)) if inner.size else np.nan,
    }


def to_numpy(t) -> np.ndarray:
    """A tensor as a float64 numpy array (detached, on the CPU)."""
    return t.detach().double().cpu().numpy()
