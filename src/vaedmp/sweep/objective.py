"""The trial objective: suggest -> config overrides -> ``train`` -> the validation error.

Each trial becomes one child MLflow run of the study's parent run (``train`` writes it, with the
per-epoch metrics; the pruning callback reports ``objective.monitor`` every validation epoch).
A trial that raises (NaN loss, an impossible combination such as ``l_sub > n_steps``) records
its reason as the trial's user attribute ``fail_reason`` and on its FAILED run, then re-raises so
Optuna marks it FAIL and the sweep goes on. A SIGTERM ends the run with the reason and stops the
worker (:class:`vaedmp.sweep.recovery.Recovering` fails and retries the trial).

One failure stops the sweep instead: a run without the ``objective.metric`` (misspelt, or one
the family does not log), which every trial would meet after its whole training. The trial
records the metric (:data:`UNKNOWN_METRIC_ATTR`), its worker stops, and :func:`check_metric`
turns it into the sweep's error, also before a later run of the command trains anything.
"""

from __future__ import annotations

import json
import math
import time
from typing import TYPE_CHECKING, Any

from vaedmp.errors import ConfigError, VaedmpError
from vaedmp.sweep import tracking
from vaedmp.sweep.spec import SweepSpec
from vaedmp.sweep.storage import WorkerTerminated

if TYPE_CHECKING:  # pragma: no cover
    import optuna


# sweeps log neither a Rerun recording nor Lightning's checkpoint per trial, unless the sweep
# file's overrides turn them back on (model.pt, config.yaml and the figure are always logged)
SWEEP_DEFAULTS = ("tracking.record=false", "tracking.log_checkpoint=false")


#: the trial attribute that records an ``objective.metric`` its run did not log
UNKNOWN_METRIC_ATTR = "unknown_objective_metric"


def check_metric(study: optuna.Study, metric: str) -> None:
    """Refuse ``metric`` when a trial of ``study`` found it missing from its run's metrics.

    Raises:
        ConfigError: ``objective.metric``, with the metrics that trial's run logged.
    """
    for t in study.get_trials(deepcopy=False):
        if t.user_attrs.get(UNKNOWN_METRIC_ATTR) == metric:
            reason = str(t.user_attrs.get("fail_reason", ""))
            logged = reason.split("one of the run's metrics: ", 1)[-1] if reason else "?"
            raise ConfigError(
                "objective.metric",
                metric,
                f"one of the metrics the runs log (trial {t.number}'s run: {logged}); the sweep "
                "stopped after that trial",
            )


def trial_overrides(spec: SweepSpec, params: dict[str, Any]) -> list[str]:
    """The ``section.key=value`` overrides for one trial's parameters (after the spec's own)."""
    return [*SWEEP_DEFAULTS, *spec.overrides, *(f"{k}={json.dumps(v)}" for k, v in params.items())]


def check_trial_configs(spec: SweepSpec) -> None:
    """Load the training config of the sweep's trials before anything of the study is written.

    Loaded: the base config, then with the file's overrides, then with each parameter at each
    end of its range (or at each of its choices), one parameter at a time; each with the
    model family's own value checks (:func:`vaedmp.train.config.check_model_values`), and the
    base config's accelerator and devices on this machine
    (:func:`vaedmp.train.api.check_device`). A key the training config does not have
    (``model.hiden``, ``modle.h``) or a value it refuses would otherwise fail every trial (or
    every trial with that value), after the study and its MLflow runs were created.
    Combinations are not tried: an impossible one (``data.l_sub`` longer than ``data.n_steps``,
    which the data module finds) fails as its own trial.

    With ``ensemble`` > 1 the base config must be one an ensemble can train
    (:func:`vaedmp.train.ensemble.unsupported`: a learned family on one CPU, 32-bit).

    Raises:
        ConfigError: ``base.KEY`` (a bad base config), ``overrides``, ``ensemble``, or
            ``space.NAME`` with the value the training config refused and its reason.
    """
    from vaedmp.train.api import check_device
    from vaedmp.train.config import check_model_values, load_config

    try:
        base = load_config(spec.base, list(SWEEP_DEFAULTS))
        check_model_values(base)
        check_device(base.trainer)  # this worker's machine: every trial would fail on it
    except ConfigError as exc:
        raise ConfigError(f"base.{exc.key}", exc.value, exc.expected) from None
    if spec.ensemble > 1:  # the trials train as ensembles: the base config must allow it
        from vaedmp.train.ensemble import unsupported

        reason = unsupported(base)
        if reason:
            raise ConfigError("ensemble", spec.ensemble, f"1 for this base config ({reason})")
    try:
        load_config(spec.base, trial_overrides(spec, {}))
    except ConfigError as exc:
        raise ConfigError(
            "overrides", spec.overrides, f"overrides the training config accepts ({exc})"
        ) from None
    for p in spec.space:
        for value in p.ends():
            try:
                check_model_values(load_config(spec.base, trial_overrides(spec, {p.name: value})))
            except ConfigError as exc:
                raise ConfigError(
                    f"space.{p.name}", value, f"a value the training config accepts ({exc})"
                ) from None


class TrialObjective:
    """Callable objective for ``study.optimize``: one call trains one configuration.

    Args:
        spec: the sweep.
        tracking_uri: MLflow tracking URI of the parent and child runs.
        experiment_id, parent_run_id: from :func:`vaedmp.sweep.tracking.ensure_parent_run`.
        threads: torch CPU threads per trial (``trainer.num_threads``).
        out_dir: where ``train`` writes checkpoints.
    """

    def __init__(
        self,
        spec: SweepSpec,
        *,
        tracking_uri: str,
        experiment_id: str,
        parent_run_id: str,
        threads: int | None = 1,
        out_dir: str = "outputs",
    ) -> None:
        self.spec = spec
        self.tracking_uri = tracking_uri
        self.experiment_id = experiment_id
        self.parent_run_id = parent_run_id
        self.threads = threads
        self.out_dir = out_dir

    def __call__(self, trial: optuna.Trial) -> float | tuple[float, float]:
        """Train the trial's configuration; returns the objective (and the training seconds)."""
        try:  # a suggest that fails (an earlier trial's other distribution) gets its reason too
            return self.train_one(trial, self.config(trial, self.suggest(trial)))
        except (Exception, WorkerTerminated, SystemExit) as exc:
            if self.record(trial, exc):
                trial.study.stop()  # every trial would train to the end and fail so
            raise

    def train_one(self, trial: optuna.Trial, config: Any) -> float | tuple[float, float]:
        """Train ``config`` as trial ``trial`` through Lightning (its pruning callback too)."""
        from vaedmp.train.api import train

        callbacks = []
        if self.spec.pruner["name"] != "none":
            from optuna_integration import PyTorchLightningPruningCallback

            monitor = self.spec.objective.monitor
            callbacks.append(PyTorchLightningPruningCallback(trial, monitor=monitor))
        start = time.perf_counter()
        result = train(
            config,
            tracking_uri=self.tracking_uri,
            callbacks=callbacks,
            parent_run_id=self.parent_run_id,
            run_name=tracking.trial_run_name(trial.number),
            tags=tracking.trial_tags(trial),
            progress=False,
            out_dir=self.out_dir,
        )
        return self.outcome(trial, result, time.perf_counter() - start)

    def suggest(self, trial: optuna.Trial) -> dict[str, Any]:
        """The trial's parameters, suggested from the sweep's space."""
        return {p.name: p.suggest(trial) for p in self.spec.space}

    def config(self, trial: optuna.Trial, params: dict[str, Any]) -> Any:
        """The trial's training config (also kept as its user attribute ``config``)."""
        from vaedmp.train.config import load_config

        overrides = trial_overrides(self.spec, params)
        overrides.append(f"tracking.experiment={json.dumps(self.spec.experiment_name)}")
        overrides.append(f"tracking.uri={json.dumps(self.tracking_uri)}")
        overrides.append("tracking.enabled=true")
        if self.threads is not None:
            overrides.append(f"trainer.num_threads={int(self.threads)}")
        config = load_config(self.spec.base, overrides)
        trial.set_user_attr(tracking.CONFIG_ATTR, config.to_dict())
        return config

    def outcome(
        self, trial: optuna.Trial, result: Any, elapsed: float
    ) -> float | tuple[float, float]:
        """Record a trained trial's run, time and metrics; its objective value(s).

        Raises:
            ConfigError: the run lacks ``objective.metric``.
            VaedmpError: the objective is NaN or infinite.
        """
        trial.set_user_attr(tracking.RUN_ATTR, result.run_id)
        trial.set_user_attr("train_time_s", round(elapsed, 3))
        finite = {k: float(v) for k, v in result.metrics.items() if _is_number(v)}
        trial.set_user_attr("metrics", {k: v for k, v in finite.items() if k.startswith("val/")})
        value = self.spec.objective.value(finite)
        if not math.isfinite(value):
            raise VaedmpError(f"objective {self.spec.objective.metric} is {value} (diverged)")
        if self.spec.objective.train_time:
            return value, elapsed
        return value

    def record(self, trial: optuna.Trial, exc: BaseException) -> bool:
        """Record why a trial ended early, on the trial and on its MLflow run.

        Pruned (``TrialPruned``) and stopped by SIGTERM: the run ends KILLED. Anything else: the
        reason is the trial's ``fail_reason`` and the run ends FAILED.

        Returns:
            whether the sweep must stop: the run lacked the objective metric (recorded as
            :data:`UNKNOWN_METRIC_ATTR`), which every later trial would miss too.
        """
        import optuna

        ids = (self.tracking_uri, self.experiment_id, self.parent_run_id, trial)
        if isinstance(exc, optuna.TrialPruned):
            tracking.record_failed_trial(*ids, f"pruned: {exc}", status="KILLED")
        elif isinstance(exc, (WorkerTerminated, SystemExit)):  # SIGTERM: Recovering fails it
            tracking.record_failed_trial(*ids, "worker stopped by SIGTERM", status="KILLED")
        else:
            reason = f"{type(exc).__name__}: {exc}"
            trial.set_user_attr("fail_reason", reason[:2000])
            tracking.record_failed_trial(*ids, reason)
            if isinstance(exc, ConfigError) and exc.key == "objective.metric":
                trial.set_user_attr(UNKNOWN_METRIC_ATTR, self.spec.objective.metric)
                return True
        return False


def _is_number(v: Any) -> bool:
    try:
        float(v)
    except (TypeError, ValueError):
        return False
    return True


class TrialProgress:
    """The sweep's progress: one step per trial finished by this command, with the best value.

    :meth:`poll` reads the study (in this process or while worker processes run) and counts
    the trials that finished since the last call (complete, pruned or failed) on a
    :class:`vaedmp.progress.Progress` labelled ``sweep '<study>'``; the best value is that of the
    first objective over every completed trial of the study, earlier ones included. An instance
    is also an Optuna callback (``study.optimize(callbacks=[...])``).

    Args:
        study: the study.
        total: the trials this command runs.
        direction: ``minimize`` or ``maximize`` (the first objective's).
    """

    def __init__(self, study: optuna.Study, total: int, direction: str = "minimize") -> None:
        from vaedmp.progress import Progress

        self.study = study
        label = f"sweep {study.study_name!r}"
        self.progress = Progress(total, label, minimize=direction != "maximize")
        self.seen: set[int] = set()
        for t in self._finished(study):
            self.seen.add(t.number)
            self._offer(t)

    @staticmethod
    def _finished(study: optuna.Study) -> list[optuna.trial.FrozenTrial]:
        from optuna.trial import TrialState

        done = (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)
        return sorted(study.get_trials(deepcopy=False, states=done), key=lambda t: t.number)

    @staticmethod
    def _objective(trial: optuna.trial.FrozenTrial) -> float | None:
        """A completed trial's first objective; None for any other trial.

        A pruned trial's stored value is its last intermediate, the pruner's monitor (an MSE of
        some epoch), not the objective: it is neither shown as its value nor the best.
        """
        from optuna.trial import TrialState

        if trial.state == TrialState.COMPLETE and trial.values:
            return float(trial.values[0])
        return None

    def _offer(self, trial: optuna.trial.FrozenTrial) -> None:
        value = self._objective(trial)
        if value is not None:
            self.progress.offer(value)

    def _outcome(self, trial: optuna.trial.FrozenTrial) -> str:
        """``trial 3 complete value 0.081``, ``trial 4 pruned after 9 epochs`` or ``trial 5 fail``.

        The pruning callback reports at step ``current_epoch`` (0-based): step 8 is 9 epochs.
        """
        from optuna.trial import TrialState

        text = f"trial {trial.number} {trial.state.name.lower()}"
        value = self._objective(trial)
        if value is not None:
            return f"{text} value {value:.6g}"
        if trial.state == TrialState.PRUNED and trial.last_step is not None:
            return f"{text} after {trial.last_step + 1} epochs"
        return text

    def poll(self, study: optuna.Study) -> int:
        """Count the trials finished since the last poll; returns how many were new."""
        new = [t for t in self._finished(study) if t.number not in self.seen]
        for t in new:
            self.seen.add(t.number)
            self._offer(t)
            self.progress.step(self._outcome(t))
        return len(new)

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        """Optuna callback: poll after each trial of this process."""
        self.poll(study)
