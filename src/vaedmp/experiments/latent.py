"""The latent space (sec. III-A1, Fig. 5, 6, 7).

2D latent trajectories coloured by movement, VAE-DMP next to the plain (frame-wise) VAE; the 3D
latent of a VAE-DMP trained with the extra walking demonstrations; the separation of the movement
types as the silhouette score of the latent points labelled by movement (sklearn, Euclidean).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.experiments import common as C

NAME = "latent"
TITLE = "Latent space (Fig. 5, 6, 7)"
CLAIM = (
    "The latent space of VAE-DMP is more meaningful than that of the VAE: movements form "
    "distinct, ordered trajectories (walking periodic, punching a line), while the VAE spreads a "
    "movement with uneven spacing; with extra walking demonstrations (3D) the walking movements "
    "form one cluster disjoint from the others (Fig. 5-7)."
)
ROLES = ("vae_dmp_2d", "vae_2d", "vae_dmp_3d")
SIZES = {"reduced": {"classes": None}, "full": {"classes": None}}


def silhouette(z: np.ndarray, labels: list[str]) -> float:
    """Silhouette score of latent frames (N, T, Z) labelled by their demonstration's movement."""
    from sklearn.metrics import silhouette_score

    n, t, zd = z.shape
    lab = np.repeat(np.asarray(labels), t)
    if len(set(labels)) < 2:
        return float("nan")
    return float(silhouette_score(z.reshape(-1, zd), lab))


def encoded(model, demos) -> np.ndarray:
    """(N, T, Z) latent means of every frame of the demonstrations."""
    import torch

    with torch.no_grad():
        return C.to_numpy(model.encode(C.as_tensor(demos.normalised(), model)))


def spacing_cv(z: np.ndarray) -> float:
    """Mean coefficient of variation of the step lengths along each latent trajectory (uneven
    spacing: large values)."""
    steps = np.linalg.norm(np.diff(z, axis=1), axis=-1)  # (N, T-1)
    return float(np.mean(steps.std(1) / (steps.mean(1) + 1e-12)))


def job_configs(
    mode: str, config: Any = None, tracking_uri: str | None = None
) -> dict[str, dict[str, Any]]:
    """{role: run config}: VAE-DMP 2D, the plain VAE 2D and VAE-DMP 3D on every movement type
    (the VAE-DMP runs are those of the learning experiment's seed 0: a report run reuses them)."""
    data = C.humanoid_data(mode, SIZES[mode]["classes"])
    out = {}
    for role, family, d in (
        ("vae_dmp_2d", "vae_dmp", 2),
        ("vae_2d", "vae", 2),
        ("vae_dmp_3d", "vae_dmp", 3),
    ):
        out[role] = C.run_config(
            NAME,
            mode,
            family=family,
            model={"latent_dim": d},
            data=data,
            base=config,
            tracking_uri=tracking_uri,
        )
    return out


def run(
    mode: str = "reduced",
    runs: dict[str, str] | None = None,
    out_dir: str | Path = "reports",
    tracking_uri: str | None = None,
    config: Any = None,
) -> C.ExperimentResult:
    from vaedmp.viz import plots

    C.check_mode(mode)
    timer = C.Timer()
    folder = C.experiment_dir(out_dir, NAME)
    jobs = [(cfg, role) for role, cfg in job_configs(mode, config, tracking_uri).items()]
    trained = C.train_all(
        jobs, runs=runs, tracking_uri=tracking_uri, workers=1 if mode == "reduced" else None
    )
    used = {role: tr.run_id for role, tr in trained.items()}
    demos = trained["vae_dmp_2d"].demos
    z_dmp = encoded(trained["vae_dmp_2d"].model, demos)
    z_vae = encoded(trained["vae_2d"].model, trained["vae_2d"].demos)
    import torch

    with torch.no_grad():
        m = trained["vae_dmp_2d"].model
        z_gen = C.to_numpy(m.generate(C.as_tensor(demos.normalised(), m)).z)
    d3 = trained["vae_dmp_3d"].demos
    z3 = encoded(trained["vae_dmp_3d"].model, d3)
    metrics = {
        "silhouette/vae_dmp_2d": silhouette(z_dmp, demos.labels),
        "silhouette/vae_2d": silhouette(z_vae, trained["vae_2d"].demos.labels),
        "silhouette/vae_dmp_3d": silhouette(z3, d3.labels),
        "spacing_cv/vae_dmp_2d": spacing_cv(z_dmp),
        "spacing_cv/vae_2d": spacing_cv(z_vae),
    }
    walk = np.array([c == "walking" for c in d3.labels])
    if walk.any() and (~walk).any():
        metrics["silhouette/vae_dmp_3d_walking_vs_rest"] = silhouette(
            z3, ["walking" if w else "other" for w in walk]
        )
    figures = {}
    f = plots.latent_trajectories(
        folder / "fig5_vaedmp_2d.png",
        {"VAE-DMP 2D: encoded frames": z_dmp, "VAE-DMP 2D: generated (eps = 0)": z_gen},
        demos.labels,
        title="Movements in the 2D latent space of VAE-DMP",
    )
    figures["Fig. 5: movements in the 2D latent space of VAE-DMP"] = f.name
    f = plots.latent_trajectories(
        folder / "fig6_vae_vs_vaedmp.png",
        {"VAE 2D": z_vae, "VAE-DMP 2D": z_dmp},
        demos.labels,
        title="Latent trajectories: VAE vs VAE-DMP",
    )
    figures["Fig. 6: latent trajectories of the VAE and of VAE-DMP"] = f.name
    f = plots.latent_3d(
        folder / "fig7_vaedmp_3d.png",
        z3,
        d3.labels,
        title=f"3D VAE-DMP, {int(walk.sum())} walking demonstrations",
    )
    figures["Fig. 7: the 3D latent space with the extra walking demonstrations"] = f.name
    from vaedmp.experiments.learning import one_per_class
    from vaedmp.viz.recording import record_models

    rrd = record_models(
        C.recording_path(folder, NAME),
        demos,
        {"VAE-DMP 2D": trained["vae_dmp_2d"].model, "VAE 2D": trained["vae_2d"].model},
        indices=one_per_class(demos.labels),
        metadata={"experiment": NAME, "runs": used},
    )
    rows = [
        [
            "VAE-DMP 2D",
            C.fmt(metrics["silhouette/vae_dmp_2d"], 3),
            C.fmt(metrics["spacing_cv/vae_dmp_2d"], 3),
        ],
        ["VAE 2D", C.fmt(metrics["silhouette/vae_2d"], 3), C.fmt(metrics["spacing_cv/vae_2d"], 3)],
        ["VAE-DMP 3D", C.fmt(metrics["silhouette/vae_dmp_3d"], 3), "-"],
    ]
    table = C.markdown_table(
        [
            "model",
            "silhouette (movement types, higher = better separated)",
            "step-length CV along trajectories (lower = more even)",
        ],
        rows,
    )
    better = metrics["silhouette/vae_dmp_2d"] > metrics["silhouette/vae_2d"]
    measured = (
        f"Silhouette of the movement types: VAE-DMP 2D {C.fmt(metrics['silhouette/vae_dmp_2d'], 3)}"
        f" vs VAE 2D {C.fmt(metrics['silhouette/vae_2d'], 3)} "
        f"({'VAE-DMP separates better' if better else 'the VAE separates as well or better'}); "
        f"VAE-DMP 3D {C.fmt(metrics['silhouette/vae_dmp_3d'], 3)}"
        + (
            f", walking vs the rest {C.fmt(metrics['silhouette/vae_dmp_3d_walking_vs_rest'], 3)}"
            if "silhouette/vae_dmp_3d_walking_vs_rest" in metrics
            else ""
        )
        + ". One seed here; the verdict over several seeds, with the step spacing, is on the "
        "ablations page."
    )
    result = C.ExperimentResult(
        name=NAME,
        title=TITLE,
        tables={"Separation of the movement types": table},
        figures=figures,
        metrics=metrics,
        claim=CLAIM,
        measured=measured,
        mode=mode,
        runs=used,
        recordings={
            "VAE-DMP 2D and the VAE 2D: latent trajectories and movements, one demonstration "
            "per movement type": rrd.name
        },
        elapsed_s=timer.elapsed,
        notes=[
            "Latent points are the encoder means of every frame (after g).",
            "The extra walking demonstrations are the five pybullet walker clips (the paper "
            "uses four more CMU subjects).",
            "Silhouette: sklearn.metrics.silhouette_score, Euclidean, frames labelled by "
            "their demonstration's movement type.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
