"""The latent space (sec. III-A1, Fig. 5, 6, 7).

2D latent trajectories coloured by movement, VAE-DMP next to the plain (frame-wise) VAE; the 3D
latent of a VAE-DMP trained with the extra walking demonstrations; the separation of the movement
types as the silhouette score of the latent points labelled by movement (sklearn, Euclidean).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vaedmp.data.demos import one_per_class
from vaedmp.experiments import common as C
from vaedmp.experiments import training as T
from vaedmp.experiments.measures import encoded, silhouette, spacing_cv

NAME = "latent"
TITLE = "Latent space (Fig. 5, 6, 7)"
CLAIM = (
    "The latent space of VAE-DMP is more meaningful than that of the VAE: movements form "
    "distinct, ordered trajectories (walking periodic, punching a line), while the VAE spreads a "
    "movement with uneven spacing; with extra walking demonstrations (3D) the walking movements "
    "form one cluster disjoint from the others (Fig. 5-7)."
)
ROLES = ("vae_dmp_2d", "vae_2d", "vae_dmp_3d")


def job_configs(
    mode: str, config: Any = None, tracking_uri: str | None = None
) -> dict[str, dict[str, Any]]:
    """{role: run config}: VAE-DMP 2D, the plain VAE 2D and VAE-DMP 3D on every movement type.

    The VAE-DMP runs are those of the learning experiment's seed 0: a report run reuses them.
    """
    return {
        role: T.humanoid_config(
            NAME, mode, d, family=family, config=config, tracking_uri=tracking_uri
        )
        for role, family, d in (
            ("vae_dmp_2d", "vae_dmp", 2),
            ("vae_2d", "vae", 2),
            ("vae_dmp_3d", "vae_dmp", 3),
        )
    }


def _figures(folder, z: dict[str, np.ndarray], labels: list[str], d3) -> dict[str, str]:
    """Fig. 5, 6 and 7: {caption: file name}."""
    from vaedmp.viz import plots

    walk = np.array([c == "walking" for c in d3.labels])
    figures = {}
    for file, curves, title, caption in (
        (
            "fig5_vaedmp_2d.png",
            {"VAE-DMP 2D: encoded frames": z["dmp"], "VAE-DMP 2D: generated (eps = 0)": z["gen"]},
            "Movements in the 2D latent space of VAE-DMP",
            "Fig. 5: movements in the 2D latent space of VAE-DMP",
        ),
        (
            "fig6_vae_vs_vaedmp.png",
            {"VAE 2D": z["vae"], "VAE-DMP 2D": z["dmp"]},
            "Latent trajectories: VAE vs VAE-DMP",
            "Fig. 6: latent trajectories of the VAE and of VAE-DMP",
        ),
    ):
        f = plots.latent_trajectories(folder / file, curves, labels, title=title)
        figures[caption] = f.name
    f = plots.latent_3d(
        folder / "fig7_vaedmp_3d.png",
        z["3d"],
        d3.labels,
        title=f"3D VAE-DMP, {int(walk.sum())} walking demonstrations",
    )
    figures["Fig. 7: the 3D latent space with the extra walking demonstrations"] = f.name
    return figures


def _metrics(z: dict[str, np.ndarray], labels: dict[str, list[str]]) -> dict[str, float]:
    """Silhouette and step spacing of the latent trajectories of every model."""
    metrics = {
        "silhouette/vae_dmp_2d": silhouette(z["dmp"], labels["dmp"]),
        "silhouette/vae_2d": silhouette(z["vae"], labels["vae"]),
        "silhouette/vae_dmp_3d": silhouette(z["3d"], labels["3d"]),
        "spacing_cv/vae_dmp_2d": spacing_cv(z["dmp"]),
        "spacing_cv/vae_2d": spacing_cv(z["vae"]),
    }
    walk = np.array([c == "walking" for c in labels["3d"]])
    if walk.any() and (~walk).any():
        metrics["silhouette/vae_dmp_3d_walking_vs_rest"] = silhouette(
            z["3d"], ["walking" if w else "other" for w in walk]
        )
    return metrics


def _table(metrics: dict[str, float]) -> str:
    rows = [
        [
            "VAE-DMP 2D",
            C.fmt(metrics["silhouette/vae_dmp_2d"], 3),
            C.fmt(metrics["spacing_cv/vae_dmp_2d"], 3),
        ],
        ["VAE 2D", C.fmt(metrics["silhouette/vae_2d"], 3), C.fmt(metrics["spacing_cv/vae_2d"], 3)],
        ["VAE-DMP 3D", C.fmt(metrics["silhouette/vae_dmp_3d"], 3), "-"],
    ]
    return C.markdown_table(
        [
            "model",
            "silhouette (movement types, higher = better separated)",
            "step-length CV along trajectories (lower = more even)",
        ],
        rows,
    )


def _measured(metrics: dict[str, float]) -> str:
    better = metrics["silhouette/vae_dmp_2d"] > metrics["silhouette/vae_2d"]
    return (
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


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """Encode the demonstrations with VAE-DMP 2D/3D and the VAE 2D; figures, separation."""
    from vaedmp.models.base import predict
    from vaedmp.viz.compare import record_models

    configs = job_configs(frame.mode, frame.config, frame.tracking_uri)
    trained = T.train_all(
        [(cfg, role) for role, cfg in configs.items()],
        runs=frame.runs,
        tracking_uri=frame.tracking_uri,
        workers=frame.workers,
    )
    used = {role: tr.run_id for role, tr in trained.items()}
    dmp2, vae, dmp3 = trained["vae_dmp_2d"], trained["vae_2d"], trained["vae_dmp_3d"]
    demos = dmp2.demos
    pred = predict(dmp2.model, demos)
    z = {
        "dmp": pred.z_demo,
        "gen": pred.z,
        "vae": encoded(vae.model, vae.demos),
        "3d": encoded(dmp3.model, dmp3.demos),
    }
    metrics = _metrics(z, {"dmp": demos.labels, "vae": vae.demos.labels, "3d": dmp3.demos.labels})
    figures = _figures(frame.folder, z, demos.labels, dmp3.demos)
    rrd = record_models(
        frame.recording,
        demos,
        {"VAE-DMP 2D": dmp2.model, "VAE 2D": vae.model},
        indices=one_per_class(demos.labels),
        metadata={"experiment": NAME, "runs": used},
    )
    return frame.finish(
        tables={"Separation of the movement types": _table(metrics)},
        figures=figures,
        metrics=metrics,
        measured=_measured(metrics),
        runs=used,
        recordings={
            "VAE-DMP 2D and the VAE 2D: latent trajectories and movements, one demonstration "
            "per movement type": rrd.name
        },
        notes=[
            "Latent points are the encoder means of every frame (after g).",
            "The extra walking demonstrations are the five pybullet walker clips (the paper "
            "uses four more CMU subjects).",
            "Silhouette: sklearn.metrics.silhouette_score, Euclidean, frames labelled by "
            "their demonstration's movement type.",
        ],
    )
