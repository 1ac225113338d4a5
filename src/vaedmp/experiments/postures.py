"""Postures of the latent space (sec. III-A2, Fig. 9).

Decoded poses on a grid of the 2D latent space within +-sigma of the prior N(0, I), drawn as
skeletons, with each grid point's density under the prior.
"""

from __future__ import annotations

import numpy as np

from vaedmp.experiments import common as C
from vaedmp.experiments import training as T
from vaedmp.experiments.measures import encoded, to_numpy

NAME = "postures"
TITLE = "Postures of the latent space (Fig. 9)"
CLAIM = (
    "Within sigma = 1 of the Gaussian latent space the decoded postures interpolate smoothly "
    "between the demonstrated movements and are viable; only between 2 sigma and 3 sigma do "
    "nonsensical postures appear (Fig. 9)."
)
ROLES = ("vae_dmp_2d",)
SIZES = {"reduced": {"grid": 3}, "full": {"grid": 7}}


def prior_density(z: np.ndarray) -> np.ndarray:
    """Density of N(0, I) at points z (..., Z)."""
    zd = z.shape[-1]
    return np.exp(-0.5 * (z**2).sum(-1)) / (2 * np.pi) ** (zd / 2)


def posture_grid(model, demos, n: int, sigma: float = 1.0) -> dict[str, np.ndarray]:
    """Decode an n x n grid over [-sigma, sigma]^2.

    Returns {"grid": (n, n, 2), "values": (n, n, D) radians, "density": (n, n)}; grid[i, j] has
    z1 from column i, z2 from row j.
    """
    import torch

    from vaedmp.models.base import model_input

    g = np.linspace(-sigma, sigma, n)
    grid = np.stack(np.meshgrid(g, g, indexing="ij"), -1)  # (n, n, 2)
    with torch.no_grad():
        x = to_numpy(model.decode(model_input(model, grid.reshape(-1, 2))))  # (n*n, D)
    values = demos.to_original(x).reshape(n, n, -1)
    return {"grid": grid, "values": values, "density": prior_density(grid)}


def _record(frame: C.Frame, tr: T.Trained, pg: dict[str, np.ndarray], z_demos: np.ndarray):
    """The recording of the decoded postures on the grid with the encoded demonstrations."""
    from vaedmp.viz.experiment_recordings import write_latent_grid_recording

    n = pg["grid"].shape[0]
    return write_latent_grid_recording(
        frame.recording,
        grid_z=pg["grid"],
        postures=pg["values"],
        density=pg["density"],
        pose=tr.demos.pose,
        z_demos=z_demos,
        labels=tr.demos.labels,
        classes=tr.demos.classes,
        spacing=1.2 * (n - 1) / 2,  # postures 1.2 m apart on the ground
        metadata={"experiment": NAME, "run": tr.run_id, "sigma": 1.0},
    )


def _measure(d, pg: dict[str, np.ndarray], z: np.ndarray) -> tuple[dict[str, float], np.ndarray]:
    """The metrics of the grid postures and their RMS distance to the nearest demo frame."""
    n = pg["grid"].shape[0]
    inside = float(np.mean(np.all(np.abs(z) <= 1.0, axis=-1)))
    lim = d.joint_limits
    in_limits = (
        1.0
        if lim is None
        else float(
            np.mean(np.all((pg["values"] >= lim[:, 0]) & (pg["values"] <= lim[:, 1]), axis=-1))
        )
    )
    # how far the grid postures are from the nearest demonstrated frame (radians, RMS)
    frames = d.values.reshape(-1, d.n_dims)
    v = pg["values"].reshape(-1, d.n_dims)
    dist = np.sqrt(((v[:, None] - frames[None]) ** 2).mean(-1)).min(1)
    metrics = {
        "grid": n,
        "demo_frames_within_1sigma": inside,
        "postures_within_limits": in_limits,
        "nearest_demo_rms/mean": float(dist.mean()),
        "nearest_demo_rms/max": float(dist.max()),
        "density/min": float(pg["density"].min()),
        "density/max": float(pg["density"].max()),
    }
    return metrics, dist


def _measured(metrics: dict[str, float]) -> str:
    """The measured paragraph with the verdict on viable postures."""
    n = int(metrics["grid"])
    in_limits = metrics["postures_within_limits"]
    inside = metrics["demo_frames_within_1sigma"]
    return (
        f"{n}×{n} postures decoded within ±1σ; {100 * in_limits:.0f}% inside the joint limits; "
        f"RMS distance to the nearest demonstrated frame {C.fmt(metrics['nearest_demo_rms/mean'], 3)}"
        f" rad on average (max {C.fmt(metrics['nearest_demo_rms/max'], 3)}); "
        f"{100 * inside:.0f}% of the encoded demonstration frames lie within ±1σ. "
        + (
            "Viable postures within ±1σ: **reproduced** (every decoded posture inside the "
            "joint limits)."
            if in_limits >= 1.0
            else f"Viable postures within ±1σ: **not reproduced** ({100 * (1 - in_limits):.0f}% "
            "of the decoded postures leave the joint limits)."
        )
    )


job_configs = T.humanoid_vae_dmp_2d_jobs(NAME)


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """Decode the latent grid of the 2D VAE-DMP, draw and record the postures, measure them."""
    from vaedmp.data.pose import bones, joint_positions
    from vaedmp.viz import plots

    tr = T.humanoid_vae_dmp_2d(
        NAME, frame.mode, runs=frame.runs, config=frame.config, tracking_uri=frame.tracking_uri
    )
    n = SIZES[frame.mode]["grid"]
    pg = posture_grid(tr.model, tr.demos, n)
    pts = np.stack([joint_positions(tr.demos.pose, pg["values"][i]) for i in range(n)])
    f = plots.postures(
        frame.folder / "fig9_postures.png",
        pg["grid"],
        pts,
        bones(tr.demos.pose),
        pg["density"],
        title="Decoded postures within ±1σ of the prior (numbers: prior density)",
    )
    z_demos = encoded(tr.model, tr.demos)  # (N, T, 2)
    rrd = _record(frame, tr, pg, z_demos)
    metrics, dist = _measure(tr.demos, pg, z_demos.reshape(-1, 2))
    rows = [
        [
            f"{pg['grid'][i, j, 0]:+.2f}",
            f"{pg['grid'][i, j, 1]:+.2f}",
            f"{pg['density'][i, j]:.4f}",
            C.fmt(float(dist.reshape(n, n)[i, j]), 3),
        ]
        for i in range(n)
        for j in range(n)
    ]
    table = C.markdown_table(["z1", "z2", "prior density", "RMS to nearest demo frame (rad)"], rows)
    return frame.finish(
        tables={"Grid points": table},
        figures={"Fig. 9: decoded postures on the latent grid (side view)": f.name},
        metrics=metrics,
        measured=_measured(metrics),
        runs={"vae_dmp_2d": tr.run_id},
        recordings={"decoded postures on the latent grid with their prior density": rrd.name},
        notes=[
            "The decoder's input is the latent after the transition g; the grid is laid over "
            "the prior N(0, I) as in the paper, whatever the latent's actual spread (the "
            "share of demonstration frames within ±1σ says how well they match)."
        ],
    )
