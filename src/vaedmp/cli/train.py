"""``vaedmp fit | validate | test | predict | quickstart``: a light argparse front-end.

Nothing heavy is imported at module level: ``vaedmp fit --help`` answers without importing torch, Lightning
or MLflow (they load inside the command functions). Dotted options ``--section.key value`` (or
``--section.key=value``) are collected generically into config overrides, e.g.
``vaedmp fit -c configs/humanoid_5d.yaml --model.latent_dim 3 --trainer.max_epochs 50``.
"""

from __future__ import annotations

import argparse
import sys

from vaedmp.cli.flags import add_out_dir, add_run

SECTIONS = ("model", "data", "trainer", "tracking", "name", "seed")
#: vaedmp.models.factory.FAMILIES, repeated so that `fit --help` imports no torch (a test compares)
MODEL_FAMILIES = (
    "vae_dmp",
    "vae_dmp_single",
    "ae_dmp",
    "ae_dmp_twin",
    "vae",
    "joint_dmp",
    "vae_dmp_rhythmic",
    "joint_dmp_rhythmic",
    "promp",
)

DOTTED_HELP = """\
config overrides:
  --SECTION.KEY VALUE    set a config key (VALUE parsed as YAML), e.g. --model.latent_dim 3,
                         --data.source path/to/demos.npz, --trainer.max_epochs 20,
                         --data.options.classes "[walking, kicking]"; sections: model, data,
                         trainer, tracking (and --name NAME, --seed N)
"""

FIT_EPILOG = (
    DOTTED_HELP
    + """
model keys:
  --help-model [FAMILY]  every key of each family (type, default, meaning);
                         --print_config shows a config with all of them resolved
"""
)


class DottedArgumentParser(argparse.ArgumentParser):
    """An ArgumentParser that collects ``--section.key value`` options instead of rejecting them.

    They land in ``args.overrides`` as a list of ``"section.key=value"`` strings.
    """

    def parse_known_args(self, args=None, namespace=None):  # type: ignore[override]
        """Parse ``args`` with the dotted options taken out first (see :func:`split_dotted`)."""
        args = list(sys.argv[1:] if args is None else args)
        rest, overrides = split_dotted(args)
        ns, extra = super().parse_known_args(rest, namespace)
        ns.overrides = list(getattr(ns, "overrides", None) or []) + overrides
        return ns, extra


def split_dotted(args: list[str]) -> tuple[list[str], list[str]]:
    """(["-c", "x.yaml", "--model.latent_dim", "3"]) -> (["-c", "x.yaml"], ["model.latent_dim=3"])."""
    rest: list[str] = []
    overrides: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--":
            rest.extend(args[i:])
            break
        key = a[2:].partition("=")[0] if a.startswith("--") else ""
        section = key.split(".")[0]
        dotted = "." in key and section in SECTIONS
        plain = key in ("name", "seed")
        if dotted or plain:
            if "=" in a:
                overrides.append(a[2:])
            elif i + 1 < len(args):
                overrides.append(f"{key}={args[i + 1]}")
                i += 1
            else:
                overrides.append(f"{key}=")
            i += 1
            continue
        rest.append(a)
        i += 1
    return rest, overrides


def _add(subparsers, name: str, **kwargs) -> argparse.ArgumentParser:
    p = subparsers.add_parser(name, formatter_class=argparse.RawDescriptionHelpFormatter, **kwargs)
    p.__class__ = DottedArgumentParser  # collect --section.key options (see split_dotted)
    return p


def _register_fit(subparsers) -> None:
    """Add ``vaedmp fit``."""
    p = _add(
        subparsers,
        "fit",
        help="train a model from a YAML config (tracked in MLflow)",
        description="Train a model from a YAML config; every run is tracked in MLflow.",
        epilog=FIT_EPILOG,
    )
    p.add_argument(
        "-c",
        "--config",
        action="append",
        metavar="FILE.yaml",
        help="YAML config (configs/*.yaml); repeat it to merge several in order, the later "
        "winning key by key; not needed with --resume",
    )
    p.add_argument(
        "--help-model",
        nargs="?",
        const="all",
        metavar="FAMILY",
        help="list the model keys of every family (or of FAMILY: "
        + ", ".join(MODEL_FAMILIES)
        + ") with type, default and meaning, and exit",
    )
    p.add_argument(
        "--tracking-uri",
        help="MLflow tracking URI (default: the config's tracking.uri, else "
        "$MLFLOW_TRACKING_URI, else sqlite:///./mlflow.db)",
    )
    p.add_argument("--resume", metavar="RUN_ID", help="continue this MLflow run from last.ckpt")
    p.add_argument(
        "--from-trial",
        metavar="STUDY[:N]",
        help="retrain the config of trial N of an Optuna study (default: its best trial)",
    )
    p.add_argument(
        "--storage",
        help="Optuna storage URL of --from-trial's study (default: sqlite:///optuna.db)",
    )
    p.add_argument(
        "--print_config",
        "--print-config",
        action="store_true",
        help="check the config and print it as YAML with every key (the family's model keys"
        " with their defaults), then exit",
    )
    p.add_argument("--no-record", action="store_true", help="do not log a Rerun recording")
    add_out_dir(p, "outputs", "checkpoints go to DIR/checkpoints/RUN_ID (default outputs)")
    p.add_argument("--run-name", help="MLflow run name")
    p.add_argument(
        "--register",
        metavar="NAME",
        help="register the run's MLflow Model as a new version of NAME (then --run "
        "models:/NAME/VERSION loads it)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress output")
    p.set_defaults(func=cmd_fit)


def register(subparsers) -> None:
    """Add fit, validate, test, predict and quickstart to the ``vaedmp`` command."""
    _register_fit(subparsers)
    for name, what in (("validate", "the validation split"), ("test", "all demonstrations")):
        q = _add(
            subparsers,
            name,
            help=f"evaluate a trained run on {what}",
            description=f"Evaluate a trained run on {what} of its data (or of --data.source"
            f" ...); prints the table and logs the metrics to that run as {name}/... (apart "
            "from the training's per-epoch val/... curves).",
            epilog=DOTTED_HELP,
        )
        add_run(q)
        q.add_argument("--tracking-uri", help="MLflow tracking URI")
        q.add_argument("--no-log", action="store_true", help="print only, log nothing to MLflow")
        q.set_defaults(func=cmd_evaluate, stage=name)

    q = _add(
        subparsers,
        "predict",
        help="write a trained run's generated trajectories (.npz)",
        description="Generate (eps = 0) or reconstruct every demonstration of a run's data "
        "and write the trajectories in original units (radians) with time stamps.",
        epilog=DOTTED_HELP,
    )
    add_run(q)
    q.add_argument(
        "-o", "--output", required=True, metavar="FILE.npz", help="the trajectories to write"
    )
    q.add_argument("--tracking-uri", help="MLflow tracking URI")
    q.add_argument(
        "--mode",
        choices=("generate", "reconstruct"),
        default="generate",
        help="generate: the whole movement rolled out from each encoded start (eps = 0); "
        "reconstruct: each demonstration encoded and decoded (default generate)",
    )
    q.add_argument(
        "--split",
        choices=("all", "train", "val"),
        default="all",
        help="which demonstrations of the run's data split (default all)",
    )
    q.set_defaults(func=cmd_predict)

    q = subparsers.add_parser(
        "quickstart",
        help="train VAE-DMP, the AE-DMP twin, a joint DMP and a ProMP on the humanoid clips",
        description="Train VAE-DMP and the AE-DMP twin (VAE-DMP without its noise) to "
        "convergence, fit the joint-space DMP and the ProMP, all on the embedded DeepMimic "
        "humanoid clips; print their errors per movement type, log everything to MLflow "
        "(experiment 'quickstart') and write a Rerun recording.",
    )
    q.add_argument(
        "--epochs",
        type=int,
        default=None,
        help="epoch cap of the two networks (each stops once converged)",
    )
    q.add_argument(
        "--tracking-uri", help="MLflow tracking URI (default: sqlite:///OUT_DIR/mlflow.db)"
    )
    add_out_dir(
        q,
        "quickstart_out",
        "output folder: MLflow store, checkpoints, recording (default quickstart_out)",
        old=("--out",),
    )
    q.add_argument(
        "--workers",
        type=int,
        default=None,
        help="processes for the two networks (default: VAEDMP_WORKERS or min(2, cores); "
        "1: one after another in this process)",
    )
    q.add_argument("--quiet", action="store_true", help="no per-epoch lines")
    q.set_defaults(func=cmd_quickstart)


# ---------------------------------------------------------------------------------- commands
def cmd_fit(args: argparse.Namespace) -> int:
    """Train from a config, a sweep trial or a run to resume; print the tables and the run."""
    from vaedmp.errors import VaedmpError
    from vaedmp.train.config import load_config

    if args.help_model:
        from vaedmp.train.config import model_help

        print(model_help(args.help_model), end="")
        return 0
    overrides = list(args.overrides)
    if args.no_record:
        overrides.append("tracking.record=false")
    if args.from_trial:
        from vaedmp.sweep.status import parse_trial_ref, trial_config

        study, number = parse_trial_ref(args.from_trial)
        cfg = load_config(trial_config(args.storage, study, number), overrides)
    elif args.config:
        cfg = load_config(args.config, overrides)
    elif args.resume:
        from vaedmp.train.runs import run_config

        cfg = load_config(run_config(args.resume, args.tracking_uri), overrides)
    else:
        raise VaedmpError(
            "give a config file (-c configs/<name>.yaml), --from-trial STUDY[:N] or --resume RUN_ID"
        )
    from vaedmp.train.config import check_model_values

    check_model_values(cfg)  # the model's own checks, before anything is built or written
    if args.print_config:
        from vaedmp.train.config import resolved_yaml

        print(resolved_yaml(cfg), end="")
        return 0
    from vaedmp.train.api import train
    from vaedmp.train.evaluate import results_table

    if args.register is not None:
        if not cfg.tracking.enabled:
            raise VaedmpError("--register needs MLflow tracking (tracking.enabled is false)")
        from vaedmp.train.mlflow_model import check_model_name

        check_model_name(args.register)  # MLflow would refuse it after the training
    res = train(
        cfg,
        tracking_uri=args.tracking_uri,
        resume=args.resume,
        run_name=args.run_name,
        progress=not args.quiet,
        out_dir=args.out_dir,
    )
    for prefix in ("train", "val"):
        if f"{prefix}/recon_mse" in res.metrics:
            print(results_table({cfg.family: res.metrics}, res.demos.classes, prefix=prefix))
    print(
        f"run {res.run_id} (experiment {cfg.tracking.experiment or cfg.name}) in {res.tracking_uri}"
    )
    print(f"checkpoint {res.checkpoint_path}")
    if args.register is not None:
        from vaedmp.train.mlflow_model import register

        version = register(res.tracking_uri, res.model_id, args.register)
        name = args.register
        print(f"registered model {name} version {version} (models:/{name}/{version})")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    """Evaluate a run on its validation split or all demonstrations; log the metrics."""
    from vaedmp.errors import VaedmpError
    from vaedmp.train import tracking
    from vaedmp.train.config import parse_override
    from vaedmp.train.evaluate import evaluate, results_table
    from vaedmp.train.runs import load_run

    run = load_run(args.run, args.tracking_uri)
    data_over = _data_overrides(args.overrides, parse_override)
    dm = run.datamodule(data_over)
    steps = None
    if args.stage == "validate":
        demos, prefix, steps = dm.demos_val, "val", dm.eval_steps("val")
        if demos is None:
            raise VaedmpError(_no_validation_reason(dm))
    else:
        demos, prefix = dm.demos, "test"
    metrics = evaluate(run.model, demos, prefix, steps)
    print(results_table({run.config.family: metrics}, demos.classes, prefix=prefix))
    if not args.no_log:
        # validate/* and test/*, apart from the training's per-epoch val/* curves
        logged = {f"{args.stage}/{k.split('/', 1)[1]}": v for k, v in metrics.items()}
        cl = tracking.client(run.tracking_uri)
        tracking.log_metrics(cl, run.run_id, logged, step=0)
        print(f"logged {len(logged)} metrics ({args.stage}/...) to run {run.run_id}")
    return 0


def _no_validation_reason(dm) -> str:
    """Why a run's data module has no validation demonstrations, for the one-line error.

    ``val_fraction: 0`` is one reason; a split by demonstration where every movement type has
    one demonstration (each kept for training) is the other, whatever ``val_fraction`` says.
    """
    if dm.split != "leave_one_out" and dm.val_fraction == 0:
        return "this data split has no validation demonstrations (val_fraction 0)"
    return (
        f"this data split has no validation demonstrations: every movement type of "
        f"{dm.demos.name} has one demonstration, which the {dm.split!r} split keeps for "
        "training; label the demonstrations by movement type (data option labels) or use "
        "split: time"
    )


def _data_overrides(overrides: list[str], parse) -> list[str]:
    """The overrides, each a ``data.*`` key (only the data can change for a trained run)."""
    from vaedmp.errors import ConfigError

    for item in overrides:
        parts, value = parse(item)
        if parts[0] != "data":
            raise ConfigError(
                ".".join(parts), value, "a data.* key (only the data can change here)"
            )
    return list(overrides)


def cmd_predict(args: argparse.Namespace) -> int:
    """Write a run's generated or reconstructed trajectories (radians) to an .npz file."""
    import numpy as np

    from vaedmp.data.demos import atomic_write_bytes
    from vaedmp.generalize.export import check_output_path
    from vaedmp.train.config import parse_override
    from vaedmp.train.runs import load_run

    path = check_output_path(args.output, (".npz",))  # before any work
    run = load_run(args.run, args.tracking_uri)
    dm = run.datamodule(_data_overrides(args.overrides, parse_override))
    demos = {"all": dm.demos, "train": dm.demos_train, "val": dm.demos_val}[args.split]
    if demos is None:
        from vaedmp.errors import VaedmpError

        raise VaedmpError(_no_validation_reason(dm))
    x, z = _trajectories(run.model, demos, args.mode)
    import io

    buf = io.BytesIO()
    np.savez(
        buf,
        x=x,  # (N, T, D) radians
        z=z,  # (N, T, Z)
        t=demos.times,  # (T,) seconds
        ground_truth=demos.values,
        joint_names=np.array(demos.joint_names),
        labels=np.array(demos.labels),
        sources=np.array(demos.sources),
        mode=np.array(args.mode),
        run_id=np.array(run.run_id),
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(path, buf.getvalue())
    print(
        f"wrote {path}: {demos.n_demos} trajectories x {demos.n_steps} steps x {demos.n_dims} "
        f"joints ({args.mode}, radians)"
    )
    return 0


def _trajectories(model, demos, mode: str) -> tuple:
    """(x in radians, z) of ``mode`` "generate" or "reconstruct" on ``demos``.

    z is the latent trajectory of the generated movement, or the encoding of the demonstrations
    for "reconstruct"; for the joint-space DMP (z = x) the normalised joint trajectory.
    """
    from vaedmp.models.base import predict

    if mode == "generate" and not model.has_dynamics:
        raise model._no_dynamics()
    pred = predict(model, demos)
    if mode == "generate":
        x, z = pred.gen, pred.z
        if model.joint_space:
            z = demos.to_normalised(x)
    else:
        x, z = pred.recon, pred.z_demo if model.has_dynamics else pred.z
        if model.joint_space:
            z = demos.normalised()
    return x, z


def cmd_quickstart(args: argparse.Namespace) -> int:
    """Train the four quickstart methods and print their comparison."""
    from vaedmp.train.quickstart import quickstart

    result = quickstart(
        epochs=args.epochs,
        tracking_uri=args.tracking_uri,
        out=args.out_dir,
        progress=not args.quiet,
        workers=args.workers,
    )
    print(result.report)
    return 0
