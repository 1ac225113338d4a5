"""Movement switching (sec. II-F, III-A3, Fig. 10).

A VAE-DMP (5D) trained on walking and jogging switches from walking to jogging between two chosen
steps by blending forcing weights and goals with eta (eq. 23), in latent space; the joint-space DMP
does the same in joint space, and the ProMP baseline (one ProMP per movement type) mixes the two
types' Gaussians with the same eta. The switched trajectory is compared with the target
demonstration after the switch; "goal only" switching (goals blended, weights kept) is the paper's contrast.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from vaedmp.data.demos import most_moving_joints
from vaedmp.experiments import common as C
from vaedmp.experiments import training as T

NAME = "switching"
TITLE = "Movement switching (Fig. 10)"
CLAIM = (
    "Blending the forcing weights and goals with eta (eq. 23) switches walking to jogging between "
    "steps 20 and 38; afterwards the movement follows the jogging demonstration. Changing only "
    "the goal also switches, but the trajectory after the switch is 'quite random' (sec. II-F)."
)
ROLES = ("vae_dmp_5d",)
PAPER_WINDOW = (20, 38)  # at T = 70


def window_for(n_steps: int) -> tuple[int, int]:
    """The paper's window 20-38 of 70 steps, scaled to ``n_steps``."""
    s = int(round(PAPER_WINDOW[0] * (n_steps - 1) / 69))
    e = int(round(PAPER_WINDOW[1] * (n_steps - 1) / 69))
    return s, max(e, s + 1)


def _hip_joint(names: list[str], values: np.ndarray) -> int:
    """The left hip, the most moving of the joints so named (else the most moving joint)."""
    cands = {i for i, n in enumerate(names) if "left_hip" in n or "lhip" in n.lower()}
    order = most_moving_joints(values, len(names))
    return next((i for i in order if i in cands), order[0])


def _compare(out: dict, d, ka: int, kb: int, start: int, end: int) -> tuple[dict, list]:
    """Metrics and table rows of every switched trajectory against the two demonstrations."""
    tail = slice(end, None)
    demo_step = float(np.abs(np.diff(d.values, axis=1)).max())
    metrics: dict[str, float] = {"start": start, "end": end, "demo_max_step": demo_step}
    rows = []
    for (method, sm), g in out.items():
        x = g.x[0]
        mse_b = float(((x[tail] - d.values[kb, tail]) ** 2).mean())
        mse_a = float(((x[tail] - d.values[ka, tail]) ** 2).mean())
        before = float(((x[:start] - d.values[ka, :start]) ** 2).mean()) if start else 0.0
        step = float(np.abs(np.diff(x, axis=0)).max())
        key = f"{method.replace(' ', '_')}/{sm}"
        metrics.update(
            {
                f"{key}/mse_to_target_after": mse_b,
                f"{key}/mse_to_source_after": mse_a,
                f"{key}/mse_to_source_before": before,
                f"{key}/max_step": step,
            }
        )
        rows.append(
            [method, sm.replace("_", " "), C.fmt(before), C.fmt(mse_b), C.fmt(mse_a)]
            + [C.fmt(step, 3)]
        )
    return metrics, rows


def _figures(folder, d, out: dict, z_demo: np.ndarray, idx: tuple[int, int], names, window):
    """Fig. 10 for VAE-DMP (latent space) and for the joint-space DMP (phase plane)."""
    from vaedmp.viz import plots

    (ka, kb), (a, b), (start, end) = idx, names, window
    vz, vg = out[("VAE-DMP", "blend")], out[("VAE-DMP", "goal_only")]
    jz, jg = out[("joint-space DMP", "blend")], out[("joint-space DMP", "goal_only")]
    # the two latent dims of largest variance; the left hip
    dims = np.argsort(-np.concatenate([z_demo.reshape(-1, z_demo.shape[-1]), vz.z[0]]).var(0))[:2]
    j = _hip_joint(d.joint_names, d.values)
    demo = {f"{a} (demo)": d.values[ka], f"{b} (demo)": d.values[kb]}
    latent = {
        f"{a} (demo, encoded)": z_demo[0][:, dims],
        f"{b} (demo, encoded)": z_demo[1][:, dims],
        "switched (weights + goals)": vz.z[0][:, dims],
        "goal only": vg.z[0][:, dims],
    }
    joint = {k: v[:, j] for k, v in demo.items()}
    joint.update({"VAE-DMP switched": vz.x[0][:, j], "VAE-DMP goal only": vg.x[0][:, j]})
    f1 = plots.switching(
        folder / "fig10_switching_vaedmp.png",
        d.times,
        start,
        end,
        latent,
        joint,
        joint_name=d.joint_names[j],
        title=f"VAE-DMP: {a} → {b}, steps {start}-{end}",
    )
    # no latent space: the left panel is the phase plane of the two most varying joints
    j2 = next(i for i in most_moving_joints(d.values, d.n_dims) if i != j)
    dmp = {"joint DMP switched": jz.x[0], "joint DMP goal only": jg.x[0]}
    f2 = plots.switching(
        folder / "fig10_switching_joint_dmp.png",
        d.times,
        start,
        end,
        {k: v[:, [j, j2]] for k, v in {**demo, **dmp}.items()},
        {k: v[:, j] for k, v in {**demo, **dmp}.items()},
        joint_name=d.joint_names[j],
        title=f"joint-space DMP: {a} → {b}, steps {start}-{end}",
        plane=(
            f"{d.joint_names[j]} (rad)",
            f"{d.joint_names[j2]} (rad)",
            "joint space: two joints",
        ),
    )
    return f1, f2, j


def _measured(metrics: dict[str, float], b: str, end: int, n_steps: int) -> str:
    v_b = metrics["VAE-DMP/blend/mse_to_target_after"]
    v_g = metrics["VAE-DMP/goal_only/mse_to_target_after"]
    return (
        f"After the switch (steps {end}-{n_steps - 1}) the VAE-DMP trajectory is "
        f"{C.fmt(v_b)} rad² from the {b} demonstration with weights + goals and "
        f"{C.fmt(v_g)} rad² with the goal only "
        + (
            "(goal only follows the target less well, as the paper says: **reproduced**); "
            if v_g > v_b
            else "(goal only is not worse here: **not reproduced**); "
        )
        + f"joint-space DMP: {C.fmt(metrics['joint-space_DMP/blend/mse_to_target_after'])} / "
        f"{C.fmt(metrics['joint-space_DMP/goal_only/mse_to_target_after'])} rad²; ProMP "
        f"(product of the two types' Gaussians): "
        f"{C.fmt(metrics['ProMP/blend/mse_to_target_after'])} / "
        f"{C.fmt(metrics['ProMP/goal_only/mse_to_target_after'])} rad². Largest step "
        f"of the switched VAE-DMP trajectory {C.fmt(metrics['VAE-DMP/blend/max_step'], 3)} rad vs "
        f"{C.fmt(metrics['demo_max_step'], 3)} rad in the demonstrations."
    )


def job_configs(
    mode: str,
    config: Any = None,
    tracking_uri: str | None = None,
    movement_a: str = "walking",
    movement_b: str = "jogging",
) -> dict[str, dict[str, Any]]:
    """{role: run config}: the 5D VAE-DMP on the two movement types (the role ``--run`` may name)."""
    cfg = T.run_config(
        NAME,
        mode,
        model={"latent_dim": 5},
        data=T.humanoid_data(mode, [movement_a, movement_b]),
        base=config,
        tracking_uri=tracking_uri,
    )
    return {"vae_dmp_5d": cfg}


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(
    frame: C.Frame, movement_a: str = "walking", movement_b: str = "jogging"
) -> C.ExperimentResult:
    """Switch ``movement_a`` to ``movement_b`` with VAE-DMP and the joint-space DMP (Fig. 10)."""
    from vaedmp import generalize as G
    from vaedmp.models.base import encode_demos
    from vaedmp.viz.experiment_recordings import write_switching_recording

    cfg = job_configs(frame.mode, frame.config, frame.tracking_uri, movement_a, movement_b)[
        "vae_dmp_5d"
    ]
    tr = T.train_or_load(cfg, "vae_dmp_5d", runs=frame.runs, tracking_uri=frame.tracking_uri)
    d = tr.demos
    start, end = window_for(d.n_steps)
    ka, kb = G.movement_index(d, movement_a), G.movement_index(d, movement_b)
    dmp = T.joint_dmp_for(d, cfg)
    promp = T.promp_for(d, cfg)  # one ProMP per movement type; eta mixes their Gaussians
    out: dict[str, Any] = {}
    for method, model in (("VAE-DMP", tr.model), ("joint-space DMP", dmp), ("ProMP", promp)):
        for sm in ("blend", "goal_only"):
            out[(method, sm)] = G.generate_switch(model, d, ka, kb, start, end, mode=sm)
    metrics, rows = _compare(out, d, ka, kb, start, end)
    table = C.markdown_table(
        [
            "method",
            "switching",
            f"MSE to {movement_a} before step {start} (rad²)",
            f"MSE to {movement_b} after step {end} (rad²)",
            f"MSE to {movement_a} after step {end} (rad²)",
            "largest step (rad)",
        ],
        rows,
    )
    z_demo = encode_demos(tr.model, d.subset([ka, kb]))  # (2, T, Z)
    names, window = (movement_a, movement_b), (start, end)
    f1, f2, j = _figures(frame.folder, d, out, z_demo, (ka, kb), names, window)
    vz = out[("VAE-DMP", "blend")]
    eta_b = np.concatenate([[0.0], G.eta_ramp(d.n_steps, start, end).double().numpy()])  # (T,)
    rrd = write_switching_recording(
        frame.recording,
        x_switch=vz.x[0],
        z_switch=vz.z[0],
        x_refs={movement_a: d.values[ka], movement_b: d.values[kb]},
        z_refs={movement_a: z_demo[0], movement_b: z_demo[1]},
        eta=np.stack([1.0 - eta_b, eta_b], -1),
        dt=d.dt,
        joint_names=d.joint_names,
        pose=d.pose,
        joints=[d.joint_names[j]],
        switch_window=(start, end),
        metadata={"experiment": NAME, "run": tr.run_id, "mode": "blend (weights + goals)"},
    )
    return frame.finish(
        tables={"Switching walking → jogging": table},
        figures={
            "Fig. 10a/b: VAE-DMP switching in latent space and in the left hip": f1.name,
            "Switching with the joint-space DMP (left hip)": f2.name,
        },
        metrics=metrics,
        measured=_measured(metrics, movement_b, end, d.n_steps),
        runs={"vae_dmp_5d": tr.run_id},
        recordings={
            f"VAE-DMP switching {movement_a} → {movement_b} (weights + goals), with the "
            "two demonstrations and eta": rrd.name
        },
        notes=[
            f"Window scaled from the paper's 20-38 of 70 steps to {start}-{end} of {d.n_steps}.",
            "Start state from the walking demonstration; eta ramps linearly.",
            "ProMP: each type's ProMP conditioned on its goal (walking also on the start), mixed "
            "step by step as the product of the Gaussians weighted by eta; 'goal only' keeps "
            "walking's ProMP and conditions it on the blended goal of the last step (jogging's).",
        ],
    )
