"""The shipped tiny config on the real clips, and the quickstart end to end (slow)."""

from __future__ import annotations

from pathlib import Path

import pytest

from vaedmp.train.api import build_datamodule, train
from vaedmp.train.config import load_config

CONFIGS = Path(__file__).parents[1] / "configs"


def test_tiny_config_trains_on_the_embedded_clips(mlflow_uri, tmp_path):
    cfg = load_config(CONFIGS / "tiny.yaml")
    dm = build_datamodule(cfg)
    assert dm.n_steps == 20 and len(dm.classes) >= 2
    res = train(cfg, tracking_uri=mlflow_uri, out_dir=tmp_path, progress=False)
    assert res.metrics["val/recon_mse"] > 0 and res.checkpoint_path.is_file()


def test_quickstart_runs_and_records(tmp_path, capsys, caplog):
    from vaedmp.train.quickstart import quickstart

    caplog.set_level("INFO", logger="vaedmp")
    # two workers: the networks train side by side in worker processes
    res = quickstart(epochs=2, out=tmp_path / "qs", progress=False, workers=2)
    assert set(res.metrics) == {"VAE-DMP", "AE-DMP twin", "DMP", "ProMP"} == set(res.runs)
    assert "mlflow ui --backend-store-uri sqlite:///" in res.report and "rerun " in res.report
    assert "AE-DMP twin" in res.report and "not the paper's AE-DMP [5]" in res.report
    assert res.recording == (tmp_path / "qs" / "quickstart.rrd").resolve()
    assert res.recording.is_file()
    for m in res.metrics.values():
        assert m["val/recon_mse"] > 0
    # the library prints nothing: progress goes to the "vaedmp" logger, the report is returned
    assert capsys.readouterr().out == ""
    assert any("[1/4] training VAE-DMP" in r.getMessage() for r in caplog.records)
    # the learned models train to convergence (the epochs are the cap): 2 epochs is too short
    assert any("not converged at epoch 2" in r.getMessage() for r in caplog.records)
    # the ProMP gets only each held-out demonstration's start and goal: the two evaluation
    # paths differ (the reconstruction is the demonstration's own basis fit)
    promp = res.metrics["ProMP"]
    assert promp["val/gen_mse"] > promp["val/recon_mse"] > 0
    from vaedmp.train import tracking
    from vaedmp.train.runs import TAG_CONVERGED, TAG_CRITERION

    tags = tracking.client(res.tracking_uri).get_run(res.runs["VAE-DMP"]).data.tags
    assert tags[TAG_CONVERGED] == "false" and "val/loss" in tags[TAG_CRITERION]


def test_quickstart_in_workers_gives_the_numbers_of_training_here(tmp_path):
    """The networks trained in worker processes give the metrics and weights of training them
    one after another in this process (same seeds, one torch thread each)."""
    import torch

    from vaedmp.train.quickstart import quickstart

    side = quickstart(epochs=2, out=tmp_path / "side", progress=False, workers=2)
    here = quickstart(epochs=2, out=tmp_path / "here", progress=False, workers=1)
    assert list(side.metrics) == list(here.metrics) == ["VAE-DMP", "AE-DMP twin", "DMP", "ProMP"]
    for method, metrics in here.metrics.items():
        for key in ("val/recon_mse", "val/gen_mse", "train/gen_mse"):
            assert side.metrics[method][key] == pytest.approx(metrics[key], rel=1e-5), (method, key)
    from vaedmp.train import tracking

    tags = tracking.client(side.tracking_uri).get_run(side.runs["VAE-DMP"]).data.tags
    assert tags["vaedmp.role"] == "VAE-DMP" and tags["vaedmp.method"] == "VAE-DMP"
    from vaedmp.train.runs import load_run

    a = load_run(side.runs["VAE-DMP"], tracking_uri=side.tracking_uri).model.state_dict()
    b = load_run(here.runs["VAE-DMP"], tracking_uri=here.tracking_uri).model.state_dict()
    assert all(torch.allclose(a[k], b[k], atol=1e-6) for k in b)


def test_quickstart_refuses_zero_workers_before_writing(tmp_path, capsys):
    from vaedmp.cli import main

    assert main(["quickstart", "--workers", "0", "--out-dir", str(tmp_path / "qs")]) != 0
    err = capsys.readouterr().err
    assert "'workers' = 0" in err and "a positive integer" in err
    assert not (tmp_path / "qs").exists()


@pytest.mark.parametrize(
    ("options", "expected"),
    [
        # each run refused max_epochs 0 after the folder and the store were made; in workers
        # the error came back as a BrokenProcessPool traceback
        (["--epochs", "0", "--workers", "1"], "config key 'epochs' = 0: expected a positive"),
        (["--epochs", "-1", "--workers", "2"], "config key 'epochs' = -1: expected a positive"),
        # MLflow's file-store traceback once the first run started
        (["--tracking-uri", "runs.db"], "config key '--tracking-uri' = 'runs.db': expected"),
    ],
)
def test_quickstart_refuses_bad_epochs_and_uris_before_writing(tmp_path, capsys, options, expected):
    from vaedmp.cli import main

    assert main(["quickstart", *options, "--out-dir", str(tmp_path / "qs")]) == 2
    err = capsys.readouterr().err
    assert expected in err and "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "qs").exists()
