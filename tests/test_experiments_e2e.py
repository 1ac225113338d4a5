"""Each experiment end to end in reduced mode (trains through train(), real MLflow store):
figures, table and result.json written, metrics finite. Slow (~30-60 s each on 2 cores)."""

from __future__ import annotations

import math

import pytest

from vaedmp.experiments import EXPERIMENTS, run_experiment


@pytest.mark.slow
@pytest.mark.parametrize("name", list(EXPERIMENTS))
def test_experiment_reduced(tmp_path, name):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    res = run_experiment(name, mode="reduced", out_dir=tmp_path / "r", tracking_uri=uri)
    folder = tmp_path / "r" / name
    assert (folder / "result.json").is_file() and (folder / "table.md").is_file()
    assert res.figures and all((folder / f).stat().st_size > 1000 for f in res.figures.values())
    assert res.metrics and all(math.isfinite(v) for v in res.metrics.values())
    assert res.mlflow_run_id is not None and res.runs
    # reusing the runs trains nothing new and gives the same numbers
    again = run_experiment(
        name, mode="reduced", runs=res.runs, out_dir=tmp_path / "r2", tracking_uri=uri
    )
    assert again.runs == res.runs
    for k, v in res.metrics.items():
        if not k.endswith("_s"):
            assert again.metrics[k] == pytest.approx(v, rel=1e-5, abs=1e-9), k
