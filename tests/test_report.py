"""The report pages: claim beside result, figures and tables linked, regenerate command on top."""

from __future__ import annotations

import re

from vaedmp.experiments import EXPERIMENTS
from vaedmp.experiments.common import ExperimentResult, finish
from vaedmp.report import build_report


def test_report_from_existing_results(tmp_path):
    out = tmp_path / "reports"
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    from vaedmp.viz import plots

    for i, name in enumerate(EXPERIMENTS):
        folder = out / name
        folder.mkdir(parents=True)
        import numpy as np

        plots.error_bars(folder / "f.png", ["a", "b"], ["m"], np.ones((1, 2)), np.ones((1, 2)))
        res = ExperimentResult(
            name=name,
            title=f"T{i}",
            tables={"tab": "| a |\n|---|\n| 1 |"},
            figures={"the figure": "f.png"},
            metrics={"x": float(i)},
            claim=f"claim {i}",
            measured=f"measured {i}",
            mode="reduced",
            runs={"r": "abc"},
            elapsed_s=10.0 * (i + 1),
        )
        finish(res, folder, uri)
        assert res.mlflow_run_id is not None
        res.recordings = {"the recording": f"{name}.rrd"}  # the page lists it (not written here)
        res.save(folder)
        assert (folder / "table.md").read_text().startswith("### tab")
    index = build_report(out, mode="full", from_existing=True)
    text = index.read_text()
    assert "vaedmp report --mode reduced" in text.split("\n\n")[2]  # the command on top
    for i, name in enumerate(EXPERIMENTS):
        page = (out / f"{name}.md").read_text()
        assert f"| claim {i} | measured {i} |" in page
        assert f"`rerun {(out / name).as_posix()}/{name}.rrd`" in page
        assert "reduced mode" in page.split("\n\n")[1]  # which mode produced the page
        for link in re.findall(r"!\[[^\]]*\]\(([^)]+)\)", page):
            assert (out / link).is_file()
        assert f"]({name}.md)" in text
        assert f"| reduced | {10 * (i + 1)} s |" in text
    assert f"{sum(10 * (i + 1) for i in range(len(EXPERIMENTS)))} s" in text


def test_experiment_results_are_logged_to_mlflow(tmp_path):
    import mlflow

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    folder = tmp_path / "x"
    folder.mkdir()
    res = finish(
        ExperimentResult(
            name="latent",
            title="T",
            tables={},
            figures={},
            metrics={"silhouette/vae": 0.5},
            claim="c",
            measured="m",
            mode="reduced",
        ),
        folder,
        uri,
    )
    client = mlflow.tracking.MlflowClient(uri)
    run = client.get_run(res.mlflow_run_id)
    assert run.data.metrics["silhouette/vae"] == 0.5
    assert client.get_experiment(run.info.experiment_id).name == "experiment-latent"


def test_report_into_a_file_is_a_one_line_error_before_any_experiment(tmp_path):
    """``build_report`` into a file (or a folder below one): a DataError before any experiment
    runs or a tracking store is made; ``--from-existing`` says so too (not "no result")."""
    import pytest

    from vaedmp.errors import DataError

    afile = tmp_path / "afile"
    afile.write_text("")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    for out, why in ((afile, "it is"), (afile / "sub", f"{afile} is")):
        message = f"{out}: the report folder cannot be written: {why} a file, not a folder"
        for from_existing in (True, False):
            with pytest.raises(DataError) as err:
                build_report(
                    out,
                    mode="reduced",
                    from_existing=from_existing,
                    only=["switching"],
                    tracking_uri=uri,
                )
            assert str(err.value) == message
    assert not (tmp_path / "mlflow.db").exists() and afile.read_text() == ""
