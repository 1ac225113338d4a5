"""Smoothness of the latent space (sec. III-A2, Fig. 8).

The norm of dx/dz of the decoder mean over a 120 x 120 grid of the 2D latent space, by autograd
(``torch.func.jacrev`` under ``torch.func.vmap``: one batched call, no loop over grid points), in
radians per latent unit; drawn as a heat map with the encoded demonstrations on top. The norm is
the Frobenius norm of the (D, 2) Jacobian; the spectral norm (largest singular value) is reported
beside it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.experiments import common as C

NAME = "smoothness"
TITLE = "Smoothness of the latent space (Fig. 8)"
CLAIM = (
    "dx/dz over a 120 x 120 grid of the 2D VAE-DMP latent space varies only between 4.7 and 7.4: "
    "the latent space is smooth, with no discontinuities or large jumps (Fig. 8)."
)
ROLES = ("vae_dmp_2d",)
SIZES = {"reduced": {"grid": 24}, "full": {"grid": 120}}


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

    z = C.as_tensor(grid, model)  # (P, Z)
    s = C.as_tensor(scale, model)  # (D,)

    def dec(zi):  # (Z,) -> (D,)
        return model.decode(zi[None])[0] * s

    with torch.no_grad():
        jac = torch.cat([vmap(jacrev(dec))(chunk) for chunk in z.split(4096)])  # (P, D, Z)
    fro = torch.linalg.matrix_norm(jac, ord="fro")
    spec = torch.linalg.matrix_norm(jac, ord=2)
    return {"frobenius": C.to_numpy(fro), "spectral": C.to_numpy(spec)}


def latent_grid(z: np.ndarray, n: int, margin: float = 0.15) -> tuple[np.ndarray, tuple]:
    """An n x n grid over the bounding box of latent points z (..., 2), widened by ``margin``.

    Returns (n*n, 2) points (row-major over z2, then z1) and the extent (z1_min, z1_max, z2_min,
    z2_max)."""
    flat = z.reshape(-1, 2)
    lo, hi = flat.min(0), flat.max(0)
    pad = margin * (hi - lo)
    lo, hi = lo - pad, hi + pad
    g1, g2 = np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n)
    zz1, zz2 = np.meshgrid(g1, g2)  # (n, n) rows along z2
    return np.stack([zz1.ravel(), zz2.ravel()], -1), (lo[0], hi[0], lo[1], hi[1])


def run(
    mode: str = "reduced",
    runs: dict[str, str] | None = None,
    out_dir: str | Path = "reports",
    tracking_uri: str | None = None,
    config: Any = None,
) -> C.ExperimentResult:
    from vaedmp.experiments.latent import encoded
    from vaedmp.viz import plots

    C.check_mode(mode)
    timer = C.Timer()
    size = SIZES[mode]
    folder = C.experiment_dir(out_dir, NAME)
    tr = C.humanoid_vae_dmp_2d(NAME, mode, runs=runs, config=config, tracking_uri=tracking_uri)
    if tr.model.latent_dim != 2:
        from vaedmp.errors import VaedmpError

        raise VaedmpError(
            f"the smoothness map needs a 2D latent space; run {tr.run_id} has "
            f"latent_dim = {tr.model.latent_dim}"
        )
    z = encoded(tr.model, tr.demos)  # (N, T, 2)
    n = size["grid"]
    pts, extent = latent_grid(z, n)
    t0 = C.Timer()
    norms = decoder_jacobian_norms(tr.model, pts, tr.demos.scale)
    jac_s = t0.elapsed
    fro = norms["frobenius"].reshape(n, n)
    spec = norms["spectral"].reshape(n, n)
    # on the demonstrations themselves
    on_demo = decoder_jacobian_norms(tr.model, z.reshape(-1, 2), tr.demos.scale)["frobenius"]
    metrics = {
        "frobenius/min": float(fro.min()),
        "frobenius/max": float(fro.max()),
        "frobenius/mean": float(fro.mean()),
        "frobenius/max_over_min": float(fro.max() / max(fro.min(), 1e-12)),
        "spectral/min": float(spec.min()),
        "spectral/max": float(spec.max()),
        "on_demos/frobenius_min": float(on_demo.min()),
        "on_demos/frobenius_max": float(on_demo.max()),
        "grid": n,
        "jacobian_s": jac_s,
    }
    f = plots.heat_map(
        folder / "fig8_smoothness.png",
        extent,
        fro,
        z_demos=z,
        labels=tr.demos.labels,
        cbar_label="‖dx/dz‖_F (rad per latent unit)",
        title=f"‖dx/dz‖ on a {n}×{n} grid, 2D VAE-DMP",
    )
    from vaedmp.experiments.learning import one_per_class
    from vaedmp.viz.recording import record_models

    rrd = record_models(
        C.recording_path(folder, NAME),
        tr.demos,
        {"VAE-DMP 2D": tr.model},
        indices=one_per_class(tr.demos.labels),
        metadata={
            "experiment": NAME,
            "run": tr.run_id,
            "frobenius_min": metrics["frobenius/min"],
            "frobenius_max": metrics["frobenius/max"],
        },
    )
    rows = [
        [
            "Frobenius ‖dx/dz‖_F (grid)",
            C.fmt(metrics["frobenius/min"], 3),
            C.fmt(metrics["frobenius/max"], 3),
            C.fmt(metrics["frobenius/mean"], 3),
        ],
        [
            "spectral ‖dx/dz‖_2 (grid)",
            C.fmt(metrics["spectral/min"], 3),
            C.fmt(metrics["spectral/max"], 3),
            "-",
        ],
        [
            "Frobenius on the demonstrations",
            C.fmt(metrics["on_demos/frobenius_min"], 3),
            C.fmt(metrics["on_demos/frobenius_max"], 3),
            "-",
        ],
    ]
    table = C.markdown_table(["norm (rad per latent unit)", "min", "max", "mean"], rows)
    measured = (
        f"‖dx/dz‖_F over the {n}×{n} grid ranges from {C.fmt(metrics['frobenius/min'], 3)} to "
        f"{C.fmt(metrics['frobenius/max'], 3)} (max/min = "
        f"{C.fmt(metrics['frobenius/max_over_min'], 3)}; the paper's 4.7-7.4 is a ratio of 1.6); "
        f"Jacobians of all {n * n} points in {jac_s:.2f} s. One seed here; the verdict over "
        "several seeds, with the ratio on the demonstrations and within ‖z‖ ≤ 1, is on the "
        "ablations page."
    )
    result = C.ExperimentResult(
        name=NAME,
        title=TITLE,
        tables={"dx/dz over the latent grid": table},
        figures={"Fig. 8: ‖dx/dz‖ over the 2D latent space, demonstrations on top": f.name},
        metrics=metrics,
        claim=CLAIM,
        measured=measured,
        mode=mode,
        runs={"vae_dmp_2d": tr.run_id},
        recordings={"the 2D VAE-DMP's latent trajectories and movements": rrd.name},
        elapsed_s=timer.elapsed,
        notes=[
            "The grid covers the encoded demonstrations' bounding box widened by 15% per side.",
            "Absolute values depend on the data's units and latent scale; compare the range "
            "(max/min) with the paper's.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
