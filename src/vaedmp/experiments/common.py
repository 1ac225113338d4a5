"""What every experiment shares: the result record, sizes per mode, training or reusing runs,
tables, and logging to MLflow (experiment ``experiment-<name>``).

An experiment module exposes ``NAME``, ``TITLE``, ``CLAIM`` and
``run(mode="reduced"|"full", runs=None, out_dir="reports", tracking_uri=None, config=None)
-> ExperimentResult``; it writes PNG figures, ``table.md`` and ``result.json`` into
``out_dir/<name>/``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.errors import ConfigError, VaedmpError

MODES = ("reduced", "full")


@dataclass
class ExperimentResult:
    """The outcome of one experiment.

    Attributes:
        name: experiment name (``learning``, ``latent``, ...).
        title: the paper's figure(s) it reproduces.
        tables: {title: Markdown table}.
        figures: {caption: path of a PNG, relative to the experiment's folder}.
        metrics: flat numbers logged to MLflow.
        claim: what the paper reports.
        measured: what this run measured, one paragraph.
        mode: ``reduced`` or ``full``.
        runs: {role: MLflow run id} of the models used.
        elapsed_s: wall time of the experiment.
        notes: extra remarks (data substitutions, choices).
        mlflow_run_id: the experiment's own MLflow run (metrics, figures, tables, recordings).
        recordings: {caption: path of a Rerun .rrd, relative to the experiment's folder}.
        convergence: {role: {"converged": True/False/None, "epochs": int, "criterion": str}}
            of every trained run in ``runs`` (read back from MLflow by :func:`finish`).
    """

    name: str
    title: str
    tables: dict[str, str]
    figures: dict[str, str]
    metrics: dict[str, float]
    claim: str
    measured: str
    mode: str
    runs: dict[str, str] = field(default_factory=dict)
    elapsed_s: float = 0.0
    notes: list[str] = field(default_factory=list)
    mlflow_run_id: str | None = None
    recordings: dict[str, str] = field(default_factory=dict)
    convergence: dict[str, dict[str, Any]] = field(default_factory=dict)

    def convergence_summary(self) -> str:
        """One sentence: how many of the experiment's trained runs met the plateau criterion."""
        rec = [c for c in self.convergence.values() if c.get("converged") is not None]
        if not rec:
            return "no run checked for convergence (fixed epoch budgets)"
        ok = sum(bool(c["converged"]) for c in rec)
        epochs = [int(c.get("epochs", 0)) for c in rec]
        criterion = next((c.get("criterion") for c in rec if c.get("criterion")), "")
        text = (
            f"{ok} of {len(rec)} trained runs converged ({criterion}); epochs used "
            f"{min(epochs)}-{max(epochs)}"
        )
        if ok < len(rec):
            text += f"; {len(rec) - ok} stopped at the epoch cap without converging"
        return text

    def save(self, folder: str | Path) -> Path:
        path = Path(folder) / "result.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=1, sort_keys=True))
        return path

    @classmethod
    def load(cls, folder: str | Path) -> ExperimentResult:
        from vaedmp.errors import DataError

        path = Path(folder) / "result.json"
        try:
            return cls(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise DataError(f"not an experiment result ({exc})", path) from exc


def check_mode(mode: str) -> str:
    if mode not in MODES:
        raise ConfigError("mode", mode, f"one of {list(MODES)}")
    return mode


class Timer:
    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    @property
    def elapsed(self) -> float:
        return time.perf_counter() - self.t0


# ------------------------------------------------------------------------------ configs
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
) -> dict[str, Any]:
    """A run configuration dict for :func:`vaedmp.train.api.train`.

    Layers, later wins: the mode's defaults (:data:`HUMANOID_MODEL`, :data:`HUMANOID_DATA`,
    :data:`TRAINER`); then ``base`` (a YAML path or a dict: the ``-c`` option), which applies
    to *every* model the experiment trains (model sizes, data and trainer sections; model keys
    the family does not take are dropped, e.g. ``h`` for the plain VAE); then the experiment's
    own design (``model``/``data``/``trainer``: family, latent size, movement types, seed).
    Tracking is always the experiment's (``experiment-<name>``, no per-run recording).
    """
    from vaedmp.train.config import load_config

    check_mode(mode)
    b: dict[str, Any] = {}
    if base is not None:
        b = load_config(base, check_model_keys=False).to_dict()
    keys = _family_keys(family)
    m: dict[str, Any] = dict(HUMANOID_MODEL[mode])
    m.update({k: v for k, v in (b.get("model") or {}).items() if k not in FIXED_KEYS})
    m.update(model or {})
    if family in ("vae_dmp", "vae_dmp_single") and "noise_hidden" not in m and "hidden" in m:
        m["noise_hidden"] = m["hidden"]
    m = {"family": family, **{k: v for k, v in m.items() if k in keys}}
    d = dict(HUMANOID_DATA[mode])
    d.update(b.get("data") or {})
    d.update(data or {})
    d["seed"] = int(seed)
    t = dict(TRAINER[mode])
    t.update(b.get("trainer") or {})
    if family == "joint_dmp":  # closed form: Lightning refuses clipping without an optimiser
        t.update(grad_clip=None, max_epochs=1, anneal_epochs=0)
    t.update(trainer or {})
    return {
        "name": f"experiment-{name}",
        "seed": int(seed),
        "model": m,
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


def joint_dmp_for(demos: Any, cfg: Mapping[str, Any], **kwargs: Any):
    """The joint-space DMP baseline fitted in closed form (eq. 4-5) to ``demos`` (all of them),
    with the basis size of the run config ``cfg`` (the same K as the latent DMP)."""
    from vaedmp.models.factory import build_model

    n_basis = int(cfg["model"].get("n_basis", HUMANOID_MODEL["full"]["n_basis"]))
    dmp = build_model(
        "joint_dmp", n_dims=demos.n_dims, n_steps=demos.n_steps, n_basis=n_basis, **kwargs
    )
    dmp.fit_closed_form(as_tensor(demos.normalised(), dmp))
    dmp.eval()
    return dmp


@dataclass
class Trained:
    """A model ready for evaluation: the model, its (training) demonstrations and the run id."""

    model: Any
    demos: Any
    run_id: str
    config: Any = None
    convergence: dict[str, Any] = field(default_factory=dict)


def train_or_load(
    config: Mapping[str, Any],
    role: str,
    *,
    runs: Mapping[str, str] | None = None,
    tracking_uri: str | None = None,
    out_dir: str | Path = "outputs",
) -> Trained:
    """Train the model of ``role`` (MLflow run name and tag ``vaedmp.role``) with
    :func:`vaedmp.train.api.train`, or load the run that ``runs`` gives for it instead."""
    from vaedmp.train import api

    run_id = pick_run(runs, role)
    if run_id:
        return load_trained(run_id, tracking_uri)
    res = api.train(
        dict(config),
        tracking_uri=tracking_uri,
        run_name=role,
        tags={"vaedmp.role": role},
        progress=False,
        out_dir=str(out_dir),
    )
    res.model.eval()
    return Trained(res.model, res.demos, res.run_id, res.config, res.convergence)


def load_trained(run_id: str, tracking_uri: str | None = None) -> Trained:
    """A finished run read back from MLflow as a :class:`Trained` (eval mode)."""
    from vaedmp.train import api

    loaded = api.load_run(run_id, tracking_uri=tracking_uri)
    loaded.model.eval()
    return Trained(loaded.model, loaded.demos, loaded.run_id, loaded.config, loaded.convergence)


def default_workers() -> int:
    """Training processes an experiment runs at once: ``VAEDMP_WORKERS`` or min(2, cores).

    Each process trains with one torch thread (the fastest setting for these small models), so
    on 2 cores two runs side by side take about the time of one.
    """
    import os

    env = os.environ.get("VAEDMP_WORKERS")
    if env:
        try:
            n = int(env)
        except ValueError as exc:
            raise ConfigError("VAEDMP_WORKERS", env, "a positive integer") from exc
        if n < 1:
            raise ConfigError("VAEDMP_WORKERS", env, "a positive integer")
        return n
    return max(1, min(2, os.cpu_count() or 1))


def _train_job(
    config: dict[str, Any], role: str, tracking_uri: str, out_dir: str
) -> tuple[str, dict[str, Any], float]:
    """One training run in a worker process: (MLflow run id, convergence record, wall s)."""
    from vaedmp.train import api

    t0 = time.perf_counter()
    res = api.train(
        dict(config),
        tracking_uri=tracking_uri,
        run_name=role,
        tags={"vaedmp.role": role},
        progress=False,
        out_dir=out_dir,
    )
    return res.run_id, res.convergence, time.perf_counter() - t0


def _worker_init(parent_pid: int) -> None:
    """A worker process ends with its parent (Linux: PR_SET_PDEATHSIG), so a killed experiment
    leaves no training process behind; a parent already gone before this ran ends it too."""
    import os
    import signal
    import sys

    if sys.platform.startswith("linux"):
        import ctypes

        try:
            ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, int(signal.SIGTERM))  # 1: PDEATHSIG
        except OSError:
            pass
    if os.getppid() != parent_pid:
        os._exit(1)


def _done_line(k: int, n: int, role: str, convergence: dict[str, Any], wall: float) -> str:
    word = {True: "converged", False: "not converged (epoch cap)", None: "fixed epochs"}
    state = word[convergence.get("converged")]
    return f"  run {k}/{n} {role}: {convergence.get('epochs', 0)} epochs, {state} ({wall:.0f} s)"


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
    (:func:`default_workers`), in the order given (put the longest first), each one an
    ordinary :func:`vaedmp.train.api.train` run, then read back from MLflow. The tracking store
    and the experiments are created here first, so that the workers never race to create them.
    """
    from vaedmp.train import tracking

    roles = [role for _, role in jobs]
    if len(set(roles)) != len(roles):
        raise VaedmpError("train_all: every job needs its own role")
    todo = [(dict(cfg), role) for cfg, role in jobs if not pick_run(runs, role)]
    n = default_workers() if workers is None else int(workers)
    out: dict[str, Trained] = {}
    if n <= 1 or len(todo) <= 1:
        for cfg, role in jobs:
            out[role] = train_or_load(
                cfg, role, runs=runs, tracking_uri=tracking_uri, out_dir=out_dir
            )
        return out
    uri = tracking.resolve_uri(tracking_uri)
    cl = tracking.client(uri)
    for name in {str(cfg["tracking"].get("experiment") or cfg["name"]) for cfg, _ in todo}:
        tracking.experiment_id(cl, name)
    import multiprocessing as mp
    import os
    import sys
    from concurrent.futures import ProcessPoolExecutor, as_completed

    ids: dict[str, str] = {}
    with ProcessPoolExecutor(
        max_workers=n,
        mp_context=mp.get_context("spawn"),
        initializer=_worker_init,
        initargs=(os.getpid(),),
    ) as pool:
        futures = {
            pool.submit(_train_job, cfg, role, uri, str(out_dir)): role for cfg, role in todo
        }
        for k, fut in enumerate(as_completed(futures), start=1):
            run_id, convergence, wall = fut.result()
            ids[futures[fut]] = run_id
            print(_done_line(k, len(todo), futures[fut], convergence, wall), file=sys.stderr)
    for _, role in jobs:
        rid = ids.get(role) or pick_run(runs, role)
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
    """The 2D VAE-DMP on every humanoid movement type (Fig. 5, 8, 9), trained for experiment
    ``name`` or loaded from the run ``runs`` gives for the role ``vae_dmp_2d``."""
    cfg = run_config(
        name,
        mode,
        model={"latent_dim": 2},
        data=humanoid_data(mode),
        base=config,
        tracking_uri=tracking_uri,
    )
    return train_or_load(cfg, "vae_dmp_2d", runs=runs, tracking_uri=tracking_uri)


def pick_run(runs: Mapping[str, str] | None, role: str) -> str | None:
    """The run id given for ``role`` (or under ``"*"`` for every role)."""
    if not runs:
        return None
    return runs.get(role) or runs.get("*")


def as_tensor(values: np.ndarray, model: Any):
    """A float tensor on the model's dtype (float32 unless the model says otherwise)."""
    import torch

    for p in list(model.parameters()) + list(model.buffers()):
        if p.is_floating_point():
            return torch.as_tensor(np.asarray(values), dtype=p.dtype, device=p.device)
    return torch.as_tensor(np.asarray(values), dtype=torch.float32)


def to_numpy(t) -> np.ndarray:
    return t.detach().double().cpu().numpy()


# ------------------------------------------------------------------------------ tables
def fmt(v: float, digits: int = 4) -> str:
    if v is None or not np.isfinite(v):
        return "-"
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e4):
        return f"{v:.{max(digits - 1, 1)}e}"
    return f"{v:.{digits}f}"


def pm(mean: float, sd: float, digits: int = 4) -> str:
    return f"{fmt(mean, digits)} ± {fmt(sd, digits)}"


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    line = "| " + " | ".join(str(h) for h in headers) + " |"
    sep = "|" + "|".join("---" for _ in headers) + "|"
    body = ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join([line, sep, *body])


def experiment_dir(out_dir: str | Path, name: str) -> Path:
    path = Path(out_dir) / name
    path.mkdir(parents=True, exist_ok=True)
    return path


def recording_path(folder: Path, name: str) -> Path:
    """``<out>/<name>/<name>.rrd``: where an experiment writes its Rerun recording."""
    return folder / f"{name}.rrd"


def finish(result: ExperimentResult, folder: Path, tracking_uri: str | None) -> ExperimentResult:
    """Write table.md and result.json, then log figures, tables and metrics to MLflow."""
    text = []
    for title, table in result.tables.items():
        text += [f"### {title}", "", table, ""]
    (folder / "table.md").write_text("\n".join(text))
    result.convergence = runs_convergence(result.runs, tracking_uri)
    result.mlflow_run_id = log_result(result, folder, tracking_uri)
    result.save(folder)
    return result


def runs_convergence(runs: Mapping[str, str], tracking_uri: str | None) -> dict[str, dict]:
    """{role: convergence record} of the given runs, read from their MLflow tags and metrics."""
    from vaedmp.train import tracking
    from vaedmp.train.api import run_convergence

    if not runs:
        return {}
    cl = tracking.client(tracking.resolve_uri(tracking_uri))
    out = {}
    for role, rid in runs.items():
        try:
            out[role] = run_convergence(tracking.get_run(cl, rid))
        except VaedmpError:  # a run of another tracking store: nothing known about it here
            out[role] = {"converged": None, "epochs": 0, "criterion": None, "change": None}
    return out


def log_result(result: ExperimentResult, folder: Path, tracking_uri: str | None) -> str | None:
    """One MLflow run in experiment ``experiment-<name>`` with metrics, figures and tables."""
    import re

    from vaedmp.train import tracking

    uri = tracking.resolve_uri(tracking_uri)
    try:
        cl = tracking.client(uri)
        exp = tracking.experiment_id(cl, f"experiment-{result.name}")
        run = cl.create_run(
            exp,
            run_name=f"{result.name}-{result.mode}",
            tags={"vaedmp.experiment": result.name, "vaedmp.mode": result.mode},
        )
        rid = run.info.run_id
        metrics = {
            re.sub(r"[^A-Za-z0-9_.\-/ ]+", "_", k): float(v) for k, v in result.metrics.items()
        }
        tracking.log_metrics(cl, rid, metrics, step=0)
        params = {"mode": result.mode, **{f"run.{k}": v for k, v in result.runs.items()}}
        tracking.log_params(cl, rid, params)
        for f in result.figures.values():
            tracking.log_file(cl, rid, folder / f, "figures")
        for f in result.recordings.values():
            tracking.log_file(cl, rid, folder / f, "recordings")
        tracking.log_file(cl, rid, folder / "table.md")
        cl.set_terminated(rid)
        return rid
    except VaedmpError:
        raise
    except Exception as exc:  # noqa: BLE001 - a tracking failure must not lose the results
        result.notes.append(f"MLflow logging failed: {exc}")
        return None
