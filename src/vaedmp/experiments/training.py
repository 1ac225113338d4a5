"""The runs an experiment trains: run configs per mode, training or reusing runs, worker processes.

Every model an experiment uses comes from :func:`train_all` (or :func:`train_or_load` for one):
an ordinary :func:`vaedmp.train.api.train` run in the MLflow experiment ``experiment-<name>``,
or the run that ``runs`` gives for its role. The run configs are built by :func:`run_config`
from the sizes of the mode, the ``-c`` config and the experiment's design; configs that two
experiments share (see ``vaedmp.report.SHARED_RUNS``) come from the same function here.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.experiments.common import check_mode
from vaedmp.progress import Progress
from vaedmp.train import parallel
from vaedmp.train.parallel import Job

logger = logging.getLogger("vaedmp.experiments")

#: the trainer settings per mode (reduced: seconds; full: the settings that train well on the
#: embedded clips, as in configs/humanoid_5d.yaml): full mode trains to convergence by the
#: plateau criterion (relative change of the training loss between two 10-epoch windows below
#: 1e-3, see vaedmp.train.callbacks.PlateauStopping), with max_epochs as the cap that keeps the
#: report within its time budget on 2 cores; every page says how many runs converged
TRAINER = {
    "reduced": {"max_epochs": 2, "anneal_epochs": 1, "check_val_every_n_epoch": 100},
    "full": {
        "max_epochs": 300,
        "lr": 2e-3,
        "anneal_epochs": 30,
        "check_val_every_n_epoch": 1000,
        "plateau_tol": 1e-3,
        "plateau_patience": 10,
    },
}
#: the epoch cap of the models trained on one movement type (the single-movement-type rows of
#: Fig. 4, the rhythmic walking models): their small data sets give a few optimiser steps an
#: epoch (3-8, against 31 for all movement types at once). Measured on 2026-12-24: at the
#: common cap of 300, 13 of the learning experiment's 30 single-movement runs stopped at it
#: with their training loss still falling by 1-5 % per window; the 10 of them trained on alone
#: with a higher cap all converged, at epochs 238-896. An epoch of theirs takes 0.03-0.07 s on
#: one core, so the higher cap costs little.
ONE_TYPE_TRAINER: dict[str, dict[str, Any]] = {"reduced": {}, "full": {"max_epochs": 1000}}
#: model sizes per mode for the humanoid (paper: 200 hidden units, h = 10, K = 50, 70 steps)
HUMANOID_MODEL = {
    "reduced": {"hidden": 16, "hidden2": 8, "h": 2, "n_basis": 6, "g_hidden": 8},
    "full": {"hidden": 200, "h": 10, "n_basis": 50},
}
HUMANOID_DATA = {
    "reduced": {"n_steps": 20, "l_sub": 5, "stride": 3, "batch_size": 64},
    "full": {"n_steps": 70, "l_sub": 10, "stride": 1, "batch_size": 64},
}
#: DeepMimic options per mode: reduced mode uses the three movement types in few clips
HUMANOID_OPTIONS = {
    "reduced": {"windows": 1, "classes": ["walking", "jogging", "kicking"]},
    "full": {"windows": 3},
}
#: keys an experiment fixes whatever the -c config says (the experiment's design)
FIXED_KEYS = ("family", "latent_dim", "goal_scaling")


def _family_keys(family: str) -> set[str]:
    from vaedmp.models.factory import config_keys

    return set(config_keys(family))


def _check_base_model_keys(base_model: Mapping[str, Any]) -> None:
    """Refuse a ``-c`` model key that no family takes (a typo such as ``hiden``).

    Keys of other families are dropped per trained family (:func:`_model_section`: one ``-c``
    serves every model); a key of none would be dropped from all of them, silently.
    """
    from vaedmp.models.factory import FAMILIES

    known = {"family"}.union(*(_family_keys(f) for f in FAMILIES))
    for key, value in base_model.items():
        if key not in known:
            raise ConfigError(
                f"model.{key}", value, f"a model key of some family: {', '.join(sorted(known))}"
            )


def _model_section(
    mode: str, family: str, base: Mapping[str, Any], model: Mapping[str, Any] | None
) -> dict[str, Any]:
    """The model section: the mode's sizes, then ``base``'s, then the design; foreign keys dropped."""
    keys = _family_keys(family)
    _check_base_model_keys(base.get("model") or {})
    m: dict[str, Any] = dict(HUMANOID_MODEL[mode])
    m.update({k: v for k, v in (base.get("model") or {}).items() if k not in FIXED_KEYS})
    m.update(model or {})
    if family in ("vae_dmp", "vae_dmp_single") and "noise_hidden" not in m and "hidden" in m:
        m["noise_hidden"] = m["hidden"]
    return {"family": family, **{k: v for k, v in m.items() if k in keys}}


def _keep_base_source(
    d: dict[str, Any], mode: str, base: Mapping[str, Any], design: Mapping[str, Any]
) -> None:
    """Where ``-c`` names its own humanoid data (e.g. configs/cmu_paper.yaml), keep it in ``d``.

    The design's data is the DeepMimic set (:func:`humanoid_data`): its DeepMimic options (the
    mode's windows and default classes) do not apply to another source; a movement-type
    selection the experiment asked for (``classes``, e.g. one type for a single model) does.
    """
    src = base.get("source")
    if src in (None, "deepmimic") or design.get("source") != "deepmimic":
        return
    opts = dict(base.get("options") or {})
    classes = (design.get("options") or {}).get("classes")
    if classes is not None and list(classes) != HUMANOID_OPTIONS[mode].get("classes"):
        opts["classes"] = list(classes)
    d["source"], d["options"] = src, opts


def run_config(
    name: str,
    mode: str,
    *,
    family: str = "vae_dmp",
    model: Mapping[str, Any] | None = None,
    data: Mapping[str, Any] | None = None,
    trainer: Mapping[str, Any] | None = None,
    seed: int = 0,
    base: str | Path | Mapping[str, Any] | None = None,
    tracking_uri: str | None = None,
    trainer_defaults: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """A run configuration dict for :func:`vaedmp.train.api.train`.

    Layers, later wins: the mode's defaults (:data:`HUMANOID_MODEL`, :data:`HUMANOID_DATA`,
    :data:`TRAINER`, then ``trainer_defaults``: an experiment's own trainer defaults for some
    of its models, such as a higher epoch cap); then ``base`` (a YAML path or a dict: the
    ``-c`` option), which applies to *every* model the experiment trains (model sizes, data
    and trainer sections; model keys the family does not take are dropped, e.g. ``h`` for the
    plain VAE); then the experiment's own design (``model``/``data``/``trainer``: family,
    latent size, movement types, seed). A ``base`` with a data source of its own keeps it and
    its options; the design's movement types then select from its labels
    (:func:`_keep_base_source`). Tracking is always the experiment's (``experiment-<name>``,
    no per-run recording).
    """
    from vaedmp.train.config import load_config

    check_mode(mode)
    b: dict[str, Any] = {}
    if base is not None:
        b = load_config(base, check_model_keys=False).to_dict()
    d = dict(HUMANOID_DATA[mode])
    d.update(b.get("data") or {})
    d.update(data or {})
    _keep_base_source(d, mode, b.get("data") or {}, data or {})
    d["seed"] = int(seed)
    t = dict(TRAINER[mode])
    t.update(trainer_defaults or {})
    t.update(b.get("trainer") or {})
    if family in ("joint_dmp", "promp"):  # closed form: no clipping without an optimiser
        t.update(grad_clip=None, max_epochs=1, anneal_epochs=0)
    t.update(trainer or {})
    return {
        "name": f"experiment-{name}",
        "seed": int(seed),
        "model": _model_section(mode, family, b, model),
        "data": d,
        "trainer": t,
        "tracking": {
            "uri": tracking_uri,
            "experiment": f"experiment-{name}",
            "record": False,
            "log_checkpoint": False,
        },
    }


def humanoid_data(mode: str, classes: Sequence[str] | None = None, **extra: Any) -> dict:
    """The data section of a DeepMimic experiment: all frames train (val_fraction 0)."""
    opts = dict(HUMANOID_OPTIONS[mode])
    if classes is not None:
        opts["classes"] = list(classes)
    return {"source": "deepmimic", "val_fraction": 0.0, "options": opts, **extra}


def humanoid_config(
    name: str,
    mode: str,
    latent_dim: int,
    *,
    family: str = "vae_dmp",
    seed: int = 0,
    config: Any = None,
    tracking_uri: str | None = None,
    model: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The run config of a model on every humanoid movement type at ``latent_dim``.

    The one config behind the runs that experiments share in a report run: the learning
    experiment's VAE-DMP 2D/3D/5D, the latent experiment's VAE-DMP and VAE, the models that
    smoothness and postures analyse and the ablations' baseline and latent rows. ``model``
    overrides more model settings (an ablation of one of them).
    """
    return run_config(
        name,
        mode,
        family=family,
        model={"latent_dim": latent_dim, **(model or {})},
        data=humanoid_data(mode),
        seed=seed,
        base=config,
        tracking_uri=tracking_uri,
    )


def joint_dmp_for(demos: Any, cfg: Mapping[str, Any], **kwargs: Any):
    """The joint-space DMP baseline fitted in closed form (eq. 4-5) to all of ``demos``.

    Args:
        demos: the demonstrations to fit.
        cfg: a run config; its ``model.n_basis`` is the basis size (the same K as the latent DMP).
        **kwargs: further options of the joint DMP (e.g. ``goal_scaling``).

    Returns:
        The fitted :class:`~vaedmp.models.joint_dmp.JointDMP` in eval mode.
    """
    from vaedmp.models.base import model_input
    from vaedmp.models.factory import build_model

    n_basis = int(cfg["model"].get("n_basis", HUMANOID_MODEL["full"]["n_basis"]))
    dmp = build_model(
        "joint_dmp", n_dims=demos.n_dims, n_steps=demos.n_steps, n_basis=n_basis, **kwargs
    )
    dmp.fit_closed_form(model_input(dmp, demos.normalised()))
    dmp.eval()
    return dmp


def promp_for(demos: Any, cfg: Mapping[str, Any], *, per_type: bool = True, **kwargs: Any):
    """The ProMP baseline fitted in closed form to all of ``demos``: one ProMP per type.

    Args:
        demos: the demonstrations to fit.
        cfg: a run config; its ``model.n_basis`` is the basis size (the joint DMP's K).
        per_type: one ProMP per movement type (``demos.labels``); False: one ProMP for all (a
            data set whose labels name single demonstrations, such as the KR5 lines).
        **kwargs: further options of the ProMP (``cov_reg``, ``blend``, ...).

    Returns:
        The fitted :class:`~vaedmp.models.promp.ProMP` in eval mode.
    """
    from vaedmp.models.base import model_input
    from vaedmp.models.factory import build_model

    n_basis = int(cfg["model"].get("n_basis", HUMANOID_MODEL["full"]["n_basis"]))
    promp = build_model(
        "promp", n_dims=demos.n_dims, n_steps=demos.n_steps, n_basis=n_basis, **kwargs
    )
    labels = list(demos.labels) if per_type else None
    promp.fit_closed_form(model_input(promp, demos.normalised()), labels)
    promp.eval()
    return promp


@dataclass
class Trained:
    """A model ready for evaluation: the model, its (training) demonstrations and the run id."""

    model: Any
    demos: Any
    run_id: str
    config: Any = None
    convergence: dict[str, Any] = field(default_factory=dict)


def pick_run(runs: Mapping[str, str] | None, role: str) -> str | None:
    """The run id given for ``role`` (or under ``"*"`` for every role)."""
    if not runs:
        return None
    return runs.get(role) or runs.get("*")


def reused_run_config(run_id: str, tracking_uri: str | None = None) -> Any:
    """The :class:`~vaedmp.train.config.RunConfig` that the run ``run_id`` was trained with.

    Read from the run's logged config alone (no model is loaded), so that :func:`check_runs`
    can refuse a run before anything trains. ``run_id`` may be a model URI
    (``models:/NAME/1``), as everywhere a run is taken.

    Raises:
        VaedmpError: no such store (none is created), run, model or logged config (named).
    """
    import tempfile

    from vaedmp.train import tracking
    from vaedmp.train.artifact import CONFIG_ARTIFACT
    from vaedmp.train.config import load_config

    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri, create=False)
    if run_id.startswith("models:/"):
        from vaedmp.train.mlflow_model import resolve_model_uri

        run_id, _ = resolve_model_uri(cl, run_id)
    tracking.get_run(cl, run_id)
    with tempfile.TemporaryDirectory(prefix="vaedmp-reuse-") as tmp:
        path = tracking.download(run_id, CONFIG_ARTIFACT, uri, tmp)
        return load_config(path, check_model_keys=False)


def _source_key(source: Any) -> str:
    """A data source in a form two configs can be compared by: a named source, or a real path."""
    text = str(source)
    path = Path(text).expanduser()
    return str(path.resolve()) if path.exists() else text


def _design_text(family: str, latent_dim: Any, source: Any) -> str:
    """``a vae_dmp run with latent_dim 2 on deepmimic``: what a role needs, or what a run is."""
    dim = "" if latent_dim is None else f" with latent_dim {latent_dim}"
    return f"a {family} run{dim} on {source}"


def check_runs(
    runs: Mapping[str, str] | None,
    configs: Mapping[str, Mapping[str, Any]],
    tracking_uri: str | None = None,
) -> None:
    """Refuse, before anything trains, a ``--run`` that the experiment cannot use.

    Every entry of ``runs`` needs a role and a run id (neither empty); a role must be one of
    ``configs`` ({role: run config} of the experiment in this mode), or ``"*"`` for every
    role. Each run given for a role must exist in the tracking store and have the role's
    design: its family, its latent size and its data source; and no run may stand for two
    roles (a bare id for the seeds of one model would analyse one run as all of them).
    Without this check a mistyped role was silently ignored (and its model trained), and a
    run of another family or data set was analysed as if it were the role's (or failed with a
    traceback after the other roles had trained).

    Raises:
        ConfigError: naming ``--run``, the ``ROLE=ID`` and what was expected.
        VaedmpError: no such store or run (named, one line).
    """
    if not runs:
        return
    for role, rid in runs.items():
        given = rid if role == "*" else f"{role}={rid}"
        if not role or not rid:
            raise ConfigError("--run", given, "ROLE=RUN_ID or one RUN_ID, neither empty")
        if role != "*" and role not in configs:
            raise ConfigError(
                "--run", given, f"a role of this experiment in this mode: {', '.join(configs)}"
            )
    roles_of: dict[str, list[str]] = {}
    for role in configs:
        rid = pick_run(runs, role)
        if rid:
            roles_of.setdefault(rid, []).append(role)
    for rid, roles in roles_of.items():
        if len(roles) > 1:  # e.g. the seeds of one model: each would be analysed as this run
            raise ConfigError(
                "--run",
                rid,
                f"a run of its own for each role: {', '.join(roles)} would all be this one "
                "(give ROLE=RUN_ID for the roles to reuse; the others train)",
            )
    found: dict[str, Any] = {}
    for role, cfg in configs.items():
        rid = pick_run(runs, role)
        if not rid:
            continue
        if rid not in found:
            found[rid] = reused_run_config(rid, tracking_uri)
        run_cfg = found[rid]
        want = (cfg["model"]["family"], cfg["model"].get("latent_dim"), cfg["data"]["source"])
        got = (run_cfg.family, run_cfg.model.get("latent_dim"), run_cfg.data.source)
        if want[:2] != got[:2] or _source_key(want[2]) != _source_key(got[2]):
            raise ConfigError(
                "--run",
                f"{role}={rid}",
                f"{_design_text(*want)} for role {role}; that run is {_design_text(*got)}",
            )


def train_or_load(
    config: Mapping[str, Any],
    role: str,
    *,
    runs: Mapping[str, str] | None = None,
    tracking_uri: str | None = None,
    out_dir: str | Path = "outputs",
    progress: Progress | None = None,
) -> Trained:
    """Train the model of ``role``, or load the run that ``runs`` gives for it instead.

    The run is named ``role`` and tagged ``vaedmp.role`` in MLflow. A trained run is counted
    on ``progress`` (default: a reporter of its own, ``training runs 1/1``).
    """
    run_id = pick_run(runs, role)
    if run_id:
        return load_trained(run_id, tracking_uri)
    progress = progress or Progress(1, "training runs")
    t0 = time.perf_counter()
    res = parallel.train_job(config, role, tracking_uri, out_dir)
    progress.step(_done_text(role, res.convergence, time.perf_counter() - t0))
    res.model.eval()
    return Trained(res.model, res.demos, res.run_id, res.config, res.convergence)


def load_trained(run_id: str, tracking_uri: str | None = None) -> Trained:
    """A finished run read back from MLflow as a :class:`Trained` (eval mode)."""
    from vaedmp.train.runs import load_run

    loaded = load_run(run_id, tracking_uri=tracking_uri)
    loaded.model.eval()
    return Trained(loaded.model, loaded.demos, loaded.run_id, loaded.config, loaded.convergence)


def ensembles_enabled() -> bool:
    """Whether :func:`train_all` trains runs that differ only in their seed as one ensemble.

    On unless ``VAEDMP_ENSEMBLES=0``. On 2 CPU cores, 3 seeds of humanoid_5d as one batched
    model took about as long as one after another with one thread (2.71x one seed against
    2.82x) and 2.28x one seed with two threads (``benchmarks/bench_ensemble.py``); the learning
    experiment, whose two worker processes already keep both cores busy, ran 1.04-1.09x as fast
    as without ensembles (``benchmarks/bench_learning.py``; benchmarks/README.md has the runs).
    The committed reports were made with ensembles on.
    """
    env = os.environ.get("VAEDMP_ENSEMBLES", "1")
    if env not in ("0", "1"):
        raise ConfigError("VAEDMP_ENSEMBLES", env, "0 or 1")
    return env == "1"


def ensemble_units(todo: Sequence[Job]) -> list[list[Job]]:
    """The jobs grouped into what trains together: runs of one shape (seeds) form one unit.

    Jobs whose configs differ only in the keys an ensemble allows
    (:data:`vaedmp.train.ensemble.FREE_KEYS`: seed, learning rate, annealing, ...) are one
    unit, trained as one batched model; every other job is a unit of its own. Units keep the
    order of their first job.
    """
    from vaedmp.train.ensemble import shape_key, unsupported

    units: dict[str, list[Job]] = {}
    for i, (cfg, role) in enumerate(todo):
        solo = not ensembles_enabled() or unsupported(cfg) is not None
        key = f"solo-{i}" if solo else shape_key(cfg)
        units.setdefault(key, []).append((cfg, role))
    return list(units.values())


def _done_text(role: str, convergence: dict[str, Any], wall: float) -> str:
    """What a finished run reports: ``<role>: 12 epochs, converged (30 s)``."""
    word = {True: "converged", False: "not converged (epoch cap)", None: "fixed epochs"}
    state = word[convergence.get("converged")]
    return f"{role}: {convergence.get('epochs', 0)} epochs, {state} ({wall:.0f} s)"


def train_all(
    jobs: Sequence[tuple[Mapping[str, Any], str]],
    *,
    runs: Mapping[str, str] | None = None,
    tracking_uri: str | None = None,
    workers: int | None = None,
    out_dir: str | Path = "outputs",
) -> dict[str, Trained]:
    """Train (or load) the run of every ``(config, role)`` job; returns {role: Trained}.

    Roles that ``runs`` names are loaded. The others are trained in ``workers`` processes
    (:func:`vaedmp.train.parallel.default_workers`; one torch thread each), in the order given
    (put the longest first), each one an ordinary :func:`vaedmp.train.api.train` run, then read
    back from MLflow; runs that differ only in their seed (:func:`ensemble_units`) train
    together as one batched ensemble (:func:`vaedmp.train.ensemble.train_ensemble`: every
    member its own run, the numbers of training it alone), unless ``VAEDMP_ENSEMBLES=0``. The
    tracking store and the experiments are created first (:func:`vaedmp.train.parallel.
    prepare_store`), so that the workers never race to create them.
    Each finished run is a step of a :class:`vaedmp.progress.Progress` (``training runs k/n
    <role>: ...; elapsed ..., remaining ...``: a bar on a terminal, else a line on the
    ``vaedmp.progress`` logger).
    """
    from vaedmp.train import tracking

    roles = [role for _, role in jobs]
    if len(set(roles)) != len(roles):
        raise VaedmpError("train_all: every job needs its own role")
    todo = [(dict(cfg), role) for cfg, role in jobs if not pick_run(runs, role)]
    units = ensemble_units(todo)
    n = parallel.default_workers() if workers is None else int(workers)
    progress = Progress(len(todo), "training runs")
    if n <= 1 or len(units) <= 1:
        trained: dict[str, Trained] = {}
        for unit in units:
            for role, res, wall in parallel.train_unit(unit, tracking_uri, out_dir):
                progress.step(_done_text(role, res.convergence, wall))
                res.model.eval()
                trained[role] = Trained(
                    res.model, res.demos, res.run_id, res.config, res.convergence
                )
        return {
            role: trained[role]
            if role in trained
            else train_or_load(cfg, role, runs=runs, tracking_uri=tracking_uri, out_dir=out_dir)
            for cfg, role in jobs
        }
    uri = tracking.resolve_uri(tracking_uri)
    parallel.prepare_store(
        uri, [str(cfg["tracking"].get("experiment") or cfg["name"]) for cfg, _ in todo]
    )
    done = parallel.train_in_processes(
        units,
        n,
        uri,
        out_dir,
        on_done=lambda f: progress.step(_done_text(f.role, f.convergence, f.wall)),
    )
    out: dict[str, Trained] = {}
    for _, role in jobs:
        rid = done[role].run_id if role in done else pick_run(runs, role)
        assert rid is not None
        out[role] = load_trained(rid, uri)
    return out


def humanoid_vae_dmp_2d(
    name: str,
    mode: str,
    *,
    runs: Mapping[str, str] | None = None,
    config: Any = None,
    tracking_uri: str | None = None,
) -> Trained:
    """The 2D VAE-DMP on every humanoid movement type (Fig. 5, 8, 9).

    Trained for experiment ``name``, or loaded from the run that ``runs`` gives for the role
    ``vae_dmp_2d``.
    """
    cfg = humanoid_config(name, mode, 2, config=config, tracking_uri=tracking_uri)
    return train_or_load(cfg, "vae_dmp_2d", runs=runs, tracking_uri=tracking_uri)


def humanoid_vae_dmp_2d_jobs(name: str) -> Callable[..., dict[str, dict[str, Any]]]:
    """The ``job_configs`` of experiment ``name`` whose one run is :func:`humanoid_vae_dmp_2d`."""

    def job_configs(
        mode: str, config: Any = None, tracking_uri: str | None = None
    ) -> dict[str, dict[str, Any]]:
        """{role: run config}: the 2D VAE-DMP on every movement type (the role ``--run`` names)."""
        cfg = humanoid_config(name, mode, 2, config=config, tracking_uri=tracking_uri)
        return {"vae_dmp_2d": cfg}

    return job_configs


#: the KR5 VAE-DMP's sizes per mode (full: the paper's d -> 100 -> 2 -> 100 -> d, h = 5,
#: l_sub = 10; trainer as configs/robot.yaml), the same as ``goal_changing.SIZES``: the
#: experiments on the robot (goal changing, obstacle avoidance) share this model in a report run
KUKA_SIZES: dict[str, dict[str, dict[str, Any]]] = {
    "reduced": {
        "model": {"hidden": 16, "h": 2, "n_basis": 10, "g_hidden": 8, "noise_hidden": 16},
        "data": {"n_steps": 30, "l_sub": 6, "stride": 3, "batch_size": 32},
        "trainer": {"max_epochs": 2, "anneal_epochs": 1},
    },
    "full": {
        "model": {"hidden": 100, "h": 5, "n_basis": 50, "noise_hidden": 100},
        "data": {"n_steps": 76, "l_sub": 10, "stride": 1, "batch_size": 32},
        # the cap of configs/robot.yaml: seeds 0-4 converged at epochs 281-408 here; the cap of
        # 300 stopped four of them first
        "trainer": {"max_epochs": 600, "lr": 1e-3, "anneal_epochs": 100},
    },
}
#: the KR5 VAE-DMP's design (sec. III-B): a 2D latent space, the forcing term scaled by the goal
KUKA_DESIGN = {"latent_dim": 2, "goal_scaling": "delta"}


def kuka_config(
    name: str,
    mode: str,
    *,
    config: Any = None,
    tracking_uri: str | None = None,
    seed: int = 0,
    design: Mapping[str, Any] | None = None,
) -> dict[str, Any]:
    """The KR5 VAE-DMP's run config for experiment ``name`` (seed 0: role ``vae_dmp_kuka``).

    The mode's :data:`KUKA_SIZES` (replaced as a whole by a ``-c`` config), the design
    :data:`KUKA_DESIGN` (``design`` replaces some of its keys: an ablation), the KUKA source
    with every demonstration in training.
    """
    own = {} if config is not None else KUKA_SIZES[mode]  # -c replaces the robot's sizes
    return run_config(
        name,
        mode,
        model={**own.get("model", {}), **KUKA_DESIGN, **(design or {})},
        data={"source": "kuka", "val_fraction": 0.0, "options": {}, **own.get("data", {})},
        trainer=own.get("trainer"),
        seed=seed,
        base=config,
        tracking_uri=tracking_uri,
    )


def kuka_trained(
    name: str,
    mode: str,
    *,
    config: Any = None,
    runs: Mapping[str, str] | None = None,
    tracking_uri: str | None = None,
) -> tuple[dict[str, Any], Trained, Any, Any]:
    """The KR5 VAE-DMP trained (or loaded), with the test goals, and the joint DMP of x^1.

    Returns:
        (the run config, the trained run whose demonstrations carry the test goals'
        ``test_joints`` / ``test_ee_path``, x^1 alone, the joint-space DMP fitted to it with
        goal scaling "delta" as the VAE-DMP's).
    """
    cfg = kuka_config(name, mode, config=config, tracking_uri=tracking_uri)
    tr = train_or_load(cfg, "vae_dmp_kuka", runs=runs, tracking_uri=tracking_uri)
    return kuka_parts(cfg, tr)


def kuka_parts(cfg: Mapping[str, Any], tr: Trained) -> tuple[dict[str, Any], Trained, Any, Any]:
    """What :func:`kuka_trained` returns, for a KR5 run ``tr`` trained with ``cfg``."""
    with_test_goals(tr)
    d1 = tr.demos.subset([0])
    return dict(cfg), tr, d1, joint_dmp_for(d1, cfg, goal_scaling="delta")


def with_test_goals(tr: Trained) -> Trained:
    """``tr`` with the KR5 test goals (``test_joints``, ``test_ee_path``) in its demonstrations.

    A run of another data set config (``n_steps``) gets them from the KUKA source at its length.
    """
    d = tr.demos
    if "test_joints" not in d.extras:
        from vaedmp.data.sources import load_demonstrations

        full = load_demonstrations("kuka", n_steps=d.n_steps)
        d.extras.update({k: full.extras[k] for k in ("test_joints", "test_ee_path")})
        d.meta.setdefault("test_goals", full.meta["test_goals"])
    return tr
