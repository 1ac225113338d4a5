"""Ablations that explain the paper's claims (sec. II-C..E, III-A1, III-A2).

VAE-DMP 5D on every humanoid movement type, one change at a time against the baseline (the
learning experiment's VAE-DMP 5D, whose runs a report run reuses):

* the encoder's KL term to N(0, I) (weight 1, not in eq. 21) switched off;
* the alpha beta scaling of the forcing weights w and the noise eps switched off (scale 1);
* the transition z* = g(z) (sec. II-C2) replaced by the identity;
* the annealing of eq. (21) switched off (T_a = 0: c = 1 from the first epoch);
* the subsequence length l_sub (sec. II-D) at 1, 5 and 20 besides the baseline's 10; l_sub = 1
  is eq. (14) alone: the latent DMP, MLP_w and the noise network are never trained;
* held-out demonstrations: one demonstration of every movement type left out of training
  (``data.split: leave_one_out``), its reconstruction and generation error beside the training
  error;

and, for the latent-space claims, the silhouette of the movement types (VAE-DMP 2D vs VAE 2D,
Fig. 6) and the range of ||dx/dz|| (Fig. 8) per seed, with the paper's figure beside them.
Rows are mean +- SD over seeds where there are several; each claim ends with a verdict and the
measured reason.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.experiments import common as C

NAME = "ablations"
TITLE = "Ablations: what each part of VAE-DMP does"
CLAIM = (
    "Annealing (eq. 21) keeps eps from short-cutting the forcing term; subsequences of a few "
    "steps are needed, too short ones leave the latent space unstructured (sec. II-D); the "
    "latent space of VAE-DMP is more meaningful than the VAE's (Fig. 6) and smooth, "
    "||dx/dz|| varying between 4.7 and 7.4 (Fig. 8)."
)
ROLES = ("vae_dmp_5d_s<seed>", "<ablation>_s<seed>", "heldout_s<seed>", "vae_dmp_2d[_s<seed>]")

#: the paper's Fig. 8 range of ||dx/dz|| and its ratio
PAPER_DXDZ = (4.7, 7.4)

SIZES = {
    "reduced": {
        "baseline_seeds": (0,),
        "seeds": (0,),
        "latent_seeds": (0,),
        "l_sub": (1, 3, 8),
        "grid": 16,
    },
    # full: the baseline over the learning experiment's two seeds (their spread is the yardstick
    # of every effect), each ablation and the held-out run at seed 0 -- what fits the report's
    # time on 2 cores (one VAE-DMP 5D run trains to convergence in ~4 min there)
    "full": {
        "baseline_seeds": (0, 1),
        "seeds": (0,),
        "latent_seeds": (0, 1),
        "l_sub": (1, 5, 20),
        "grid": 120,
    },
}


def variants(mode: str) -> list[tuple[str, str, dict, dict, dict]]:
    """(key, label, model overrides, data overrides, trainer overrides) of every ablation."""
    out = [
        ("encoder_kl0", "encoder KL weight 0 (baseline 1)", {"encoder_kl": 0.0}, {}, {}),
        (
            "no_ab_scale",
            "w and eps unscaled (baseline: times alpha beta)",
            {"w_scale": 1.0, "eps_scale": 1.0},
            {},
            {},
        ),
        (
            "g_identity",
            "transition g = identity (baseline: residual MLP)",
            {"transition": "identity"},
            {},
            {},
        ),
        ("no_anneal", "no annealing, T_a = 0 (baseline: T_a = 30)", {}, {}, {"anneal_epochs": 0}),
    ]
    base_l = C.HUMANOID_DATA[mode]["l_sub"]
    for k in SIZES[mode]["l_sub"]:
        out.append((f"lsub{k}", f"l_sub = {k} (baseline {base_l})", {}, {"l_sub": k}, {}))
    return out


def _jobs(mode: str, config: Any, tracking_uri: str | None):
    size = SIZES[mode]
    data = C.humanoid_data(mode)
    jobs: list[tuple[dict, str]] = []
    labels: dict[str, str] = {}
    for seed in size["baseline_seeds"]:
        # the baseline: the same config as the learning experiment's VAE-DMP 5D
        cfg = C.run_config(
            "learning",
            mode,
            model={"latent_dim": 5},
            data=data,
            seed=seed,
            base=config,
            tracking_uri=tracking_uri,
        )
        cfg["name"] = cfg["tracking"]["experiment"] = f"experiment-{NAME}"
        jobs.append((cfg, f"vae_dmp_5d_s{seed}"))
        labels[f"vae_dmp_5d_s{seed}"] = "baseline"
    for seed in size["seeds"]:
        for key, _label, model, d, trainer in variants(mode):
            cfg = C.run_config(
                NAME,
                mode,
                model={"latent_dim": 5, **model},
                data={**data, **d},
                trainer=trainer or None,
                seed=seed,
                base=config,
                tracking_uri=tracking_uri,
            )
            jobs.append((cfg, f"{key}_s{seed}"))
            labels[f"{key}_s{seed}"] = key
        cfg = C.run_config(
            NAME,
            mode,
            model={"latent_dim": 5},
            data={**data, "split": "leave_one_out"},
            trainer={"plateau_monitor": "train/loss"},
            seed=seed,
            base=config,
            tracking_uri=tracking_uri,
        )
        jobs.append((cfg, f"heldout_s{seed}"))
        labels[f"heldout_s{seed}"] = "heldout"
    for seed in size["latent_seeds"]:
        suffix = "" if seed == 0 else f"_s{seed}"  # seed 0: the latent experiment's runs
        for family in ("vae_dmp", "vae"):
            cfg = C.run_config(
                "latent",
                mode,
                family=family,
                model={"latent_dim": 2},
                data=data,
                seed=seed,
                base=config,
                tracking_uri=tracking_uri,
            )
            cfg["name"] = cfg["tracking"]["experiment"] = f"experiment-{NAME}"
            role = f"{family}_2d{suffix}"
            jobs.append((cfg, role))
            labels[role] = f"{family}_2d"
    return jobs, labels


def _effect_word(per_kind: dict[str, dict[str, list[float]]], key: str) -> str:
    a, b = per_kind[key]["gen"], per_kind["baseline"]["gen"]
    if clearly_greater(a, b):
        return "worse"
    if clearly_greater(b, a):
        return "better"
    return "same"


def _mean_errors(model, demos) -> tuple[float, float]:
    from vaedmp.train.evaluate import errors_per_demo

    e = errors_per_demo(model, demos)
    return float(e["recon"].mean()), float(e["gen"].mean())


def _ms(values: list[float]) -> tuple[float, float]:
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def job_configs(mode: str) -> dict[str, dict]:
    """{role: run config} of every run the experiment trains (for checks of shared runs)."""
    return {role: cfg for cfg, role in _jobs(mode, None, None)[0]}


def clearly_greater(a: list[float], b: list[float], margin: float = 0.05) -> bool:
    """mean(a) exceeds mean(b) by more than the seeds' spread (SD of a + SD of b) and by more
    than ``margin`` of |mean(b)|: a difference that a different seed would not undo. A side
    with one seed takes the other side's SD as its own (the same seed-to-seed noise)."""
    (ma, sa), (mb, sb) = _ms(a), _ms(b)
    if len(a) < 2:
        sa = sb
    if len(b) < 2:
        sb = sa
    return ma - mb > max(sa + sb, margin * abs(mb))


def ms_text(values: list[float], digits: int = 4) -> str:
    """mean ± SD over seeds, or the value alone with one seed."""
    if len(values) < 2:
        return C.fmt(float(values[0]), digits) if values else "-"
    return C.pm(*_ms(values), digits)


def _dxdz(model, demos, n: int) -> dict[str, float]:
    """||dx/dz||_F range on the grid (Fig. 8), on the demonstrations and within |z| <= 1."""
    from vaedmp.experiments.latent import encoded
    from vaedmp.experiments.smoothness import decoder_jacobian_norms, latent_grid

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


def run(
    mode: str = "reduced",
    runs: dict[str, str] | None = None,
    out_dir: str | Path = "reports",
    tracking_uri: str | None = None,
    config: Any = None,
) -> C.ExperimentResult:
    from vaedmp.data.datamodule import MotionDataModule
    from vaedmp.experiments.latent import encoded, silhouette, spacing_cv

    C.check_mode(mode)
    timer = C.Timer()
    size = SIZES[mode]
    folder = C.experiment_dir(out_dir, NAME)
    jobs, kinds = _jobs(mode, config, tracking_uri)
    trained = C.train_all(
        jobs, runs=runs, tracking_uri=tracking_uri, workers=1 if mode == "reduced" else None
    )
    used = {role: tr.run_id for role, tr in trained.items()}
    metrics: dict[str, float] = {}

    # ---- the ablation rows: mean +- SD over seeds of the training-set errors
    per_kind: dict[str, dict[str, list[float]]] = {}
    for role, tr in trained.items():
        kind = kinds[role]
        if kind in ("heldout", "vae_dmp_2d", "vae_2d"):
            continue
        r, g = _mean_errors(tr.model, tr.demos)
        per_kind.setdefault(kind, {"recon": [], "gen": []})
        per_kind[kind]["recon"].append(r)
        per_kind[kind]["gen"].append(g)
    base_r, base_g = _ms(per_kind["baseline"]["recon"]), _ms(per_kind["baseline"]["gen"])
    rows = [
        [
            f"VAE-DMP 5D (baseline, {len(per_kind['baseline']['gen'])} seed(s))",
            ms_text(per_kind["baseline"]["recon"]),
            ms_text(per_kind["baseline"]["gen"]),
            "1.00",
            "-",
        ]
    ]
    labels = {key: label for key, label, *_ in variants(mode)}
    verdict_of: dict[str, float] = {}
    for key, label in labels.items():
        r, g = _ms(per_kind[key]["recon"]), _ms(per_kind[key]["gen"])
        ratio = g[0] / max(base_g[0], 1e-30)
        verdict_of[key] = ratio
        rows.append(
            [
                label,
                ms_text(per_kind[key]["recon"]),
                ms_text(per_kind[key]["gen"]),
                f"{ratio:.2f}",
                _effect_word(per_kind, key),
            ]
        )
        metrics[f"{key}/recon_mse"], metrics[f"{key}/gen_mse"] = r[0], g[0]
    metrics["baseline/recon_mse"], metrics["baseline/gen_mse"] = base_r[0], base_g[0]
    table = C.markdown_table(
        [
            "VAE-DMP 5D",
            "recon MSE (rad²), mean ± SD over seeds",
            "gen MSE (rad²), mean ± SD over seeds",
            "gen MSE / baseline",
            "effect (beyond the baseline's seed spread)",
        ],
        rows,
    )

    # ---- held-out demonstrations
    held: dict[str, list[float]] = {
        "train_recon": [],
        "train_gen": [],
        "val_recon": [],
        "val_gen": [],
    }
    for seed in size["seeds"]:
        tr = trained[f"heldout_s{seed}"]
        dm = MotionDataModule(**tr.config.to_dict()["data"]).setup()
        demos = tr.demos
        r, g = _mean_errors(tr.model, demos.subset(list(dm.train_index)))
        held["train_recon"].append(r)
        held["train_gen"].append(g)
        r, g = _mean_errors(tr.model, demos.subset(list(dm.val_index)))
        held["val_recon"].append(r)
        held["val_gen"].append(g)
    n_held = len(dm.val_index)
    held_rows = [
        [
            "training demonstrations",
            ms_text(held["train_recon"]),
            ms_text(held["train_gen"]),
        ],
        [
            f"held-out demonstrations ({n_held}, one per movement type)",
            ms_text(held["val_recon"]),
            ms_text(held["val_gen"]),
        ],
    ]
    for k, v in held.items():
        metrics[f"heldout/{k}_mse"] = _ms(v)[0]
    held_table = C.markdown_table(
        ["VAE-DMP 5D, leave one out", "recon MSE (rad²)", "gen MSE (rad²)"], held_rows
    )

    # ---- latent claims per seed
    lat_rows = []
    sil: dict[str, list[float]] = {"vae_dmp_2d": [], "vae_2d": []}
    spacing: dict[str, list[float]] = {"vae_dmp_2d": [], "vae_2d": []}
    dx: list[dict[str, float]] = []
    for seed in size["latent_seeds"]:
        suffix = "" if seed == 0 else f"_s{seed}"
        row = [str(seed)]
        for fam in ("vae_dmp_2d", "vae_2d"):
            tr = trained[f"{fam.replace('_2d', '')}_2d{suffix}"]
            z = encoded(tr.model, tr.demos)
            sil[fam].append(silhouette(z, tr.demos.labels))
            spacing[fam].append(spacing_cv(z))
            row += [C.fmt(sil[fam][-1], 3), C.fmt(spacing[fam][-1], 3)]
        tr = trained[f"vae_dmp_2d{suffix}"]
        dx.append(_dxdz(tr.model, tr.demos, size["grid"]))
        row += [
            C.fmt(dx[-1]["grid_ratio"], 3),
            C.fmt(dx[-1]["unit_disk_ratio"], 3),
            C.fmt(dx[-1]["demo_ratio"], 3),
        ]
        lat_rows.append(row)
    paper_ratio = PAPER_DXDZ[1] / PAPER_DXDZ[0]
    lat_rows.append(["paper", "-", "-", "-", "-", f"{paper_ratio:.2f}", "-", "-"])
    lat_table = C.markdown_table(
        [
            "seed",
            "silhouette VAE-DMP 2D",
            "step CV VAE-DMP 2D",
            "silhouette VAE 2D",
            "step CV VAE 2D",
            "‖dx/dz‖ max/min, grid",
            "max/min within ‖z‖ ≤ 1",
            "max/min on the demonstrations",
        ],
        lat_rows,
    )
    sil_d, sil_v = _ms(sil["vae_dmp_2d"]), _ms(sil["vae_2d"])
    sp_d, sp_v = _ms(spacing["vae_dmp_2d"]), _ms(spacing["vae_2d"])
    grid_r = _ms([d["grid_ratio"] for d in dx])
    disk_r = _ms([d["unit_disk_ratio"] for d in dx])
    demo_r = _ms([d["demo_ratio"] for d in dx])
    metrics.update(
        {
            "silhouette/vae_dmp_2d": sil_d[0],
            "silhouette/vae_2d": sil_v[0],
            "spacing_cv/vae_dmp_2d": sp_d[0],
            "spacing_cv/vae_2d": sp_v[0],
            "dxdz/grid_ratio": grid_r[0],
            "dxdz/unit_disk_ratio": disk_r[0],
            "dxdz/demo_ratio": demo_r[0],
        }
    )

    # ---- verdicts, each with its measured reason
    def gen_of(key: str) -> list[float]:
        return per_kind[key]["gen"]

    def gap(key: str) -> list[float]:  # gen / recon per seed: how much eps carries (gen: eps = 0)
        return [g / max(r, 1e-30) for r, g in zip(per_kind[key]["recon"], gen_of(key))]

    def changed(key: str) -> str:
        return f"{verdict_of[key]:.2f}x the baseline's generation MSE"

    def effect(key: str) -> str:
        if clearly_greater(gen_of(key), gen_of("baseline")):
            return "worse"
        if clearly_greater(gen_of("baseline"), gen_of(key)):
            return "better"
        return "same"

    lsubs = list(size["l_sub"])
    shortest = f"lsub{min(lsubs)}"
    gap_b, gap_n = gap("baseline"), gap("no_anneal")
    anneal = effect("no_anneal")
    verdicts = [
        f"Annealing: without it (T_a = 0) VAE-DMP reaches {changed('no_anneal')}, and the ratio "
        f"gen/recon (how much of the movement the inferred noise carries; generation sets "
        f"eps = 0) is {ms_text(gap_n, 3)} vs {ms_text(gap_b, 3)} with annealing: "
        + (
            "**reproduced**: without annealing generation is worse and the noise carries more."
            if anneal == "worse"
            else "**partly reproduced**: without annealing the inferred noise carries more of the "
            "movement (the short cut the paper describes), but generation is not worse here."
            if clearly_greater(gap_n, gap_b)
            else "**not reproduced**: the measured reason is that eps does not short-cut the "
            "forcing term here even without annealing (gen/recon stays near 1), so there is "
            "nothing for annealing to prevent."
        ),
        f"Subsequence length: l_sub = {min(lsubs)} gives {changed(shortest)} (the latent DMP "
        "is never trained), "
        + ", ".join(f"l_sub = {k} {changed(f'lsub{k}')}" for k in lsubs if k != min(lsubs))
        + ": "
        + (
            "**reproduced** (too short subsequences fail)."
            if effect(shortest) == "worse"
            else "**not reproduced** (no measurable loss with too short subsequences)."
        ),
        f"Latent space more meaningful than the VAE's (Fig. 6): silhouette of the movement types "
        f"VAE-DMP 2D {C.pm(*sil_d, 3)} vs VAE 2D {C.pm(*sil_v, 3)} over "
        f"{len(size['latent_seeds'])} seed(s): "
        + (
            "**reproduced** for separation"
            if clearly_greater(sil["vae_dmp_2d"], sil["vae_2d"])
            else "**not reproduced** for separation (the difference is within the seeds' SD "
            "or below 5 %)"
        )
        + f"; the evenness of the steps along a trajectory (step-length CV, lower = more even) "
        f"is {C.pm(*sp_d, 3)} for VAE-DMP vs {C.pm(*sp_v, 3)} for the VAE: "
        + (
            "VAE-DMP spaces its trajectories more evenly, the spacing part of the claim is "
            "**reproduced**."
            if clearly_greater(spacing["vae_2d"], spacing["vae_dmp_2d"])
            else "not measurably more even, the spacing part is **not reproduced**."
        ),
        f"Smoothness (Fig. 8: 4.7-7.4, max/min {paper_ratio:.2f}): max/min of ‖dx/dz‖ is "
        f"{C.pm(*grid_r, 3)} on the grid (the demonstrations' bounding box + 15%), "
        f"{C.pm(*disk_r, 3)} within ‖z‖ ≤ 1 and {C.pm(*demo_r, 3)} on the demonstrations. "
        + (
            "Within twice the paper's ratio on the grid: **reproduced**."
            if grid_r[0] <= 2 * paper_ratio
            else "More than twice the paper's ratio on the grid: **not reproduced** there; "
            + (
                "the measured reason is the region: where the data lie (on the "
                "demonstrations) the ratio is within twice the paper's, the large values come "
                "from parts of the grid far from any demonstration."
                if demo_r[0] <= 2 * paper_ratio
                else "on the demonstrations too."
            )
        ),
        "Design choices of this implementation (not claims of the paper): the encoder KL term "
        f"(not in eq. 21; it makes Fig. 9's density a standard normal): without it "
        f"{changed('encoder_kl0')} ({effect('encoder_kl0')}); the alpha beta scaling of w and "
        f"eps: without it {changed('no_ab_scale')} ({effect('no_ab_scale')}); the residual "
        f"transition g: the identity gives {changed('g_identity')} ({effect('g_identity')}).",
        f"Held-out demonstrations: generation MSE {ms_text(held['val_gen'])} rad² on "
        f"{n_held} unseen demonstrations vs {ms_text(held['train_gen'])} on the training "
        "ones.",
    ]
    # ---- figure and recording (first seed of every variant)
    from vaedmp.experiments.learning import one_per_class
    from vaedmp.viz import plots
    from vaedmp.viz.recording import record_models

    names = ["VAE-DMP 5D (baseline)", *labels.values()]
    keys = ["baseline", *labels]
    gen = np.array([[_ms(per_kind[k]["gen"])[0]] for k in keys])
    gen_sd = np.array([[_ms(per_kind[k]["gen"])[1]] for k in keys])
    f = plots.error_bars(
        folder / "ablations_gen.png",
        ["all movement types"],
        names,
        gen,
        gen_sd,
        title="generation MSE of each ablation (error bars: SD over seeds)",
    )
    seed0 = size["seeds"][0]
    first = {
        label: trained[f"{key}_s{seed0}" if key != "baseline" else f"vae_dmp_5d_s{seed0}"].model
        for key, label in zip(keys, names)
    }
    base_demos = trained[f"vae_dmp_5d_s{seed0}"].demos
    rrd = record_models(
        C.recording_path(folder, NAME),
        base_demos,
        first,
        indices=one_per_class(base_demos.labels),
        metadata={"experiment": NAME, "seed": seed0, "runs": used},
    )
    metrics = {k: v for k, v in metrics.items() if np.isfinite(v)}
    result = C.ExperimentResult(
        name=NAME,
        title=TITLE,
        tables={
            "One change at a time (VAE-DMP 5D, all movement types, training demonstrations)": table,
            "Held-out demonstrations": held_table,
            "Latent space per seed (Fig. 6, 8)": lat_table,
        },
        figures={"Generation MSE of every ablation, mean ± SD over seeds": f.name},
        recordings={
            "the generated movements of the baseline and of every ablation (first seed), one "
            "demonstration per movement type": rrd.name
        },
        metrics=metrics,
        claim=CLAIM,
        measured=" ".join(verdicts),
        mode=mode,
        runs=used,
        elapsed_s=timer.elapsed,
        notes=[
            f"{len(size['seeds'])} seed(s) per ablation and for the held-out run, "
            f"{len(size['baseline_seeds'])} for the baseline (the learning experiment's VAE-DMP "
            f"5D, reused by a report run), {len(size['latent_seeds'])} for the latent rows (the "
            "learning experiment's 2D VAE-DMP and the latent experiment's VAE 2D at seed 0). An "
            "effect counts where the difference exceeds the seeds' spread (a one-seed row is "
            "given the baseline's SD) and 5 % of the baseline.",
            "Step CV: the coefficient of variation of the step lengths along each encoded "
            "trajectory (lower = more even spacing).",
            "l_sub = 1 trains eq. (14) alone: the l > 1 path that trains the latent DMP, MLP_w "
            "and the noise network is empty.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
