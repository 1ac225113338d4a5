"""What every experiment shares: the result record, the frame of ``run()``, tables, MLflow.

An experiment module exposes ``NAME``, ``TITLE``, ``CLAIM`` and
``run(mode="reduced"|"full", runs=None, out_dir="reports", tracking_uri=None, config=None)
-> ExperimentResult``, made by :func:`experiment` from a body that receives a :class:`Frame`;
it writes PNG figures, ``table.md`` and ``result.json`` into ``out_dir/<name>/``. Run configs
and training live in :mod:`vaedmp.experiments.training`, the latent-space measures that several
experiments take in :mod:`vaedmp.experiments.measures`.
"""

from __future__ import annotations

import functools
import json
import re
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from vaedmp.errors import ConfigError, DataError, VaedmpError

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
            text += " (" + _not_converged(self.convergence) + ")"
        return text

    def save(self, folder: str | Path) -> Path:
        """Write ``<folder>/result.json`` (keys in the page's order: a rebuilt page matches); its path."""
        path = Path(folder) / "result.json"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(asdict(self), indent=1))
        return path

    @classmethod
    def load(cls, folder: str | Path) -> ExperimentResult:
        """Read ``<folder>/result.json`` back (DataError where it is not a result)."""
        path = Path(folder) / "result.json"
        try:
            return cls(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise DataError(f"not an experiment result ({exc})", path) from exc


#: at most this many runs that did not converge are named on a page (then "and N more")
NAMED_AT_CAP = 8


def _not_converged(convergence: Mapping[str, Mapping[str, Any]]) -> str:
    """The runs that stopped at their cap, each with how fast its loss was still falling.

    ``change`` is the criterion's relative change between its last two windows (positive: the
    monitored loss still fell by that fraction), :func:`vaedmp.train.callbacks.plateau_change`.
    """
    parts = []
    for role, c in convergence.items():
        if c.get("converged") is False:
            change = c.get("change")
            still = (
                f", still falling {100 * float(change):.1f} % per window"
                if isinstance(change, (int, float)) and float(change) > 0
                else ""
            )
            parts.append(f"{role} at {int(c.get('epochs', 0))} epochs{still}")
    if len(parts) > NAMED_AT_CAP:
        parts = [*parts[:NAMED_AT_CAP], f"and {len(parts) - NAMED_AT_CAP} more"]
    return "; ".join(parts)


def check_mode(mode: str) -> str:
    """``mode`` itself where it is one of :data:`MODES`, else a ConfigError."""
    if mode not in MODES:
        raise ConfigError("mode", mode, f"one of {list(MODES)}")
    return mode


class Timer:
    """Wall time since the timer was made (``elapsed``, seconds)."""

    def __init__(self) -> None:
        self.t0 = time.perf_counter()

    @property
    def elapsed(self) -> float:
        """Seconds since the timer was made."""
        return time.perf_counter() - self.t0


# ------------------------------------------------------------------------------ tables
def fmt(v: float, digits: int = 4) -> str:
    """A number for a table: ``digits`` decimals, scientific when tiny or huge, ``-`` if not finite."""
    if v is None or not np.isfinite(v):
        return "-"
    if v != 0 and (abs(v) < 1e-3 or abs(v) >= 1e4):
        return f"{v:.{max(digits - 1, 1)}e}"
    return f"{v:.{digits}f}"


def pm(mean: float, sd: float, digits: int = 4) -> str:
    """``mean ± sd``, each formatted by :func:`fmt`."""
    return f"{fmt(mean, digits)} ± {fmt(sd, digits)}"


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
    """(mean, SD) of values, e.g. over seeds."""
    a = np.asarray(values, dtype=np.float64)
    return float(a.mean()), float(a.std())


def ms_text(values: Sequence[float], digits: int = 4) -> str:
    """Mean ± SD over seeds, or the value alone with one seed."""
    if len(values) < 2:
        return fmt(float(values[0]), digits) if values else "-"
    return pm(*mean_sd(values), digits)


def effect_bar(
    a: Sequence[float], b: Sequence[float], margin: float = 0.05
) -> tuple[float, float, float]:
    """(mean(a) - mean(b), the seeds' spread, ``margin`` of |mean(b)|).

    What :func:`clearly_greater` compares. The spread is SD of a + SD of b; a side with one
    seed takes the other side's SD as its own (the same seed-to-seed noise).
    """
    (ma, sa), (mb, sb) = mean_sd(a), mean_sd(b)
    if len(a) < 2:
        sa = sb
    if len(b) < 2:
        sb = sa
    return ma - mb, sa + sb, margin * abs(mb)


def clearly_greater(a: Sequence[float], b: Sequence[float], margin: float = 0.05) -> bool:
    """Whether mean(a) exceeds mean(b) by more than a different seed would undo.

    That is by more than the seeds' spread (SD of a + SD of b) and by more than ``margin`` of
    |mean(b)| (:func:`effect_bar`).
    """
    diff, spread, floor = effect_bar(a, b, margin)
    return diff > max(spread, floor)


def effect_bar_text(
    a: Sequence[float], b: Sequence[float], margin: float = 0.05, digits: int = 3
) -> str:
    """The numbers behind :func:`clearly_greater`, for a verdict's measured reason."""
    diff, spread, floor = effect_bar(a, b, margin)
    return (
        f"the difference {fmt(diff, digits)} against the seeds' spread {fmt(spread, digits)} "
        f"and {100 * margin:g} % of the reference, {fmt(floor, digits)}; an effect must exceed both"
    )


def markdown_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A GitHub Markdown table."""
    line = "| " + " | ".join(str(h) for h in headers) + " |"
    sep = "|" + "|".join("---" for _ in headers) + "|"
    body = ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join([line, sep, *body])


def experiment_dir(out_dir: str | Path, name: str) -> Path:
    """``<out_dir>/<name>/``, created if needed."""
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
    from vaedmp.train.runs import run_convergence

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


# ------------------------------------------------------------------------------ the frame of run()
@dataclass
class Frame:
    """The start and the end that every experiment's ``run()`` shares.

    :func:`experiment` makes it before the experiment's body runs: the mode is checked, the
    folder ``out_dir/<name>/`` exists and the clock runs. The body reads its arguments here and
    ends with :meth:`finish`.

    Attributes:
        name: experiment name (``learning``, ``latent``, ...).
        title: the paper's figure(s) it reproduces.
        claim: what the paper reports.
        mode: ``reduced`` or ``full``.
        folder: ``out_dir/<name>/``, where figures, tables and recordings go.
        runs: {role: MLflow run id} of models to reuse instead of training them.
        tracking_uri: the MLflow store (None: the default).
        config: the ``-c`` run config applied to every trained model (None: the mode's sizes).
        timer: started with the frame; the result's wall time.
    """

    name: str
    title: str
    claim: str
    mode: str
    folder: Path
    runs: dict[str, str] | None = None
    tracking_uri: str | None = None
    config: Any = None
    timer: Timer = field(default_factory=Timer)

    @property
    def recording(self) -> Path:
        """``<folder>/<name>.rrd``: where the experiment writes its Rerun recording."""
        return recording_path(self.folder, self.name)

    @property
    def workers(self) -> int | None:
        """Training processes for :func:`~vaedmp.experiments.training.train_all`.

        Reduced mode trains in this process; full mode takes the default.
        """
        return 1 if self.mode == "reduced" else None

    def finish(
        self,
        *,
        measured: str,
        metrics: dict[str, float],
        tables: dict[str, str],
        figures: dict[str, str],
        runs: dict[str, str],
        recordings: dict[str, str],
        notes: list[str],
    ) -> ExperimentResult:
        """The experiment's result, written and logged by :func:`finish` (module function).

        Name, title, claim, mode and wall time come from the frame; the arguments are the
        fields of :class:`ExperimentResult` of the same names.
        """
        result = ExperimentResult(
            name=self.name,
            title=self.title,
            tables=tables,
            figures=figures,
            metrics=metrics,
            claim=self.claim,
            measured=measured,
            mode=self.mode,
            runs=runs,
            recordings=recordings,
            elapsed_s=self.timer.elapsed,
            notes=notes,
        )
        return finish(result, self.folder, self.tracking_uri)


def check_inputs(
    mode: str,
    runs: Mapping[str, str] | None,
    tracking_uri: str | None,
    configs: Callable[..., Mapping[str, Mapping[str, Any]]],
    config: Any = None,
    **options: Any,
) -> None:
    """Check an experiment's arguments before its folder, a store or a run is made.

    The mode, the tracking URI (a plain path is refused), the ``-c`` config (its run configs
    are built: an unreadable file or a bad key fails here) and the runs to reuse
    (:func:`vaedmp.experiments.training.check_runs`: known roles, existing runs of the role's
    design). A bad input so fails in one line and writes nothing: no empty result folder, no
    run trained before a run id that could be checked first turned out wrong.

    Args:
        mode: ``reduced`` or ``full``.
        runs: {role: run id} to reuse (``"*"``: every role), or None.
        tracking_uri: the MLflow store (None: the default).
        configs: the experiment's ``job_configs(mode, config, tracking_uri, **options)``:
            {role: run config} of every run it trains in this mode.
        config: the ``-c`` run config.
        **options: the experiment's own keyword options (e.g. switching's movement types).
    """
    from vaedmp.experiments.training import check_runs
    from vaedmp.train.tracking import resolve_uri

    check_mode(mode)
    resolve_uri(tracking_uri)
    check_runs(runs, configs(mode, config, tracking_uri, **options), tracking_uri)


def experiment(
    name: str,
    title: str,
    claim: str,
    configs: Callable[..., Mapping[str, Mapping[str, Any]]],
) -> Callable[[Callable[..., ExperimentResult]], Callable[..., ExperimentResult]]:
    """Make an experiment's ``run()`` from its body ``body(frame, **options)``.

    The ``run`` made here takes ``mode="reduced"|"full"``, ``runs=None`` ({role: run id} to
    reuse), ``out_dir="reports"``, ``tracking_uri=None``, ``config=None`` (the ``-c`` run
    config) and the body's own keyword options; it checks them (:func:`check_inputs`), starts
    the :class:`Frame` and calls the body, which returns ``frame.finish(...)``.

    Args:
        name: the experiment's name (its folder and MLflow experiment ``experiment-<name>``).
        title: the paper's figure(s) it reproduces.
        claim: what the paper reports.
        configs: the experiment's ``job_configs(mode, config=None, tracking_uri=None,
            **options)``: {role: run config} of every run it trains, the roles ``runs`` may
            name.

    Returns:
        The decorator.
    """

    def wrap(body: Callable[..., ExperimentResult]) -> Callable[..., ExperimentResult]:
        @functools.wraps(body)
        def run(
            mode: str = "reduced",
            runs: dict[str, str] | None = None,
            out_dir: str | Path = "reports",
            tracking_uri: str | None = None,
            config: Any = None,
            **options: Any,
        ) -> ExperimentResult:
            check_inputs(mode, runs, tracking_uri, configs, config, **options)
            frame = Frame(
                name=name,
                title=title,
                claim=claim,
                mode=mode,
                folder=experiment_dir(out_dir, name),
                runs=runs,
                tracking_uri=tracking_uri,
                config=config,
            )
            return body(frame, **options)

        del run.__wrapped__  # the signature is run's, not the body's
        return run

    return wrap
