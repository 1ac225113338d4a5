"""Obstacle avoidance through decode and FK (vaedmp.generalize.obstacle) and its experiment page:
the latent term is J^T C (or the damped pseudo-inverse), differentiable, equal to the model's
rollout when off; a joint-space DMP on a KR5 fan keeps clear of a sphere on its path; bad input
gets one-line errors; the reduced experiment writes a table, a figure and a readable recording."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
import torch

from vaedmp.data.demos import Demonstrations
from vaedmp.data.kuka import KR5_JOINT_NAMES, KR5_LIMITS, kr5_fk, kr5_fk_torch
from vaedmp.dmp.coupling import SphereObstacle, steering_coupling
from vaedmp.errors import ConfigError
from vaedmp.generalize import GoalOptions, latent_state
from vaedmp.generalize.obstacle import (
    avoid_obstacle,
    check_obstacle,
    latent_coupling,
    rollout_avoiding,
    task_jacobian,
)
from vaedmp.models.factory import build_model

T = 30
Q_START = np.array([0.0, -0.9, 0.6, 0.0, 0.9, 0.0])


def kr5_fan(with_fk: bool = True) -> Demonstrations:
    """3 minimum-jerk KR5 movements that swing q1 (no inverse kinematics needed)."""
    s = np.linspace(0.0, 1.0, T)[:, None]
    phase = 10 * s**3 - 15 * s**4 + 6 * s**5
    goals = [Q_START + np.array([a, 0.2, -0.15, 0.0, 0.0, 0.0]) for a in (-0.6, 0.0, 0.6)]
    return Demonstrations(
        name="kr5-fan",
        values=np.stack([Q_START + phase * (g - Q_START) for g in goals]),
        dt=0.04,
        joint_names=list(KR5_JOINT_NAMES),
        labels=["left", "centre", "right"],
        joint_limits=KR5_LIMITS.copy(),
        pose={"kind": "kr5"} if with_fk else None,
    )


def _tiny_decoder() -> torch.nn.Module:
    torch.manual_seed(0)
    return torch.nn.Sequential(
        torch.nn.Linear(2, 8), torch.nn.Tanh(), torch.nn.Linear(8, 6)
    ).double()


def test_the_latent_term_is_the_jacobian_transpose_or_damped_inverse_of_the_task_term():
    a = torch.tensor([[0.3, 0.1], [-0.2, 0.5], [0.05, 0.02]], dtype=torch.float64)  # (3, 2)
    obs = SphereObstacle((0.2, 0.3, 0.0), 0.05)
    z = torch.tensor([[0.1, 0.2], [0.4, -0.1]], dtype=torch.float64)
    zd = torch.tensor([[1.0, 0.5], [0.3, 1.2]], dtype=torch.float64)
    c = steering_coupling(z @ a.T, zd @ a.T, obs)  # (2, 3), the task term at p = A z, v = A zd
    got = latent_coupling(lambda u: u @ a.T, obs)(z, zd)
    torch.testing.assert_close(got, c @ a)  # J^T C with J = A
    lam = 0.1
    got = latent_coupling(lambda u: u @ a.T, obs, mapping="damped_pinv", damping=lam)(z, zd)
    want = torch.linalg.solve(a.T @ a + lam**2 * torch.eye(2, dtype=a.dtype), (c @ a).T).T
    torch.testing.assert_close(got, want)
    assert float(c.norm()) > 1.0  # the term is on: the check compares something


def test_the_task_jacobian_matches_finite_differences():
    dec = _tiny_decoder()

    def task_map(z):
        return kr5_fk_torch(dec(z))[..., -1, :]

    z = torch.tensor([[0.3, -0.4], [1.0, 0.2]], dtype=torch.float64)
    p, jac = task_jacobian(task_map, z)
    h = 1e-6
    for j in range(2):
        dz = torch.zeros_like(z)
        dz[:, j] = h
        fd = (task_map(z + dz) - task_map(z - dz)) / (2 * h)
        torch.testing.assert_close(jac[:, :, j], fd.detach(), rtol=1e-6, atol=1e-8)
    torch.testing.assert_close(p, task_map(z).detach())


def test_the_latent_term_is_differentiable_through_decode_and_fk():
    dec = _tiny_decoder()

    def task_map(z):
        return kr5_fk_torch(dec(z))[..., -1, :]

    z = torch.tensor([[0.3, -0.4]], dtype=torch.float64, requires_grad=True)
    zd = torch.tensor([[2.0, 1.5]], dtype=torch.float64, requires_grad=True)
    p0 = task_map(z).detach()[0]
    v0 = (task_jacobian(task_map, z)[1][0] @ zd[0]).detach()
    # a sphere 0.15 m ahead of the tool, slightly off its line of motion: the term is large
    side = torch.linalg.cross(v0, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))
    centre = p0 + 0.15 * v0 / v0.norm() + 0.02 * side / side.norm()
    obs = SphereObstacle(tuple(centre.tolist()), 0.05, gamma=1000.0)
    for mapping in ("transpose", "damped_pinv"):
        term = latent_coupling(task_map, obs, mapping=mapping, create_graph=True)
        assert float(term(z, zd).detach().norm()) > 0.1
        assert torch.autograd.gradcheck(term, (z, zd), eps=1e-6, atol=1e-5)


@pytest.mark.parametrize("family", ["joint_dmp", "vae_dmp"])
def test_without_the_term_the_rollout_is_the_models_rollout(family):
    d = kr5_fan()
    x = torch.tensor(d.normalised(), dtype=torch.float32)
    kw = {"hidden": 8, "h": 2, "n_basis": 6, "latent_dim": 2} if family == "vae_dmp" else {}
    model = build_model(family, n_dims=6, n_steps=T, goal_scaling="delta", **kw)
    if family == "joint_dmp":
        model.fit_closed_form(x)
    model.eval()
    s = latent_state(model, x)
    z_goal = s.z_goal + 0.1
    with torch.no_grad():
        want = model.rollout_latent(
            s.z0, s.z_dot0, z_goal, s.w, 40, tau=1.3, z_goal_fit=s.z_goal, z0_fit=s.z0
        )
        got, c = rollout_avoiding(model, s, z_goal, 40, None, tau=1.3)
    torch.testing.assert_close(got, want, rtol=1e-4, atol=1e-4)
    assert c.shape == (3, 39, want.shape[-1]) and float(c.abs().max()) == 0.0


def _joint_dmp_on_the_fan():
    d = kr5_fan().subset([1])
    dmp = build_model("joint_dmp", n_dims=6, n_steps=T, goal_scaling="delta")
    dmp.fit_closed_form(torch.tensor(d.normalised(), dtype=torch.float32))
    return d, dmp.eval()


def test_a_joint_space_dmp_keeps_clear_of_a_sphere_on_its_path():
    d, dmp = _joint_dmp_on_the_fan()
    goal = d.values[0, -1] + np.array([0.8, 0.0, 0.0, 0.0, 0.0, 0.0])  # a 0.7 m arc
    plain_ee = kr5_fk(avoid_obstacle(dmp, d, goal, {"centre": [9, 9, 9], "radius": 0.1}).plain.x[0])
    mid, ahead = plain_ee[T // 2, -1], plain_ee[T // 2 + 1, -1] - plain_ee[T // 2 - 1, -1]
    side = np.cross(ahead, [0.0, 0.0, 1.0])
    centre = mid + 0.01 * side / np.linalg.norm(side)  # on the path, 1 cm to the side
    for mapping in ("transpose", "damped_pinv"):
        res = avoid_obstacle(
            dmp, d, goal, SphereObstacle(tuple(centre), 0.03), mapping=mapping, damping=0.05
        )
        gaps = [
            np.linalg.norm(kr5_fk(g.x[0])[:, -1] - centre, axis=-1).min() - 0.03
            for g in (res.plain, res.avoided)
        ]
        assert gaps[0] < -0.015 and gaps[1] > 0.0, (mapping, gaps)
        end = kr5_fk(res.avoided.x[0])[-1, -1]
        assert np.linalg.norm(end - kr5_fk(goal[None])[0, -1]) < 0.01  # still at the goal
        assert res.avoided.meta["kind"] == "obstacle" and res.avoided.meta["coupling_peak"] > 0


def test_bad_obstacle_input_gets_one_line_errors_naming_the_key():
    d, dmp = _joint_dmp_on_the_fan()
    goal = d.values[0, -1]
    cases = [
        ({"centre": [0, 0, 0], "radius": 0.0}, {}, "obstacle.radius"),
        ({"centre": [0, 0], "radius": 0.1}, {}, "obstacle.centre"),
        ("a sphere", {}, "obstacle"),
        ({"centre": [0, 0, 0], "radius": 0.1}, {"mapping": "inverse"}, "mapping"),
        ({"centre": [0, 0, 0], "radius": 0.1}, {"mapping": "damped_pinv", "damping": 0}, "damping"),
    ]
    for obstacle, kw, key in cases:
        with pytest.raises(ConfigError) as err:
            avoid_obstacle(dmp, d, goal, obstacle, **kw)
        assert err.value.key == key and "\n" not in str(err.value), (key, str(err.value))
    no_fk = kr5_fan(with_fk=False)
    with pytest.raises(ConfigError) as err:
        check_obstacle(no_fk, {"centre": [0, 0, 0], "radius": 0.1})
    assert err.value.key == "obstacle" and "forward kinematics" in str(err.value)
    assert "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="'obstacle'"):
        avoid_obstacle(dmp, no_fk, goal, {"centre": [0, 0, 0], "radius": 0.1})
    # the ProMP has no DMP whose acceleration the term could enter
    promp = build_model("promp", n_dims=d.n_dims, n_steps=d.n_steps, n_basis=5)
    with pytest.raises(ConfigError) as err:
        avoid_obstacle(promp, d, goal, {"centre": [0, 0, 0], "radius": 0.1})
    assert err.value.key == "model" and "a model with a DMP" in str(err.value)


def test_the_settled_rollout_of_a_goal_option_is_kept():
    """With settle=True the avoiding rollout is cut like the plain one (the latent speed)."""
    d, dmp = _joint_dmp_on_the_fan()
    goal = d.values[0, -1] + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
    res = avoid_obstacle(
        dmp, d, goal, {"centre": [9.0, 9.0, 9.0], "radius": 0.1}, GoalOptions(settle=True)
    )
    assert res.avoided.x.shape == res.plain.x.shape  # far away: the same movement
    np.testing.assert_allclose(res.avoided.x, res.plain.x, atol=1e-4)
    assert res.avoided.meta["settle"]["steps"] == res.plain.x.shape[1]
    assert not math.isnan(res.avoided.meta["coupling_peak"])


def test_the_robot_experiments_share_one_run_config():
    """obstacle trains the very run goal_changing trains (one model in a report run)."""
    from vaedmp.experiments import goal_changing, obstacle
    from vaedmp.report import SHARED_RUNS

    assert ("goal_changing", "vae_dmp_kuka", "vae_dmp_kuka") in SHARED_RUNS["obstacle"]
    for mode in ("reduced", "full"):
        mine = obstacle.job_configs(mode)["vae_dmp_kuka"]
        theirs = goal_changing.job_configs(mode)["vae_dmp_kuka"]
        for key in ("seed", "model", "data", "trainer"):
            assert mine[key] == theirs[key]
        assert mine["model"]["latent_dim"] == 2 and mine["model"]["goal_scaling"] == "delta"


@pytest.fixture(scope="module")
def reduced(tmp_path_factory):
    """(result, its folder, the tracking URI) of one reduced run (trains the reduced KR5 model)."""
    from vaedmp.experiments import run_experiment

    tmp = tmp_path_factory.mktemp("obstacle")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    res = run_experiment("obstacle", mode="reduced", out_dir=tmp / "r", tracking_uri=uri)
    return res, tmp / "r" / "obstacle", uri


def test_the_grid_summary_counts_the_settings_that_keep_clear_and_the_detours():
    from vaedmp.experiments.obstacle import JOINT, VAE, grid_summary

    def row(clear, length):
        return {"min_clearance_m": clear, "path_length_m": length, "final_error_m": 0.001}

    res = {(VAE, "off"): {"path_length_m": 1.0, "hits": 1}}
    res[(JOINT, "off")] = {"path_length_m": 0.5, "hits": 0}
    grid = {
        (VAE, 1e3, 0.1): row(-0.01, 1.01),
        (VAE, 1e3, 0.03): row(0.02, 1.2),
        (VAE, 1e4, 0.03): row(0.2, 2.5),
        (JOINT, 1e3, 0.1): row(0.1, 0.52),
    }
    text = grid_summary(grid, res)
    assert (
        "VAE-DMP task + damped pinv keeps clear in 2 of 3 settings, tool path 1.010-2.500 m" in text
    )
    assert "a detour of 0.010 to 1.500 m" in text and "more than twice as long in 1 of 3" in text
    assert "joint-space DMP + damped pinv keeps clear in 1 of 1 settings (it misses" in text


@pytest.mark.slow  # trains the reduced KR5 VAE-DMP (~20-60 s on a loaded 2-core machine)
def test_the_reduced_experiment_writes_its_page_and_a_readable_recording(reduced):
    import mlflow

    from vaedmp.viz.rerun_io import verify_rrd

    res, folder, uri = reduced
    table = res.tables["x^1 sent to p6 past a sphere"]  # the main table; the grid has its own
    assert table in (folder / "table.md").read_text()
    assert table.count("| joint-space DMP |") == 3 and table.count("| VAE-DMP task |") == 3
    assert all(math.isfinite(v) for v in res.metrics.values())
    for key in ("min_clearance_m", "path_length_m", "final_error_m"):
        assert f"VAE-DMP_task/damped_pinv/{key}" in res.metrics
        assert f"joint-space_DMP/off/{key}" in res.metrics
    assert res.runs == {"vae_dmp_kuka": res.runs["vae_dmp_kuka"]}
    assert all((folder / f).stat().st_size > 1000 for f in res.figures.values())
    (rrd,) = res.recordings.values()
    verify_rrd(folder / rrd)
    from rerun.chunk import RrdReader

    entities = {c.entity_path for c in RrdReader(folder / rrd).stream().to_chunks()}
    assert "/obstacle" in entities and any(e.startswith("/clearance/") for e in entities)
    cl = mlflow.tracking.MlflowClient(uri)
    logged = {a.path for a in cl.list_artifacts(res.mlflow_run_id, "recordings")}
    assert logged == {f"recordings/{rrd}"}


@pytest.mark.slow  # the reduced run of the fixture (trains the reduced KR5 VAE-DMP)
def test_the_reduced_experiment_has_a_gain_grid_with_its_metrics_and_summary(reduced):
    import re

    import mlflow

    from vaedmp.experiments import obstacle as O

    res, folder, uri = reduced
    grid = O.GRID["reduced"]
    n = len(grid["gamma"]) * len(grid["damping"])
    table = res.tables[O.GRID_TITLE]
    assert f"### {O.GRID_TITLE}" in (folder / "table.md").read_text()
    rows = [line for line in table.splitlines()[2:] if line.startswith("|")]
    assert len(rows) == n * len(O.GRID_METHODS)
    logged = mlflow.tracking.MlflowClient(uri).get_run(res.mlflow_run_id).data.metrics
    for method in O.GRID_METHODS:
        clear, lengths = 0, []
        for gamma, damping in itertools.product(grid["gamma"], grid["damping"]):
            p = O.grid_prefix(method, gamma, damping)
            assert f"| {method} | damped pinv | {gamma:g} | {damping:g} |" in table
            for key in ("min_clearance_m", "hits", "path_length_m", "final_error_m"):
                assert math.isfinite(res.metrics[f"{p}/{key}"])
                assert logged[f"{p}/{key}"] == pytest.approx(res.metrics[f"{p}/{key}"])
            clear += res.metrics[f"{p}/min_clearance_m"] > 0
            lengths.append(res.metrics[f"{p}/path_length_m"])
        said = re.search(
            rf"{re.escape(method)} \+ damped pinv keeps clear in (\d+) of (\d+) settings"
            r".*?tool path ([\d.]+)-([\d.]+) m",
            res.measured,
        )
        assert said, res.measured
        assert (int(said[1]), int(said[2])) == (clear, n)
        assert float(said[3]) == pytest.approx(min(lengths), abs=6e-4)
        assert float(said[4]) == pytest.approx(max(lengths), abs=6e-4)
    assert "chosen by hand" in res.measured
    assert any("sensitivity" in note and "chosen" in note for note in res.notes)


@pytest.mark.slow  # trains the reduced KR5 VAE-DMP once and runs both robot experiments
def test_a_report_run_trains_the_kr5_model_once_for_both_robot_experiments(tmp_path):
    import mlflow

    from vaedmp.experiments.common import ExperimentResult
    from vaedmp.report import build_report

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    out = tmp_path / "report"
    build_report(out, mode="reduced", only=["goal_changing", "obstacle"], tracking_uri=uri)
    goal = ExperimentResult.load(out / "goal_changing")
    obst = ExperimentResult.load(out / "obstacle")
    assert obst.runs["vae_dmp_kuka"] == goal.runs["vae_dmp_kuka"]
    assert any("Reuses models" in n for n in obst.notes)
    trained = mlflow.tracking.MlflowClient(uri).search_runs(
        [e.experiment_id for e in mlflow.tracking.MlflowClient(uri).search_experiments()],
        "tags.`vaedmp.role` = 'vae_dmp_kuka'",
    )
    assert len(trained) == 1
    assert "obstacle" in (out / "index.md").read_text()


def test_goal_changing_trains_its_kr5_model_over_seeds_as_one_ensemble_unit():
    """Every seed of the table over seeds is the seed-0 model's config but for its seed, and
    the latent-size ablation's runs that config but for their latent size: one ensemble each."""
    from vaedmp.experiments import goal_changing
    from vaedmp.experiments.training import ensemble_units

    for mode, seeds in goal_changing.SEEDS.items():
        configs = goal_changing.job_configs(mode)
        sizes = (2, *goal_changing.LATENT_SIZES[mode])
        assert list(configs) == [goal_changing.seed_role(s, z) for z in sizes for s in seeds]
        assert [c["seed"] for c in configs.values()] == list(seeds) * len(sizes)
        assert [c["data"]["seed"] for c in configs.values()] == list(seeds) * len(sizes)
        base = configs["vae_dmp_kuka"]
        assert base["model"]["latent_dim"] == 2  # the paper's
        for z in sizes:
            for s in seeds:
                cfg = configs[goal_changing.seed_role(s, z)]
                # the seeds' runs are the seed-0 run but for the seed, the ablation's its latent
                same = {
                    **cfg,
                    "seed": 0,
                    "data": {**cfg["data"], "seed": 0},
                    "model": {**cfg["model"], "latent_dim": 2},
                }
                assert same == base
                assert cfg["model"]["latent_dim"] == z
        units = ensemble_units([(c, r) for r, c in configs.items()])
        # one batched ensemble per latent size, of its seeds
        assert [[r for _, r in u] for u in units] == [
            [goal_changing.seed_role(s, z) for s in seeds] for z in sizes
        ]
