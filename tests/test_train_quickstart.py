"""The shipped tiny config on the real clips, and the quickstart end to end (slow)."""

from __future__ import annotations

from pathlib import Path

from vaedmp.train.api import build_datamodule, train
from vaedmp.train.config import load_config

CONFIGS = Path(__file__).parents[1] / "configs"


def test_tiny_config_trains_on_the_embedded_clips(mlflow_uri, tmp_path):
    cfg = load_config(CONFIGS / "tiny.yaml")
    dm = build_datamodule(cfg)
    assert dm.n_steps == 20 and len(dm.classes) >= 2
    res = train(cfg, tracking_uri=mlflow_uri, out_dir=tmp_path, progress=False)
    assert res.metrics["val/recon_mse"] > 0 and res.checkpoint_path.is_file()


def test_quickstart_runs_and_records(tmp_path, capsys):
    from vaedmp.train.quickstart import quickstart

    results = quickstart(epochs=2, out=tmp_path / "qs", progress=False)
    assert set(results) == {"VAE-DMP", "AE-DMP twin", "DMP"}
    out = capsys.readouterr().out
    assert "mlflow ui --backend-store-uri sqlite:///" in out and "rerun " in out
    assert "AE-DMP twin" in out and "not the paper's AE-DMP [5]" in out
    assert (tmp_path / "qs" / "quickstart.rrd").is_file()
    for m in results.values():
        assert m["val/recon_mse"] > 0
