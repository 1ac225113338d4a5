"""Learning different movements (sec. III-A1, Fig. 4).

All movement types in one VAE-DMP at d' = 2, 3, 5, 7, against "VAE-DMP single" (5D, one model per
movement type, 120 hidden units), "AE-DMP single" (5D) and the joint-space DMP; reconstruction and
generation MSE in radians per movement type, several seeds (mean +- SD across seeds), with
frame-wise PCA at the same d' as the linear reference (the best a static linear projection of the
frames reconstructs).
"""

from __future__ import annotations

from collections import Counter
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
ROLES = ("vae_dmp_<d>d_s<seed>", "single_<family>_<class>_s<seed>")

SIZES = {
    "reduced": {"dims": (2,), "seeds": (0,), "classes": ["walking", "jogging"]},
    "full": {"dims": (2, 3, 5, 7), "seeds": (0, 1, 2), "classes": None},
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


def claim_check(mean_of, dims, per_class: tuple[int, int]) -> str:
    """One sentence: does the largest-latent VAE-DMP beat AE-DMP single, as the paper says?"""
    big = [f"VAE-DMP {d}D" for d in dims if d >= 5] or [f"VAE-DMP {max(dims)}D"]
    ae = mean_of("AE-DMP single 5D")
    parts = []
    for m in big:
        ratio = mean_of(m) / max(ae, 1e-30)
        word = "lower" if ratio < 1 else "higher"
        parts.append(f"{m} is {ratio:.2f}x AE-DMP single ({word})")
    ok = all(mean_of(m) < ae for m in big)
    return "; ".join(parts) + (
        ": the paper's ordering (VAE-DMP 5/7D below AE-DMP single) is reproduced."
        if ok
        else ": the paper's ordering (VAE-DMP 5/7D below AE-DMP single) is NOT reproduced "
        "on these clips (errors on the training demonstrations; the single models see "
        "1-18 demonstrations each)."
    )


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
    data = C.humanoid_data(mode, size["classes"])
    # per method -> class -> path -> list over seeds of (mean over demos, sd over demos)
    stats: dict[str, dict[str, dict[str, list[tuple[float, float]]]]] = {}
    used: dict[str, str] = {}
    demos_all = None
    shown: dict[str, Any] = {}  # the models of the first seed, for the recording

    def add(method: str, labels: list[str], errs: dict[str, np.ndarray]) -> None:
        lab = np.asarray(labels)
        for c in sorted(set(labels)):
            for path, e in errs.items():
                v = e[lab == c]
                stats.setdefault(method, {}).setdefault(c, {}).setdefault(path, []).append(
                    (float(v.mean()), float(v.std()))
                )

    for seed in size["seeds"]:
        for d in size["dims"]:
            role = f"vae_dmp_{d}d_s{seed}"
            cfg = C.run_config(
                NAME,
                mode,
                model={"latent_dim": d},
                data=data,
                seed=seed,
                base=config,
                tracking_uri=tracking_uri,
            )
            tr = C.train_or_load(cfg, role, runs=runs, tracking_uri=tracking_uri)
            used[role] = tr.run_id
            demos_all = tr.demos
            if seed == size["seeds"][0]:
                shown[f"VAE-DMP {d}D"] = tr.model
            add(f"VAE-DMP {d}D", tr.demos.labels, _errors(tr.model, tr.demos))
        assert demos_all is not None
        for c in demos_all.classes:
            for family, label in (
                ("vae_dmp_single", "VAE-DMP single 5D"),
                ("ae_dmp", "AE-DMP single 5D"),
            ):
                role = f"single_{family}_{c}_s{seed}"
                opts = dict(data["options"], classes=[c])
                model = {"latent_dim": 5}
                if family == "vae_dmp_single" and mode == "full":
                    model.update(hidden=120, noise_hidden=120)  # the paper's single models
                cfg = C.run_config(
                    NAME,
                    mode,
                    family=family,
                    model=model,
                    data=dict(data, options=opts),
                    seed=seed,
                    base=config,
                    tracking_uri=tracking_uri,
                )
                tr = C.train_or_load(cfg, role, runs=runs, tracking_uri=tracking_uri)
                used[role] = tr.run_id
                add(label, tr.demos.labels, _errors(tr.model, tr.demos))
    # the joint-space DMP (closed form, deterministic: one fit)
    assert demos_all is not None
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
    counts = Counter(demos_all.labels)
    vae = [m for m in methods if m.startswith("VAE-DMP") and "single" not in m]
    measured = (
        f"Lowest mean reconstruction MSE: {best} ({C.fmt(mean_of(best))} rad²). "
        + "; ".join(f"{m}: {C.fmt(mean_of(m))}" for m in vae)
        + f"; AE-DMP single 5D: {C.fmt(mean_of('AE-DMP single 5D'))}; "
        f"joint-space DMP: {C.fmt(mean_of('joint-space DMP'))} rad². "
        f"{len(size['seeds'])} seed(s), {demos_all.n_demos} demonstrations of "
        f"{len(classes)} movement types. "
        + claim_check(mean_of, size["dims"], (min(counts.values()), max(counts.values())))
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
            "Errors on the training demonstrations, as in the paper's Fig. 4.",
            "The joint-space DMP is fitted in closed form (ridge, eq. 4-5), one fit.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
