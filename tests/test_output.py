"""Progress and quiet output: step k of n with elapsed and remaining time (a bar on a terminal,
lines otherwise); Lightning's banners, MLflow's database set-up lines and known-harmless warnings
off stderr, scoped to a command or a call, while real warnings and errors still show."""

from __future__ import annotations

import logging
import os
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

from vaedmp.progress import Progress, duration, quiet_output, timing

ROOT = Path(__file__).parents[1]
#: the chatter that must stay off the default output
CHATTER = (
    "GPU available",
    "TPU available",
    "litlogger",
    "Context impl SQLiteImpl",
    "non-transactional DDL",
    "Creating initial MLflow database tables",
    "Updating database tables",
    "You defined a `validation_step` but have no `val_dataloader`",
    "Attempting to set identical",
)


def test_progress_lines_count_steps_with_best_elapsed_and_remaining(caplog):
    caplog.set_level(logging.INFO, logger="vaedmp.progress")
    p = Progress(4, "sweep 's'", bar=False)
    p.t0 -= 30.0  # as if the first step took 30 s
    first = p.step("trial 0 complete", value=0.5)
    assert first == "sweep 's' 1/4 (25%) trial 0 complete; best 0.5; elapsed 30s, remaining ~1m30s"
    p.step(value=0.7)  # worse: the best stays
    p.step(value=0.2)
    last = p.step(value=float("nan"))  # a failed trial has no value
    assert "4/4 (100%)" in last and "best 0.2" in last and last.endswith("remaining 0s")
    assert [r.getMessage() for r in caplog.records if r.name == "vaedmp.progress"][0] == first
    up = Progress(2, "m", bar=False, minimize=False)
    up.step(value=1.0)
    up.step(value=3.0)
    assert up.best == 3.0
    assert duration(42.4) == "42s" and duration(185) == "3m05s" and duration(3720) == "1h02m"
    assert timing(10, 0, 3) == "elapsed 10s, remaining unknown"


def _read_all(master: int) -> str:
    """Everything written to a pseudo-terminal whose other end is closed.

    One ``os.read`` returns what the terminal has passed on so far, which under load can be the
    first of the two bar lines only; the reads end at EOF (EIO on Linux) or after 5 s of silence.
    """
    import select

    chunks = []
    while select.select([master], [], [], 5.0)[0]:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the slave end is closed and everything was read
            break
        if not chunk:
            break
        chunks.append(chunk)
    return b"".join(chunks).decode()


def test_progress_draws_a_bar_on_a_terminal_and_logs_nothing(caplog):
    """On a real pseudo-terminal the reporter redraws one bar line; the logger gets no line."""
    caplog.set_level(logging.INFO, logger="vaedmp.progress")
    master, slave = os.openpty()
    try:
        with os.fdopen(slave, "w", closefd=False) as tty:
            assert tty.isatty()
            p = Progress(2, "report", stream=tty)
            assert p.bar  # a TTY and INFO shown
            p.step("experiment a done")
            p.step("experiment b done")
        os.close(slave)
        slave = None
        text = _read_all(master)
    finally:
        os.close(master)
        if slave is not None:
            os.close(slave)
    assert text.count("\r[") == 2 and "[############............] report 1/2 (50%)" in text
    assert "[########################] report 2/2 (100%)" in text and text.endswith("\n")
    assert not [r for r in caplog.records if r.name == "vaedmp.progress"]


def test_quiet_output_drops_the_chatter_only_and_only_inside(caplog, recwarn, monkeypatch):
    """The known records and warnings are dropped inside the scope; other records of the same
    loggers, a user's warning and a real library warning still show; after the scope
    everything shows again."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    caplog.set_level(logging.INFO)
    rank_zero = logging.getLogger("lightning.pytorch.utilities.rank_zero")
    db = logging.getLogger("mlflow.store.db.utils")
    alembic = logging.getLogger("alembic.runtime.migration")
    for logger in (rank_zero, db, alembic):
        # what earlier tests of the session did to these loggers (MLflow turns propagation off,
        # migrations raise levels) must not decide what this test sees
        caplog.set_level(logging.INFO, logger=logger.name)
        monkeypatch.setattr(logger, "propagate", True)
        monkeypatch.setattr(logger, "disabled", False)

    def emit() -> None:
        rank_zero.info("GPU available: False, used: False")
        rank_zero.info("💡 Tip: For seamless cloud logging, try installing [litlogger](...)")
        rank_zero.info("`Trainer.fit` stopped: `max_epochs=2` reached.")
        db.info("Creating initial MLflow database tables...")
        alembic.info("Context impl SQLiteImpl.")
        alembic.info("Will assume non-transactional DDL.")
        alembic.error("Can't locate revision identified by 'abc'")
        fig, ax = plt.subplots()
        ax.set_xlim(1.0, 1.0)  # matplotlib's real warning: identical limits
        plt.close(fig)
        warnings.warn("the user's own warning", UserWarning, stacklevel=1)
        with np.errstate(divide="warn"):
            np.log(np.zeros(1))  # numpy's real RuntimeWarning
        warnings.warn_explicit(  # what MLflow's SQL store makes SQLAlchemy say once a process
            "The ``noload`` loader strategy is deprecated and will be removed in a future release.",
            DeprecationWarning,
            "sqlalchemy_store.py",
            356,
            module="mlflow.store.tracking.sqlalchemy_store",
        )
        warnings.warn_explicit(  # Lightning fitting a closed-form model (no optimiser)
            "`LightningModule.configure_optimizers` returned `None`, this fit will run with no "
            "optimizer",
            UserWarning,
            "optimizer.py",
            183,
            module="lightning.pytorch.core.optimizer",
        )

    warnings.simplefilter("always")
    with quiet_output():
        assert os.environ["MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR"] == "false"
        emit()
    names = (rank_zero.name, db.name, alembic.name)
    inside = [r.getMessage() for r in caplog.records if r.name in names]
    assert inside == [
        "`Trainer.fit` stopped: `max_epochs=2` reached.",
        "Can't locate revision identified by 'abc'",
    ]
    shown = [str(w.message) for w in recwarn]
    assert "the user's own warning" in shown
    assert any("divide by zero" in m for m in shown)
    assert not any("identical" in m for m in shown)
    assert not any("noload" in m for m in shown)
    assert not any("configure_optimizers" in m for m in shown)
    assert os.environ.get("MLFLOW_ENABLE_ARTIFACTS_PROGRESS_BAR") != "false"
    caplog.clear()
    recwarn.clear()
    emit()  # outside the scope nothing is filtered
    assert len([r for r in caplog.records if r.name in names]) == 7
    assert any("identical" in str(w.message) for w in recwarn)
    assert any("noload" in str(w.message) for w in recwarn)
    assert any("configure_optimizers" in str(w.message) for w in recwarn)


_USER_CODE = """
import sys, warnings
import numpy as np
import vaedmp.train.api as api
from vaedmp.cli import main

real_train = api.train

def train(*args, **kwargs):  # the user's wrapper: warns, then trains for real
    warnings.warn("USER WARNING: check the data", UserWarning, stacklevel=2)
    np.log(np.zeros(1))  # numpy's own RuntimeWarning
    return real_train(*args, **kwargs)

api.train = train
sys.exit(main(sys.argv[1:]))
"""


def _vaedmp(tmp_path: Path, *args: str, user_code: bool = False) -> subprocess.CompletedProcess:
    """``vaedmp ARGS`` in a subprocess in ``tmp_path``, stdout and stderr pipes (not a TTY)."""
    env = {**os.environ, "PYTHONWARNINGS": "", "VAEDMP_WORKERS": "1"}
    env.pop("MLFLOW_TRACKING_URI", None)
    cmd = (
        [sys.executable, "-c", textwrap.dedent(_USER_CODE)]
        if user_code
        else [
            sys.executable,
            "-m",
            "vaedmp",
        ]
    )
    return subprocess.run(
        [*cmd, *args], cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600
    )


def _no_chatter(err: str) -> None:
    for text in CHATTER:
        assert text not in err, f"{text!r} on stderr:\n{err}"


def test_fit_shows_epoch_progress_and_no_chatter_but_real_warnings(tmp_path):
    """``vaedmp fit`` on a fresh SQLite store, stderr a pipe: epoch k of n with elapsed and
    remaining time, none of the banners or database set-up lines, results on stdout; the
    user's warning and numpy's warning still reach stderr."""
    uri = f"sqlite:///{tmp_path / 'fresh.db'}"
    p = _vaedmp(
        tmp_path,
        "fit",
        "-c",
        str(ROOT / "configs" / "tiny.yaml"),
        "--tracking.uri",
        uri,
        user_code=True,
    )
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "fresh.db").is_file()  # the store was created in this call
    lines = re.findall(r"^vae_dmp epoch (\d)/2 .*elapsed \w+, remaining (\S+)\)$", p.stderr, re.M)
    assert [k for k, _ in lines] == ["1", "2"], p.stderr
    assert lines[0][1].startswith("~") and lines[1][1] == "0s"
    _no_chatter(p.stderr)
    assert "USER WARNING: check the data" in p.stderr
    assert "RuntimeWarning: divide by zero" in p.stderr
    assert "MSE (rad^2)" in p.stdout and "epoch 1/2" not in p.stdout


@pytest.mark.slow  # trains a reduced model and draws the smoothness figures (~40 s)
def test_experiment_shows_run_progress_and_no_chatter(tmp_path):
    uri = f"sqlite:///{tmp_path / 'fresh.db'}"
    p = _vaedmp(
        tmp_path,
        "experiment",
        "smoothness",
        "--mode",
        "reduced",
        "--tracking-uri",
        uri,
        user_code=True,
    )
    assert p.returncode == 0, p.stderr
    line = re.search(r"^training runs 1/1 \(100%\) vae_dmp_2d: .*$", p.stderr, re.M)
    assert line is not None, p.stderr
    assert re.search(r"; elapsed \w+, remaining 0s$", line.group(0))
    _no_chatter(p.stderr)
    assert "USER WARNING: check the data" in p.stderr
    assert "training runs" not in p.stdout


def test_sweep_progress_counts_only_completed_trials_as_the_best(caplog):
    """A pruned trial's stored value is its last intermediate (the pruner's monitor, an MSE of
    some epoch), not the objective: the sweep's progress line names its epochs, never its value,
    and the best stays that of the completed trials."""
    import optuna

    from vaedmp.sweep.objective import TrialProgress

    caplog.set_level(logging.INFO, logger="vaedmp.progress")
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="minimize")
    tracker = TrialProgress(study, 3)
    done = study.ask()
    study.tell(done, 0.08)
    pruned = study.ask()
    for step, value in enumerate((0.03, 0.01)):  # intermediates far below the objective
        pruned.report(value, step)
    study.tell(pruned, state=optuna.trial.TrialState.PRUNED)
    failed = study.ask()
    study.tell(failed, state=optuna.trial.TrialState.FAIL)
    assert tracker.poll(study) == 3
    lines = [r.getMessage() for r in caplog.records if r.name == "vaedmp.progress"]
    assert "trial 0 complete value 0.08; best 0.08" in lines[0]
    assert "trial 1 pruned after 2 epochs; best 0.08" in lines[1]
    assert "value" not in lines[1].split(";")[0]
    assert "trial 2 fail; best 0.08" in lines[2]
