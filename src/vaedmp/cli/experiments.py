"""``vaedmp experiment NAME``, ``vaedmp generate``, ``vaedmp report``.

The experiments, the generalisation functions and the report builder are imported inside the
command functions so that ``vaedmp --help`` answers fast.
"""

from __future__ import annotations

import argparse
import re
import sys

from vaedmp.cli.flags import add_out_dir, add_run

EXPERIMENT_NAMES = (
    "learning",
    "latent",
    "smoothness",
    "postures",
    "switching",
    "goal_changing",
    "obstacle",
    "ablations",
    "rhythmic",
)
MODE_HELP = (
    "reduced: tiny models, 2 epochs, 3 movement types (seconds: a smoke check, not results); "
    "full: the paper's settings, trained to convergence (default full)"
)
TRACKING_HELP = "MLflow tracking URI (default $MLFLOW_TRACKING_URI, else sqlite:///./mlflow.db)"
SWITCH_RE = re.compile(r"^(?P<a>[^:@]+):(?P<b>[^:@]+)@(?P<s>-?\d+)-(?P<e>-?\d+)$")


def register(sub) -> None:
    """Add experiment, generate and report to the ``vaedmp`` parser."""
    _add_experiment(sub)
    _add_generate(sub)
    _add_report(sub)


def _add_experiment(sub) -> None:
    p = sub.add_parser(
        "experiment",
        help="run one of the paper's experiments",
        description="Train (or reuse runs), evaluate, write figures and a table "
        "into the report folder and log them to MLflow.",
    )
    p.add_argument(
        "name",
        choices=EXPERIMENT_NAMES,
        metavar="NAME",
        help=f"one of {', '.join(EXPERIMENT_NAMES)}",
    )
    p.add_argument(
        "-c",
        "--config",
        help="run config (YAML, e.g. configs/humanoid_5d.yaml) applied to every model the "
        "experiment trains (VAE-DMP, VAE-DMP single, AE-DMP, the AE-DMP twin, VAE, the rhythmic "
        "ones): its model sizes (keys a "
        "family does not take are dropped), data and trainer sections replace the mode's "
        "defaults; the experiment keeps its design (family, latent size, movement types, "
        "seeds). The closed-form joint-space DMP and ProMP take its n_basis.",
    )
    p.add_argument(
        "--run",
        action="append",
        default=[],
        metavar="[ROLE=]RUN_ID",
        help="reuse an MLflow run instead of training (ROLE=ID, or one ID for every "
        "role); repeatable",
    )
    p.add_argument("--mode", choices=("reduced", "full"), default="full", help=MODE_HELP)
    add_out_dir(p, "reports", "report folder (default reports/)", old=("--out",))
    p.add_argument("--tracking-uri", default=None, help=TRACKING_HELP)
    p.set_defaults(func=cmd_experiment)


def _add_generate(sub) -> None:
    g = sub.add_parser(
        "generate",
        help="generate joint trajectories from a trained run",
        description="New goal, movement switch or latent samples -> joint "
        "trajectories with time stamps (radians), .npz or .csv.",
    )
    add_run(g, "of the trained model")
    what = g.add_mutually_exclusive_group(required=True)
    what.add_argument(
        "--goal",
        metavar="V1,V2,...",
        help="new goal: D joint values in radians, or with --goal-mode task the tool position "
        "x,y,z in metres",
    )
    what.add_argument("--switch", metavar="A:B@START-END", help="switch movement A to B")
    what.add_argument("--sample", type=int, metavar="N", help="N latent samples")
    g.add_argument("--movement", default="0", help="movement (or demonstration index) for --goal")
    g.add_argument(
        "--goal-mode",
        default="encode",
        metavar="MODE",
        help="--goal: how the latent goal is found: encode (the paper's: encode the joint goal), "
        "invert (invert the decoder at the joint goal) or task (a Cartesian tool goal, for "
        "sources with forward kinematics: the KUKA KR5); default encode",
    )
    g.add_argument(
        "--settle",
        action="store_true",
        help="--goal: extend the movement past its duration until the latent state has settled "
        "at its goal (at most three times the duration; time stamps continue)",
    )
    g.add_argument("--goal-only", action="store_true", help="--switch: blend the goals only")
    g.add_argument("--sigma", type=float, default=0.1, help="--sample: goal perturbation")
    g.add_argument("--seed", type=int, default=0, help="--sample: random seed (default 0)")
    g.add_argument(
        "-o",
        "--output",
        required=True,
        metavar="FILE",
        help="the trajectories to write: FILE.npz or FILE.csv",
    )
    g.add_argument("--rrd", metavar="FILE.rrd", help="also write a Rerun recording")
    g.add_argument("--tracking-uri", default=None, help=TRACKING_HELP)
    g.set_defaults(func=cmd_generate)


def _add_report(sub) -> None:
    r = sub.add_parser(
        "report",
        help="assemble reports/ from the experiments",
        description="Run every experiment (or reuse their results) and write "
        "reports/index.md and one page per experiment.",
    )
    r.add_argument("--mode", choices=("reduced", "full"), default="full", help=MODE_HELP)
    add_out_dir(r, "reports", "report folder (default reports/)", old=("--out",))
    r.add_argument(
        "--from-existing",
        action="store_true",
        help="only rebuild the pages from the results already in --out-dir",
    )
    r.add_argument(
        "--only",
        action="append",
        choices=EXPERIMENT_NAMES,
        metavar="NAME",
        help="run only this experiment (repeatable; default all of them)",
    )
    r.add_argument("--tracking-uri", default=None, help=TRACKING_HELP)
    r.set_defaults(func=cmd_report)


def parse_runs(items: list[str]) -> dict[str, str]:
    """``["ROLE=ID", "ID"]`` -> ``{"ROLE": "ID", "*": "ID"}`` (a bare id stands for every role).

    A role given twice (or two bare ids) is a ConfigError naming ``--run``: which of the two
    runs the user meant cannot be told (the last one was kept silently). Empty roles and ids
    are refused by the experiment's own check of its roles.
    """
    from vaedmp.errors import ConfigError

    runs: dict[str, str] = {}
    for item in items:
        role, sep, rid = item.partition("=")
        role, rid = (role.strip(), rid.strip()) if sep else ("*", item.strip())
        if role in runs:
            first = runs[role] if role == "*" else f"{role}={runs[role]}"
            raise ConfigError("--run", item, f"each role once (it was given before as {first})")
        runs[role] = rid
    return runs


def cmd_experiment(args: argparse.Namespace) -> int:
    """Run one experiment and print what it measured and where it wrote."""
    from vaedmp.experiments import run_experiment

    res = run_experiment(
        args.name,
        mode=args.mode,
        runs=parse_runs(args.run),
        out_dir=args.out_dir,
        tracking_uri=args.tracking_uri,
        config=args.config,
    )
    print(f"{res.name} ({res.mode}, {res.elapsed_s:.0f} s): {res.measured}")
    print(f"written: {args.out_dir}/{res.name}/")
    return 0


def parse_switch(text: str) -> tuple[str, str, int, int]:
    """``"A:B@START-END"`` -> (A, B, START, END), else a ConfigError naming ``--switch``."""
    from vaedmp.errors import ConfigError

    m = SWITCH_RE.match(text.strip())
    if not m:
        raise ConfigError("--switch", text, "A:B@START-END, e.g. walking:jogging@20-38")
    return m["a"], m["b"], int(m["s"]), int(m["e"])


def parse_goal(text: str) -> list[float]:
    """``"v1,v2,..."`` -> the numbers, else a ConfigError naming ``--goal``."""
    from vaedmp.errors import ConfigError

    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError as exc:
        raise ConfigError(
            "--goal", text, "comma-separated numbers (radians, or metres for --goal-mode task)"
        ) from exc


def cmd_generate(args: argparse.Namespace) -> int:
    """Generate trajectories (new goal, switch or samples) from a run and export them."""
    from vaedmp import generalize as G

    path = G.check_export_path(args.output)  # before any work
    if args.rrd:
        from vaedmp.errors import check_output_file

        check_output_file(args.rrd, (".rrd",), "--rrd")
    switch = parse_switch(args.switch) if args.switch else None
    goal = parse_goal(args.goal) if args.goal is not None else None
    goal_mode = G.check_goal_mode(args.goal_mode)
    if goal is None and (goal_mode != "encode" or args.settle):
        from vaedmp.errors import ConfigError

        given = f"--goal-mode {goal_mode}" if goal_mode != "encode" else "--settle"
        raise ConfigError("--goal-mode/--settle", given, "--goal (they apply to it only)")
    if args.sample is not None and args.sample < 1:
        from vaedmp.errors import ConfigError

        raise ConfigError("--sample", args.sample, "a positive number of samples")
    from vaedmp.train.runs import load_run

    loaded = load_run(args.run, tracking_uri=args.tracking_uri)
    model, demos = loaded.model, loaded.demos
    if switch:
        a, b, s, e = switch
        out = G.generate_switch(
            model, demos, a, b, s, e, mode="goal_only" if args.goal_only else "blend"
        )
    elif goal is not None:
        options = G.GoalOptions(goal_mode=goal_mode, settle=args.settle)
        out = G.generate_goal(model, demos, goal, options, movement=args.movement)
    else:
        out = G.generate_samples(model, demos, args.sample, sigma=args.sigma, seed=args.seed)
    G.export_trajectories(
        path,
        out.times,
        out.x,
        out.joint_names,
        labels=out.labels,
        meta={**out.meta, **_run_meta(args.run, loaded.run_id)},
    )
    if args.rrd:
        _write_rrd(args.rrd, out, demos, model, loaded.run_id)
    v = out.violations
    extra = ""
    if out.meta.get("kind") == "goal":
        unit = " m (tool)" if out.meta["goal_mode"] == "task" else " (normalised joints)"
        res = max(out.meta["goal_residual"])
        extra = f"; goal mode {out.meta['goal_mode']}: decode(z_goal) {res:.3g}{unit} from the goal"
        if out.meta.get("settle"):
            st = out.meta["settle"]
            extra += f"; settled: {st['settled']} after {st['extra_steps']} extra step(s)"
    print(
        f"wrote {path}: {out.x.shape[0]} trajectories x {out.x.shape[1]} steps x "
        f"{out.x.shape[2]} joints (radians), dt = {demos.dt:.4g} s; "
        f"{v['steps']} step(s) outside the joint limits{extra}"
    )
    return 0


def _run_meta(given: str, run_id: str) -> dict[str, str]:
    """The run id a file records, and the model URI it was given as (``models:/NAME/1``)."""
    return {"run_id": run_id} if given == run_id else {"run_id": run_id, "model_uri": given}


def reference_indices(out) -> list[int]:
    """The demonstration each generated trajectory is compared with in the recording.

    That is the movement sent to the new goal, the switch's target B, or a sample's first source.
    """
    meta = out.meta
    m = out.x.shape[0]
    if meta.get("kind") == "switch":
        return [int(meta["demo_b"])] * m
    ref = meta.get("demo", 0)
    return [int(i) for i in ref] if isinstance(ref, list) else [int(ref)] * m


def _write_rrd(path: str, out, demos, model, run_id: str) -> None:
    """Record the generated trajectories against their reference demonstrations.

    The layout is the comparison recording's: poses, latent, joints, error.
    """
    from vaedmp.viz.compare import MethodTrack, write_recording

    idx = reference_indices(out)
    track = MethodTrack("generated", out.x, z=None if model.joint_space else out.z)
    ref = demos.subset(idx)
    n = out.x.shape[1]
    if n > ref.n_steps:  # a settled movement runs past T: the references hold their last frame
        from dataclasses import replace

        import numpy as np

        held = np.concatenate([ref.values, np.repeat(ref.values[:, -1:], n - ref.n_steps, 1)], 1)
        ref = replace(ref, values=held, extras={}, mean=ref.mean, scale=ref.scale)
    write_recording(
        path,
        ref,
        [track],
        metadata={"run_id": run_id, "labels": list(out.labels), **out.meta},
        application_id="vaedmp-generate",
        demo_ids=list(range(len(idx))),
        classes=demos.classes,
    )


def cmd_report(args: argparse.Namespace) -> int:
    """Build the report pages (running the experiments unless --from-existing)."""
    from vaedmp.report import build_report

    index = build_report(
        out_dir=args.out_dir,
        mode=args.mode,
        from_existing=args.from_existing,
        only=args.only,
        tracking_uri=args.tracking_uri,
    )
    print(f"report written: {index}", file=sys.stdout)
    return 0
