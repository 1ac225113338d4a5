"""Reading a study back: ``sweep status``, a trial's config for ``fit --from-trial``, the dashboard."""

from __future__ import annotations

import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.sweep import tracking
from vaedmp.sweep.storage import StorageURL, make_storage, parse_storage

if TYPE_CHECKING:  # pragma: no cover
    import optuna


def _check_exists(parsed: StorageURL) -> None:
    if (
        parsed.kind in ("sqlite", "journal")
        and parsed.path is not None
        and not parsed.path.is_file()
    ):
        raise VaedmpError(f"no study storage at {parsed.path} (run `vaedmp sweep FILE` first)")


def load_study(storage: str | None, study: str) -> optuna.Study:
    """Load an existing study; a missing storage file or study name is a clear error."""
    import optuna

    parsed = parse_storage(storage)
    _check_exists(parsed)
    st = make_storage(parsed)
    try:
        return optuna.load_study(study_name=study, storage=st)
    except KeyError:
        names = [s.study_name for s in optuna.get_all_study_summaries(st, include_best_trial=False)]
        raise ConfigError(
            "study", study, f"one of the studies in {parsed.redacted()}: {names}"
        ) from None


def study_status(storage: str | None, study: str) -> dict[str, Any]:
    """Trials, their states and values, and the best params and value of a study.

    Returns:
        {"study", "directions", "objective_names", "states": {STATE: n}, "n_trials" (budget),
        "trials": [{number, state, values (the objectives; None but for COMPLETE trials),
        params, duration_s, last_step, fail_reason, run_id}],
        "best": [{number, values, params, run_id}], "parent_run_id"}
    """
    from optuna.trial import TrialState

    s = load_study(storage, study)
    rows = []
    for t in s.get_trials(deepcopy=False):
        duration = None
        if t.datetime_start is not None and t.datetime_complete is not None:
            duration = (t.datetime_complete - t.datetime_start).total_seconds()
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                # a pruned trial's stored value is its last intermediate, the pruner's monitor
                # (the MSE of some epoch), not the objective: None, as in the table
                "values": None if t.state == TrialState.PRUNED else t.values,
                "params": dict(t.params),
                "duration_s": duration,
                "last_step": t.last_step,
                "fail_reason": t.user_attrs.get("fail_reason"),
                "run_id": t.user_attrs.get(tracking.RUN_ATTR),
            }
        )
    best = [
        {
            "number": t.number,
            "values": t.values,
            "params": dict(t.params),
            "run_id": t.user_attrs.get(tracking.RUN_ATTR),
        }
        for t in tracking.best_trials(s)
    ]
    return {
        "study": s.study_name,
        "directions": [d.name.lower() for d in s.directions],
        "objective_names": tracking.objective_names(s),
        "states": tracking.trial_states(s),
        "n_trials": s.user_attrs.get("n_trials"),
        "trials": rows,
        "best": best,
        "parent_run_id": s.user_attrs.get(tracking.PARENT_ATTR),
    }


def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return f"{v:.4g}" if math.isfinite(v) else str(v)
    return str(v)


def format_status(status: dict[str, Any]) -> str:
    """A plain-text table for ``vaedmp sweep status``."""
    names = status["objective_names"]
    states = (
        ", ".join(f"{n} {k.lower()}" for k, n in sorted(status["states"].items())) or "no trials"
    )
    budget = status["n_trials"]
    lines = [
        f"study {status['study']!r} ({', '.join(f'{d} {n}' for d, n in zip(status['directions'], names))})",
        f"trials: {states}" + (f" (budget {budget})" if budget else ""),
        *(
            [
                f"{running} trial(s) RUNNING: the MLflow parent run stays RUNNING until none runs"
                " (a rerun of `vaedmp sweep FILE` fails the trials of dead workers)"
            ]
            if (running := status["states"].get("RUNNING"))
            else []
        ),
        "",
        f"{'#':>4}  {'state':<8}  {'value':>10}  {'epochs':>6}  {'time s':>7}  params / reason",
    ]
    for r in status["trials"]:
        value = "" if r["values"] is None else ", ".join(_fmt(v) for v in r["values"])
        epochs = "" if r["last_step"] is None else str(r["last_step"] + 1)
        dur = "" if r["duration_s"] is None else f"{r['duration_s']:.0f}"
        params = " ".join(f"{k}={_fmt(v)}" for k, v in r["params"].items())
        if r["fail_reason"]:
            params += f"  [{r['fail_reason'][:100]}]"
        lines.append(
            f"{r['number']:>4}  {r['state']:<8}  {value:>10}  {epochs:>6}  {dur:>7}  {params}"
        )
    lines.append("")
    if status["best"]:
        for b in status["best"]:
            vals = ", ".join(f"{n}={_fmt(v)}" for n, v in zip(names, b["values"]))
            lines.append(f"best trial {b['number']}: {vals}")
            lines.append("  params: " + " ".join(f"{k}={_fmt(v)}" for k, v in b["params"].items()))
            if b["run_id"]:
                lines.append(f"  MLflow run {b['run_id']} (parent {status['parent_run_id']})")
    else:
        lines.append("no completed trial yet")
    return "\n".join(lines)


def parse_trial_ref(ref: str) -> tuple[str, int | None]:
    """``"STUDY"`` -> (STUDY, None: the best trial); ``"STUDY:12"`` -> (STUDY, 12)."""
    study, sep, number = ref.rpartition(":")
    if sep and number.isdigit() and study:
        return study, int(number)
    return ref, None


def trial_config(storage_url: str | None, study: str, number: int | None = None) -> dict[str, Any]:
    """The resolved training config (nested dict) of trial ``number``, or of the best trial.

    For ``vaedmp fit --from-trial STUDY[:N]``: ``load_config(trial_config(...))`` retrains it.
    The MLflow URI of the sweep is dropped (the retrained run goes to the user's default).

    Raises:
        ConfigError: no such trial, or a trial that never started training.
    """
    from optuna.trial import TrialState

    s = load_study(storage_url, study)
    if number is None:
        best = tracking.best_trials(s)
        if not best:
            raise ConfigError("from_trial", study, "a study with at least one completed trial")
        trial = best[0]
    else:
        trials = {t.number: t for t in s.get_trials(deepcopy=False)}
        if number not in trials:
            raise ConfigError(
                "from_trial", f"{study}:{number}", f"a trial number in 0..{len(trials) - 1}"
            )
        trial = trials[number]
    config = trial.user_attrs.get(tracking.CONFIG_ATTR)
    if config is None:
        state = trial.state.name if trial.state != TrialState.COMPLETE else "COMPLETE"
        raise ConfigError(
            "from_trial", f"{study}:{trial.number}", f"a trial whose config was resolved ({state})"
        )
    config = dict(config)
    tracking_section = dict(config.get("tracking") or {})
    tracking_section["uri"] = None
    tracking_section["experiment"] = None
    config["tracking"] = tracking_section
    return config


# ---------------------------------------------------------------------------------- dashboard
def dashboard_command(storage: str | None, port: int = 8081, host: str = "127.0.0.1") -> list[str]:
    """The optuna-dashboard command line for ``storage`` (bound to 127.0.0.1 by default)."""
    parsed = parse_storage(storage)
    exe = Path(sys.executable).with_name("optuna-dashboard")
    prog = str(exe) if exe.is_file() else "optuna-dashboard"
    return [prog, parsed.url, "--host", host, "--port", str(int(port))]


def start_dashboard(
    storage: str | None, port: int = 8081, host: str = "127.0.0.1", *, wait_s: float = 30.0
) -> subprocess.Popen:
    """Start optuna-dashboard in its own process group and wait until ``/api/studies`` answers.

    optuna-dashboard crashes on a missing database, so the storage must exist. Stop it with
    ``proc.terminate()``.

    Raises:
        VaedmpError: a missing storage, or a dashboard that did not answer within ``wait_s``.
    """
    import urllib.request

    parsed = parse_storage(storage)
    _check_exists(parsed)
    # its access log, open as long as the process; a pipe nobody reads would fill up
    log = tempfile.TemporaryFile()  # noqa: SIM115
    proc = subprocess.Popen(
        dashboard_command(storage, port, host),
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
    )
    url = f"http://{host}:{port}/api/studies"
    deadline = time.monotonic() + wait_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            log.seek(0)
            err = log.read().decode(errors="replace")[-500:]
            raise VaedmpError(f"optuna-dashboard exited with code {proc.returncode}: {err}")
        try:
            with urllib.request.urlopen(url, timeout=1) as resp:
                if resp.status == 200:
                    return proc
        except OSError:
            time.sleep(0.3)
    proc.terminate()
    raise VaedmpError(f"optuna-dashboard did not answer on {url} within {wait_s:.0f} s")
