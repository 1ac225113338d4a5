"""``vaedmp experiment NAME --run ROLE=ID`` (and ``-c``, ``--tracking-uri``) with input the
experiment cannot use: one line, exit 2, before any run trains, no result folder, no store.

A real MLflow SQLite store holds one closed-form joint-space DMP run on the DeepMimic clips
(trained through train() in a second), the run of the wrong family for every role here.
"""

from __future__ import annotations

import pytest

from vaedmp.cli import main


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    """(tracking URI, the folder, the id of a joint-space DMP run of two movement types)."""
    from vaedmp.experiments.training import run_config
    from vaedmp.train.api import train

    tmp = tmp_path_factory.mktemp("reuse")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    data = {"source": "deepmimic", "val_fraction": 0.0, "options": {"classes": ["walking"]}}
    cfg = run_config("reuse", "reduced", family="joint_dmp", data=data, tracking_uri=uri)
    res = train(cfg, tracking_uri=uri, progress=False, out_dir=str(tmp / "out"))
    return uri, tmp, res.run_id


def _runs_of(uri: str, name: str) -> int:
    """How many runs the MLflow experiment ``experiment-<name>`` holds in the store."""
    from mlflow.tracking import MlflowClient

    cl = MlflowClient(tracking_uri=uri)
    exp = cl.get_experiment_by_name(f"experiment-{name}")
    return 0 if exp is None else len(cl.search_runs([exp.experiment_id]))


CASES = [
    # a role the experiment does not have: was ignored, and vae_dmp_2d trained
    (["smoothness", "--run", "vae_dmp_3d=RID"], "expected a role of this experiment"),
    # empty: was ignored, and the run trained
    (["smoothness", "--run", ""], "neither empty"),
    (["smoothness", "--run", "vae_dmp_2d="], "neither empty"),
    # one role twice: the last one was kept silently
    (["smoothness", "--run", "vae_dmp_2d=RID", "--run", "vae_dmp_2d=other"], "each role once"),
    # a run id that does not exist: found after vae_dmp_2d and vae_dmp_3d had trained
    (["latent", "--run", "vae_2d=0123abcd"], "no MLflow run '0123abcd'"),
    # a run of another family: was analysed as the 2D VAE-DMP (or failed later)
    (["smoothness", "--run", "vae_dmp_2d=RID"], "that run is a joint_dmp run on deepmimic"),
    # a humanoid run for the robot's role: a KeyError traceback
    (["goal_changing", "--run", "vae_dmp_kuka=RID"], "on kuka for role vae_dmp_kuka"),
    # one run for every seed's role: each seed would have been analysed as that one run
    (
        ["goal_changing", "--run", "RID"],
        "a run of its own for each role: vae_dmp_kuka, vae_dmp_kuka_s1, vae_dmp_kuka_d3, "
        "vae_dmp_kuka_d3_s1 would all be this one",
    ),
    (
        ["goal_changing", "--run", "vae_dmp_kuka=RID", "--run", "vae_dmp_kuka_s1=RID"],
        "a run of its own for each role",
    ),
    # a store that does not exist: none is created
    (
        ["smoothness", "--run", "vae_dmp_2d=RID", "--tracking-uri", "sqlite:///TMP/none.db"],
        "no MLflow tracking store",
    ),
    # errors that were one line already, but left an empty result folder behind
    (["smoothness", "--tracking-uri", "plain.db"], "'--tracking-uri'"),
    (["smoothness", "-c", "TMP/missing.yaml"], "cannot read the config file"),
]


@pytest.mark.parametrize("args, message", CASES, ids=[" ".join(a) for a, _ in CASES])
def test_an_unusable_run_option_is_one_line_before_anything_trains(
    store, tmp_path, capsys, args, message
):
    uri, tmp, rid = store
    argv = [a.replace("RID", rid).replace("TMP", str(tmp_path)) for a in args]
    if "--tracking-uri" not in argv:
        argv += ["--tracking-uri", uri]
    out = tmp_path / "reports"
    assert main(["experiment", *argv, "--mode", "reduced", "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and "\n" not in err and "Traceback" not in err, err
    assert not out.exists()  # no result folder, not even an empty one
    assert _runs_of(uri, argv[0]) == 0  # nothing trained, nothing logged
    assert not (tmp_path / "none.db").exists()


def test_the_roles_of_an_experiment_are_those_it_trains_in_the_mode(store):
    """--run may name exactly the roles the mode trains: learning's reduced mode has one
    latent size (2D), so a 5D role is refused rather than ignored."""
    from vaedmp.errors import ConfigError
    from vaedmp.experiments import learning
    from vaedmp.experiments.training import check_runs

    uri, _, _ = store
    configs = learning.job_configs("reduced")
    assert "vae_dmp_2d_s0" in configs and "vae_dmp_5d_s0" not in configs
    with pytest.raises(ConfigError, match="vae_dmp_5d_s0"):
        check_runs({"vae_dmp_5d_s0": "x"}, configs, uri)


def test_a_config_model_key_no_family_takes_is_one_line_before_anything_trains(
    store, tmp_path, capsys
):
    """-c with a mistyped model key (``hiden``): named, not dropped from every model silently."""
    uri, _, _ = store
    cfg = tmp_path / "mine.yaml"
    cfg.write_text("model: {family: vae_dmp, hiden: 32}\n")
    out = tmp_path / "reports"
    argv = ["experiment", "smoothness", "-c", str(cfg), "--mode", "reduced"]
    assert main([*argv, "--tracking-uri", uri, "--out-dir", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "config key 'model.hiden' = 32: expected a model key of some family" in err, err
    assert not out.exists() and _runs_of(uri, "smoothness") == 0
