"""One light sweep worker for the load test and the scale benchmark (no torch in this process).

    python tests/sweep_scale_worker.py CONFIG.json

CONFIG holds ``spec`` (a sweep spec dict), ``storage`` (the ``--storage`` URL), ``tracking_uri``
(an MLflow server, or null for no MLflow), ``sleep`` (seconds of one trial, in ``steps`` equal
parts), ``worker_index`` (offsets the sampler seed), ``go`` (a file to wait for after start-up, or
null) and ``timings`` (a file to write the
storage calls' durations to, or null). The worker goes through the platform's own worker path,
:func:`vaedmp.sweep.runner.run_worker` (storage, heartbeats, dead-worker recovery, retries, the
budget); its objective, :class:`StandIn`, sleeps instead of training but opens a real MLflow
child run under the study's parent run and reports an intermediate value every step (pruning).
"""

from __future__ import annotations

import json
import os
import random
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import optuna

from vaedmp.sweep import tracking
from vaedmp.sweep.runner import run_worker
from vaedmp.train import tracking as run_tracking

TIMED = {
    "create_new_trial": "ask",
    "set_trial_state_values": "tell",
    "set_trial_intermediate_value": "report",
}


class StandIn:
    """The stand-in objective: ``(alpha - 20)^2``-like values over ``steps`` reports.

    The value of step s is ``v (1 + 1 / (s + 1))`` with ``v = (alpha - 20)^2 / 100`` plus noise,
    so trials worse than the median at a step are pruned by the median pruner.
    """

    def __init__(self, sleep: float, steps: int, tracking_uri: str | None) -> None:
        self.sleep, self.steps, self.uri = sleep, steps, tracking_uri
        self.client = run_tracking.client(tracking_uri) if tracking_uri else None

    def __call__(self, trial: optuna.Trial) -> float:
        alpha = trial.suggest_float("model.alpha", 5.0, 50.0)
        value = (alpha - 20.0) ** 2 / 100.0 + random.random()
        run_id = self._open_run(trial)
        for step in range(self.steps):
            time.sleep(self.sleep / self.steps)
            current = value * (1.0 + 1.0 / (step + 1))
            if self.client is not None:
                self.client.log_metric(run_id, "val/loss", current, step=step)
            trial.report(current, step)
            if trial.should_prune():
                self._close_run(run_id, "KILLED")
                raise optuna.TrialPruned(f"pruned at step {step}")
        if self.client is not None:
            self.client.log_metric(run_id, "objective", value, step=self.steps)
        self._close_run(run_id, "FINISHED")
        return value

    def _open_run(self, trial: optuna.Trial) -> str | None:
        if self.client is None:
            return None
        study = trial.study
        parent = study.user_attrs[tracking.PARENT_ATTR]
        run = self.client.create_run(
            study.user_attrs[tracking.EXPERIMENT_ATTR],
            run_name=tracking.trial_run_name(trial.number),
            tags={**tracking.trial_tags(trial), run_tracking.PARENT_TAG: parent},
        )
        trial.set_user_attr(tracking.RUN_ATTR, run.info.run_id)
        return run.info.run_id

    def _close_run(self, run_id: str | None, status: str) -> None:
        if self.client is not None and run_id is not None:
            self.client.set_terminated(run_id, status)


def time_storage_calls(durations: dict[str, list[float]]) -> None:
    """Wrap the storage methods of :data:`TIMED` on every new study of this process."""
    original = optuna.load_study

    def load_study(*args, **kwargs):
        study = original(*args, **kwargs)
        storage = study._storage
        for method, name in TIMED.items():
            durations.setdefault(name, [])
            setattr(storage, method, _timed(getattr(storage, method), durations[name]))
        return study

    optuna.load_study = load_study  # the runner calls optuna.load_study at run time


def _timed(fn, out: list[float]):
    def call(*args, **kwargs):
        start = time.perf_counter()
        try:
            return fn(*args, **kwargs)
        finally:
            out.append(time.perf_counter() - start)

    return call


def say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def main(path: str) -> int:
    config = json.loads(Path(path).read_text())
    durations: dict[str, list[float]] = {}
    if config.get("timings"):
        time_storage_calls(durations)
    objective = StandIn(config["sleep"], config["steps"], config.get("tracking_uri"))
    say(f"READY {os.getpid()}")
    if config.get("go"):
        while not Path(config["go"]).exists():
            time.sleep(0.01)
    ran = run_worker(
        config["spec"],
        config["storage"],
        tracking_uri=config.get("tracking_uri"),
        worker_index=int(config.get("worker_index", 0)),
        objective=objective,
    )
    if config.get("timings"):
        Path(config["timings"]).write_text(json.dumps(durations))
    say(f"DONE {ran}")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1]))
