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
        # Lightning's own values, refused before a run starts (they were tracebacks after it)
        ("trainer.precision=7", "trainer.precision"),
        ("trainer.devices=0", "trainer.devices"),
        ("trainer.devices=gpus", "trainer.devices"),
        ("trainer.devices=[]", "trainer.devices"),
        # several devices: one process and one MLflow run per device (two FINISHED runs)
        ("trainer.devices=2", "trainer.devices"),
        ("trainer.devices=[0, 1]", "trainer.devices"),
        ("trainer.devices='0,1'", "trainer.devices"),
        ("trainer.limit_train_batches=1.5", "trainer.limit_train_batches"),
        ("trainer.limit_val_batches=-2", "trainer.limit_val_batches"),
    ],
)
def test_bad_keys_and_values_name_the_dotted_key(override, key):
    with pytest.raises(ConfigError) as err:
        load_config({"model": {"family": "vae_dmp"}}, [override])
    assert err.value.key == key


@pytest.mark.parametrize(
    "override,value",
    [
        ("trainer.precision=bf16-mixed", "bf16-mixed"),
        ("trainer.precision=16", 16),
        ("trainer.devices=auto", "auto"),
        ("trainer.devices=-1", -1),
        ("trainer.devices=[1]", [1]),
        ("trainer.devices='1,'", "1,"),
        ("trainer.limit_train_batches=0.5", 0.5),
        ("trainer.limit_train_batches=3", 3),
    ],
)
def test_lightning_trainer_values_are_taken_as_given(override, value):
    cfg = load_config({"model": {"family": "vae_dmp"}}, [override])
    section, key = override.split("=")[0].split(".")
    assert getattr(cfg.trainer, key) == value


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


def test_a_key_written_twice_is_an_error_at_its_second_line(tmp_path):
    """PyYAML kept the last of two equal keys: the first ``trainer:`` section was lost unsaid."""
    from vaedmp.train import yaml_io

    dup = tmp_path / "dup.yaml"
    dup.write_text("name: x\ntrainer:\n  lr: 0.1\nmodel: {family: vae_dmp}\ntrainer:\n  lr: 0.2\n")
    with pytest.raises(DataError) as err:
        load_config(dup)
    assert err.value.line == 5 and "key 'trainer' is written twice" in str(err.value)
    assert "(first at line 2)" in str(err.value)
    nested = tmp_path / "nested.yaml"
    nested.write_text("trainer:\n  lr: 0.1\n  max_epochs: 3\n  lr: 0.2\n")
    with pytest.raises(DataError) as err:
        yaml_io.read_yaml(nested)
    assert err.value.line == 4 and "'lr'" in str(err.value)
    with pytest.raises(ConfigError, match="written twice"):
        load_config({"model": {"family": "vae_dmp"}}, ["data.options={a: 1, a: 2}"])
    # keys merged in with << may be overridden, as YAML means
    merged = tmp_path / "merged.yaml"
    merged.write_text("defaults: &d {lr: 0.1, max_epochs: 3}\ntrainer:\n  <<: *d\n  lr: 0.2\n")
    assert yaml_io.read_yaml(merged)[0]["trainer"] == {"lr": 0.2, "max_epochs": 3}


# ---------------------------------------------------------------------------------- merging
def _write(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_repeated_configs_merge_in_order_the_later_winning(tmp_path):
    # `fit -c tiny.yaml -c over.yaml` kept only over.yaml's keys
    base = _write(
        tmp_path / "base.yaml",
        "seed: 3\nmodel: {family: vae_dmp, latent_dim: 3, hidden: 16}\n"
        "data: {l_sub: 5, options: {classes: [walking], windows: 1}}\n"
        "trainer: {max_epochs: 2, lr: 0.01}\n",
    )
    over = _write(
        tmp_path / "over.yaml",
        "model: {latent_dim: 4}\ndata: {options: {windows: 2}}\ntrainer: {max_epochs: 9}\n",
    )
    cfg = load_config([base, over], ["trainer.max_epochs=11"])
    assert cfg.name == "base" and cfg.seed == 3  # the name: the first file's stem
    assert cfg.model == {"family": "vae_dmp", "latent_dim": 4, "hidden": 16}
    assert cfg.data.l_sub == 5 and cfg.data.options == {"classes": ["walking"], "windows": 2}
    assert cfg.trainer.lr == 0.01 and cfg.trainer.max_epochs == 11  # the overrides come last
    swapped = load_config([over, base])
    assert swapped.model["latent_dim"] == 3 and swapped.trainer.max_epochs == 2
    assert swapped.data.options == {"classes": ["walking"], "windows": 1}


def test_a_later_family_or_source_replaces_what_belonged_to_the_earlier(tmp_path):
    base = _write(
        tmp_path / "base.yaml",
        "model: {family: vae_dmp, h: 3, latent_dim: 3}\n"
        "data: {source: deepmimic, options: {classes: [walking]}}\n",
    )
    other = _write(tmp_path / "other.yaml", "model: {family: joint_dmp, reg: 0.01}\n")
    cfg = load_config([base, other])  # h is not a joint_dmp key: it must not survive
    assert cfg.model == {"family": "joint_dmp", "reg": 0.01}
    same = _write(tmp_path / "same.yaml", "model: {family: vae_dmp, hidden: 8}\n")
    assert load_config([base, same]).model == {
        "family": "vae_dmp",
        "h": 3,
        "latent_dim": 3,
        "hidden": 8,
    }
    moved = _write(tmp_path / "moved.yaml", "data: {source: demos.npz}\ntrainer:\n")
    cfg = load_config([base, moved])
    assert cfg.data.source == "demos.npz" and cfg.data.options == {}
    assert cfg.trainer.max_epochs == 100  # an empty section sets nothing


# ---------------------------------------------------------------------------------- resolved
def test_resolved_dict_holds_every_key_of_the_family_with_its_default(tmp_path):
    import json

    from vaedmp.models import factory
    from vaedmp.train.config import resolved_dict

    cfg = load_config({"model": {"family": "vae_dmp", "latent_dim": 3}, "data": {"n_steps": 40}})
    out = resolved_dict(cfg)
    model = out["model"]
    # the count: 26 settings, of which n_dims and n_steps come from the data
    assert len(factory.config_keys("vae_dmp")) == 26
    assert list(model) == ["family"] + [
        k for k in factory.config_keys("vae_dmp") if k not in ("n_dims", "n_steps")
    ]
    assert model["latent_dim"] == 3  # set: its value
    assert (model["hidden"], model["h"], model["n_basis"], model["alpha"]) == (200, 10, 50, 25.0)
    assert model["beta"] is None and model["learn_dec_sigma"] is True
    assert out["data"]["n_steps"] == 40 and out["trainer"]["lr"] == 1e-3
    assert set(out) == {"name", "seed", "model", "data", "trainer", "tracking"}
    assert json.loads(json.dumps(out)) == out
    again = load_config(yaml.safe_load(yaml.safe_dump(out)))
    assert resolved_dict(again) == out  # the resolved config reads back to itself
    single = resolved_dict(load_config({"model": {"family": "vae_dmp_single"}}))["model"]
    assert single["hidden"] == single["noise_hidden"] == factory.SINGLE_HIDDEN
    for family in factory.FAMILIES:
        keys = set(resolved_dict(load_config({"model": {"family": family}}))["model"])
        assert keys == {"family"} | set(factory.model_defaults(family))


def test_model_help_lists_every_family_and_key_with_type_default_and_meaning():
    from vaedmp.cli.train import MODEL_FAMILIES
    from vaedmp.models import factory
    from vaedmp.train.config import model_help

    assert MODEL_FAMILIES == factory.FAMILIES  # the light `fit --help` names them all
    text = model_help()
    blocks = text.split("model.family: ")[1:]
    assert [b.split(" ", 1)[0] for b in blocks] == list(factory.FAMILIES)
    for family, block in zip(factory.FAMILIES, blocks, strict=True):
        rows = {line.split()[0]: line for line in block.splitlines()[1:] if line.strip()}
        for info in factory.family_fields(family):
            if info.linked:
                assert info.name not in rows
                continue
            assert info.meaning, f"{family}.{info.name} has no line in an Attributes: section"
            row = rows[info.name]
            assert info.type in row and info.meaning in row, row
    lines = {ln.split()[0]: ln for ln in model_help("vae_dmp").splitlines()[1:] if ln.strip()}
    assert lines["hidden"].split()[1:3] == ["int", "200"]
    assert "float | None" in lines["beta"] and " null " in lines["beta"]
    assert "'time' | 'phase'" in lines["basis"]
    assert "K basis functions" in lines["n_basis"]
    assert model_help("joint_dmp").count("model.family:") == 1
    with pytest.raises(ConfigError, match="model.family"):
        model_help("transformer")
