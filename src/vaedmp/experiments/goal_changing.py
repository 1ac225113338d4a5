"""Goal changing on the KUKA KR5 (sec. II-G, III-B, Fig. 11, 12).

VAE-DMP (2D latent) trained on the 5 straight-line demonstrations x^1..x^5; the joint-space DMP
fitted to x^1 only; both with the forcing term scaled by (z_goal - z0) / (g - y0) (goal scaling
"delta", sec. III-B). New goals p6 (inside the demonstrations' fan) and p7 (beyond it) with the
forcing term f^1 of x^1: end-effector paths against the optimal straight line (max and mean
deviation), joint trajectories against the joint limits, limit violations counted.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.experiments import common as C

NAME = "goal_changing"
TITLE = "Goal changing on the KUKA KR5 (Fig. 11, 12)"
CLAIM = (
    "Changing the goal to p7 = (0.8, 0.8), VAE-DMP generates a movement close to the optimal "
    "straight line, while the joint-space DMP keeps the invariance of each joint separately, "
    "strays from the line and is likely to push joints out of range (Fig. 12)."
)
ROLES = ("vae_dmp_kuka",)
#: the robot's sizes per mode (full: the paper's d -> 100 -> 2 -> 100 -> d, h = 5, l_sub = 10;
#: trainer as configs/robot.yaml); a -c config replaces all of them
SIZES = {
    "reduced": {
        "model": {"hidden": 16, "h": 2, "n_basis": 10, "g_hidden": 8, "noise_hidden": 16},
        "data": {"n_steps": 30, "l_sub": 6, "stride": 3, "batch_size": 32},
        "trainer": {"max_epochs": 2, "anneal_epochs": 1},
    },
    "full": {
        "model": {"hidden": 100, "h": 5, "n_basis": 50, "noise_hidden": 100},
        "data": {"n_steps": 76, "l_sub": 10, "stride": 1, "batch_size": 32},
        "trainer": {"max_epochs": 300, "lr": 1e-3, "anneal_epochs": 100},
    },
}


def line_deviation(path: np.ndarray, p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
    """(T, 3) points -> (T,) distance of each point to the segment p0 -> p1 (metres)."""
    d = p1 - p0
    s = np.clip(((path - p0) @ d) / max(float(d @ d), 1e-12), 0.0, 1.0)
    return np.linalg.norm(path - (p0 + s[:, None] * d), axis=-1)


def run(
    mode: str = "reduced",
    runs: dict[str, str] | None = None,
    out_dir: str | Path = "reports",
    tracking_uri: str | None = None,
    config: Any = None,
) -> C.ExperimentResult:
    from vaedmp import generalize as G
    from vaedmp.data.kuka import kr5_fk
    from vaedmp.viz import plots

    C.check_mode(mode)
    timer = C.Timer()
    folder = C.experiment_dir(out_dir, NAME)
    size = SIZES[mode]
    design = {"latent_dim": 2, "goal_scaling": "delta"}
    own = {} if config is not None else size  # -c replaces the robot's default sizes
    cfg = C.run_config(
        NAME,
        mode,
        model={**own.get("model", {}), **design},
        data={"source": "kuka", "val_fraction": 0.0, "options": {}, **own.get("data", {})},
        trainer=own.get("trainer"),
        base=config,
        tracking_uri=tracking_uri,
    )
    tr = C.train_or_load(cfg, "vae_dmp_kuka", runs=runs, tracking_uri=tracking_uri)
    d = tr.demos
    if "test_joints" not in d.extras:
        from vaedmp.data.sources import load_demonstrations

        full = load_demonstrations("kuka", n_steps=d.n_steps)
        d.extras.update({k: full.extras[k] for k in ("test_joints", "test_ee_path")})
        d.meta.setdefault("test_goals", full.meta["test_goals"])
    tests = d.meta["test_goals"]
    d1 = d.subset([0])
    dmp = C.joint_dmp_for(d1, cfg, goal_scaling="delta")
    p0 = d.extras["ee_path"][0, 0]
    metrics: dict[str, float] = {}
    rows = []
    figures = {}
    recordings = {}
    f = plots.end_effector_paths(
        folder / "fig11_dataset.png",
        d.extras["ee_path"],
        {},
        optimal={f"optimal to {k}": d.extras["test_ee_path"][v["index"]] for k, v in tests.items()},
        title="KR5 data set: demonstrations p0 → p1..p5, test goals",
    )
    figures["Fig. 11: the robot data set (tool paths) and the test goals' straight lines"] = f.name
    for name, info in tests.items():
        k = info["index"]
        q_goal = d.extras["test_joints"][k, -1]  # (6,) the IK solution at the new goal
        optimal = d.extras["test_ee_path"][k]  # (T, 3)
        curves = {f"optimal (IK) to {name}": d.extras["test_joints"][k]}
        paths = {}
        arms = {}
        for method, m, demos in (("VAE-DMP", tr.model, d), ("joint-space DMP", dmp, d1)):
            g = G.generate_goal(m, demos, q_goal, movement=0)
            q = g.x[0]  # (T, 6)
            ee = kr5_fk(q)[:, -1]  # (T, 3)
            dev = line_deviation(ee, p0, optimal[-1])
            viol = G.limit_violations(q, d.joint_limits)
            key = f"{name}/{method.replace(' ', '_')}"
            metrics.update(
                {
                    f"{key}/max_dev_m": float(dev.max()),
                    f"{key}/mean_dev_m": float(dev.mean()),
                    f"{key}/final_error_m": float(np.linalg.norm(ee[-1] - optimal[-1])),
                    f"{key}/limit_violation_steps": viol["steps"],
                    f"{key}/max_excess_rad": viol["max_excess"],
                }
            )
            joints_out = [d.joint_names[j] for j, c in enumerate(viol["per_joint"]) if c]
            rows.append(
                [
                    name,
                    method,
                    C.fmt(float(dev.max()), 3),
                    C.fmt(float(dev.mean()), 3),
                    C.fmt(metrics[f"{key}/final_error_m"], 3),
                    viol["steps"],
                    ", ".join(joints_out) or "none",
                ]
            )
            curves[method] = q
            paths[method] = ee
            arms[method] = q
        from vaedmp.viz.recording import write_goal_change_recording

        rrd = write_goal_change_recording(
            folder / f"{NAME}_{name}.rrd",
            methods=arms,
            optimal=d.extras["test_joints"][k],
            dt=d.dt,
            demos=d.values,
            goal=optimal[-1],
            joint_limits=d.joint_limits,
            joint_names=d.joint_names,
            metadata={"experiment": NAME, "goal_name": name, "run": tr.run_id},
        )
        recordings[f"KR5 arms of both methods to {name} with the optimal straight line"] = rrd.name
        f = plots.end_effector_paths(
            folder / f"fig12_paths_{name}.png",
            d.extras["ee_path"],
            paths,
            optimal={"optimal straight line": optimal},
            title=f"goal changed to {name} = {tuple(info['xy'])}",
        )
        figures[f"Fig. 12: tool paths for the new goal {name}"] = f.name
        f = plots.joint_trajectories(
            folder / f"fig12_joints_{name}.png",
            d.times,
            curves,
            d.joint_names,
            limits=d.joint_limits,
            title=f"joint trajectories to {name} (red: joint limits)",
        )
        figures[f"Fig. 12: joint trajectories for {name} with the joint limits"] = f.name
    table = C.markdown_table(
        [
            "goal",
            "method",
            "max deviation from the line (m)",
            "mean deviation (m)",
            "final position error (m)",
            "steps outside the joint limits",
            "joints outside",
        ],
        rows,
    )
    p7 = "p7" if "p7" in tests else list(tests)[-1]
    measured = (
        f"To {p7}: VAE-DMP deviates at most {C.fmt(metrics[f'{p7}/VAE-DMP/max_dev_m'], 3)} m "
        f"(mean {C.fmt(metrics[f'{p7}/VAE-DMP/mean_dev_m'], 3)} m) from the straight line, the "
        f"joint-space DMP {C.fmt(metrics[f'{p7}/joint-space_DMP/max_dev_m'], 3)} m (mean "
        f"{C.fmt(metrics[f'{p7}/joint-space_DMP/mean_dev_m'], 3)} m); the tool ends "
        f"{C.fmt(metrics[f'{p7}/VAE-DMP/final_error_m'], 3)} m (VAE-DMP) and "
        f"{C.fmt(metrics[f'{p7}/joint-space_DMP/final_error_m'], 3)} m (joint-space DMP) from "
        f"{p7}; steps outside the joint "
        f"limits: VAE-DMP {int(metrics[f'{p7}/VAE-DMP/limit_violation_steps'])}, joint-space DMP "
        f"{int(metrics[f'{p7}/joint-space_DMP/limit_violation_steps'])}."
    )
    result = C.ExperimentResult(
        name=NAME,
        title=TITLE,
        tables={"New goals p6, p7 (forcing term f^1)": table},
        figures=figures,
        metrics=metrics,
        claim=CLAIM,
        measured=measured,
        mode=mode,
        runs={"vae_dmp_kuka": tr.run_id},
        recordings=recordings,
        elapsed_s=timer.elapsed,
        notes=[
            "Data: KR5 straight tool lines by seeded IK (vaedmp.data.kuka), 76 steps.",
            "The new joint-space goal is the IK solution at the new tool position; both "
            "methods start from x^1 with its forcing weights (f^1).",
            "Deviation: distance of each tool position to the segment p0 -> new goal.",
        ],
    )
    return C.finish(result, folder, tracking_uri)
