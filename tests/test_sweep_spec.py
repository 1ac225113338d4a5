"""Sweep files: parsing, validation errors that name the key, samplers, pruners, storages."""

from __future__ import annotations

from pathlib import Path

import optuna
import pytest
import yaml

from vaedmp.errors import ConfigError, DataError
from vaedmp.sweep.spec import Objective, from_dict, load_spec
from vaedmp.sweep.storage import parse_storage

REPO = Path(__file__).resolve().parents[1]

SPACE = {
    "data.l_sub": {"type": "int", "low": 10, "high": 30, "step": 10},
    "model.latent_dim": {"type": "int", "low": 2, "high": 3},
    "model.alpha": {"type": "float", "low": 5.0, "high": 50.0, "log": True},
    "trainer.lr": {"type": "float", "low": "1e-4", "high": "1e-2", "log": True},
}


def spec_dict(**changes):
    d = {"study": "s", "base": {"name": "b", "model": {"family": "vae_dmp"}}, "space": dict(SPACE)}
    d.update(changes)
    return d


def test_humanoid_sweep_file_is_valid():
    spec = load_spec(REPO / "sweeps" / "humanoid.yaml")
    names = {p.name for p in spec.space}
    assert {"data.l_sub", "model.latent_dim", "model.h", "model.alpha"} <= names
    assert spec.n_trials >= 20 and spec.pruner["name"] != "none"
    assert spec.base["model"]["family"] == "vae_dmp"
    from vaedmp.train.config import load_config

    load_config(spec.base, spec.overrides)  # the base config + overrides validate


def test_training_sweep_file_batches_every_trial():
    """Its space keeps the model's shape, so every trial can train in a worker's ensemble."""
    from vaedmp.sweep.objective import check_trial_configs, trial_overrides
    from vaedmp.train.config import load_config
    from vaedmp.train.ensemble import FREE_KEYS, shape_key

    spec = load_spec(REPO / "sweeps" / "humanoid_training.yaml", check=check_trial_configs)
    assert spec.ensemble > 1 and spec.pruner["name"] != "none"
    assert {p.name for p in spec.space} <= {*FREE_KEYS, "model.alpha"}  # alpha: VAE-DMP's
    ends = [
        load_config(spec.base, trial_overrides(spec, {p.name: v}))
        for p in spec.space
        for v in p.ends()
    ]
    assert len({shape_key(cfg) for cfg in ends}) == 1


def test_yaml_floats_and_defaults():
    spec = from_dict(spec_dict())
    lr = next(p for p in spec.space if p.name == "trainer.lr")
    assert lr.low == pytest.approx(1e-4) and isinstance(lr.low, float)
    assert spec.sampler["name"] == "tpe" and spec.objective.metric == "val/gen_rmse"
    assert spec.objective.monitor == "val/gen_mse" and spec.ensemble == 1
    assert spec.experiment_name == "sweep-s"


@pytest.mark.parametrize(
    ("changes", "key"),
    [
        ({"sampler": "annealing"}, "sampler.name"),
        ({"pruner": {"name": "hyperband2"}}, "pruner.name"),
        ({"n_trials": 0}, "n_trials"),
        ({"space": {"l_sub": {"type": "int", "low": 1, "high": 2}}}, "space.l_sub"),
        ({"space": {"data.l_sub": {"type": "int", "low": 5, "high": 2}}}, "space.data.l_sub.high"),
        # an int's step that is not an integer: suggest_int took int(0.5) = 0, every trial failed
        (
            {"space": {"data.l_sub": {"type": "int", "low": 1, "high": 3, "step": 0.5}}},
            "space.data.l_sub.step",
        ),
        (
            {"space": {"model.alpha": {"low": 0.0, "high": 1.0, "log": True}}},
            "space.model.alpha.low",
        ),
        (
            {"space": {"model.hidden": {"type": "categorical", "choices": []}}},
            "space.model.hidden.choices",
        ),
        ({"objective": {"metric": "gen_mse"}}, "objective.metric"),
        ({"objective": {"train_time": True}}, "pruner.name"),
        ({"heartbeat": {"interval": 10, "grace": 5}}, "heartbeat.grace"),
        ({"bogus": 1}, "bogus"),
    ],
)
def test_bad_values_name_the_key(changes, key):
    with pytest.raises(ConfigError) as info:
        from_dict(spec_dict(**changes))
    assert info.value.key == key


def test_bad_file_gives_path_and_line(tmp_path):
    path = tmp_path / "bad.yaml"
    d = spec_dict(sampler={"name": "nope"})
    path.write_text(yaml.safe_dump(d, sort_keys=False))
    with pytest.raises(DataError) as info:
        load_spec(path)
    assert info.value.path == str(path)
    lines = path.read_text().splitlines()
    assert info.value.line is not None and "name: nope" in lines[info.value.line - 1]
    path.write_text("study: s\n  base: [\n")
    with pytest.raises(DataError) as info:
        load_spec(path)
    assert info.value.line is not None


def test_base_path_relative_to_sweep_file(tmp_path):
    (tmp_path / "configs").mkdir()
    (tmp_path / "configs" / "c.yaml").write_text("model: {family: vae_dmp, latent_dim: 3}\n")
    (tmp_path / "sweeps").mkdir()
    d = spec_dict(base="../configs/c.yaml")
    (tmp_path / "sweeps" / "x.yaml").write_text(yaml.safe_dump(d))
    spec = load_spec(tmp_path / "sweeps" / "x.yaml")
    assert spec.base["model"]["latent_dim"] == 3 and spec.base["name"] == "c"


@pytest.mark.parametrize("name", ["tpe", "cmaes", "gp", "grid", "random"])
def test_samplers_run_on_the_space(name):
    space = dict(SPACE)
    if name == "grid":  # a grid needs steps or choices
        space["model.alpha"] = {"type": "float", "low": 5.0, "high": 50.0, "step": 15.0}
        space["trainer.lr"] = {"choices": [1e-3, 1e-2]}
    spec = from_dict(spec_dict(space=space, sampler={"name": name, "seed": 1}))
    study = optuna.create_study(sampler=spec.make_sampler(), pruner=spec.make_pruner())

    def objective(trial):
        values = {p.name: p.suggest(trial) for p in spec.space}
        assert values["data.l_sub"] in (10, 20, 30)
        assert 5.0 <= values["model.alpha"] <= 50.0
        return values["model.alpha"] / values["data.l_sub"]

    study.optimize(objective, n_trials=4)
    assert len(study.trials) == 4


def test_grid_covers_the_whole_grid():
    space = {
        "data.l_sub": {"type": "int", "low": 10, "high": 30, "step": 10},
        "model.hidden": {"choices": [16, 32]},
    }
    spec = from_dict(spec_dict(space=space, sampler="grid"))
    assert spec.grid_size() == 6
    study = optuna.create_study(sampler=spec.make_sampler())
    seen = set()

    def objective(t):
        seen.add(tuple(p.suggest(t) for p in spec.space))
        return 0.0

    study.optimize(objective, n_trials=20)  # the grid sampler stops the study when exhausted
    assert len(seen) == 6 and len(study.trials) == 6
    bad = {"model.alpha": {"type": "float", "low": 1.0, "high": 2.0}}
    with pytest.raises(ConfigError):
        from_dict(spec_dict(space=bad, sampler="grid"))


def test_pruners_and_multi_objective():
    assert isinstance(
        from_dict(spec_dict(pruner="successive_halving")).make_pruner(),
        optuna.pruners.SuccessiveHalvingPruner,
    )
    spec = from_dict(
        spec_dict(pruner="none", objective={"metric": "val/recon_mse", "train_time": True})
    )
    assert spec.objective.directions == ["minimize", "minimize"]
    assert spec.objective.names == ["val/recon_mse", "train_time_s"]


def test_objective_rmse_is_sqrt_of_mse():
    obj = Objective(metric="val/gen_rmse")
    assert obj.value({"val/gen_mse": 0.04}) == pytest.approx(0.2)
    with pytest.raises(ConfigError):
        obj.value({"val/recon_mse": 0.04})


def test_storage_urls(tmp_path):
    assert parse_storage(None).kind == "sqlite"
    j = parse_storage(f"journal://{tmp_path}/a.log")
    assert j.kind == "journal" and j.path == tmp_path / "a.log"
    assert parse_storage("runs/study.log").kind == "journal"
    pg = parse_storage("postgresql://user:secret@127.0.0.1:5432/db")
    assert pg.kind == "postgresql" and "secret" not in pg.redacted()
    with pytest.raises(ConfigError):
        parse_storage("mysql://x")


def test_quoted_choices_stay_strings_and_unquoted_scientific_is_a_float(tmp_path):
    path = tmp_path / "s.yaml"
    path.write_text(
        "study: s\nbase: {model: {family: vae_dmp}}\n"
        "space:\n"
        '  data.options.tag: {choices: ["1e-3", 1e-3, walk]}\n'
        "  trainer.lr: {type: float, low: 1e-4, high: 1E-2, log: true}\n"
        "timeout: 1e3\n"
    )
    spec = load_spec(path)
    tag, lr = spec.space
    assert tag.choices == ["1e-3", 1e-3, "walk"] and isinstance(tag.choices[1], float)
    assert (lr.low, lr.high) == (1e-4, 1e-2) and spec.timeout == 1000.0


@pytest.mark.parametrize(
    ("line", "key", "expected"),
    [
        ("objective: {metric: val/gen_rmse, direction: up}", "objective.direction", "one of"),
        ("n_trials: many", "n_trials", "an integer"),
        ("timeout: soon", "timeout", "a number or null"),
    ],
)
def test_a_value_of_the_wrong_type_names_the_key_and_the_line(tmp_path, line, key, expected):
    path = tmp_path / "s.yaml"
    path.write_text(
        "study: s\nbase: {model: {family: vae_dmp}}\n"
        "space:\n  model.alpha: {low: 1.0, high: 2.0}\n" + line + "\n"
    )
    with pytest.raises(DataError) as info:
        load_spec(path)
    assert info.value.path == str(path) and info.value.line == 5
    assert f"config key {key!r}" in str(info.value) and expected in str(info.value)
    assert isinstance(info.value.__cause__, ConfigError) and info.value.__cause__.key == key


def test_a_grid_budget_is_at_most_the_grid_and_defaults_to_it():
    space = {"model.hidden": {"choices": [16, 32]}, "data.l_sub": {"choices": [10, 20]}}
    assert from_dict(spec_dict(space=space, sampler="grid")).n_trials == 4  # the whole grid
    assert from_dict(spec_dict(space=space, sampler="grid", n_trials=3)).n_trials == 3
    # more than the grid: each run of the command after the grid was done repeated one point
    with pytest.raises(ConfigError) as info:
        from_dict(spec_dict(space=space, sampler="grid", n_trials=5))
    assert info.value.key == "n_trials" and "at most 4" in str(info.value)
    spec = from_dict(spec_dict(space=space, sampler="grid"))
    with pytest.raises(ConfigError):
        spec.with_options(n_trials=20)  # --n-trials 20
