"""The run config: YAML, overrides, unknown keys, flattening; and the shipped configs."""

from __future__ import annotations

from pathlib import Path

import pytest
import yaml

from vaedmp.errors import ConfigError, DataError
from vaedmp.train.callbacks import anneal_c
from vaedmp.train.config import flatten_config, load_config

CONFIGS = sorted((Path(__file__).parents[1] / "configs").glob("*.yaml"))
CONFIG_DIR = Path(__file__).parents[1] / "configs"


def test_yaml_and_overrides(tmp_path):
    path = tmp_path / "exp.yaml"
    path.write_text(
        "name: exp\nseed: 3\nmodel: {family: vae_dmp, latent_dim: 5}\n"
        "data: {l_sub: 10, options: {classes: [walking]}}\ntrainer: {lr: 1e-3}\n"
    )
    cfg = load_config(
        path,
        [
            "model.latent_dim=3",
            "trainer.max_epochs=7",
            "data.options.windows=2",
            "tracking.record=false",
            "trainer.grad_clip=null",
        ],
    )
    assert cfg.name == "exp" and cfg.seed == 3
    assert cfg.model == {"family": "vae_dmp", "latent_dim": 3}
    assert cfg.trainer.lr == pytest.approx(1e-3) and isinstance(cfg.trainer.lr, float)
    assert cfg.trainer.max_epochs == 7 and cfg.trainer.grad_clip is None
    assert cfg.data.options == {"classes": ["walking"], "windows": 2}
    assert cfg.tracking.record is False
    again = load_config(yaml.safe_load(cfg.to_yaml()))
    assert again == cfg


def test_name_defaults_to_the_file_stem(tmp_path):
    path = tmp_path / "my_exp.yaml"
    path.write_text("model: {family: ae_dmp}\n")
    assert load_config(path).name == "my_exp"


@pytest.mark.parametrize(
    "override,key",
    [
        ("trainer.max_epoch=3", "trainer.max_epoch"),
        ("data.lsub=3", "data.lsub"),
        ("tracking.url=x", "tracking.url"),
        ("trainer.lr=-1", "trainer.lr"),
        ("data.split=random", "data.split"),
        ("model.n_dims=3", "model.n_dims"),
    ],
)
def test_bad_keys_and_values_name_the_dotted_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_config({"model": {"family": "vae_dmp"}}, [override])
    assert err.value.key == key


def test_unknown_model_key_lists_the_family_keys():
    with pytest.raises(ConfigError) as err:
        load_config({"model": {"family": "vae_dmp", "latnt_dim": 3}})
    assert err.value.key == "model.latnt_dim"
    assert "latent_dim" in str(err.value)
    with pytest.raises(ConfigError, match="model.family"):
        load_config({"model": {"family": "transformer"}})


def test_unknown_section_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="optimizer"):
        load_config({"optimizer": {}})
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nmodel: {family: vae_dmp\n  latent_dim: 3\n")
    with pytest.raises(DataError) as err:
        load_config(bad)
    assert err.value.path == str(bad) and err.value.line is not None
    with pytest.raises(DataError, match="cannot read"):
        load_config(tmp_path / "missing.yaml")


def test_flatten_config():
    cfg = load_config(
        {
            "name": "x",
            "model": {"family": "vae_dmp", "latent_dim": 2},
            "data": {"options": {"classes": ["a", "b"]}},
        }
    )
    flat = flatten_config(cfg)
    assert flat["model.latent_dim"] == "2" and flat["name"] == "x"
    assert flat["data.options.classes"] == '["a", "b"]'
    assert flat["trainer.max_epochs"] == str(cfg.trainer.max_epochs)
    assert all(isinstance(v, str) for v in flat.values())


def test_anneal_schedule_eq21():
    assert anneal_c(0, 10) == pytest.approx(0.01)
    assert anneal_c(5, 10) == pytest.approx(0.51)
    assert anneal_c(10, 10) == 1.0 and anneal_c(50, 10) == 1.0
    assert anneal_c(0, 0) == 1.0
    values = [anneal_c(t, 7) for t in range(12)]
    assert values == sorted(values)


@pytest.mark.parametrize("path", CONFIGS, ids=[p.stem for p in CONFIGS])
def test_shipped_configs_are_valid(path):
    cfg = load_config(path)
    assert cfg.name
    assert cfg.trainer.max_epochs >= 1


def test_the_expected_configs_exist():
    names = {p.stem for p in CONFIGS}
    assert {
        "humanoid_2d",
        "humanoid_3d",
        "humanoid_5d",
        "humanoid_7d",
        "humanoid_single",
        "robot",
        "ae_dmp",
        "ae_dmp_twin",
        "dmp",
        "vae",
        "tiny",
    } <= names


def test_another_data_source_drops_the_old_sources_options():
    """Any config can take its data from a file: DeepMimic's clip options must not follow
    ``--data.source demos.npz`` to the array reader (it would reject them)."""
    cfg = load_config(CONFIG_DIR / "tiny.yaml", ["data.source=demos.npz"])
    assert cfg.data.source == "demos.npz" and cfg.data.options == {}
    kept = load_config(CONFIG_DIR / "tiny.yaml", ["data.source=demos.csv", "data.options.dt=0.02"])
    assert kept.data.options == {"dt": 0.02}
    same = load_config(CONFIG_DIR / "tiny.yaml", ["data.n_steps=30"])
    assert same.data.options == load_config(CONFIG_DIR / "tiny.yaml").data.options != {}


def test_quoted_numbers_stay_strings_unquoted_scientific_is_a_float(tmp_path):
    """PyYAML (YAML 1.1) reads ``1e-3`` as a string; the loader reads it as a float, while a
    quoted scalar stays a string (``classes: ["1e3", walk]`` is not ``[1000.0, "walk"]``)."""
    path = tmp_path / "exp.yaml"
    path.write_text(
        "model: {family: vae_dmp}\n"
        'data: {options: {classes: ["1e3", walk], tag: "5E+2"}}\n'
        "trainer: {lr: 1e-3, weight_decay: 5E-4, plateau_tol: 1.0e-3}\n"
    )
    cfg = load_config(path, ['data.options.names=["2e1", x]', "trainer.grad_clip=2e1"])
    assert cfg.data.options["classes"] == ["1e3", "walk"] and cfg.data.options["tag"] == "5E+2"
    assert cfg.data.options["names"] == ["2e1", "x"]
    assert cfg.trainer.lr == 1e-3 and cfg.trainer.weight_decay == 5e-4
    assert cfg.trainer.plateau_tol == 1e-3 and cfg.trainer.grad_clip == 20.0
    assert all(isinstance(v, float) for v in (cfg.trainer.lr, cfg.trainer.grad_clip))


def test_values_are_converted_by_the_declared_type():
    cfg = load_config(
        {"model": {"family": "vae_dmp"}, "trainer": {"lr": "1e-3", "max_epochs": "5"}}
    )
    assert cfg.trainer.lr == 1e-3 and cfg.trainer.max_epochs == 5
    assert (
        load_config({"model": {"family": "vae_dmp"}}, ["trainer.max_epochs=5"]).trainer.max_epochs
        == 5
    )
    for override, key, expected in [
        ("trainer.lr=abc", "trainer.lr", "a number"),
        ("trainer.max_epochs=2.5", "trainer.max_epochs", "an integer"),
        ("trainer.grad_clip=abc", "trainer.grad_clip", "a number or null"),
        ("tracking.record=1", "tracking.record", "true or false"),
        ("data.source=[a]", "data.source", "a string"),
        ("trainer.accelerator=tpu", "trainer.accelerator", "one of 'auto', 'cpu'"),
    ]:
        with pytest.raises(ConfigError) as err:
            load_config({"model": {"family": "vae_dmp"}}, [override])
        assert err.value.key == key and err.value.expected.startswith(expected)


def test_config_literals_match_the_data_module():
    from typing import get_args

    from vaedmp.data import datamodule
    from vaedmp.train import config

    assert get_args(config.Split) == get_args(datamodule.Split)


def test_yaml_errors_carry_the_file_and_the_line(tmp_path):
    from vaedmp.train import yaml_io

    bad = tmp_path / "bad.yaml"
    bad.write_text("name: x\nseed: 0\ntrainer: {lr: 1e-3\nmodel: {family: vae_dmp}\n")
    with pytest.raises(DataError) as err:
        load_config(bad)
    assert err.value.path == str(bad) and err.value.line == 4
    assert str(err.value).startswith(f"{bad}:4: invalid YAML")
    listed = tmp_path / "list.yaml"
    listed.write_text("- a\n- b\n")
    with pytest.raises(DataError, match="mapping") as err:
        yaml_io.read_yaml(listed)
    assert err.value.line == 1
    text = "space:\n  data.l_sub: {type: int}\n  model.h:\n    low: 2\n    high: 1\nsampler: tpe\n"
    assert yaml_io.line_of(text, "space.model.h.high") == 5
    assert yaml_io.line_of(text, "space.data.l_sub.type") == 2  # inside a flow mapping
    assert yaml_io.line_of(text, "sampler.name") == 6
    assert yaml_io.line_of(text, "pruner") is None
