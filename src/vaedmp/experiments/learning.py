"""Learning different movements (sec. III-A1, Fig. 4).

All movement types in one VAE-DMP at d' = 2, 3, 5, 7, against "VAE-DMP single" (5D, one model per
movement type, 120 hidden units), the paper's baseline "AE-DMP single" (ref. [5]: a denoising
autoencoder with one DMP per movement type, family ``ae_dmp``), the ablation ``ae_dmp_twin``
(VAE-DMP without its noise) per movement type and all in one, and the joint-space DMP;
reconstruction and generation MSE in radians per movement type, several seeds (mean +- SD across
seeds), with frame-wise PCA at the same d' as the linear reference (the best a static linear
projection of the frames reconstructs). The runs train in parallel processes
(:func:`~vaedmp.experiments.common.train_all`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.experiments import common as C

NAME = "learning"
TITLE = "Learning different movements (Fig. 4)"
CLAIM = (
    "With enough latent dimensions (5 or 7) the reconstruction error of one VAE-DMP for all "
    "movements is much lower than AE-DMP single; the lowest error is VAE-DMP single, with "
    "7D VAE-DMP a close second (Fig. 4)."
)
ROLES = (
    "vae_dmp_<d>d_s<seed>",
    "ae_dmp_twin_5d_s<seed>",
    "single_<family>_<class>_s<seed>",
)

#: full mode: two seeds (mean +- SD) keep the experiment within its 20 minutes on 2 cores
SIZES = {
    "reduced": {"dims": (2,), "seeds": (0,), "classes": None},
    "full": {"dims": (2, 3, 5, 7), "seeds": (0, 1), "classes": None},
}


def pca_errors(values_norm: np.ndarray, d: int, scale: np.ndarray) -> np.ndarray:
    """Frame-wise PCA at d components: (N, T, D) normalised -> (N,) MSE in original units.

    The frames are already zero-mean per joint (the paper's preprocessing); PCA by numpy SVD.
    """
    n, t, dim = values_norm.shape
    x = values_norm.reshape(-1, dim)  # (N*T, D)
    mu = x.mean(0)
    _, _, vt = np.linalg.svd(x - mu, full_matrices=False)
    p = vt[:d]  # (d, D)
    rec = (x - mu) @ p.T @ p + mu  # (N*T, D)
    err = ((rec - x) * scale) ** 2
    return err.reshape(n, t, dim).mean(axis=(1, 2))


def _errors(model, demos) -> dict[str, np.ndarray]:
    from vaedmp.train.evaluate import errors_per_demo

    return errors_per_demo(model, demos)


def claim_check(mean_of, dims) -> str:
    """The verdicts on the paper's Fig. 4 claims, each with the measured figures behind it.

    1. VAE-DMP 5D/7D (one model for all movements) below AE-DMP [5] single;
    2. VAE-DMP single the lowest of the VAE-DMP rows, 7D a close second;
    and, where the twin rows exist, what separates the models: the noise (VAE-DMP 5D vs the
    twin 5D, same data and networks) and one model per movement type (twin single vs twin 5D).
    """
    big = [f"VAE-DMP {d}D" for d in dims if d >= 5] or [f"VAE-DMP {max(dims)}D"]
    ae = mean_of("AE-DMP [5] single 5D")
    parts = []
    for m in big:
        ratio = mean_of(m) / max(ae, 1e-30)
        parts.append(f"{m} is {ratio:.2f}x AE-DMP [5] single")
    ok = all(mean_of(m) < ae for m in big)
    out = "Claim 1 (VAE-DMP 5D/7D below AE-DMP [5] single): " + "; ".join(parts)
    out += ": **reproduced**. " if ok else ": **not reproduced**. "
    single = mean_of("VAE-DMP single 5D")
    rows = {f"VAE-DMP {d}D": mean_of(f"VAE-DMP {d}D") for d in dims}
    lowest = single < min(rows.values())
    out += (
        f"Claim 2 (VAE-DMP single lowest of the VAE-DMP models): single {C.fmt(single)} vs "
        f"best all-in-one {min(rows, key=rows.get)} {C.fmt(min(rows.values()))} rad²: "
        + ("**reproduced**. " if lowest else "**not reproduced**. ")
    )
    try:
        twin = mean_of("AE-DMP twin 5D (all in one)")
        twin_single = mean_of("AE-DMP twin single 5D")
        vae5 = mean_of("VAE-DMP 5D")
    except KeyError:
        return out
    out += (
        f"What separates the models (measured): without its noise (AE-DMP twin 5D, same "
        f"networks and data) VAE-DMP 5D goes from {C.fmt(vae5)} to {C.fmt(twin)} rad² "
        f"({twin / max(vae5, 1e-30):.2f}x); one model per movement type (twin single) gives "
        f"{C.fmt(twin_single)} rad² ({twin_single / max(twin, 1e-30):.2f}x the twin 5D); "
        f"AE-DMP [5] single, one forcing term per movement type shared by all its "
        f"demonstrations, gives {C.fmt(ae)} rad²."
    )
    return out


def one_per_class(labels: list[str]) -> list[int]:
    """The index of the first demonstration of each movement type, in class order."""
    first: dict[str, int] = {}
    for i, c in enumerate(labels):
        first.setdefault(c, i)
    return [first[c] for c in sorted(first)]


def record(folder: Path, demos, models: dict[str, Any], runs: dict[str, str]) -> Path:
    """``<folder>/learning.rrd``: each model's generated movements (record_models)."""
    from vaedmp.viz.recording import record_models

    return record_models(
        C.recording_path(folder, NAME),
        demos,
        models,
        indices=one_per_class(demos.labels),
        metadata={"experiment": NAME, "runs": runs},
    )


#: the single-movement-type rows of Fig. 4: (family, label, extra model keys, data overrides)
SINGLES = (
    ("vae_dmp_single", "VAE-DMP single 5D", {}, {}),
    ("ae_dmp", "AE-DMP [5] single 5D", {}, {"whole": True}),
    ("ae_dmp_twin", "AE-DMP twin single 5D", {}, {}),
)


def jobs_for(
    mode: str, data: dict[str, Any], classes: list[str], config: Any, tracking_uri: str | None
) -> list[tuple[dict[str, Any], str, str]]:
    """Every training run of the experiment: (run config, role, method label), longest first."""
    size = SIZES[mode]
    jobs = []
    for seed in size["seeds"]:
        for d in size["dims"]:
            cfg = C.run_config(
                NAME,
                mode,
                model={"latent_dim": d},
                data=data,
                seed=seed,
                base=config,
                tracking_uri=tracking_uri,
            )
            jobs.append((cfg, f"vae_dmp_{d}d_s{seed}", f"VAE-DMP {d}D"))
        cfg = C.run_config(
            NAME,
            mode,
            family="ae_dmp_twin",
            model={"latent_dim": 5},
            data=data,
            seed=seed,
            base=config,
            tracking_uri=tracking_uri,
        )
        jobs.append((cfg, f"ae_dmp_twin_5d_s{seed}", "AE-DMP twin 5D (all in one)"))
    for seed in size["seeds"]:
        for c in classes:
            for family, label, model, extra in SINGLES:
                d = dict(data, options=dict(data["options"], classes=[c]))
                if extra.get("whole"):  # ref. [5] trains on whole movements (no l_sub):
                    # one window per demonstration, so small batches give several steps an epoch
                    d["l_sub"] = int(d.get("n_steps") or C.HUMANOID_DATA[mode]["n_steps"])
                    d["stride"], d["batch_size"] = 1, 4
                m = {"latent_dim": 5, **model}
                if family == "vae_dmp_single" and mode == "full":
                    m.update(hidden=120, noise_hidden=120)  # the paper's single models
                cfg = C.run_config(
                    NAME,
                    mode,
                    family=family,
                    model=m,
                    data=d,
                    seed=seed,
                    base=config,
                    tracking_uri=tracking_uri,
                )
                jobs.append((cfg, f"single_{family}_{c}_s{seed}", label))
    return jobs


def all_jobs(
    mode: str, config: Any = None, tracking_uri: str | None = None
) -> list[tuple[dict[str, Any], str, str]]:
    """:func:`jobs_for` on the mode's data, its movement types read from the data set."""
    from vaedmp.data.sources import load_demonstrations

    size = SIZES[mode]
    data = C.humanoid_data(mode, size["classes"])
    if size["classes"] is not None:
        classes = list(size["classes"])
    else:
        d0 = C.run_config(NAME, mode, data=data, base=config, tracking_uri=tracking_uri)["data"]
        classes = load_demonstrations(
            d0["source"], n_steps=d0.get("n_steps"), **(d0.get("options") or {})
        ).classes
    return jobs_for(mode, data, list(classes), config, tracking_uri)


def job_configs(mode: str) -> dict[str, dict[str, Any]]:
    """{role: run config} of every run the experiment trains (for checks of shared runs)."""
    return {role: cfg for cfg, role, _ in all_jobs(mode)}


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
    size = SIZES[mode]
    folder = C.experiment_dir(out_dir, NAME)
    jobs = all_jobs(mode, config, tracking_uri)
    trained = C.train_all(
        [(cfg, role) for cfg, role, _ in jobs],
        runs=runs,
        tracking_uri=tracking_uri,
        workers=1 if mode == "reduced" else None,
    )
    # per method -> class -> path -> list over seeds of (mean over demos, sd over demos)
    stats: dict[str, dict[str, dict[str, list[tuple[float, float]]]]] = {}
    used = {role: tr.run_id for role, tr in trained.items()}
    shown: dict[str, Any] = {}  # the models of the first seed, for the recording

    def add(method: str, labels: list[str], errs: dict[str, np.ndarray]) -> None:
        lab = np.asarray(labels)
        for c in sorted(set(labels)):
            for path, e in errs.items():
                v = e[lab == c]
                stats.setdefault(method, {}).setdefault(c, {}).setdefault(path, []).append(
                    (float(v.mean()), float(v.std()))
                )

    first = f"_s{size['seeds'][0]}"
    for _, role, label in jobs:
        tr = trained[role]
        add(label, tr.demos.labels, _errors(tr.model, tr.demos))
        if role.endswith(first) and not role.startswith("single_"):
            shown[label] = tr.model
    demos_all = trained[f"vae_dmp_{size['dims'][0]}d{first}"].demos
    cfg = jobs[0][0]
    # the joint-space DMP (closed form, deterministic: one fit)
    dmp = C.joint_dmp_for(demos_all, cfg)
    add("joint-space DMP", demos_all.labels, _errors(dmp, demos_all))
    shown["joint-space DMP"] = dmp
    recordings = {
        "generated movements of every model (first seed) against the demonstrations, one "
        "demonstration per movement type": record(folder, demos_all, shown, used).name
    }
    # PCA references
    pca = {d: pca_errors(demos_all.normalised(), d, demos_all.scale) for d in size["dims"]}
    lab = np.asarray(demos_all.labels)
    classes = demos_all.classes

    methods = list(stats)
    metrics: dict[str, float] = {}
    rows = []
    agg = {}
    for m in methods:
        for c in classes:
            for path in ("recon", "gen"):
                vals = stats[m].get(c, {}).get(path, [])
                if not vals:
                    continue
                means = np.array([v[0] for v in vals])
                within = np.array([v[1] for v in vals])
                agg[(m, c, path)] = (means.mean(), means.std(), within.mean())
                key = f"{m.replace(' ', '_')}/{path}_mse/{c}"
                metrics[key] = float(means.mean())
    for c in classes:
        for m in methods:
            r = agg.get((m, c, "recon"))
            g = agg.get((m, c, "gen"))
            if r is None:
                continue
            rows.append(
                [
                    c,
                    m,
                    C.pm(r[0], r[1]),
                    C.fmt(r[2]),
                    "-" if g is None else C.pm(g[0], g[1]),
                    "-" if g is None else C.fmt(g[2]),
                ]
            )
        for d in size["dims"]:
            v = pca[d][lab == c]
            rows.append(
                [
                    c,
                    f"PCA {d}D (linear reference)",
                    C.fmt(float(v.mean())),
                    C.fmt(float(v.std())),
                    "-",
                    "-",
                ]
            )
            metrics[f"PCA_{d}D/recon_mse/{c}"] = float(v.mean())
    headers = [
        "movement",
        "method",
        "recon MSE (rad²), mean ± SD over seeds",
        "SD over demos",
        "gen MSE (rad²), mean ± SD over seeds",
        "SD over demos",
    ]
    table = C.markdown_table(headers, rows)
    # overall means (averaged over movement types)
    summary_rows = []
    for m in methods:
        r = [agg[(m, c, "recon")][0] for c in classes if (m, c, "recon") in agg]
        g = [agg[(m, c, "gen")][0] for c in classes if (m, c, "gen") in agg]
        metrics[f"{m.replace(' ', '_')}/recon_mse"] = float(np.mean(r))
        metrics[f"{m.replace(' ', '_')}/gen_mse"] = float(np.mean(g))
        summary_rows.append([m, C.fmt(float(np.mean(r))), C.fmt(float(np.mean(g)))])
    for d in size["dims"]:
        metrics[f"PCA_{d}D/recon_mse"] = float(pca[d].mean())
        summary_rows.append([f"PCA {d}D", C.fmt(float(pca[d].mean())), "-"])
    summary = C.markdown_table(["method", "recon MSE (rad²)", "gen MSE (rad²)"], summary_rows)

    figures = {}
    for path, word in (("recon", "reconstruction"), ("gen", "generation")):
        mean = np.array(
            [[agg.get((m, c, path), (np.nan,) * 3)[0] for c in classes] for m in methods]
        )
        sd = np.array([[agg.get((m, c, path), (np.nan,) * 3)[2] for c in classes] for m in methods])
        ref = (
            {
                f"PCA {d}D": np.array([pca[d][lab == c].mean() for c in classes])
                for d in size["dims"]
            }
            if path == "recon"
            else None
        )
        f = plots.error_bars(
            folder / f"fig4_{path}.png",
            classes,
            methods,
            mean,
            sd,
            reference=ref,
            title=f"{word} MSE per movement (error bars: SD over demonstrations)",
        )
        figures[f"Fig. 4 ({word}): MSE ± SD per movement and method, radians²"] = f.name

    def mean_of(m: str) -> float:
        return metrics[m.replace(" ", "_") + "/recon_mse"]

    best = min(methods, key=mean_of)
    vae = [m for m in methods if m.startswith("VAE-DMP") and "single" not in m]
    measured = (
        f"Lowest mean reconstruction MSE: {best} ({C.fmt(mean_of(best))} rad²). "
        + "; ".join(f"{m}: {C.fmt(mean_of(m))}" for m in vae)
        + f"; AE-DMP [5] single 5D: {C.fmt(mean_of('AE-DMP [5] single 5D'))}; "
        f"joint-space DMP: {C.fmt(mean_of('joint-space DMP'))} rad². "
        f"{len(size['seeds'])} seed(s), {demos_all.n_demos} demonstrations of "
        f"{len(classes)} movement types. " + claim_check(mean_of, size["dims"])
    )
    result = C.ExperimentResult(
        name=NAME,
        title=TITLE,
        tables={"Mean over movement types": summary, "Per movement type": table},
        figures=figures,
        metrics=metrics,
        claim=CLAIM,
        measured=measured,
        mode=mode,
        runs=used,
        recordings=recordings,
        elapsed_s=timer.elapsed,
        notes=[
            "Data: DeepMimic humanoid clips (pybullet_data), not the paper's CMU subjects; "
            "classes " + ", ".join(classes) + ".",
            "Errors on the training demonstrations, as in the paper's Fig. 4 (held-out errors: "
            "the ablations page).",
            "AE-DMP [5]: a deep denoising autoencoder whose feature layer carries one DMP per "
            "model, with its forcing weights as network parameters (no MLP_w), trained on whole "
            "movements; AE-DMP twin: VAE-DMP's networks and l_sub training without the noise "
            "(an ablation, not ref. [5]).",
            "The joint-space DMP is fitted in closed form (ridge, eq. 4-5), one fit.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
