"""The experiments train runs that differ only in their seed as one batched ensemble."""

from __future__ import annotations

import mlflow
import pytest

from vaedmp.errors import ConfigError
from vaedmp.experiments.training import ensemble_units, humanoid_config, train_all


def jobs(uri: str, seeds=(0, 1), dims=(2,)):
    return [
        (humanoid_config("ens", "reduced", d, seed=s, tracking_uri=uri), f"vae_dmp_{d}d_s{s}")
        for d in dims
        for s in seeds
    ]


def test_seeds_of_one_shape_form_one_unit_and_other_shapes_their_own(tmp_path, monkeypatch):
    monkeypatch.delenv("VAEDMP_ENSEMBLES", raising=False)
    todo = jobs(None, seeds=(0, 1), dims=(2, 3))
    units = ensemble_units(todo)
    assert [[role for _, role in u] for u in units] == [
        ["vae_dmp_2d_s0", "vae_dmp_2d_s1"],
        ["vae_dmp_3d_s0", "vae_dmp_3d_s1"],
    ]
    monkeypatch.setenv("VAEDMP_ENSEMBLES", "0")
    assert [len(u) for u in ensemble_units(todo)] == [1, 1, 1, 1]
    monkeypatch.setenv("VAEDMP_ENSEMBLES", "yes")
    with pytest.raises(ConfigError, match="VAEDMP_ENSEMBLES"):
        ensemble_units(todo)


def test_train_all_trains_the_seeds_as_one_ensemble_each_its_own_run(tmp_path, monkeypatch):
    monkeypatch.delenv("VAEDMP_ENSEMBLES", raising=False)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    trained = train_all(jobs(uri), tracking_uri=uri, workers=1, out_dir=tmp_path)
    client = mlflow.MlflowClient(uri)
    tags = {}
    for role, t in trained.items():
        run = client.get_run(t.run_id)
        assert run.info.status == "FINISHED" and run.info.run_name == role
        tags[role] = run.data.tags.get("vaedmp.ensemble")
        assert t.model is not None and t.convergence["epochs"] == 2
    assert tags == {"vae_dmp_2d_s0": "1/2", "vae_dmp_2d_s1": "2/2"}
