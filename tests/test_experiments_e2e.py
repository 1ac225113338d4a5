"""Each experiment end to end in reduced mode (trains through train(), real MLflow SQLite store,
real Rerun recordings read back): figures, table, result.json and .rrd written and logged,
metrics finite, reusing the runs reproduces the numbers. ~2-8 s each on 2 cores (one process:
the ~6 s of imports and the MLflow schema creation are paid once)."""

from __future__ import annotations

import math

import pytest

from vaedmp.experiments import EXPERIMENTS, run_experiment

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("experiments")
    return tmp, f"sqlite:///{tmp / 'mlflow.db'}"


def _entities(path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream().to_chunks()}


# the experiments that train several models (seconds to a minute each) run with the slow tests
QUICK = {"smoothness", "postures"}


@pytest.mark.parametrize(
    "name", [n if n in QUICK else pytest.param(n, marks=pytest.mark.slow) for n in EXPERIMENTS]
)
def test_experiment_reduced(store, name):
    import mlflow

    tmp, uri = store
    res = run_experiment(name, mode="reduced", out_dir=tmp / "r", tracking_uri=uri)
    folder = tmp / "r" / name
    assert (folder / "result.json").is_file() and (folder / "table.md").is_file()
    assert res.figures and all((folder / f).stat().st_size > 1000 for f in res.figures.values())
    assert res.metrics and all(math.isfinite(v) for v in res.metrics.values())
    assert res.mlflow_run_id is not None and res.runs
    # a Rerun recording per experiment, readable, with data in it, logged to the MLflow run
    assert res.recordings
    for f in res.recordings.values():
        assert f.endswith(".rrd") and f.startswith(name)
        ents = _entities(folder / f)
        assert any(e.startswith("/meta") for e in ents) and len(ents) > 3
    cl = mlflow.tracking.MlflowClient(uri)
    logged = {a.path for a in cl.list_artifacts(res.mlflow_run_id, "recordings")}
    assert logged == {f"recordings/{f}" for f in res.recordings.values()}
    # reusing the runs trains nothing new and gives the same numbers
    again = run_experiment(
        name, mode="reduced", runs=res.runs, out_dir=tmp / "r2", tracking_uri=uri
    )
    assert again.runs == res.runs
    for k, v in res.metrics.items():
        if not k.endswith("_s"):
            assert again.metrics[k] == pytest.approx(v, rel=1e-5, abs=1e-9), k


@pytest.mark.slow  # trains the learning experiment
def test_report_shares_the_latent_model(store):
    """In a report run smoothness and postures analyse the latent experiment's 2D VAE-DMP."""
    from vaedmp.report import build_report

    tmp, uri = store
    out = tmp / "report"
    index = build_report(
        out, mode="reduced", only=["latent", "smoothness", "postures"], tracking_uri=uri
    )
    from vaedmp.experiments.common import ExperimentResult

    latent = ExperimentResult.load(out / "latent")
    for name in ("smoothness", "postures"):
        r = ExperimentResult.load(out / name)
        assert r.runs["vae_dmp_2d"] == latent.runs["vae_dmp_2d"]
        page = (out / f"{name}.md").read_text()
        assert f"`rerun {(out / name).as_posix()}/{name}.rrd`" in page
        assert "reduced mode" in page
    assert "| reduced |" in index.read_text()
