"""One process per run: ``train`` holds ``<checkpoint_dir>/run.lock`` while the run trains."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import lightning.pytorch as pl
import pytest

from conftest import tiny_run_config
from vaedmp.errors import VaedmpError
from vaedmp.train import run_lock
from vaedmp.train.run_lock import RunBusyError


def _client(uri):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


class _TryTheLock(pl.Callback):
    """At each epoch end, try to take the training run's lock, as a second process would."""

    def __init__(self, out_dir: Path):
        self.out_dir, self.refusals = out_dir, []

    def on_train_epoch_end(self, trainer, pl_module):
        (ckpt_dir,) = (self.out_dir / "checkpoints").iterdir()
        with pytest.raises(RunBusyError) as err:
            run_lock.hold(ckpt_dir, ckpt_dir.name).release()
        self.refusals.append(str(err.value))


def test_a_run_holds_its_lock_while_it_trains_and_frees_it_when_it_ends(train_tiny, tmp_path):
    probe = _TryTheLock(tmp_path)
    res = train_tiny(tiny_run_config(epochs=2), callbacks=[probe])
    assert len(probe.refusals) == 2  # refused at both epochs: the run held it throughout
    assert f"pid {os.getpid()} on " in probe.refusals[0] and res.run_id in probe.refusals[0]
    run_lock.hold(res.checkpoint_path.parent, res.run_id).release()  # free once it ended


HOLDER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from vaedmp.train import run_lock
    lock = run_lock.hold(Path(sys.argv[1]), sys.argv[2])
    print("held", flush=True)
    time.sleep(600)
    """
)


def _files(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir()) if p.name != "run.lock"}


def test_a_resume_while_another_process_trains_the_run_is_refused_untouched(
    train_tiny, mlflow_uri, tmp_path
):
    """Both would have trained the run: two writers of last.ckpt, each metric twice per step.

    The holder stands for a ``vaedmp fit`` still training the run; once it dies (kill -9, so
    nothing of it cleans up), the kernel frees the lock and the resume continues the run.
    """
    first = train_tiny(tiny_run_config(epochs=2))
    ckpt_dir = first.checkpoint_path.parent
    cl = _client(mlflow_uri)
    cl.update_run(first.run_id, "RUNNING")  # as MLflow shows a run still training
    holder = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(ckpt_dir), first.run_id],
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline().strip() == "held"
        files = _files(ckpt_dir)
        losses = cl.get_metric_history(first.run_id, "train/loss")
        with pytest.raises(RunBusyError) as err:
            train_tiny(tiny_run_config(epochs=4), resume=first.run_id)
        msg = str(err.value)
        assert f"run {first.run_id} is being trained by another process (pid {holder.pid} on " in (
            msg
        )
        assert str(ckpt_dir / "run.lock") in msg
        # untouched: status, metrics, checkpoints
        assert cl.get_run(first.run_id).info.status == "RUNNING"
        assert cl.get_metric_history(first.run_id, "train/loss") == losses
        assert _files(ckpt_dir) == files
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=30)
    res = train_tiny(tiny_run_config(epochs=4), resume=first.run_id)
    assert res.run_id == first.run_id and cl.get_run(res.run_id).info.status == "FINISHED"
    steps = [m.step for m in cl.get_metric_history(res.run_id, "train/loss")]
    assert len(steps) == len(set(steps)) == 4  # each epoch once


def test_a_checkpoint_folder_that_cannot_be_made_fails_the_new_run_not_leaves_it_running(
    train_tiny, mlflow_uri, tmp_path
):
    """A fresh run whose out_dir is a file: one line, and the run it created ends FAILED."""
    blocker = tmp_path / "results.csv"
    blocker.write_text("a,b\n")
    with pytest.raises(VaedmpError, match=r"cannot write the checkpoint folder .*results.csv"):
        train_tiny(tiny_run_config(epochs=2), out_dir=blocker)
    cl = _client(mlflow_uri)
    (run,) = cl.search_runs([cl.get_experiment_by_name("test").experiment_id])
    assert run.info.status == "FAILED"
    assert "cannot write the checkpoint folder" in run.data.tags["vaedmp.failure"]
