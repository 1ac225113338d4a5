"""MLflow for a study: one parent run per study, one child run per trial (written by ``train``).

Optuna's ``MLflowCallback`` is deprecated; the nesting is done here by hand. The parent run's id
is stored as the study's user attribute ``mlflow_parent_run_id``, so every worker (on any
machine) and every later invocation of the same command finds the same parent. At the end of a
sweep the parent gets the study's figures (optimisation history, parameter importances,
parallel coordinates), the best trial's config as ``best_config.yaml``, and the best child run
gets the tag ``optuna.best_trial = true``.
"""

from __future__ import annotations

import json
import math
import time
from typing import TYPE_CHECKING, Any

from vaedmp.train import tracking as run_tracking

if TYPE_CHECKING:  # pragma: no cover
    import optuna

PARENT_ATTR = "mlflow_parent_run_id"
EXPERIMENT_ATTR = "mlflow_experiment_id"
RUN_ATTR = "mlflow_run_id"
CONFIG_ATTR = "config"
BEST_TAG = "optuna.best_trial"


def ensure_parent_run(
    study: optuna.Study, tracking_uri: str, experiment: str, *, tags: dict[str, str] | None = None
) -> tuple[str, str]:
    """Create (once) the study's MLflow experiment and parent run; mark it RUNNING.

    Returns:
        (experiment_id, parent_run_id).
    """
    client = run_tracking.client(tracking_uri)
    exp_id = run_tracking.experiment_id(client, experiment)
    run_id = study.user_attrs.get(PARENT_ATTR)
    if run_id is not None:
        try:
            client.get_run(run_id)
        except Exception:  # noqa: BLE001 - a parent lost with a deleted tracking store
            run_id = None
    if run_id is None:
        run = client.create_run(
            exp_id,
            run_name=study.study_name,
            tags={"optuna.study": study.study_name, "optuna.role": "study", **(tags or {})},
        )
        run_id = run.info.run_id
        study.set_user_attr(PARENT_ATTR, run_id)
        study.set_user_attr(EXPERIMENT_ATTR, exp_id)
    else:
        client.update_run(run_id, status="RUNNING")
    return exp_id, run_id


def child_runs(tracking_uri: str, experiment_id: str, parent_run_id: str) -> list[Any]:
    """The trial runs under a parent (MLflow ``Run`` objects)."""
    client = run_tracking.client(tracking_uri)
    return list(
        client.search_runs(
            [experiment_id],
            filter_string=f"tags.{run_tracking.PARENT_TAG} = '{parent_run_id}'",
            max_results=10000,
        )
    )


def record_failed_trial(
    tracking_uri: str,
    experiment_id: str,
    parent_run_id: str,
    trial: optuna.Trial | optuna.trial.FrozenTrial,
    reason: str,
    status: str = "FAILED",
    *,
    study_name: str | None = None,
) -> str:
    """Make sure trial ``trial`` has a child run in state ``status`` with the failure reason.

    ``train`` closes its own run when it fails inside fit; a trial that fails before ``train``
    opens a run (an impossible config such as ``l_sub > n_steps``), or whose worker died, gets
    one here. A run in another state is moved to ``status``: RUNNING, FINISHED (a non-finite
    objective, or a worker killed after it ended its run but before the trial's tell) or KILLED
    (a worker killed after it ended a pruned trial's run, before the tell). The reason goes in
    the ``vaedmp.failure`` tag. ``study_name`` is needed for a ``FrozenTrial``.
    """
    client = run_tracking.client(tracking_uri)
    runs = client.search_runs(
        [experiment_id],
        filter_string=(
            f"tags.{run_tracking.PARENT_TAG} = '{parent_run_id}' and "
            f"tags.`optuna.trial_number` = '{trial.number}'"
        ),
    )
    if runs:
        run_id = runs[0].info.run_id
        if runs[0].info.status != status:
            client.set_terminated(run_id, status)
    else:
        run = client.create_run(
            experiment_id,
            run_name=trial_run_name(trial.number),
            tags={**trial_tags(trial, study_name), run_tracking.PARENT_TAG: parent_run_id},
        )
        run_id = run.info.run_id
        for k, v in trial.params.items():
            client.log_param(run_id, k, v)
        client.set_terminated(run_id, status)
    _set_tag(client, run_id, run_tracking.TAG_FAILURE, reason[:5000])
    return run_id


def close_failed_trial_runs(study: optuna.Study, tracking_uri: str) -> list[int]:
    """Give the child run of every FAIL trial the state of its failure, or create it if missing.

    Trials failed because their worker died (:func:`vaedmp.sweep.storage.fail_dead_trials`, or
    Optuna's own heartbeat check in a worker) leave their run RUNNING -- or, when the kill landed
    after the run was ended but before the trial's tell, FINISHED or KILLED (pruned). Each one
    ends FAILED here, with the trial's ``fail_reason`` as its ``vaedmp.failure`` tag. A trial its
    worker stopped on SIGTERM keeps its run KILLED (:func:`failure_states`).

    Returns:
        the numbers of the trials whose run was ended or created.
    """
    from optuna.trial import TrialState

    parent = study.user_attrs.get(PARENT_ATTR)
    exp_id = study.user_attrs.get(EXPERIMENT_ATTR)
    failed = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
    if parent is None or exp_id is None or not failed:
        return []
    runs: dict[int, list[Any]] = {}
    for run in child_runs(tracking_uri, exp_id, parent):
        number = run.data.tags.get("optuna.trial_number")
        if number is not None and number.isdigit():
            runs.setdefault(int(number), []).append(run)
    closed = []
    for t in failed:
        mine = runs.get(t.number, [])
        final = failure_states(t)
        if mine and all(r.info.status in final for r in mine):
            continue
        reason = str(t.user_attrs.get("fail_reason") or "the trial's worker stopped")
        record_failed_trial(
            tracking_uri, exp_id, parent, t, reason, final[0], study_name=study.study_name
        )
        closed.append(t.number)
    return closed


def failure_states(trial: optuna.trial.FrozenTrial) -> tuple[str, ...]:
    """The MLflow states a FAIL trial's run may end in, the one to set first.

    A trial its own worker stopped on a signal (``fail_reason`` "worker ... stopped by
    SIGTERM") ends KILLED, or FAILED where training ended it so; every other one FAILED.
    """
    reason = str(trial.user_attrs.get("fail_reason") or "")
    if reason.startswith("worker ") and " stopped by " in reason:
        return ("KILLED", "FAILED")
    return ("FAILED",)


def trial_run_name(number: int) -> str:
    """The MLflow run name of trial ``number`` (``trial-0007``)."""
    return f"trial-{number:04d}"


def trial_tags(trial: Any, study_name: str | None = None) -> dict[str, str]:
    """The MLflow tags of a trial's child run: study, trial number, parameters as JSON."""
    return {
        "optuna.study": study_name or trial.study.study_name,
        "optuna.trial_number": str(trial.number),
        "optuna.params": json.dumps(trial.params, default=str),
    }


def trial_states(study: optuna.Study) -> dict[str, int]:
    """How many trials are in each state, by state name (``{"COMPLETE": 3, "FAIL": 1}``)."""
    states: dict[str, int] = {}
    for t in study.get_trials(deepcopy=False):
        states[t.state.name] = states.get(t.state.name, 0) + 1
    return states


def best_trials(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
    """The best trial (single objective) or the Pareto front (multi-objective); [] if none."""
    from optuna.trial import TrialState

    if not any(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False)):
        return []
    if len(study.directions) > 1:
        return list(study.best_trials)
    return [study.best_trial]


#: what a SQL tracking store says when two writers insert one tag at once (PostgreSQL through
#: an ``mlflow server``, SQLite, MySQL)
_UNIQUE_VIOLATION = (
    "UniqueViolation",
    "duplicate key value",
    "UNIQUE constraint failed",
    "Duplicate entry",
)


def _set_tag(client, run_id: str, key: str, value: str, attempts: int = 3) -> None:
    """``client.set_tag``, again where another worker inserted the same tag at the same moment.

    MLflow's SQL store sets a tag by looking for it, then inserting it: two workers finalizing
    one study at once both insert, and the second fails on the primary key (seen with
    PostgreSQL behind an ``mlflow server``: the worker exited 1 at the end of its sweep). The
    tag exists by then, so a second try updates it.
    """
    for attempt in range(attempts):
        try:
            client.set_tag(run_id, key, value)
            return
        except Exception as exc:
            if attempt == attempts - 1 or not any(m in str(exc) for m in _UNIQUE_VIOLATION):
                raise
            time.sleep(0.05 * (attempt + 1))


def finalize_parent_run(
    study: optuna.Study, tracking_uri: str, *, terminate: bool = True, status: str = "FINISHED"
) -> dict[str, Any]:
    """Tag the best child run(s), log the study's figures and best config on the parent run.

    The child runs of failed trials are ended first (:func:`close_failed_trial_runs`). The parent
    run is ended (``status``) only when no trial runs: with trials still RUNNING (another
    command's workers) it stays RUNNING, and its tag ``optuna.n_running`` says how many.
    Idempotent: every worker and every rerun may call it, also at the same moment (a tag two
    workers insert at once is set again: :func:`_set_tag`); the last call wins.

    Returns:
        a summary {"best_run_ids", "best_value", "figures", "terminated"}.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import yaml

    parent = study.user_attrs.get(PARENT_ATTR)
    exp_id = study.user_attrs.get(EXPERIMENT_ATTR)
    if parent is None or exp_id is None:
        return {"best_run_ids": [], "best_value": None, "figures": [], "terminated": False}
    close_failed_trial_runs(study, tracking_uri)
    client = run_tracking.client(tracking_uri)
    best = best_trials(study)
    best_numbers = {t.number for t in best}
    best_run_ids = []
    for run in child_runs(tracking_uri, exp_id, parent):
        number = run.data.tags.get("optuna.trial_number")
        is_best = number is not None and int(number) in best_numbers
        if is_best:
            best_run_ids.append(run.info.run_id)
        if is_best or run.data.tags.get(BEST_TAG) == "true":
            _set_tag(client, run.info.run_id, BEST_TAG, "true" if is_best else "false")
    states = trial_states(study)
    running = states.get("RUNNING", 0)
    summary: dict[str, Any] = {
        "best_run_ids": best_run_ids,
        "best_value": None,
        "figures": [],
        "terminated": terminate and not running,
    }
    for state, count in {"RUNNING": 0, **states}.items():
        _set_tag(client, parent, f"optuna.n_{state.lower()}", str(count))
    if best:
        top = best[0]
        summary["best_value"] = top.values
        _set_tag(client, parent, "optuna.best_trial_number", ",".join(str(t.number) for t in best))
        if best_run_ids:
            _set_tag(client, parent, "optuna.best_run_id", ",".join(best_run_ids))
        _set_tag(client, parent, "optuna.best_params", json.dumps(top.params, default=str))
        n_done = sum(states.get(s, 0) for s in ("COMPLETE", "PRUNED", "FAIL"))
        for name, value in zip(objective_names(study), top.values):
            if math.isfinite(value):
                client.log_metric(parent, f"best/{name}", value, step=n_done)
        config = top.user_attrs.get(CONFIG_ATTR)
        if config is not None:
            client.log_text(parent, yaml.safe_dump(config, sort_keys=False), "best_config.yaml")
        summary["figures"] = _log_figures(client, parent, study, plt)
    if summary["terminated"]:
        client.set_terminated(parent, status)
    return summary


def objective_names(study: optuna.Study) -> list[str]:
    """The study's objective names (``objective_0``, ... where the study has none stored)."""
    names = study.user_attrs.get("objective_names")
    if isinstance(names, list) and len(names) == len(study.directions):
        return [str(n) for n in names]
    return [f"objective_{i}" for i in range(len(study.directions))]


def _log_figures(client, run_id: str, study: optuna.Study, plt) -> list[str]:
    """Log Optuna's matplotlib figures as PNG artifacts under ``plots/``.

    Figures that cannot be drawn yet are skipped (importances need two finished trials with
    varying parameters). Returns the artifact paths logged.
    """
    import warnings

    import optuna
    from optuna.trial import TrialState
    from optuna.visualization import matplotlib as ovm

    names = objective_names(study)
    multi = len(study.directions) > 1
    target = (lambda t: t.values[0]) if multi else None
    target_name = names[0]
    n_complete = sum(t.state == TrialState.COMPLETE for t in study.get_trials(deepcopy=False))
    plots = {
        "optimization_history": lambda: ovm.plot_optimization_history(
            study, target=target, target_name=target_name
        ),
        "param_importances": lambda: ovm.plot_param_importances(
            study, target=target, target_name=target_name
        ),
        "parallel_coordinate": lambda: ovm.plot_parallel_coordinate(
            study, target=target, target_name=target_name
        ),
    }
    if multi:
        plots["pareto_front"] = lambda: ovm.plot_pareto_front(study, target_names=names)
    logged = []
    for name, make in plots.items():
        if name == "param_importances" and n_complete < 2:
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            try:
                ax = make()
            except (ValueError, RuntimeError, ZeroDivisionError):
                continue
        fig = ax.figure if hasattr(ax, "figure") else ax.flat[0].figure
        fig.set_size_inches(9, 5.5)
        fig.tight_layout()
        client.log_figure(run_id, fig, f"plots/{name}.png")
        plt.close(fig)
        logged.append(f"plots/{name}.png")
    return logged
