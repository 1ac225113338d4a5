"""Goal changing on the KUKA KR5 (sec. II-G, III-B, Fig. 11, 12).

VAE-DMP (2D latent) trained on the 5 straight-line demonstrations x^1..x^5; the joint-space DMP
fitted to x^1 only (the ProMP baseline: one ProMP of all five lines, conditioned on x^1's start
and the new goal); both DMPs with the forcing term scaled by (z_goal - z0) / (g - y0) (goal scaling
"delta", sec. III-B). New goals p6 (inside the demonstrations' fan) and p7 (beyond it) with the
forcing term f^1 of x^1: end-effector paths against the optimal straight line (max and mean
deviation), joint trajectories against the joint limits, limit violations counted.

VAE-DMP finds its latent goal in three ways (``vaedmp.generalize.GOAL_MODES``): ``encode`` (the
paper's: the encoding of the IK joint goal), ``invert`` (the decoder inverted at the IK joint
goal, started at the encoding) and ``task`` (the Cartesian goal itself: FK(decode(z)) fitted to
it, started at the best demonstration goal). ``invert`` and ``task`` roll out until the latent
state has settled (``settle=True``); their unsettled numbers are kept as metrics. The targets
(set for the full mode): final tool error <= 1 cm, maximum deviation from the line <= half the
joint-space DMP's, no step outside the joint limits.

Seed 0 draws the figures and the recordings (and is the run the obstacle experiment shares);
every seed of :data:`SEEDS` is sent to p6 and p7 in every goal mode, with its decoder's reach,
for the table over seeds: how much of a result is the one trained model's.

An ablation of the latent size (:data:`LATENT_SIZES`, not the paper's d' = 2) trains the same
model with a larger latent over the same seeds: whether a goal the 2D decoder does not reach
comes within reach of a larger one, and what that costs the path's straightness.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from vaedmp.experiments import common as C
from vaedmp.experiments import training as T

NAME = "goal_changing"
TITLE = "Goal changing on the KUKA KR5 (Fig. 11, 12)"
CLAIM = (
    "Changing the goal to p7 = (0.8, 0.8), VAE-DMP generates a movement close to the optimal "
    "straight line, while the joint-space DMP keeps the invariance of each joint separately, "
    "strays from the line and is likely to push joints out of range (Fig. 12)."
)
ROLES = ("vae_dmp_kuka", "vae_dmp_kuka_s<seed>", "vae_dmp_kuka_d<size>[_s<seed>]")
#: the KR5 VAE-DMP's seeds per mode (seed 0: the role ``vae_dmp_kuka``, figures, recordings)
SEEDS = {"reduced": (0, 1), "full": (0, 1, 2, 3, 4)}
#: the paper's latent size of the KR5 VAE-DMP, and the larger ones of the ablation (each trained
#: over :data:`SEEDS`)
PAPER_LATENT = int(T.KUKA_DESIGN["latent_dim"])
LATENT_SIZES = {"reduced": (3,), "full": (3, 4)}


def seed_role(seed: int, latent: int = PAPER_LATENT) -> str:
    """The role of the KR5 VAE-DMP of ``seed`` and latent size ``latent``.

    ``vae_dmp_kuka`` (seed 0, the paper's size), ``vae_dmp_kuka_s1``, ``vae_dmp_kuka_d3``,
    ``vae_dmp_kuka_d3_s1``.
    """
    size = "" if latent == PAPER_LATENT else f"_d{latent}"
    return f"vae_dmp_kuka{size}" + ("" if seed == 0 else f"_s{seed}")


#: the robot's sizes per mode (full: the paper's d -> 100 -> 2 -> 100 -> d, h = 5, l_sub = 10;
#: trainer as configs/robot.yaml), shared with the obstacle experiment; a -c config replaces them
SIZES = T.KUKA_SIZES


def line_deviation(path: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(T, 3) points -> (T,) distance of each point to the segment p0 -> p1 (metres)."""
    d = p1 - p0
    s = np.clip(((path - p0) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(path - (p0 + s[:, None] * d), axis=-1)


#: VAE-DMP's goal modes in the table (label, goal mode, settle): the paper's encoding over T
#: steps; the two searches rolled out until the latent state has settled
VAE_MODES = (
    ("VAE-DMP encode (paper)", "encode", False),
    ("VAE-DMP invert", "invert", True),
    ("VAE-DMP task", "task", True),
)
JOINT = "joint-space DMP"
#: the ProMP baseline: one ProMP over all five lines, conditioned on x^1's start and the IK goal
PROMP = "ProMP"
#: the targets (full mode): final tool error (m) and the share of the joint-space DMP's deviation
TARGET_FINAL_M = 0.01
TARGET_DEV_SHARE = 0.5


#: the metric name of each method: ``<goal>/VAE-DMP/<goal mode>/...``, ``<goal>/joint-space_DMP/...``
METRIC_NAMES = {
    **{label: f"VAE-DMP/{mode}" for label, mode, _ in VAE_MODES},
    JOINT: "joint-space_DMP",
    PROMP: "ProMP",
}


def metric_key(goal: str, method: str) -> str:
    """The metric prefix of a goal and a method (a label of the table): ``p7/VAE-DMP/task``."""
    return f"{goal}/{METRIC_NAMES[method]}"


def hold_to(q: np.ndarray, n: int) -> np.ndarray:
    """(T, D) -> (n, D), n >= T: the trajectory followed by its last frame held.

    For drawing trajectories of different lengths on one time axis.
    """
    return np.concatenate([q, np.repeat(q[-1:], n - q.shape[0], axis=0)], axis=0)


def path_metrics(
    q: np.ndarray, p0: np.ndarray, p_goal: np.ndarray, limits: np.ndarray | None
) -> dict[str, Any]:
    """Tool-path numbers of a (T, 6) joint trajectory sent to ``p_goal``.

    Returns:
        The tool path ``ee`` (T, 3), the max / mean distance to the segment p0 -> p_goal, the
        final tool error (m) and the joint-limit violations.
    """
    from vaedmp import generalize as G
    from vaedmp.data.kuka import kr5_fk

    ee = kr5_fk(q)[:, -1]  # (T, 3)
    dev = line_deviation(ee, p0, p_goal)
    viol = G.limit_violations(q, limits)
    return {
        "ee": ee,
        "max_dev_m": float(dev.max()),
        "mean_dev_m": float(dev.mean()),
        "final_error_m": float(np.linalg.norm(ee[-1] - p_goal)),
        "limit_violation_steps": int(viol["steps"]),
        "max_excess_rad": float(viol["max_excess"]),
        "per_joint": viol["per_joint"],
    }


def targets_met(m: Mapping[str, float], joint_max_dev: float) -> dict[str, bool]:
    """Which of the three targets a method's metrics meet."""
    return {
        "final": m["final_error_m"] <= TARGET_FINAL_M,
        "deviation": m["max_dev_m"] <= TARGET_DEV_SHARE * joint_max_dev,
        "limits": m["limit_violation_steps"] == 0,
    }


def describe_targets(
    metrics: Mapping[str, float], goals: list[str], methods: list[str]
) -> tuple[str, str]:
    """(the measured paragraph's target sentences, the best non-paper method)."""
    parts, score = [], {}
    for method in methods:
        per_goal, met_all, n_met, err = [], True, 0, 0.0
        for g in goals:
            k, kj = metric_key(g, method), metric_key(g, JOINT)
            half = TARGET_DEV_SHARE * metrics[f"{kj}/max_dev_m"]
            fin, dev = metrics[f"{k}/final_error_m"], metrics[f"{k}/max_dev_m"]
            lim = int(metrics[f"{k}/limit_violation_steps"])
            ok = targets_met(
                {"final_error_m": fin, "max_dev_m": dev, "limit_violation_steps": lim},
                metrics[f"{kj}/max_dev_m"],
            )
            n_met += sum(ok.values())
            err += fin
            met_all = met_all and all(ok.values())
            word = {key: "meets" if v else "misses" for key, v in ok.items()}
            per_goal.append(
                f"{g}: final error {C.fmt(fin, 4)} m ({word['final']}), max deviation "
                f"{C.fmt(dev, 3)} m ({word['deviation']} <= {C.fmt(half, 3)} m), {lim} limit "
                f"step(s) ({word['limits']})"
            )
        score[method] = (n_met, -err)
        verdict = "meets every target" if met_all else "does not meet every target"
        parts.append(f"{method} {verdict}: " + "; ".join(per_goal) + ".")
    searched = [m for m in methods if "(paper)" not in m]
    best = max(searched, key=lambda m: score[m]) if searched else methods[0]
    return " ".join(parts), best


@dataclass
class _Setup:
    """What every goal of the experiment uses: the run, its data, the joint DMP, the start."""

    tr: T.Trained
    d: Any  # the demonstrations, with the test goals
    d1: Any  # x^1 alone, the joint-space DMP's data
    dmp: Any
    p0: np.ndarray  # (3,) the tool's start
    promp: Any = None  # the ProMP of all the lines (one movement type)
    seeds: dict[int, T.Trained] = field(default_factory=dict)  # every seed's run (0 included)
    #: {latent size: {seed: run}} of the ablation's larger latents
    latents: dict[int, dict[int, T.Trained]] = field(default_factory=dict)


def job_configs(
    mode: str, config: Any = None, tracking_uri: str | None = None
) -> dict[str, dict[str, Any]]:
    """{role: run config} of the runs the experiment trains (the roles ``--run`` may name).

    The paper's latent size over :data:`SEEDS`, then each size of :data:`LATENT_SIZES`.
    """
    return {
        seed_role(seed, latent): T.kuka_config(
            NAME,
            mode,
            config=config,
            tracking_uri=tracking_uri,
            seed=seed,
            design={"latent_dim": latent},
        )
        for latent in (PAPER_LATENT, *LATENT_SIZES[mode])
        for seed in SEEDS[mode]
    }


def _setup(frame: C.Frame) -> _Setup:
    """Train (or load) the VAE-DMP of every seed on the KR5 lines; the joint DMP fits x^1."""
    jobs = job_configs(frame.mode, frame.config, frame.tracking_uri)
    trained = T.train_all(
        [(cfg, role) for role, cfg in jobs.items()],
        runs=frame.runs,
        tracking_uri=frame.tracking_uri,
    )
    cfg, tr, d1, dmp = T.kuka_parts(jobs[seed_role(0)], trained[seed_role(0)])
    d = tr.demos
    promp = T.promp_for(d, cfg, per_type=False)  # labels name single lines: one ProMP of all
    seeds = {seed: T.with_test_goals(trained[seed_role(seed)]) for seed in SEEDS[frame.mode]}
    latents = {
        latent: {
            seed: T.with_test_goals(trained[seed_role(seed, latent)]) for seed in SEEDS[frame.mode]
        }
        for latent in LATENT_SIZES[frame.mode]
    }
    return _Setup(tr, d, d1, dmp, d.extras["ee_path"][0, 0], promp, seeds, latents)


#: the latent grid of :func:`decoder_reach`: points per axis by latent size, and how far it
#: extends beyond the box of the encoded demonstration frames on each side (in multiples of the
#: box's size); the grid is decoded this many points at a time
REACH_GRID = {2: 300, 3: 100}
REACH_MARGIN = 2.0
REACH_CHUNK = 65536


def decoder_reach(model: Any, d: Any, p_goals: np.ndarray) -> np.ndarray | None:
    """(G,) the closest the decoder comes to each task-space goal at all (metres), or None.

    The tool of decode(z) within the joint limits, minimised over a grid of
    :data:`REACH_GRID` points per latent axis that covers the encoded demonstration frames' box
    widened by :data:`REACH_MARGIN` times its size on each side: a global bound on what any
    latent goal search (``task``) can reach with this decoder. None for a latent size without a
    grid (more than 3 dimensions: the grid would be too large).
    """
    import torch

    from vaedmp.generalize.task_space import limit_penalty, normalised_bounds, task_fk
    from vaedmp.models.base import model_input

    xn = d.normalised()
    fk, bounds = task_fk(d), normalised_bounds(d, model)
    with torch.no_grad():
        zf = model.encode(model_input(model, xn.reshape(-1, xn.shape[-1])))  # (N T, Z)
        n = REACH_GRID.get(zf.shape[-1])
        if n is None:
            return None
        lo, hi = zf.min(0).values, zf.max(0).values
        span = hi - lo
        axes = [
            torch.linspace(
                float(lo[i] - REACH_MARGIN * span[i]), float(hi[i] + REACH_MARGIN * span[i]), n
            )
            for i in range(zf.shape[-1])
        ]
        grid = torch.cartesian_prod(*axes).to(zf.dtype)  # (n^Z, Z)
        goals = torch.as_tensor(np.asarray(p_goals))
        inside_best = torch.full((goals.shape[0],), math.inf, dtype=torch.float64)
        any_best = inside_best.clone()
        for z in grid.split(REACH_CHUNK):
            x = model.decode(z)  # (M, D)
            dist = torch.cdist(goals.to(x.dtype), fk(x)).double()  # (G, M)
            any_best = torch.minimum(any_best, dist.min(1).values)
            inside = limit_penalty(x, bounds) <= 0
            if inside.any():
                inside_best = torch.minimum(inside_best, dist[:, inside].min(1).values)
        # no decoded configuration within the limits at all: the closest of every one
        best = inside_best if torch.isfinite(inside_best).all() else any_best
        return best.numpy()


def _method_metrics(key: str, g, q: np.ndarray, pm: dict, kw: dict, settle: bool, d, p0, p_goal):
    """The metrics of one method's trajectory ``q`` to one goal, under ``key``."""
    keep = ("max_dev_m", "mean_dev_m", "final_error_m", "limit_violation_steps", "max_excess_rad")
    out: dict[str, float] = {f"{key}/{f}": pm[f] for f in keep}
    out[f"{key}/steps"] = q.shape[0]
    if kw:  # decode(z_goal) to the goal: tool metres (task), normalised radians (else)
        unit = "m" if kw["goal_mode"] == "task" else "rad"
        out[f"{key}/goal_residual_{unit}"] = float(g.meta["goal_residual"][0])
    if settle:  # the first T steps are the unsettled rollout: what settling adds
        pp = path_metrics(q[: d.n_steps], p0, p_goal, d.joint_limits)
        for f in ("final_error_m", "max_dev_m", "limit_violation_steps"):
            out[f"{key}/unsettled_{f}"] = pp[f]
    return out


def _send(model, demos, goal, kw: dict, settle: bool, d, p0, p_goal, key: str):
    """One method sent to one goal: (its joints (T', 6), its path metrics, its metrics).

    T' > T where the rollout settled past T; the metrics are under ``key``.
    """
    from vaedmp import generalize as G

    g = G.generate_goal(model, demos, goal, G.GoalOptions(settle=settle, **kw), movement=0)
    q = g.x[0]
    pm = path_metrics(q, p0, p_goal, d.joint_limits)
    return q, pm, _method_metrics(key, g, q, pm, kw, settle, d, p0, p_goal)


def _goal_of(d, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Test goal k: (the IK joint solution (6,), the Cartesian point (3,))."""
    return d.extras["test_joints"][k, -1], d.extras["test_ee_path"][k][-1]


def _to_goal(s: _Setup, name: str, k: int, metrics: dict, rows: list) -> tuple[dict, dict]:
    """Every method sent to test goal ``name``: ({label: joints}, {label: tool path})."""
    d = s.d
    q_goal, p_goal = _goal_of(d, k)
    runs_of: list[tuple[str, Any, Any, np.ndarray, dict[str, Any]]] = [
        (label, s.tr.model, d, p_goal if mode == "task" else q_goal, {"goal_mode": mode})
        for label, mode, _ in VAE_MODES
    ]
    runs_of.append((JOINT, s.dmp, s.d1, q_goal, {}))
    runs_of.append((PROMP, s.promp, d, q_goal, {}))
    arms: dict[str, np.ndarray] = {}
    paths: dict[str, np.ndarray] = {}
    for label, m, demos, goal, kw in runs_of:
        settle = any(lab == label and st for lab, _, st in VAE_MODES)
        key = metric_key(name, label)
        q, pm, out = _send(m, demos, goal, kw, settle, d, s.p0, p_goal, key)
        metrics.update(out)
        joints_out = [d.joint_names[j] for j, c in enumerate(pm["per_joint"]) if c]
        rows.append(
            [
                name,
                label,
                "task (x, y, z)" if kw.get("goal_mode") == "task" else "joints (IK)",
                f"{q.shape[0]}" + (" (settled)" if settle else ""),
                C.fmt(pm["max_dev_m"], 3),
                C.fmt(pm["mean_dev_m"], 3),
                C.fmt(pm["final_error_m"], 3),
                pm["limit_violation_steps"],
                ", ".join(joints_out) or "none",
            ]
        )
        arms[label] = q
        paths[label] = pm["ee"]
    return arms, paths


def _draw_goal(frame: C.Frame, s: _Setup, name: str, info: dict, arms: dict, paths: dict):
    """The recording and the two Fig. 12 figures of one goal: (rrd, {caption: file name})."""
    from vaedmp.viz import plots
    from vaedmp.viz.experiment_recordings import write_goal_change_recording

    d, k = s.d, info["index"]
    n_max = max(q.shape[0] for q in arms.values())
    held = {lab: hold_to(q, n_max) for lab, q in arms.items()}
    q_opt = d.extras["test_joints"][k]  # (T, 6)
    rrd = write_goal_change_recording(
        frame.folder / f"{NAME}_{name}.rrd",
        methods=held,
        optimal=hold_to(q_opt, n_max),
        dt=d.dt,
        demos=np.stack([hold_to(v, n_max) for v in d.values]),
        goal=d.extras["test_ee_path"][k][-1],
        joint_limits=d.joint_limits,
        joint_names=d.joint_names,
        metadata={
            "experiment": NAME,
            "goal_name": name,
            "run": s.tr.run_id,
            "steps": {lab: int(q.shape[0]) for lab, q in arms.items()},
            "note": "shorter trajectories hold their last configuration",
        },
    )
    f = plots.end_effector_paths(
        frame.folder / f"fig12_paths_{name}.png",
        d.extras["ee_path"],
        paths,
        optimal={"optimal straight line": d.extras["test_ee_path"][k]},
        title=f"goal changed to {name} = {tuple(info['xy'])}: goal modes side by side",
    )
    figures = {f"Fig. 12: tool paths for the new goal {name}, every goal mode": f.name}
    f = plots.joint_trajectories(
        frame.folder / f"fig12_joints_{name}.png",
        np.arange(n_max) * d.dt,
        {f"optimal (IK) to {name}": hold_to(q_opt, n_max), **held},
        d.joint_names,
        limits=d.joint_limits,
        title=f"joint trajectories to {name} (red: joint limits; ends held)",
    )
    figures[f"Fig. 12: joint trajectories for {name} with the joint limits"] = f.name
    return rrd, figures


def _paper_verdict(metrics: Mapping[str, float], p7: str) -> str:
    """The verdict on the paper's claim for goal ``p7`` (VAE-DMP encode vs the joint DMP)."""
    kj, kp = metric_key(p7, JOINT), metric_key(p7, VAE_MODES[0][0])  # the paper's goal (encode)
    straighter = metrics[f"{kp}/max_dev_m"] < metrics[f"{kj}/max_dev_m"]
    in_limits = metrics[f"{kp}/limit_violation_steps"] <= metrics[f"{kj}/limit_violation_steps"]
    return (
        f"The paper's claim: VAE-DMP (encode, as the paper) strays at most "
        f"{C.fmt(metrics[f'{kp}/max_dev_m'], 3)} m from the straight line to {p7} with "
        f"{int(metrics[f'{kp}/limit_violation_steps'])} limit step(s), the joint-space DMP "
        f"{C.fmt(metrics[f'{kj}/max_dev_m'], 3)} m with "
        f"{int(metrics[f'{kj}/limit_violation_steps'])}: "
        + (
            "**reproduced** for the path and the joint limits; "
            if straighter and in_limits
            else "**not reproduced**; "
        )
        + f"but the paper's encoded goal ends {C.fmt(metrics[f'{kp}/final_error_m'], 3)} m from "
        f"{p7} (its joint goal lies outside the demonstrations' fan and encodes next to theirs), "
        "which the goal searches below repair. "
    )


def _measured(metrics: Mapping[str, float], goals: list[str], mode: str) -> str:
    """The measured paragraph: the paper's claim, the joint DMP, the targets, settling."""
    p7 = "p7" if "p7" in goals else goals[-1]
    vae = [label for label, _, _ in VAE_MODES]
    target_text, best = describe_targets(metrics, goals, vae)
    kj = metric_key(p7, JOINT)

    def unsettled(label: str, g: str) -> str:
        k = metric_key(g, label)
        return (
            f"{C.fmt(metrics[f'{k}/unsettled_final_error_m'], 3)} m over T steps -> "
            f"{C.fmt(metrics[f'{k}/final_error_m'], 3)} m settled"
        )

    settled = [label for label, _, st in VAE_MODES if st]
    return _paper_verdict(metrics, p7) + (
        f"To {p7} the joint-space DMP deviates at most {C.fmt(metrics[f'{kj}/max_dev_m'], 3)} m "
        f"(mean {C.fmt(metrics[f'{kj}/mean_dev_m'], 3)} m) from the straight line, ends "
        f"{C.fmt(metrics[f'{kj}/final_error_m'], 3)} m from {p7} and has "
        f"{int(metrics[f'{kj}/limit_violation_steps'])} step(s) outside the joint limits. "
        f"Targets ({'set for the full mode; ' if mode != 'full' else ''}final tool error <= "
        f"{TARGET_FINAL_M} m, max deviation <= half the joint-space DMP's, 0 limit steps): "
        f"{target_text} Best non-paper mode: {best}"
        + (
            " (the tool of decode(z_goal) itself, the closest the search found and where the "
            "settled movement ends, lies "
            + ", ".join(
                f"{C.fmt(metrics[metric_key(g, best) + '/goal_residual_m'], 4)} m from {g}"
                for g in goals
            )
            + ")"
            if best.endswith("task")
            else ""
        )
        + ". "
        + _reach_text(metrics, goals)
        + "Settling (rolling out until the latent "
        "speed is below its tolerance) is used for "
        + ", ".join(settled)
        + ": final error "
        + "; ".join(f"{lab} {g} {unsettled(lab, g)}" for lab in settled for g in goals)
        + "."
    )


def _reach_text(metrics: Mapping[str, float], goals: list[str]) -> str:
    """What limits the task mode: the decoder's reach (:func:`decoder_reach`) vs the search's end."""
    if not all(f"{g}/decoder_reach_m" in metrics for g in goals):
        return ""
    parts = []
    for g in goals:
        reach = metrics[f"{g}/decoder_reach_m"]
        found = metrics[metric_key(g, "VAE-DMP task") + "/goal_residual_m"]
        if reach > TARGET_FINAL_M:
            why = "out of this decoder's reach"
        elif found > reach + 1e-3:
            why = "within the decoder's reach, but the search does not find it"
        else:
            why = "within reach, and the search finds it"
        parts.append(
            f"{g}: the closest decoded configuration within the joint limits lies "
            f"{C.fmt(reach, 4)} m from it, the task search ends {C.fmt(found, 4)} m from it "
            f"(the {TARGET_FINAL_M} m target is {why})"
        )
    return (
        f"What limits the task mode (measured over a {REACH_GRID[2]} x {REACH_GRID[2]} grid of "
        f"the latent plane, the encoded demonstrations' box widened by {REACH_MARGIN:g} times its "
        "size on each side): " + "; ".join(parts) + ". "
    )


def _reach_of(model: Any, d: Any, tests: Mapping[str, Any]) -> dict[str, float]:
    """{``<goal>/decoder_reach_m``: metres} of every test goal (empty beyond a 3D latent)."""
    ends = np.stack([_goal_of(d, v["index"])[1] for v in tests.values()])
    reach = decoder_reach(model, d, ends)
    return {} if reach is None else {f"{g}/decoder_reach_m": float(r) for g, r in zip(tests, reach)}


def _vae_metrics(
    tr: T.Trained, p0: np.ndarray, tests: Mapping[str, Any], modes: tuple = VAE_MODES
) -> dict[str, float]:
    """One seed's VAE-DMP sent to every test goal in the goal modes ``modes``, and its reach.

    ``modes``: entries of :data:`VAE_MODES`. The keys are those of seed 0's metrics
    (``p7/VAE-DMP/task/final_error_m``, ...).
    """
    d = tr.demos
    out: dict[str, float] = {}
    for name, info in tests.items():
        q_goal, p_goal = _goal_of(d, info["index"])
        for label, mode, settle in modes:
            goal = p_goal if mode == "task" else q_goal
            key = metric_key(name, label)
            out.update(_send(tr.model, d, goal, {"goal_mode": mode}, settle, d, p0, p_goal, key)[2])
    out.update(_reach_of(tr.model, d, tests))
    return out


#: how far beyond the decoder's reach a task search may end and still count as finding it (m)
SEARCH_SLACK_M = 0.002
#: what the table over seeds shows of each method and goal, and its metric name
SEED_FIELDS = ("final_error_m", "max_dev_m", "limit_violation_steps")


def _seed_metrics(per_seed: Mapping[int, Mapping[str, float]], goals: list[str]) -> dict:
    """The per-seed numbers (seed 0's are the main metrics) and their mean, SD, min and max.

    ``seeds/s<k>/<key>`` for seeds k > 0; ``seeds/<key>/{mean,sd,min,max}`` over every seed.
    """
    keys = [
        f"{metric_key(g, lab)}/{f}" for g in goals for lab, _, _ in VAE_MODES for f in SEED_FIELDS
    ]
    keys += [f"{g}/decoder_reach_m" for g in goals]
    out: dict[str, float] = {}
    for seed, m in per_seed.items():
        if seed != 0:
            out.update({f"seeds/s{seed}/{k}": float(m[k]) for k in keys if k in m})
    for k in keys:
        vals = np.array([m[k] for m in per_seed.values() if k in m], dtype=float)
        if vals.size:
            sd = float(vals.std(ddof=1)) if vals.size > 1 else 0.0
            stats = {"mean": float(vals.mean()), "sd": sd, "min": vals.min(), "max": vals.max()}
            out.update({f"seeds/{k}/{name}": float(v) for name, v in stats.items()})
    return out


#: the columns of the table over seeds
SEED_HEADERS = (
    "seed",
    "goal",
    "epochs",
    *(f"{label} final error (m)" for label, _, _ in VAE_MODES),
    "decoder reach (m)",
    "VAE-DMP task max deviation (m)",
    "steps outside the joint limits (every mode)",
)


def _seed_table(
    per_seed: Mapping[int, Mapping[str, float]],
    convergence: Mapping[int, Mapping[str, Any]],
    goals: list[str],
    stats: Mapping[str, float],
) -> str:
    """The table over seeds: a row per seed and goal, then mean ± SD per goal."""

    def cell(m: Mapping[str, float], key: str, digits: int = 4) -> str:
        return C.fmt(m[key], digits) if key in m else "-"

    rows = []
    for seed, m in per_seed.items():
        conv = convergence.get(seed, {})
        epochs = f"{conv.get('epochs', '-')}" + (" (converged)" if conv.get("converged") else "")
        for g in goals:
            limits = sum(
                int(m[f"{metric_key(g, lab)}/limit_violation_steps"]) for lab, _, _ in VAE_MODES
            )
            rows.append(
                [
                    seed,
                    g,
                    epochs,
                    *(cell(m, f"{metric_key(g, lab)}/final_error_m") for lab, _, _ in VAE_MODES),
                    cell(m, f"{g}/decoder_reach_m"),
                    cell(m, f"{metric_key(g, 'VAE-DMP task')}/max_dev_m", 3),
                    limits,
                ]
            )

    def mean_sd(key: str, digits: int = 4) -> str:
        if f"seeds/{key}/mean" not in stats:
            return "-"
        mean, sd = stats[f"seeds/{key}/mean"], stats[f"seeds/{key}/sd"]
        return f"{C.fmt(mean, digits)} ± {C.fmt(sd, digits)}"

    for g in goals:
        rows.append(
            [
                f"mean ± SD ({len(per_seed)} seeds)",
                g,
                "",
                *(mean_sd(f"{metric_key(g, lab)}/final_error_m") for lab, _, _ in VAE_MODES),
                mean_sd(f"{g}/decoder_reach_m"),
                mean_sd(f"{metric_key(g, 'VAE-DMP task')}/max_dev_m", 3),
                "",
            ]
        )
    return C.markdown_table(list(SEED_HEADERS), rows)


def _seeds_text(per_seed: Mapping[int, Mapping[str, float]], goals: list[str]) -> str:
    """The measured paragraph's sentences over seeds: the task mode and the decoder's reach."""
    n = len(per_seed)
    if n < 2:
        return ""
    parts = []
    for g in goals:
        task = [m[f"{metric_key(g, 'VAE-DMP task')}/final_error_m"] for m in per_seed.values()]
        enc = [m[f"{metric_key(g, VAE_MODES[0][0])}/final_error_m"] for m in per_seed.values()]
        reach = [
            m[f"{g}/decoder_reach_m"] for m in per_seed.values() if f"{g}/decoder_reach_m" in m
        ]
        text = (
            f"{g}: VAE-DMP task ends {C.fmt(np.mean(task), 3)} ± "
            f"{C.fmt(np.std(task, ddof=1), 3)} m from it (range {C.fmt(min(task), 3)}-"
            f"{C.fmt(max(task), 3)} m; within "
            f"{TARGET_FINAL_M} m for {sum(v <= TARGET_FINAL_M for v in task)} of {n} seeds), the "
            f"paper's encode {C.fmt(np.mean(enc), 3)} ± {C.fmt(np.std(enc, ddof=1), 3)} m"
        )
        if len(reach) == n:
            within = sum(r <= TARGET_FINAL_M for r in reach)
            text += (
                f"; the closest decoded configuration lies {C.fmt(min(reach), 3)}-"
                f"{C.fmt(max(reach), 3)} m from it ({within} of {n} seeds within the target)"
            )
        parts.append(text)
    out = f" Over {n} seeds of the KR5 VAE-DMP (the table over seeds): " + "; ".join(parts) + "."
    gaps = [
        m[f"{metric_key(g, 'VAE-DMP task')}/goal_residual_m"] - m[f"{g}/decoder_reach_m"]
        for m in per_seed.values()
        for g in goals
        if f"{g}/decoder_reach_m" in m and f"{metric_key(g, 'VAE-DMP task')}/goal_residual_m" in m
    ]
    if gaps:
        worst = max(gaps)
        decoder = (
            ": where a goal is missed, it is the seed's decoder that does not reach it (how it "
            "extrapolates beyond the demonstrations' fan), not the search."
        )
        if worst <= 0:
            out += (
                " In every seed the task search ends at least as close to each goal as the "
                "grid's closest decoded configuration within the joint limits" + decoder
            )
        elif worst <= SEARCH_SLACK_M:
            out += (
                f" In every seed the task search ends within {C.fmt(worst, 3)} m of the grid's "
                "closest decoded configuration within the joint limits" + decoder
            )
        else:
            out += (
                f" The task search ends up to {C.fmt(worst, 3)} m beyond the grid's closest "
                "decoded configuration within the joint limits: there the search too falls short."
            )
    return out


#: the goal mode of the latent-size ablation: the Cartesian search, the one mode the decoder's
#: reach bounds
TASK = next(m for m in VAE_MODES if m[1] == "task")


def _latent_counts(
    per_latent: Mapping[int, Mapping[int, Mapping[str, float]]],
    goals: list[str],
    joint_dev: Mapping[str, float],
) -> dict[tuple[int, str], dict[str, Any]]:
    """Per (latent size, goal): the task mode's numbers over seeds, and the targets' counts.

    In how many seeds it meets each target (:func:`targets_met`, against the joint-space DMP's
    ``joint_dev``) and all three.
    """
    out: dict[tuple[int, str], dict[str, Any]] = {}
    for latent, per_seed in per_latent.items():
        for g in goals:
            k = metric_key(g, TASK[0])
            nums = [{f: m[f"{k}/{f}"] for f in SEED_FIELDS} for m in per_seed.values()]
            met = [targets_met(n, joint_dev[g]) for n in nums]
            out[(latent, g)] = {
                "n": len(nums),
                **{t: sum(ok[t] for ok in met) for t in ("final", "deviation", "limits")},
                "all": sum(all(ok.values()) for ok in met),
                "final_m": [n["final_error_m"] for n in nums],
                "dev_m": [n["max_dev_m"] for n in nums],
                "reach_m": [
                    m[f"{g}/decoder_reach_m"]
                    for m in per_seed.values()
                    if f"{g}/decoder_reach_m" in m
                ],
            }
    return out


def _latent_metrics(counts: Mapping[tuple[int, str], Mapping[str, Any]]) -> dict[str, float]:
    """``latent_d<size>/<goal>/task/...``: the seeds meeting each target, and the means."""
    out: dict[str, float] = {}
    for (latent, g), c in counts.items():
        key = f"latent_d{latent}/{g}/task"
        for t in ("final", "deviation", "limits", "all"):
            out[f"{key}/seeds_meeting_{t}"] = float(c[t])
        out[f"{key}/final_error_m/mean"] = float(np.mean(c["final_m"]))
        out[f"{key}/max_dev_m/mean"] = float(np.mean(c["dev_m"]))
    return out


#: the columns of the latent-size table
LATENT_HEADERS = (
    "latent size d'",
    "goal",
    "task final error (m), mean ± SD",
    "seeds within 0.01 m",
    "task max deviation (m), mean ± SD",
    "seeds within half the joint-space DMP's",
    "seeds with no step outside the limits",
    "seeds meeting every target",
    "decoder reach (m), range",
)


def _latent_table(counts: Mapping[tuple[int, str], Mapping[str, Any]]) -> str:
    """A row per latent size and goal: the task mode over the seeds."""

    def mean_sd(v: list[float], digits: int) -> str:
        sd = float(np.std(v, ddof=1)) if len(v) > 1 else 0.0
        return f"{C.fmt(float(np.mean(v)), digits)} ± {C.fmt(sd, digits)}"

    rows = []
    for (latent, g), c in counts.items():
        n, reach = c["n"], c["reach_m"]
        rows.append(
            [
                f"{latent}" + (" (paper)" if latent == PAPER_LATENT else ""),
                g,
                mean_sd(c["final_m"], 4),
                f"{c['final']} of {n}",
                mean_sd(c["dev_m"], 3),
                f"{c['deviation']} of {n}",
                f"{c['limits']} of {n}",
                f"{c['all']} of {n}",
                f"{C.fmt(min(reach), 3)}-{C.fmt(max(reach), 3)}" if len(reach) == n else "-",
            ]
        )
    return C.markdown_table(list(LATENT_HEADERS), rows)


def _latent_text(counts: Mapping[tuple[int, str], Mapping[str, Any]], goals: list[str]) -> str:
    """The measured paragraph's sentences on the latent size.

    Per goal: what a larger latent reaches against the paper's, and at what cost to the line.
    """
    sizes = sorted({latent for latent, _ in counts})
    larger = [z for z in sizes if z != PAPER_LATENT]
    if not larger or PAPER_LATENT not in sizes:
        return ""
    parts = []
    for g in goals:
        paper = counts[(PAPER_LATENT, g)]
        n = paper["n"]

        def said(latent: int, g: str = g, n: int = n) -> str:
            c = counts[(latent, g)]
            text = (
                f"d' = {latent} ends within {TARGET_FINAL_M} m in {c['final']} of {n} seeds "
                f"(range {C.fmt(min(c['final_m']), 3)}-{C.fmt(max(c['final_m']), 3)} m"
            )
            if len(c["reach_m"]) == n:  # the decoder's reach: the bound on any latent search
                within = sum(r <= TARGET_FINAL_M for r in c["reach_m"])
                text += f"; its decoder comes within {TARGET_FINAL_M} m in {within}"
            return text + (
                f"), keeps its max deviation within the target in {c['deviation']} (range "
                f"{C.fmt(min(c['dev_m']), 3)}-{C.fmt(max(c['dev_m']), 3)} m) and meets every "
                f"target in {c['all']}"
            )

        text = f"{g}: " + "; ".join(said(z) for z in sizes)
        best = max(sizes, key=lambda z: (counts[(z, g)]["all"], -z))
        if counts[(best, g)]["all"] == 0:
            text += ": no latent size tried meets every target in any seed"
        elif best != PAPER_LATENT and counts[(best, g)]["all"] > paper["all"]:
            text += f": d' = {best} meets every target in more seeds than the paper's size"
        reach = [z for z in larger if counts[(z, g)]["final"] > paper["final"]]
        bent = [z for z in reach if counts[(z, g)]["deviation"] < paper["deviation"]]
        if bent:
            verb = ("reaches", "keeps") if len(bent) == 1 else ("reach", "keep")
            text += (
                f"; d' = {', '.join(map(str, bent))} {verb[0]} the goal in more seeds than "
                f"d' = {PAPER_LATENT} but {verb[1]} within the deviation target in fewer: what "
                f"the {PAPER_LATENT}D decoder cannot reach, a larger one reaches at the cost of "
                "the straight path"
            )
        parts.append(text)
    return (
        f" The latent size (an ablation; the paper's is d' = {PAPER_LATENT}), VAE-DMP task over "
        f"the same seeds (the latent-size table): " + "; ".join(parts) + "."
    )


def _promp_text(metrics: Mapping[str, float], goals: list[str]) -> str:
    """The ProMP baseline's sentence of the measured paragraph (its numbers per goal)."""
    parts = []
    for g in goals:
        k = metric_key(g, PROMP)
        parts.append(
            f"{g}: max deviation {C.fmt(metrics[f'{k}/max_dev_m'], 3)} m, final error "
            f"{C.fmt(metrics[f'{k}/final_error_m'], 4)} m, "
            f"{int(metrics[f'{k}/limit_violation_steps'])} limit step(s)"
        )
    head = " ProMP baseline (all lines, start and IK goal as via-points): "
    return head + "; ".join(parts) + "."


#: the columns of the table
HEADERS = (
    "goal",
    "method",
    "goal given as",
    "steps",
    "max deviation from the line (m)",
    "mean deviation (m)",
    "final position error (m)",
    "steps outside the joint limits",
    "joints outside",
)


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """Send VAE-DMP (every goal mode) and the joint-space DMP to the test goals p6 and p7."""
    from vaedmp.viz import plots

    s = _setup(frame)
    tests = s.d.meta["test_goals"]
    f = plots.end_effector_paths(
        frame.folder / "fig11_dataset.png",
        s.d.extras["ee_path"],
        {},
        optimal={
            f"optimal to {k}": s.d.extras["test_ee_path"][v["index"]] for k, v in tests.items()
        },
        title="KR5 data set: demonstrations p0 → p1..p5, test goals",
    )
    figures = {
        "Fig. 11: the robot data set (tool paths) and the test goals' straight lines": f.name
    }
    metrics: dict[str, float] = {}
    rows: list = []
    recordings = {}
    for name, info in tests.items():
        arms, paths = _to_goal(s, name, info["index"], metrics, rows)
        rrd, figs = _draw_goal(frame, s, name, info, arms, paths)
        recordings[
            f"KR5 arms to {name}: VAE-DMP encode / invert / task and the joint-space DMP, with "
            "the optimal straight line"
        ] = rrd.name
        figures.update(figs)
    metrics.update(_reach_of(s.tr.model, s.d, tests))
    goals = list(tests)
    per_seed = {
        seed: metrics if seed == 0 else _vae_metrics(tr, s.p0, tests)
        for seed, tr in s.seeds.items()
    }
    stats = _seed_metrics(per_seed, goals)
    metrics.update(stats)
    per_latent = {PAPER_LATENT: per_seed}
    for latent, runs in s.latents.items():
        per_latent[latent] = {
            seed: _vae_metrics(tr, s.p0, tests, modes=(TASK,)) for seed, tr in runs.items()
        }
    joint_dev = {g: metrics[f"{metric_key(g, JOINT)}/max_dev_m"] for g in goals}
    counts = _latent_counts(per_latent, goals, joint_dev)
    metrics.update(_latent_metrics(counts))
    tables = {
        "New goals p6, p7 (forcing term f^1), every goal mode": C.markdown_table(
            list(HEADERS), rows
        )
    }
    if len(per_seed) > 1:
        convergence = {seed: tr.convergence for seed, tr in s.seeds.items()}
        tables["VAE-DMP over seeds: every goal mode and the decoder's reach"] = _seed_table(
            per_seed, convergence, goals, stats
        )
    if len(per_latent) > 1:
        tables[
            f"The latent size: d' = {PAPER_LATENT} (the paper's) against larger latents, "
            "VAE-DMP task over seeds"
        ] = _latent_table(counts)
    return frame.finish(
        tables=tables,
        figures=figures,
        metrics=metrics,
        measured=_measured(metrics, goals, frame.mode)
        + _seeds_text(per_seed, goals)
        + _latent_text(counts, goals)
        + _promp_text(metrics, goals),
        runs={
            seed_role(seed, latent): tr.run_id
            for latent, runs in {PAPER_LATENT: s.seeds, **s.latents}.items()
            for seed, tr in runs.items()
        },
        recordings=recordings,
        notes=[
            "Data: KR5 straight tool lines by seeded IK (vaedmp.data.kuka), 76 steps.",
            "Every method starts from x^1 with its forcing weights (f^1). The joint-space DMP and "
            "VAE-DMP encode / invert get the IK solution at the new tool position as their "
            "goal; VAE-DMP task gets the Cartesian goal (x, y, z) and needs no IK.",
            "encode: z_goal = encode(q_goal) (the paper's, sec. II-G); invert: argmin_z "
            "||decode(z) - q_goal||^2 from the encoding (Adam, 300 steps, normalised units); "
            "task: argmin_z ||FK(decode(z)) - p||^2 + a joint-limit penalty, started at the best "
            "of the demonstrations' encoded goals (differentiable KR5 FK, Adam, 300 steps).",
            "invert and task roll out until the latent speed stays below 0.01 (latent units per "
            "movement duration), at most 2 (T - 1) extra steps (time stamps continue); the steps "
            "column gives each trajectory's length. In the figures and recordings shorter "
            "trajectories hold their last configuration.",
            "Deviation: distance of each tool position to the segment p0 -> new goal.",
            "ProMP (Paraschos et al. 2013): one ProMP of all five lines (their labels name "
            "single lines), conditioned on x^1's start and the IK goal as via-points.",
            "Decoder reach: the tool of decode(z) within the joint limits over a latent grid "
            f"({REACH_GRID[2]} points per axis in 2D, {REACH_GRID[3]} in 3D; {REACH_MARGIN:g} "
            "times the encoded demonstrations' box beyond it on each side), closest to each "
            "goal: a bound on what any latent goal search can reach with this decoder.",
            f"Seeds: the VAE-DMP is trained with seeds {', '.join(map(str, SEEDS[frame.mode]))} "
            "(as one batched ensemble where they differ only in the seed); seed 0 (role "
            "vae_dmp_kuka) gives the first table, the figures and the recordings, and is the "
            "run the obstacle experiment shares; every seed is sent to every goal in every "
            "goal mode for the table over seeds.",
            "Latent size (an ablation, not the paper's): the same VAE-DMP with d' = "
            + ", ".join(map(str, LATENT_SIZES[frame.mode]))
            + " (roles vae_dmp_kuka_d<size>[_s<seed>]) over the same seeds, sent to every goal "
            "by the task mode; the targets are those above.",
        ],
    )
