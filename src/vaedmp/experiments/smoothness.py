"""Smoothness of the latent space (sec. III-A2, Fig. 8).

The norm of dx/dz of the decoder mean over a 120 x 120 grid of the 2D latent space, by autograd
(``torch.func.jacrev`` under ``torch.func.vmap``: one batched call, no loop over grid points), in
radians per latent unit; drawn as a heat map with the encoded demonstrations on top. The norm is
the Frobenius norm of the (D, 2) Jacobian; the spectral norm (largest singular value) is reported
beside it.
"""

from __future__ import annotations

from vaedmp.data.demos import one_per_class
from vaedmp.experiments import common as C
from vaedmp.experiments import training as T
from vaedmp.experiments.measures import decoder_jacobian_norms, encoded, latent_grid

NAME = "smoothness"
TITLE = "Smoothness of the latent space (Fig. 8)"
CLAIM = (
    "dx/dz over a 120 x 120 grid of the 2D VAE-DMP latent space varies only between 4.7 and 7.4: "
    "the latent space is smooth, with no discontinuities or large jumps (Fig. 8)."
)
ROLES = ("vae_dmp_2d",)
SIZES = {"reduced": {"grid": 24}, "full": {"grid": 120}}


def _table(metrics: dict[str, float]) -> str:
    """The min / max / mean of the norms on the grid and on the demonstrations."""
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
    return C.markdown_table(["norm (rad per latent unit)", "min", "max", "mean"], rows)


job_configs = T.humanoid_vae_dmp_2d_jobs(NAME)


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """||dx/dz|| of the 2D VAE-DMP's decoder on the grid and on the demonstrations (Fig. 8)."""
    from vaedmp.errors import VaedmpError
    from vaedmp.viz import plots
    from vaedmp.viz.compare import record_models

    tr = T.humanoid_vae_dmp_2d(
        NAME, frame.mode, runs=frame.runs, config=frame.config, tracking_uri=frame.tracking_uri
    )
    if tr.model.latent_dim != 2:
        raise VaedmpError(
            f"the smoothness map needs a 2D latent space; run {tr.run_id} has "
            f"latent_dim = {tr.model.latent_dim}"
        )
    z = encoded(tr.model, tr.demos)  # (N, T, 2)
    n = SIZES[frame.mode]["grid"]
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
        frame.folder / "fig8_smoothness.png",
        extent,
        fro,
        z_demos=z,
        labels=tr.demos.labels,
        cbar_label="‖dx/dz‖_F (rad per latent unit)",
        title=f"‖dx/dz‖ on a {n}×{n} grid, 2D VAE-DMP",
    )
    rrd = record_models(
        frame.recording,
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
    measured = (
        f"‖dx/dz‖_F over the {n}×{n} grid ranges from {C.fmt(metrics['frobenius/min'], 3)} to "
        f"{C.fmt(metrics['frobenius/max'], 3)} (max/min = "
        f"{C.fmt(metrics['frobenius/max_over_min'], 3)}; the paper's 4.7-7.4 is a ratio of 1.6); "
        f"Jacobians of all {n * n} points in {jac_s:.2f} s. One seed here; the verdict over "
        "several seeds, with the ratio on the demonstrations and within ‖z‖ ≤ 1, is on the "
        "ablations page."
    )
    return frame.finish(
        tables={"dx/dz over the latent grid": _table(metrics)},
        figures={"Fig. 8: ‖dx/dz‖ over the 2D latent space, demonstrations on top": f.name},
        metrics=metrics,
        measured=measured,
        runs={"vae_dmp_2d": tr.run_id},
        recordings={"the 2D VAE-DMP's latent trajectories and movements": rrd.name},
        notes=[
            "The grid covers the encoded demonstrations' bounding box widened by 15% per side.",
            "Absolute values depend on the data's units and latent scale; compare the range "
            "(max/min) with the paper's.",
        ],
    )
