"""Obstacle avoidance on the KUKA KR5: a coupling term in joint and in latent space (sec. II-G).

The KR5 goal-changing setup (the VAE-DMP of ``goal_changing``, the same run in a report run;
the joint-space DMP fitted to x^1) sends x^1's movement to p6 with a sphere on the straight line
p0 -> p6. The coupling term is the steering-angle term of Hoffmann et al. (ICRA 2009) in the
task space (:mod:`vaedmp.dmp.coupling`), pulled back to each DMP's space by the Jacobian of the
task map, J = dFK(q)/dq for the joint-space DMP and J = dFK(decode(z))/dz for VAE-DMP
(:mod:`vaedmp.generalize.obstacle`), in two ways: J^T C, and the damped pseudo-inverse
(J^T J + lambda^2 I)^{-1} J^T C (J^T C is weak where the task map is insensitive: VAE-DMP's 2D
latent space moves the tool sideways little). For each method without and with the term: the
minimum clearance of the tool to the sphere's surface, the tool path's length and the final
error. The gains of the main table (:data:`SETUP`) were chosen by hand on a trained model; the
gain-sensitivity table repeats the damped-pinv rollouts over a grid of gamma x lambda
(:data:`GRID`) to show how much the result depends on that choice.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from itertools import product
from typing import Any

import numpy as np

from vaedmp.experiments import common as C
from vaedmp.experiments import training as T

NAME = "obstacle"
TITLE = "Obstacle avoidance by a coupling term on the KUKA KR5 (sec. II-G)"
CLAIM = (
    "A coupling term added to the DMP's acceleration avoids obstacles (sec. II-G, after "
    "Hoffmann et al. 2009); for VAE-DMP the term acts in the latent space, through the decoder."
)
ROLES = ("vae_dmp_kuka",)
#: the goal, the sphere (centre at ``at`` of the way along the straight line p0 -> goal, radius in
#: metres) and the gains of the coupling term (the same for every method)
SETUP: dict[str, Any] = {
    "goal": "p6",
    "at": 0.5,
    "radius": 0.06,
    "gamma": 3000.0,
    "k": 5.0,
    "damping": 0.03,
}
#: the ways the task-space term enters a DMP (the mappings of vaedmp.generalize.obstacle)
MAPPINGS = ("transpose", "damped_pinv")
COUPLING_NAMES = {"transpose": "J^T C", "damped_pinv": "damped pinv"}
#: VAE-DMP's goal mode here: the Cartesian goal itself, rolled out until settled
VAE_OPTIONS = {"goal_mode": "task", "settle": True}
JOINT, VAE = "joint-space DMP", "VAE-DMP task"
GRID_TITLE = "Gain sensitivity: the damped-pinv term over gamma x damping (k as above)"
HEADERS = (
    "method",
    "coupling term",
    "steps",
    "min clearance to the sphere (m)",
    "hits the sphere",
    "tool path length (m)",
    "final position error (m)",
    "steps outside the joint limits",
)
#: the gain-sensitivity grid per mode: gamma x damping lambda (k as in SETUP), the damped-pinv
#: mapping, for the methods of GRID_METHODS
GRID: dict[str, dict[str, tuple[float, ...]]] = {
    "reduced": {"gamma": (1000.0, 10000.0), "damping": (0.03,)},
    "full": {"gamma": (1000.0, 3000.0, 10000.0), "damping": (0.01, 0.03, 0.1)},
}
GRID_MAPPING = "damped_pinv"
GRID_METHODS = (VAE, JOINT)
GRID_HEADERS = (*HEADERS[:2], "gamma", "damping lambda", *HEADERS[2:])


def job_configs(mode: str, config: Any = None, tracking_uri: str | None = None) -> dict[str, dict]:
    """{role: run config} this experiment trains: the KR5 VAE-DMP of ``goal_changing``."""
    return {"vae_dmp_kuka": T.kuka_config(NAME, mode, config=config, tracking_uri=tracking_uri)}


@dataclass
class _Setup:
    """The run, its data (with the test goals), the joint-space DMP and the scene."""

    tr: T.Trained
    d: Any
    d1: Any
    dmp: Any
    p0: np.ndarray  # (3,) the tool's start
    p_goal: np.ndarray  # (3,) the new goal
    q_goal: np.ndarray  # (6,) the IK solution there
    obstacle: Any  # the SphereObstacle


def _setup(frame: C.Frame) -> _Setup:
    """Train (or load) the KR5 VAE-DMP, fit the joint-space DMP to x^1, place the sphere."""
    from vaedmp.dmp.coupling import SphereObstacle

    cfg, tr, d1, dmp = T.kuka_trained(
        NAME, frame.mode, config=frame.config, runs=frame.runs, tracking_uri=frame.tracking_uri
    )
    d = tr.demos
    k = d.meta["test_goals"][SETUP["goal"]]["index"]
    p0 = np.asarray(d.extras["ee_path"][0, 0], float)
    p_goal = np.asarray(d.extras["test_ee_path"][k][-1], float)
    centre = p0 + SETUP["at"] * (p_goal - p0)
    obstacle = SphereObstacle(tuple(centre), SETUP["radius"], gamma=SETUP["gamma"], k=SETUP["k"])
    q_goal = np.asarray(d.extras["test_joints"][k, -1], float)
    return _Setup(tr, d, d1, dmp, p0, p_goal, q_goal, obstacle)


def _numbers(q: np.ndarray, s: _Setup) -> dict[str, Any]:
    """The tool path of a (T, 6) trajectory and its clearance, length, final error, limits."""
    from vaedmp import generalize as G
    from vaedmp.data.kuka import kr5_fk

    ee = kr5_fk(q)[:, -1]  # (T, 3)
    gap = np.linalg.norm(ee - np.asarray(s.obstacle.centre), axis=-1) - s.obstacle.radius
    return {
        "ee": ee,
        "min_clearance_m": float(gap.min()),
        "hits": int(gap.min() < 0),
        "path_length_m": float(np.linalg.norm(np.diff(ee, axis=0), axis=-1).sum()),
        "final_error_m": float(np.linalg.norm(ee[-1] - s.p_goal)),
        "limit_violation_steps": int(G.limit_violations(q, s.d.joint_limits)["steps"]),
        "steps": int(q.shape[0]),
    }


def _avoid(s: _Setup, method: str, mapping: str, gamma: float, damping: float, plain=None):
    """One :func:`avoid_obstacle` of ``method`` (JOINT or VAE) with gains gamma and lambda."""
    from vaedmp.generalize import GoalOptions
    from vaedmp.generalize.obstacle import avoid_obstacle

    model, demos, goal, kw = {
        JOINT: (s.dmp, s.d1, s.q_goal, {}),
        VAE: (s.tr.model, s.d, s.p_goal, VAE_OPTIONS),
    }[method]
    obstacle = replace(s.obstacle, gamma=float(gamma))
    return avoid_obstacle(
        model,
        demos,
        goal,
        obstacle,
        GoalOptions(**kw),
        movement=0,
        mapping=mapping,
        damping=float(damping),
        plain=plain,
    )


def _avoided(res: Any, s: _Setup) -> dict[str, Any]:
    """The numbers (+ the joints ``q`` and the term's peak) of an Avoidance's avoiding rollout."""
    q = res.avoided.x[0]
    return {**_numbers(q, s), "q": q, "coupling_peak": float(res.avoided.meta["coupling_peak"])}


def _methods(
    s: _Setup, gamma: float = SETUP["gamma"], damping: float = SETUP["damping"]
) -> dict[tuple[str, str], dict[str, Any]]:
    """{(method, coupling): numbers (+ the joints ``q``)}, coupling ``off`` or a mapping.

    The ``off`` rows also keep the plain movement (``plain``) for rollouts at other gains.
    """
    out: dict[tuple[str, str], dict[str, Any]] = {}
    for method in (JOINT, VAE):
        plain = None
        for mapping in MAPPINGS:
            res = _avoid(s, method, mapping, gamma, damping, plain)
            if plain is None:
                plain = res.plain
                q = plain.x[0]
                out[(method, "off")] = {**_numbers(q, s), "q": q, "plain": plain}
            out[(method, mapping)] = _avoided(res, s)
    return out


def _grid(
    s: _Setup, res: dict[tuple[str, str], dict[str, Any]], mode: str
) -> dict[tuple[str, float, float], dict[str, Any]]:
    """{(method, gamma, lambda): numbers} of the damped-pinv rollouts over :data:`GRID`.

    The plain movement of ``res`` is reused; the setting of :data:`SETUP` is the main table's row.
    """
    out: dict[tuple[str, float, float], dict[str, Any]] = {}
    main = (SETUP["gamma"], SETUP["damping"])
    for method in GRID_METHODS:
        for gamma, damping in product(GRID[mode]["gamma"], GRID[mode]["damping"]):
            if (gamma, damping) == main:
                out[(method, gamma, damping)] = res[(method, GRID_MAPPING)]
                continue
            plain = res[(method, "off")]["plain"]
            out[(method, gamma, damping)] = _avoided(
                _avoid(s, method, GRID_MAPPING, gamma, damping, plain), s
            )
    return out


def label(method: str, coupling: str) -> str:
    """The display name of a row: ``VAE-DMP task + J^T C``; the method alone without a term."""
    return method if coupling == "off" else f"{method} + {COUPLING_NAMES[coupling]}"


def metric_prefix(method: str, coupling: str) -> str:
    """``joint-space_DMP/transpose``, ``VAE-DMP_task/off``: the metric prefix of a row."""
    return f"{method.replace(' ', '_')}/{coupling}"


def _row(p: str, r: dict[str, Any]) -> tuple[dict[str, float], list]:
    """The metrics ``<p>/<field>`` of one rollout's numbers and its cells from ``steps`` on."""
    fields = ("min_clearance_m", "hits", "path_length_m", "final_error_m", "steps")
    metrics = {f"{p}/{f}": float(r[f]) for f in (*fields, "limit_violation_steps")}
    if "coupling_peak" in r:
        metrics[f"{p}/coupling_peak"] = r["coupling_peak"]
    cells = [
        r["steps"],
        C.fmt(r["min_clearance_m"], 3),
        "yes" if r["hits"] else "no",
        C.fmt(r["path_length_m"], 3),
        C.fmt(r["final_error_m"], 3),
        r["limit_violation_steps"],
    ]
    return metrics, cells


def _metrics_rows(res: dict[tuple[str, str], dict[str, Any]]) -> tuple[dict, list[list]]:
    """The main table's metrics and rows (:data:`HEADERS`)."""
    metrics: dict[str, float] = {}
    rows = []
    for (method, coupling), r in res.items():
        m, cells = _row(metric_prefix(method, coupling), r)
        metrics.update(m)
        rows.append([method, COUPLING_NAMES.get(coupling, "off"), *cells])
    return metrics, rows


def grid_prefix(method: str, gamma: float, damping: float) -> str:
    """``grid/VAE-DMP_task/damped_pinv/gamma_1000/damping_0.03``: a grid row's metric prefix."""
    return f"grid/{metric_prefix(method, GRID_MAPPING)}/gamma_{gamma:g}/damping_{damping:g}"


def _grid_metrics_rows(grid: dict[tuple[str, float, float], dict]) -> tuple[dict, list[list]]:
    """The gain-sensitivity table's metrics and rows (:data:`GRID_HEADERS`)."""
    metrics: dict[str, float] = {}
    rows = []
    for (method, gamma, damping), r in grid.items():
        m, cells = _row(grid_prefix(method, gamma, damping), r)
        metrics.update(m)
        rows.append([method, COUPLING_NAMES[GRID_MAPPING], f"{gamma:g}", f"{damping:g}", *cells])
    return metrics, rows


def grid_summary(
    grid: dict[tuple[str, float, float], dict], res: dict[tuple[str, str], dict[str, Any]]
) -> str:
    """Per method: in how many grid settings it keeps clear, and its path lengths (detours).

    A detour is the path length minus that of the plain movement (without the term); a path
    counts as doubled when it is more than twice the plain one.
    """
    parts = []
    for method in GRID_METHODS:
        rows = [r for (m, *_), r in grid.items() if m == method]
        clear = sum(r["min_clearance_m"] > 0 for r in rows)
        lengths = [r["path_length_m"] for r in rows]
        off = res[(method, "off")]
        base = off["path_length_m"]
        doubled = sum(x > 2 * base for x in lengths)
        parts.append(
            f"{method} + {COUPLING_NAMES[GRID_MAPPING]} keeps clear in {clear} of {len(rows)} "
            f"settings{'' if off['hits'] else ' (it misses the sphere without the term too)'}, "
            f"tool path {C.fmt(min(lengths), 3)}-{C.fmt(max(lengths), 3)} m (a detour of "
            f"{C.fmt(min(lengths) - base, 3)} to {C.fmt(max(lengths) - base, 3)} m over the "
            f"{C.fmt(base, 3)} m without the term; more than twice as long in {doubled} of "
            f"{len(rows)}), final error up to {C.fmt(max(r['final_error_m'] for r in rows), 3)} m"
        )
    return "; ".join(parts) + "."


def _sentence(res: dict[tuple[str, str], dict[str, Any]], method: str) -> str:
    """What the term does for one method: clearance, path length and final error."""
    a = res[(method, "off")]
    text = (
        f"{method} without the term: clearance {C.fmt(a['min_clearance_m'], 3)} m "
        f"({'it hits the sphere' if a['hits'] else 'it misses the sphere'}), path "
        f"{C.fmt(a['path_length_m'], 3)} m, final error {C.fmt(a['final_error_m'], 3)} m"
    )
    for mapping in MAPPINGS:
        b = res[(method, mapping)]
        verdict = "keeps clear" if b["min_clearance_m"] > 0 else "hits the sphere"
        text += (
            f"; with {COUPLING_NAMES[mapping]}: clearance {C.fmt(b['min_clearance_m'], 3)} m "
            f"({verdict}), path {C.fmt(b['path_length_m'], 3)} m, final error "
            f"{C.fmt(b['final_error_m'], 3)} m"
        )
    return text + "."


def _measured(
    res: dict[tuple[str, str], dict[str, Any]],
    s: _Setup,
    grid: dict[tuple[str, float, float], dict],
    mode: str,
) -> str:
    """The measured paragraph: does each method avoid the sphere, at what cost, how sensitive."""
    hit = [m for m in (JOINT, VAE) if res[(m, "off")]["hits"]]
    avoided = {
        m: [COUPLING_NAMES[k] for k in MAPPINGS if res[(m, k)]["min_clearance_m"] > 0]
        for m in (JOINT, VAE)
    }
    summary = " ".join(
        f"{m}: the term keeps it clear with {', '.join(avoided[m])}."
        if avoided[m]
        else f"{m}: no mapping keeps it clear."
        for m in (JOINT, VAE)
    )
    shown = all(avoided[m] for m in hit) and bool(hit)
    robust = all(
        r["min_clearance_m"] > 0 and r["path_length_m"] <= 2 * res[(m, "off")]["path_length_m"]
        for (m, *_), r in grid.items()
        if m in hit
    )
    return (
        f"Sphere of radius {SETUP['radius']} m at {SETUP['at']:.0%} of the straight line p0 -> "
        f"{SETUP['goal']} (centre {tuple(round(float(c), 3) for c in s.obstacle.centre)}), the "
        f"same gains for every method (gamma {SETUP['gamma']:g}, k {SETUP['k']:g} / m, damping "
        f"{SETUP['damping']:g}), chosen by hand on a trained model of this run config: "
        "settings that worked for VAE-DMP there, not fixed in advance. "
        + " ".join(_sentence(res, m) for m in (JOINT, VAE))
        + f" {summary} "
        + (
            "At these gains a coupling term keeps every method that hits the sphere off it: "
            + (
                "**shown**, and at every gain setting of the grid below (clear, path at most "
                "twice as long)."
                if robust
                else "**partly shown**: only at hand-picked gains; across the grid below some "
                "settings hit the sphere or take detours of more than twice the path."
            )
            if shown
            else "Not every method that hits the sphere is kept off it: **not shown**."
            if hit
            else "No method hits the sphere without the term here: nothing to show."
        )
        + f" Gain sensitivity over gamma {_values(GRID[mode]['gamma'])} x damping "
        f"{_values(GRID[mode]['damping'])}: " + grid_summary(grid, res)
    )


def _values(xs: tuple[float, ...]) -> str:
    """(1000.0, 3000.0) -> ``{1000, 3000}``."""
    return "{" + ", ".join(f"{x:g}" for x in xs) + "}"


def _hold(q: np.ndarray, n: int) -> np.ndarray:
    """(T, D) -> (n, D), n >= T: the trajectory followed by its last frame held."""
    return np.concatenate([q, np.repeat(q[-1:], n - q.shape[0], axis=0)], axis=0)


def _draw(frame: C.Frame, s: _Setup, res: dict[tuple[str, str], dict[str, Any]]):
    """({caption: PNG}, {caption: .rrd}) of the tool paths and the arms around the sphere."""
    named = {label(*key): r for key, r in res.items()}
    from vaedmp.viz.obstacle_views import obstacle_paths_figure, write_obstacle_recording

    line = np.stack([s.p0, s.p_goal])
    title = f"goal {SETUP['goal']} with a sphere on the straight line"
    f = obstacle_paths_figure(
        frame.folder / f"obstacle_paths_{SETUP['goal']}.png",
        s.d.extras["ee_path"],
        {k: r["ee"] for k, r in named.items()},
        s.obstacle.centre,
        s.obstacle.radius,
        line=line,
        title=title,
    )
    n_max = max(r["q"].shape[0] for r in named.values())
    rrd = write_obstacle_recording(
        frame.folder / f"{NAME}_{SETUP['goal']}.rrd",
        methods={k: _hold(r["q"], n_max) for k, r in named.items()},
        centre=s.obstacle.centre,
        radius=s.obstacle.radius,
        dt=s.d.dt,
        goal=s.p_goal,
        line=line,
        demo_paths=s.d.extras["ee_path"],
        metadata={"run": s.tr.run_id, "note": "shorter trajectories hold their last frame"},
    )
    caption = f"Tool paths to {SETUP['goal']} around the sphere, without and with the term"
    figures = {caption: f.name}
    recordings = {
        f"KR5 arms to {SETUP['goal']} around the sphere: joint-space DMP and VAE-DMP, each "
        "without and with the coupling term": rrd.name
    }
    return figures, recordings


@C.experiment(NAME, TITLE, CLAIM, job_configs)
def run(frame: C.Frame) -> C.ExperimentResult:
    """The joint-space DMP and VAE-DMP sent to p6 past a sphere, without and with the term."""
    s = _setup(frame)
    res = _methods(s)
    grid = _grid(s, res, frame.mode)
    metrics, rows = _metrics_rows(res)
    grid_metrics, grid_rows = _grid_metrics_rows(grid)
    figures, recordings = _draw(frame, s, res)
    return frame.finish(
        tables={
            f"x^1 sent to {SETUP['goal']} past a sphere": C.markdown_table(list(HEADERS), rows),
            GRID_TITLE: C.markdown_table(list(GRID_HEADERS), grid_rows),
        },
        figures=figures,
        metrics={**metrics, **grid_metrics},
        measured=_measured(res, s, grid, frame.mode),
        runs={"vae_dmp_kuka": s.tr.run_id},
        recordings=recordings,
        notes=[
            "The model: the KR5 VAE-DMP of the goal-changing experiment (the same run config; "
            "in a report run the same run). The joint-space DMP is fitted to x^1.",
            "Coupling term (task space, metres): C = gamma R v phi exp(-beta phi) exp(-k d), "
            "phi the angle between the tool velocity v and the direction to the sphere's "
            "centre, R v the velocity turned by 90 degrees away from it, d the distance to "
            "the surface (Hoffmann et al. 2009, with a distance factor); beta = 20 / pi.",
            "It enters each DMP's acceleration as J^T C or as the damped pseudo-inverse "
            "(J^T J + lambda^2 I)^-1 J^T C, J the Jacobian of the tool position in the DMP's "
            "coordinates by autograd: FK of the normalised joints for the joint-space DMP, "
            "FK(decode(z)) for VAE-DMP; the rollout runs step by step. J^T C moves the tool by "
            "J J^T C, which is weak along directions the task map barely moves the tool in (for "
            "VAE-DMP sideways of the demonstrated paths).",
            "VAE-DMP takes the Cartesian goal (goal mode task) and rolls out until settled; the "
            "joint-space DMP the IK solution at the goal. Clearance: tool distance to the "
            "sphere's surface (the arm's links are not checked).",
            f"The gains (gamma {SETUP['gamma']:g}, k {SETUP['k']:g} / m, damping "
            f"{SETUP['damping']:g}) were chosen by trying settings on a full-mode trained model "
            "of this run config until VAE-DMP kept clear with a short detour; they are not "
            "tuned per method or per run. The gain-sensitivity table repeats the damped-pinv "
            "rollouts (same plain movement, same sphere) over a grid of gamma x damping to show "
            "how much the result depends on that choice; its row at the main gains is the main "
            "table's.",
        ],
    )
