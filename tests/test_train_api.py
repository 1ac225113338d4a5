"""train() and load_run() end to end on tiny synthetic data with a real SQLite MLflow store."""

from __future__ import annotations

import math
from pathlib import Path

import lightning.pytorch as pl
import numpy as np
import pytest
import torch

from conftest import tiny_model, tiny_run_config
from vaedmp.errors import VaedmpError
from vaedmp.train.api import train
from vaedmp.train.callbacks import anneal_c
from vaedmp.train.runs import load_run


def tiny_config(epochs=2, model=None, **trainer):
    return tiny_run_config(epochs, model, **trainer)


def _client(uri):
    from mlflow.tracking import MlflowClient

    return MlflowClient(tracking_uri=uri)


def test_train_tracks_everything_in_mlflow(tiny_demos, mlflow_uri, tmp_path):
    cfg = tiny_config(epochs=2)
    cfg["tracking"]["record"] = True
    res = train(
        cfg,
        demos=tiny_demos,
        tracking_uri=mlflow_uri,
        out_dir=tmp_path / "out",
        progress=False,
        tags={"purpose": "test"},
        run_name="tiny-run",
    )
    cl = _client(mlflow_uri)
    run = cl.get_run(res.run_id)
    assert run.info.status == "FINISHED" and run.info.run_name == "tiny-run"
    assert cl.get_experiment(run.info.experiment_id).name == "test"
    assert run.data.params["model.latent_dim"] == "2"
    assert run.data.params["data.hash"] == tiny_demos.content_hash()
    assert run.data.tags["vaedmp.data.hash"] == tiny_demos.content_hash()
    assert run.data.tags["purpose"] == "test"
    # per-epoch metrics (two epochs) and the whole-demonstration errors per class
    assert len(cl.get_metric_history(res.run_id, "train/loss")) == 2
    assert [m.value for m in cl.get_metric_history(res.run_id, "train/anneal_c")] == pytest.approx(
        [anneal_c(0, 4), anneal_c(1, 4)]
    )
    keys = set(run.data.metrics)
    val_classes = sorted(set(res.datamodule.demos_val.labels))
    for c in val_classes:
        assert f"val/recon_mse/{c}" in keys and f"val/gen_mse/{c}" in keys
    assert {"train/recon_mse", "train/gen_mse", "val/recon_mse", "val/gen_mse"} <= keys
    assert all(math.isfinite(v) for v in res.metrics.values())
    arts = {a.path for a in cl.list_artifacts(res.run_id)}
    assert {"config.yaml", "model.pt", "figures", "checkpoints", "recording.rrd"} <= arts
    assert res.checkpoint_path.is_file()
    assert res.checkpoint_path.parent == (tmp_path / "out" / "checkpoints" / res.run_id).resolve()
    # model.pt is plain tensors: loadable with weights_only=True
    import mlflow.artifacts

    pt = mlflow.artifacts.download_artifacts(
        run_id=res.run_id,
        artifact_path="model.pt",
        dst_path=str(tmp_path / "dl"),
        tracking_uri=mlflow_uri,
    )
    payload = torch.load(pt, weights_only=True)
    assert payload["family"] == "vae_dmp" and payload["config"]["n_dims"] == tiny_demos.n_dims
    assert np.allclose(payload["stats"]["mean"].numpy(), res.datamodule.stats[0])
    # load_run rebuilds the same model
    loaded = load_run(res.run_id, mlflow_uri, demos=tiny_demos)
    x = torch.as_tensor(res.demos.normalised(), dtype=torch.float32)
    with torch.no_grad():
        assert torch.allclose(loaded.model.generate(x).x, res.model.generate(x).x)
    assert loaded.config == res.config
    assert np.allclose(loaded.demos.mean, res.demos.mean)


def test_same_seed_same_weights(tiny_demos, tmp_path):
    cfg = tiny_config(epochs=2)
    cfg["tracking"]["enabled"] = False
    a = train(cfg, demos=tiny_demos, progress=False, out_dir=tmp_path / "a")
    b = train(cfg, demos=tiny_demos, progress=False, out_dir=tmp_path / "b")
    cfg["seed"] = 1
    c = train(cfg, demos=tiny_demos, progress=False, out_dir=tmp_path / "c")
    sa, sb, sc = (r.model.state_dict() for r in (a, b, c))
    assert sa.keys() == sb.keys()
    assert all(torch.equal(sa[k], sb[k]) for k in sa)
    assert not all(torch.equal(sa[k], sc[k]) for k in sa)


def test_joint_dmp_is_fitted_in_closed_form(tiny_demos, mlflow_uri, tmp_path):
    cfg = tiny_config(epochs=1, model={"family": "joint_dmp", "n_basis": 10})
    res = train(cfg, demos=tiny_demos, tracking_uri=mlflow_uri, out_dir=tmp_path, progress=False)
    assert res.model.fitted
    assert res.metrics["train/gen_mse"] < 1e-2  # the fit reproduces its training demonstrations
    assert _client(mlflow_uri).get_run(res.run_id).info.status == "FINISHED"


def test_plain_vae_logs_reconstruction_only(tiny_demos, tmp_path):
    cfg = tiny_config(epochs=1, model={"family": "vae", "latent_dim": 2, "hidden": 16})
    cfg["tracking"]["enabled"] = False
    res = train(cfg, demos=tiny_demos, progress=False, out_dir=tmp_path)
    assert "val/recon_mse" in res.metrics and "val/gen_mse" not in res.metrics


class _PoisonAt(pl.Callback):
    """Makes the weights NaN at the start of an epoch (an injected divergence)."""

    def __init__(self, epoch):
        self.epoch = epoch

    def on_train_epoch_start(self, trainer, pl_module):
        if trainer.current_epoch == self.epoch:
            with torch.no_grad():
                for p in pl_module.model.parameters():
                    p.fill_(float("nan"))


def test_nan_loss_stops_with_a_clear_error_and_keeps_the_last_good_checkpoint(
    train_tiny, mlflow_uri, tmp_path
):
    cfg = tiny_config(epochs=4)
    with pytest.raises(VaedmpError, match=r"training loss is nan at epoch 2, step \d+") as err:
        train_tiny(cfg, callbacks=[_PoisonAt(2)])
    assert "last good checkpoint" in str(err.value)
    cl = _client(mlflow_uri)
    (run,) = cl.search_runs([cl.get_experiment_by_name("test").experiment_id])
    assert run.info.status == "FAILED"
    assert "training loss is nan" in run.data.tags["vaedmp.failure"]
    ckpt = torch.load(tmp_path / "checkpoints" / run.info.run_id / "last.ckpt", weights_only=False)
    assert ckpt["epoch"] == 1  # the last finished epoch before the bad one
    assert all(
        torch.isfinite(v).all() for v in ckpt["state_dict"].values() if v.is_floating_point()
    )


class _LastCheckpointAtEpochStart(pl.Callback):
    """The epoch in last.ckpt at the start of every epoch (None: no file yet); raises at
    the start of epoch ``fail_at``."""

    def __init__(self, fail_at: int | None = None):
        self.seen: list[int | None] = []
        self.fail_at = fail_at

    def on_train_epoch_start(self, trainer, pl_module):
        last = Path(trainer.checkpoint_callback.dirpath) / "last.ckpt"
        self.seen.append(torch.load(last, weights_only=False)["epoch"] if last.is_file() else None)
        if trainer.current_epoch == self.fail_at:
            raise RuntimeError(f"stopped at the start of epoch {self.fail_at}")


@pytest.mark.parametrize(("every_s", "seen"), [(0, [None, 0, 1, 2, 3]), (1000, [None, 0, 0, 0, 0])])
def test_checkpoints_are_written_at_most_every_checkpoint_every_s(train_tiny, every_s, seen):
    """The first epoch is written, then one at most every checkpoint_every_s seconds; the last
    epoch always is, when the fit ends."""
    watch = _LastCheckpointAtEpochStart()
    res = train_tiny(tiny_config(epochs=5, checkpoint_every_s=every_s), callbacks=[watch])
    assert watch.seen == seen
    assert torch.load(res.checkpoint_path, weights_only=False)["epoch"] == 4
    folder = res.checkpoint_path.parent
    assert sorted(p.name for p in folder.glob("*.ckpt")) == ["epoch4.ckpt", "last.ckpt"]


def test_an_error_writes_the_last_finished_epoch_and_the_resume_continues_it_exactly(
    train_tiny, tiny_demos, mlflow_uri, tmp_path
):
    """An epoch that was only kept in memory is written when the fit stops with an error, and
    resuming from it gives the weights of an uninterrupted run."""
    cfg = tiny_config(epochs=5, checkpoint_every_s=1000)
    watch = _LastCheckpointAtEpochStart(fail_at=3)
    with pytest.raises(RuntimeError, match="stopped at the start of epoch 3"):
        train_tiny(cfg, callbacks=[watch])
    assert watch.seen == [None, 0, 0, 0]  # epochs 1 and 2 were in memory only
    cl = _client(mlflow_uri)
    (run,) = cl.search_runs([cl.get_experiment_by_name("test").experiment_id])
    folder = tmp_path / "checkpoints" / run.info.run_id
    assert sorted(p.name for p in folder.glob("*.ckpt")) == ["epoch2.ckpt", "last.ckpt"]
    assert torch.load(folder / "last.ckpt", weights_only=False)["epoch"] == 2
    res = train_tiny(cfg, resume=run.info.run_id)
    steps = [m.step for m in cl.get_metric_history(res.run_id, "train/loss")]
    assert len(steps) == len(set(steps)) == 5
    whole = tiny_config(epochs=5)
    whole["tracking"]["enabled"] = False
    ref = train(whole, demos=tiny_demos, out_dir=tmp_path / "ref", progress=False)
    sa, sb = res.model.state_dict(), ref.model.state_dict()
    assert all(torch.allclose(sa[k], sb[k], atol=1e-6) for k in sa)


class TrialPruned(Exception):
    """Named like optuna.TrialPruned (checked by class name)."""


class _Prune(pl.Callback):
    def on_train_epoch_end(self, trainer, pl_module):
        raise TrialPruned("pruned at epoch 0")


def test_pruned_run_ends_killed(train_tiny, mlflow_uri):
    with pytest.raises(TrialPruned):
        train_tiny(tiny_config(epochs=3), callbacks=[_Prune()], parent_run_id="parent123")
    cl = _client(mlflow_uri)
    (run,) = cl.search_runs([cl.get_experiment_by_name("test").experiment_id])
    assert run.info.status == "KILLED"
    assert run.data.tags["mlflow.parentRunId"] == "parent123"
    assert "pruned at epoch 0" in run.data.tags["vaedmp.failure"]


@pytest.mark.slow  # a resume fault test (tests/test_train_cli.py has the quick one)
def test_resume_continues_run_and_annealing(train_tiny, tiny_demos, mlflow_uri, tmp_path):
    first = train_tiny(tiny_config(epochs=2))
    steps_per_epoch = len(first.datamodule.train_dataloader())
    res = train_tiny(tiny_config(epochs=4), resume=first.run_id)
    assert res.run_id == first.run_id
    cl = _client(mlflow_uri)
    hist = cl.get_metric_history(res.run_id, "train/anneal_c")
    assert [m.value for m in sorted(hist, key=lambda m: m.step)] == pytest.approx(
        [anneal_c(t, 4) for t in range(4)]
    )
    loss_steps = sorted(m.step for m in cl.get_metric_history(res.run_id, "train/loss"))
    assert len(set(loss_steps)) == 4  # two epochs before, two after the resume
    assert max(loss_steps) >= 4 * steps_per_epoch - 1
    assert cl.get_run(res.run_id).info.status == "FINISHED"
    # the resumed run's weights equal an uninterrupted run's
    whole = tiny_config(epochs=4)
    whole["tracking"]["enabled"] = False
    ref = train(whole, demos=tiny_demos, out_dir=tmp_path / "ref", progress=False)
    sa, sb = res.model.state_dict(), ref.model.state_dict()
    assert all(torch.allclose(sa[k], sb[k], atol=1e-6) for k in sa)


def test_a_resume_from_the_first_epoch_checkpoint_keeps_writing_last_ckpt(train_tiny):
    """last.ckpt of a run's first epoch is a copy of epoch0.ckpt, serialised before
    Lightning knew of last.ckpt; resumed from it, Lightning's version counter wrote the new
    epochs to last-v1.ckpt and left last.ckpt at epoch 0, so a second crash lost every epoch
    since (a CI run hit it: kill -9 between epoch1.ckpt and its copy). Now last.ckpt follows."""
    first = train_tiny(tiny_config(epochs=1))
    folder = first.checkpoint_path.parent
    assert torch.load(first.checkpoint_path, weights_only=False)["epoch"] == 0
    res = train_tiny(tiny_config(epochs=3), resume=first.run_id)
    assert res.checkpoint_path == first.checkpoint_path
    assert torch.load(res.checkpoint_path, weights_only=False)["epoch"] == 2
    assert sorted(p.name for p in folder.glob("*.ckpt")) == ["epoch2.ckpt", "last.ckpt"]
    again = train_tiny(tiny_config(epochs=4), resume=first.run_id)  # and from there on
    assert torch.load(again.checkpoint_path, weights_only=False)["epoch"] == 3


def test_unknown_run_ids_are_named(mlflow_uri):
    from vaedmp.train import tracking

    with pytest.raises(VaedmpError, match="no MLflow tracking store at .*mlflow.db"):
        load_run("deadbeef", mlflow_uri)  # no store yet: it is named, and none is created
    assert not (Path.cwd() / "mlflow.db").exists()
    tracking.client(mlflow_uri)  # an empty store
    with pytest.raises(VaedmpError, match="deadbeef"):
        load_run("deadbeef", mlflow_uri)
    with pytest.raises(VaedmpError, match="deadbeef"):
        train(tiny_config(), tracking_uri=mlflow_uri, resume="deadbeef")


@pytest.mark.parametrize(
    "accelerator, says",
    [("gpu", "use auto or cpu"), ("cuda", "use auto or cpu"), ("mps", "an Apple MPS device")],
)
def test_an_accelerator_the_machine_lacks_is_refused_before_any_run(
    tiny_demos, mlflow_uri, tmp_path, monkeypatch, accelerator, says
):
    """Lightning's 'No supported gpu backend found!' came as a traceback after the run started."""
    from vaedmp.errors import ConfigError

    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)  # as on a CPU wheel
    monkeypatch.setattr(torch.backends.mps, "is_available", lambda: False)
    with pytest.raises(ConfigError) as err:
        train(tiny_config(accelerator=accelerator), tracking_uri=mlflow_uri, demos=tiny_demos)
    assert err.value.key == "trainer.accelerator" and says in str(err.value)
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "outputs").exists()


@pytest.mark.parametrize(
    "gpus, accelerator, devices, says",
    [
        # `fit --trainer.devices 2` on the CPU trained in two processes and left two FINISHED
        # MLflow runs; now refused by the config itself (test_train_config), these by the machine
        (0, "auto", -1, "1 or 'auto' on a CPU or MPS device"),
        (0, "cpu", [0], "1 or 'auto' on a CPU or MPS device"),
        (2, "cpu", "0,", "1 or 'auto' on a CPU or MPS device"),
        (2, "auto", "auto", "here it means all 2 GPUs"),
        (2, "gpu", -1, "here it means all 2 GPUs"),
        (2, "cuda", [2], "a GPU index below 2"),
        (1, "gpu", "3,", "a GPU index below 1"),
    ],
)
def test_devices_that_resolve_to_several_or_none_are_refused_before_any_run(
    tiny_demos, mlflow_uri, tmp_path, monkeypatch, gpus, accelerator, devices, says
):
    from vaedmp.errors import ConfigError
    from vaedmp.train.api import check_device
    from vaedmp.train.config import load_config

    monkeypatch.setattr(torch.cuda, "is_available", lambda: gpus > 0)  # the GPUs torch sees
    monkeypatch.setattr(torch.cuda, "device_count", lambda: gpus)
    cfg = tiny_config(accelerator=accelerator, devices=devices)
    with pytest.raises(ConfigError) as err:
        train(cfg, tracking_uri=mlflow_uri, demos=tiny_demos)
    assert err.value.key == "trainer.devices" and says in str(err.value), str(err.value)
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "outputs").exists()
    # what one device is passes: 1 and 'auto' anywhere, one index of a GPU there is
    on_gpu = gpus > 0 and accelerator != "cpu"
    for ok in (1, "auto", *([[gpus - 1], f"{gpus - 1},"] if on_gpu else [])):
        if not (ok == "auto" and on_gpu and gpus > 1):
            check_device(load_config(tiny_config(accelerator=accelerator, devices=ok)).trainer)


def test_a_model_value_the_family_refuses_fails_before_any_run(mlflow_uri, tmp_path):
    """``train`` checks the model's values as ``fit`` does: a run was created, then FAILED."""
    from vaedmp.errors import ConfigError

    cfg = tiny_run_config(model={**tiny_model(), "alpha": -1.0}, source="deepmimic")
    with pytest.raises(ConfigError) as err:
        train(cfg, tracking_uri=mlflow_uri)
    assert err.value.key == "model.alpha"
    assert not (tmp_path / "mlflow.db").exists() and not (tmp_path / "outputs").exists()
