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
Fig. 6) and the range of ||dx/dz|| (Fig. 8) per seed, with the paper's figure beside them; the
range also for VAE-DMP 2D with the identity in place of the transition g and for the VAE 2D,
which locate where a range wider than the paper's comes from.
Rows are mean +- SD over seeds where there are several; each claim ends with a verdict and the
measured reason.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vaedmp.experiments import common as C
from vaedmp.experiments import training as T
from vaedmp.experiments.measures import dxdz_ratios, encoded, silhouette, spacing_cv

NAME = "ablations"
TITLE = "Ablations: what each part of VAE-DMP does"
CLAIM = (
    "Annealing (eq. 21) keeps eps from short-cutting the forcing term; subsequences of a few "
    "steps are needed, too short ones leave the latent space unstructured (sec. II-D); the "
    "latent space of VAE-DMP is more meaningful than the VAE's (Fig. 6) and smooth, "
    "||dx/dz|| varying between 4.7 and 7.4 (Fig. 8)."
)
ROLES = (
    "vae_dmp_5d_s<seed>",
    "<ablation>_s<seed>",
    "heldout_s<seed>",
    "vae_dmp_2d[_s<seed>]",
    "vae_2d[_s<seed>]",
    "vae_dmp_2d_gid[_s<seed>]",
)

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
    # full: the baseline, every ablation and the held-out run over three seeds (their spread is
    # the yardstick of every effect; with two, the annealing and identity-g verdicts moved with
    # the CPU's rounding). Seeds 0 and 1 of the baseline and of VAE-DMP 2D are the learning
    # experiment's runs in a report run; the ablations that change only a loss weight, a scale
    # or the annealing train as one ensemble (train.ensemble.FREE_KEYS)
    "full": {
        "baseline_seeds": (0, 1, 2),
        "seeds": (0, 1, 2),
        "latent_seeds": (0, 1, 2),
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
    base_l = T.HUMANOID_DATA[mode]["l_sub"]
    for k in SIZES[mode]["l_sub"]:
        out.append((f"lsub{k}", f"l_sub = {k} (baseline {base_l})", {}, {"l_sub": k}, {}))
    return out


def _jobs(mode: str, config: Any, tracking_uri: str | None):
    """([(run config, role)], {role: kind}) of every run, kinds: baseline, <ablation>, ..."""
    size = SIZES[mode]
    data = T.humanoid_data(mode)
    jobs: list[tuple[dict, str]] = []
    kinds: dict[str, str] = {}

    def add(cfg: dict, role: str, kind: str) -> None:
        jobs.append((cfg, role))
        kinds[role] = kind

    for seed in size["baseline_seeds"]:
        # the baseline: the same config as the learning experiment's VAE-DMP 5D
        cfg = T.humanoid_config(NAME, mode, 5, seed=seed, config=config, tracking_uri=tracking_uri)
        add(cfg, f"vae_dmp_5d_s{seed}", "baseline")
    base_l = T.HUMANOID_DATA[mode]["l_sub"]
    for seed in size["seeds"]:
        # the longest runs first (train_all's order): the longer subsequences cost more
        by_cost = sorted(variants(mode), key=lambda v: -int(v[3].get("l_sub", base_l)))
        for key, _label, model, d, trainer in by_cost:
            cfg = T.run_config(
                NAME,
                mode,
                model={"latent_dim": 5, **model},
                data={**data, **d},
                trainer=trainer or None,
                seed=seed,
                base=config,
                tracking_uri=tracking_uri,
            )
            add(cfg, f"{key}_s{seed}", key)
        cfg = T.run_config(
            NAME,
            mode,
            model={"latent_dim": 5},
            data={**data, "split": "leave_one_out"},
            trainer={"plateau_monitor": "train/loss"},
            seed=seed,
            base=config,
            tracking_uri=tracking_uri,
        )
        add(cfg, f"heldout_s{seed}", "heldout")
    for seed in size["latent_seeds"]:
        suffix = "" if seed == 0 else f"_s{seed}"  # seed 0: the latent experiment's runs
        for family in ("vae_dmp", "vae"):
            cfg = T.humanoid_config(
                NAME, mode, 2, family=family, seed=seed, config=config, tracking_uri=tracking_uri
            )
            add(cfg, f"{family}_2d{suffix}", f"{family}_2d")
        # Fig. 8 with the identity in place of g: the residual transition reshapes the latent
        # space the decoder reads, so it is the first suspect of a wider ||dx/dz|| range
        cfg = T.humanoid_config(
            NAME,
            mode,
            2,
            seed=seed,
            config=config,
            tracking_uri=tracking_uri,
            model={"transition": "identity"},
        )
        add(cfg, f"vae_dmp_2d_gid{suffix}", "vae_dmp_2d_gid")
    return jobs, kinds


def _mean_errors(model, demos) -> tuple[float, float]:
    from vaedmp.train.evaluate import errors_per_demo

    e = errors_per_demo(model, demos)
    return float(e["recon"].mean()), float(e["gen"].mean())


def job_configs(mode: str, config: Any = None, tracking_uri: str | None = None) -> dict[str, dict]:
    """{role: run config} of every run the experiment trains (the roles ``--run`` may name)."""
    return {role: cfg for cfg, role in _jobs(mode, config, tracking_uri)[0]}


@dataclass
class _Found:
    """What the experiment measured, for the tables, the verdicts and the metrics."""

    #: {kind: {"recon": [per seed], "gen": [per seed]}} of the training-set errors
    per_kind: dict[str, dict[str, list[float]]] = field(default_factory=dict)
    #: {"train_recon" | "train_gen" | "val_recon" | "val_gen": [per seed]} of the held-out run
    held: dict[str, list[float]] = field(default_factory=dict)
    n_held: int = 0
    #: {"vae_dmp_2d" | "vae_2d": [per seed]}: silhouette and step CV of the latent trajectories
    sil: dict[str, list[float]] = field(default_factory=dict)
    spacing: dict[str, list[float]] = field(default_factory=dict)
    #: per latent seed, the ||dx/dz|| ratios of :func:`~vaedmp.experiments.measures.dxdz_ratios`
    dx: list[dict[str, float]] = field(default_factory=list)
    #: per latent seed, the grid ratio of VAE-DMP 2D with g = identity and of the VAE 2D
    dx_other: dict[str, list[float]] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)

    def gen_of(self, key: str) -> list[float]:
        """The generation MSE per seed of the ablation ``key`` (or ``baseline``)."""
        return self.per_kind[key]["gen"]

    def ratio(self, key: str) -> float:
        """The ablation's mean generation MSE over the baseline's."""
        return C.mean_sd(self.gen_of(key))[0] / max(C.mean_sd(self.gen_of("baseline"))[0], 1e-30)

    def changed(self, key: str) -> str:
        """``<ratio>x the baseline's generation MSE``."""
        return f"{self.ratio(key):.2f}x the baseline's generation MSE"

    def effect(self, key: str) -> str:
        """``worse``, ``better`` or ``same``: the ablation's generation MSE against the baseline."""
        if C.clearly_greater(self.gen_of(key), self.gen_of("baseline")):
            return "worse"
        if C.clearly_greater(self.gen_of("baseline"), self.gen_of(key)):
            return "better"
        return "same"

    def gap(self, key: str) -> list[float]:
        """The ratio gen / recon per seed: how much the inferred noise carries (generation: eps = 0)."""
        return [g / max(r, 1e-30) for r, g in zip(self.per_kind[key]["recon"], self.gen_of(key))]


def _ablation_table(found: _Found, trained: dict, kinds: dict[str, str], mode: str) -> str:
    """The one-change-at-a-time table (fills ``found.per_kind`` and its metrics)."""
    per_kind = found.per_kind
    for role, tr in trained.items():
        kind = kinds[role]
        if kind in ("heldout", "vae_dmp_2d", "vae_2d", "vae_dmp_2d_gid"):
            continue
        r, g = _mean_errors(tr.model, tr.demos)
        per_kind.setdefault(kind, {"recon": [], "gen": []})
        per_kind[kind]["recon"].append(r)
        per_kind[kind]["gen"].append(g)
    base = per_kind["baseline"]
    rows = [
        [
            f"VAE-DMP 5D (baseline, {len(base['gen'])} seed(s))",
            C.ms_text(base["recon"]),
            C.ms_text(base["gen"]),
            "1.00",
            "-",
        ]
    ]
    for key, label, *_ in variants(mode):
        rows.append(
            [
                label,
                C.ms_text(per_kind[key]["recon"]),
                C.ms_text(per_kind[key]["gen"]),
                f"{found.ratio(key):.2f}",
                found.effect(key),
            ]
        )
        found.metrics[f"{key}/recon_mse"] = C.mean_sd(per_kind[key]["recon"])[0]
        found.metrics[f"{key}/gen_mse"] = C.mean_sd(per_kind[key]["gen"])[0]
    found.metrics["baseline/recon_mse"] = C.mean_sd(base["recon"])[0]
    found.metrics["baseline/gen_mse"] = C.mean_sd(base["gen"])[0]
    return C.markdown_table(
        [
            "VAE-DMP 5D",
            "recon MSE (rad²), mean ± SD over seeds",
            "gen MSE (rad²), mean ± SD over seeds",
            "gen MSE / baseline",
            "effect (beyond the baseline's seed spread)",
        ],
        rows,
    )


def _heldout_table(found: _Found, trained: dict, seeds) -> str:
    """The held-out table: training vs left-out demonstrations (fills ``found.held``)."""
    from vaedmp.data.datamodule import MotionDataModule

    held = found.held = {"train_recon": [], "train_gen": [], "val_recon": [], "val_gen": []}
    for seed in seeds:
        tr = trained[f"heldout_s{seed}"]
        dm = MotionDataModule(**tr.config.to_dict()["data"]).setup()
        for part, index in (("train", dm.train_index), ("val", dm.val_index)):
            r, g = _mean_errors(tr.model, tr.demos.subset(list(index)))
            held[f"{part}_recon"].append(r)
            held[f"{part}_gen"].append(g)
        found.n_held = len(dm.val_index)
    for k, v in held.items():
        found.metrics[f"heldout/{k}_mse"] = C.mean_sd(v)[0]
    rows = [
        ["training demonstrations", C.ms_text(held["train_recon"]), C.ms_text(held["train_gen"])],
        [
            f"held-out demonstrations ({found.n_held}, one per movement type)",
            C.ms_text(held["val_recon"]),
            C.ms_text(held["val_gen"]),
        ],
    ]
    return C.markdown_table(
        ["VAE-DMP 5D, leave one out", "recon MSE (rad²)", "gen MSE (rad²)"], rows
    )


def _latent_table(found: _Found, trained: dict, size: dict) -> str:
    """Silhouette, step CV and ||dx/dz|| ratios per latent seed (fills ``found``)."""
    found.sil = {"vae_dmp_2d": [], "vae_2d": []}
    found.spacing = {"vae_dmp_2d": [], "vae_2d": []}
    rows = []
    for seed in size["latent_seeds"]:
        suffix = "" if seed == 0 else f"_s{seed}"
        row = [str(seed)]
        for fam in ("vae_dmp_2d", "vae_2d"):
            tr = trained[f"{fam.replace('_2d', '')}_2d{suffix}"]
            z = encoded(tr.model, tr.demos)
            found.sil[fam].append(silhouette(z, tr.demos.labels))
            found.spacing[fam].append(spacing_cv(z))
            row += [C.fmt(found.sil[fam][-1], 3), C.fmt(found.spacing[fam][-1], 3)]
        tr = trained[f"vae_dmp_2d{suffix}"]
        found.dx.append(dxdz_ratios(tr.model, tr.demos, size["grid"]))
        row += [C.fmt(found.dx[-1][k], 3) for k in ("grid_ratio", "unit_disk_ratio", "demo_ratio")]
        for other in OTHER_DX:
            tr = trained[f"{other}{suffix}"]
            ratio = dxdz_ratios(tr.model, tr.demos, size["grid"])["grid_ratio"]
            found.dx_other.setdefault(other, []).append(ratio)
            row.append(C.fmt(ratio, 3))
        rows.append(row)
    paper = f"{PAPER_DXDZ[1] / PAPER_DXDZ[0]:.2f}"
    rows.append(["paper", "-", "-", "-", "-", paper, "-", "-", "-", "-"])
    found.metrics.update(
        {
            "silhouette/vae_dmp_2d": C.mean_sd(found.sil["vae_dmp_2d"])[0],
            "silhouette/vae_2d": C.mean_sd(found.sil["vae_2d"])[0],
            "spacing_cv/vae_dmp_2d": C.mean_sd(found.spacing["vae_dmp_2d"])[0],
            "spacing_cv/vae_2d": C.mean_sd(found.spacing["vae_2d"])[0],
            **{f"dxdz/{k}": C.mean_sd([d[k] for d in found.dx])[0] for k in DX_RATIOS},
            **{f"dxdz/grid_ratio_{k}": C.mean_sd(v)[0] for k, v in found.dx_other.items()},
        }
    )
    return C.markdown_table(
        [
            "seed",
            "silhouette VAE-DMP 2D",
            "step CV VAE-DMP 2D",
            "silhouette VAE 2D",
            "step CV VAE 2D",
            "‖dx/dz‖ max/min, grid",
            "max/min within ‖z‖ ≤ 1",
            "max/min on the demonstrations",
            "max/min, grid, VAE-DMP 2D with g = identity",
            "max/min, grid, VAE 2D",
        ],
        rows,
    )


#: the ||dx/dz|| ratios of the latent rows (metrics ``dxdz/<ratio>``)
DX_RATIOS = ("grid_ratio", "unit_disk_ratio", "demo_ratio")
#: the models whose grid ratio stands beside VAE-DMP 2D's (metrics ``dxdz/grid_ratio_<model>``)
OTHER_DX = ("vae_dmp_2d_gid", "vae_2d")


def _training_verdicts(found: _Found, size: dict) -> list[str]:
    """The verdicts on annealing and on the subsequence length."""
    lsubs = list(size["l_sub"])
    shortest = f"lsub{min(lsubs)}"
    gap_b, gap_n = found.gap("baseline"), found.gap("no_anneal")
    per_seed = ""
    if len(gap_n) > 1 or len(gap_b) > 1:
        per_seed = (
            f" (per seed {', '.join(C.fmt(g, 3) for g in gap_n)} without, "
            f"{', '.join(C.fmt(g, 3) for g in gap_b)} with)"
        )
    return [
        f"Annealing: without it (T_a = 0) VAE-DMP reaches {found.changed('no_anneal')}, and the "
        f"ratio gen/recon (how much of the movement the inferred noise carries; generation sets "
        f"eps = 0) is {C.ms_text(gap_n, 3)} vs {C.ms_text(gap_b, 3)} with annealing{per_seed}: "
        + (
            "**reproduced**: without annealing generation is worse and the noise carries more."
            if found.effect("no_anneal") == "worse"
            else "**partly reproduced**: without annealing the inferred noise carries more of the "
            f"movement (the short cut the paper describes; {C.effect_bar_text(gap_n, gap_b)}), "
            "but generation is not worse here."
            if C.clearly_greater(gap_n, gap_b)
            else "**not reproduced**: the measured reason is that eps does not measurably "
            "short-cut the forcing term here even without annealing: gen/recon stays near 1 "
            f"({C.effect_bar_text(gap_n, gap_b)}), and generation is not worse, so there is "
            "nothing for annealing to prevent."
        ),
        f"Subsequence length: l_sub = {min(lsubs)} gives {found.changed(shortest)} (the latent "
        "DMP is never trained), "
        + ", ".join(f"l_sub = {k} {found.changed(f'lsub{k}')}" for k in lsubs if k != min(lsubs))
        + ": "
        + (
            "**reproduced** (too short subsequences fail)."
            if found.effect(shortest) == "worse"
            else "**not reproduced** (no measurable loss with too short subsequences)."
        ),
    ]


def _latent_verdicts(found: _Found, size: dict) -> list[str]:
    """The verdicts on the meaning (Fig. 6) and the smoothness (Fig. 8) of the latent space."""
    sil, spacing = found.sil, found.spacing
    sil_d, sil_v = C.mean_sd(sil["vae_dmp_2d"]), C.mean_sd(sil["vae_2d"])
    sp_d, sp_v = C.mean_sd(spacing["vae_dmp_2d"]), C.mean_sd(spacing["vae_2d"])
    grid_r, disk_r, demo_r = (C.mean_sd([d[k] for d in found.dx]) for k in DX_RATIOS)
    paper_ratio = PAPER_DXDZ[1] / PAPER_DXDZ[0]
    return [
        f"Latent space more meaningful than the VAE's (Fig. 6): silhouette of the movement types "
        f"VAE-DMP 2D {C.pm(*sil_d, 3)} vs VAE 2D {C.pm(*sil_v, 3)} over "
        f"{len(size['latent_seeds'])} seed(s): "
        + (
            "**reproduced** for separation"
            if C.clearly_greater(sil["vae_dmp_2d"], sil["vae_2d"])
            else "**not reproduced** for separation (the difference is within the seeds' SD "
            "or below 5 %)"
        )
        + f"; the evenness of the steps along a trajectory (step-length CV, lower = more even) "
        f"is {C.pm(*sp_d, 3)} for VAE-DMP vs {C.pm(*sp_v, 3)} for the VAE: "
        + (
            "VAE-DMP spaces its trajectories more evenly, the spacing part of the claim is "
            "**reproduced**."
            if C.clearly_greater(spacing["vae_2d"], spacing["vae_dmp_2d"])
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
        )
        + (" " + _dxdz_reason(found, paper_ratio) if found.dx_other else ""),
    ]


def _span(values: list[float]) -> str:
    """``lo-hi`` of per-seed values (the value alone with one seed)."""
    lo, hi = min(values), max(values)
    return C.fmt(lo, 2) if len(values) < 2 else f"{C.fmt(lo, 2)}-{C.fmt(hi, 2)}"


def _dxdz_reason(found: _Found, paper_ratio: float) -> str:
    """Where the grid's ||dx/dz|| range comes from: the transition g, the latent DMP, or neither."""
    grid = [d["grid_ratio"] for d in found.dx]
    gid, vae = found.dx_other["vae_dmp_2d_gid"], found.dx_other["vae_2d"]
    text = (
        f"Where the range comes from: with the identity in place of the transition g the grid "
        f"ratio is {C.ms_text(gid, 3)} (seeds {_span(gid)}; with g {_span(grid)}), and the plain "
        f"VAE 2D, which has no latent DMP, gives {C.ms_text(vae, 3)}. "
    )
    if C.clearly_greater(grid, gid):
        text += f"The residual g widens the range ({C.effect_bar_text(grid, gid)}). "
    else:
        text += f"The residual g does not measurably widen it ({C.effect_bar_text(grid, gid)}). "
    text += (
        "Without g the ratio is within twice the paper's"
        if C.mean_sd(gid)[0] <= 2 * paper_ratio
        else "Without g the ratio is still more than twice the paper's"
    )
    if C.clearly_greater(gid, vae):
        return text + ", and wider than the VAE's: the latent DMP widens it."
    if C.clearly_greater(vae, gid):
        return text + ", and narrower than the VAE's: the latent DMP does not widen it."
    return (
        text + ", and as wide as the VAE's: the latent DMP does not make the gap to the paper; "
        "a plain VAE's decoder varies as much on these data (the embedded DeepMimic clips, not "
        "the paper's CMU recordings)."
    )


def _design_verdicts(found: _Found) -> list[str]:
    """The design choices of this implementation and the held-out demonstrations."""
    return [
        "Design choices of this implementation (not claims of the paper): the encoder KL term "
        f"(not in eq. 21; it makes Fig. 9's density a standard normal): without it "
        f"{found.changed('encoder_kl0')} ({found.effect('encoder_kl0')}); the alpha beta scaling "
        f"of w and eps: without it {found.changed('no_ab_scale')} "
        f"({found.effect('no_ab_scale')}); the residual transition g: the identity gives "
        f"{found.changed('g_identity')} ({found.effect('g_identity')}).",
        f"Held-out demonstrations: generation MSE {C.ms_text(found.held['val_gen'])} rad² on "
        f"{found.n_held} unseen demonstrations vs {C.ms_text(found.held['train_gen'])} on the "
        "training ones.",
    ]


def _figure_and_recording(frame: C.Frame, found: _Found, trained: dict, used: dict, seed0: int):
    """The generation MSE of every ablation and the recording of their first seeds."""
    from vaedmp.data.demos import one_per_class
    from vaedmp.viz import plots
    from vaedmp.viz.compare import record_models

    labels = {key: label for key, label, *_ in variants(frame.mode)}
    names = ["VAE-DMP 5D (baseline)", *labels.values()]
    keys = ["baseline", *labels]
    f = plots.error_bars(
        frame.folder / "ablations_gen.png",
        ["all movement types"],
        names,
        np.array([[C.mean_sd(found.gen_of(k))[0]] for k in keys]),
        np.array([[C.mean_sd(found.gen_of(k))[1]] for k in keys]),
        title="generation MSE of each ablation (error bars: SD over seeds)",
    )
    first = {
        label: trained[f"{key}_s{seed0}" if key != "baseline" else f"vae_dmp_5d_s{seed0}"].model
        for key, label in zip(keys, names)
    }
    base_demos = trained[f"vae_dmp_5d_s{seed0}"].demos
    rrd = record_models(
        frame.recording,
        base_demos,
        first,
        indices=one_per_class(base_demos.labels),
        metadata={"experiment": NAME, "seed": seed0, "runs": used},
    )
    return f, rrd


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """Train every ablation, the held-out run and the latent rows; tables and verdicts."""
    size = SIZES[frame.mode]
    jobs, kinds = _jobs(frame.mode, frame.config, frame.tracking_uri)
    trained = T.train_all(
        jobs, runs=frame.runs, tracking_uri=frame.tracking_uri, workers=frame.workers
    )
    used = {role: tr.run_id for role, tr in trained.items()}
    found = _Found()
    tables = {
        "One change at a time (VAE-DMP 5D, all movement types, training demonstrations)": (
            _ablation_table(found, trained, kinds, frame.mode)
        ),
        "Held-out demonstrations": _heldout_table(found, trained, size["seeds"]),
        "Latent space per seed (Fig. 6, 8)": _latent_table(found, trained, size),
    }
    verdicts = [
        *_training_verdicts(found, size),
        *_latent_verdicts(found, size),
        *_design_verdicts(found),
    ]
    f, rrd = _figure_and_recording(frame, found, trained, used, size["seeds"][0])
    return frame.finish(
        tables=tables,
        figures={"Generation MSE of every ablation, mean ± SD over seeds": f.name},
        recordings={
            "the generated movements of the baseline and of every ablation (first seed), one "
            "demonstration per movement type": rrd.name
        },
        metrics={k: v for k, v in found.metrics.items() if np.isfinite(v)},
        measured=" ".join(verdicts),
        runs=used,
        notes=[
            f"{len(size['seeds'])} seed(s) per ablation and for the held-out run, "
            f"{len(size['baseline_seeds'])} for the baseline (the learning experiment's VAE-DMP "
            f"5D), {len(size['latent_seeds'])} for the latent rows (VAE-DMP 2D and VAE 2D as in "
            "the learning and latent experiments, and VAE-DMP 2D with g = identity). A report "
            "run reuses the seeds those experiments trained; the others train here. An effect "
            "counts where the difference exceeds the seeds' spread (a one-seed row is given the "
            "baseline's SD) and 5 % of the reference (the baseline, or the model compared with).",
            "Step CV: the coefficient of variation of the step lengths along each encoded "
            "trajectory (lower = more even spacing).",
            "l_sub = 1 trains eq. (14) alone: the l > 1 path that trains the latent DMP, MLP_w "
            "and the noise network is empty.",
        ],
    )
