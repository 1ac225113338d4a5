"""Fast tests of the experiments' measuring parts (no training): PCA reference, batched decoder
Jacobian, latent grid, silhouette, line deviation, prior density, window scaling, tables."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vaedmp.errors import VaedmpError
from vaedmp.experiments import common as C
from vaedmp.experiments import training as T
from vaedmp.experiments.goal_changing import line_deviation
from vaedmp.experiments.learning import pca_errors
from vaedmp.experiments.measures import decoder_jacobian_norms, latent_grid, silhouette, spacing_cv
from vaedmp.experiments.postures import prior_density
from vaedmp.experiments.switching import window_for


def test_pca_reference_is_exact_at_full_rank_and_decreases():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, 10, 6)) @ rng.normal(size=(6, 6))
    x -= x.reshape(-1, 6).mean(0)
    errs = [pca_errors(x, d, np.ones(6)).mean() for d in range(1, 7)]
    assert all(a >= b - 1e-12 for a, b in zip(errs, errs[1:]))
    assert errs[-1] < 1e-20
    # scale maps to original units: errors scale with its square
    np.testing.assert_allclose(pca_errors(x, 2, 2 * np.ones(6)), 4 * pca_errors(x, 2, np.ones(6)))


class _Linear(torch.nn.Module):
    """A decoder x = tanh(z) A: its Jacobian is known in closed form."""

    def __init__(self, a):
        super().__init__()
        self.a = torch.nn.Parameter(torch.as_tensor(a, dtype=torch.float64))

    def decode(self, z):
        return torch.tanh(z) @ self.a


def test_decoder_jacobian_matches_closed_form():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(2, 5))
    m = _Linear(a)
    pts, extent = latent_grid(rng.normal(size=(3, 7, 2)), 11)
    assert pts.shape == (121, 2) and extent[0] < extent[1] and extent[2] < extent[3]
    scale = np.array([1.0, 2.0, 1.0, 0.5, 1.0])
    out = decoder_jacobian_norms(m, pts, scale)
    jac = (1 - np.tanh(pts) ** 2)[:, :, None] * a[None] * scale  # (P, 2, 5) = dx/dz transposed
    np.testing.assert_allclose(out["frobenius"], np.linalg.norm(jac, axis=(1, 2)), rtol=1e-10)
    np.testing.assert_allclose(out["spectral"], np.linalg.norm(jac, ord=2, axis=(1, 2)), rtol=1e-10)


def test_silhouette_separates_clusters_and_spacing():
    rng = np.random.default_rng(2)
    near = rng.normal(size=(4, 10, 2)) * 0.05
    far = near + np.array([5.0, 0.0])
    z = np.concatenate([near, far])
    labels = ["a"] * 4 + ["b"] * 4
    assert silhouette(z, labels) > 0.9
    assert silhouette(rng.normal(size=(8, 10, 2)), labels) < 0.2
    even = np.linspace(0, 1, 10)[None, :, None] * np.ones((1, 1, 2))
    uneven = (np.linspace(0, 1, 10) ** 3)[None, :, None] * np.ones((1, 1, 2))
    assert spacing_cv(even) < 1e-9 < spacing_cv(uneven)


def test_line_deviation():
    p0, p1 = np.zeros(3), np.array([1.0, 0, 0])
    path = np.array([[0.0, 0, 0], [0.5, 0.2, 0], [1.0, 0, 0.1], [2.0, 0, 0]])
    np.testing.assert_allclose(line_deviation(path, p0, p1), [0, 0.2, 0.1, 1.0])


def test_prior_density_and_window():
    assert prior_density(np.zeros((1, 2)))[0] == pytest.approx(1 / (2 * np.pi))
    assert prior_density(np.ones((1, 2)))[0] < prior_density(np.zeros((1, 2)))[0]
    assert window_for(70) == (20, 38)
    s, e = window_for(24)
    assert 0 <= s < e <= 23


def test_tables_and_modes(tmp_path):
    t = C.markdown_table(["a", "b"], [[1, C.pm(0.5, 0.25)]])
    assert t.splitlines()[1] == "|---|---|" and "0.5000 ± 0.2500" in t
    assert C.fmt(float("nan")) == "-"
    with pytest.raises(Exception, match="mode"):
        C.check_mode("huge")
    r = C.ExperimentResult(
        name="x",
        title="X",
        tables={"t": t},
        figures={},
        metrics={"m": 1.0},
        claim="c",
        measured="m",
        mode="reduced",
    )
    r.save(tmp_path)
    assert C.ExperimentResult.load(tmp_path) == r


def test_a_saved_result_keeps_the_order_of_its_tables_figures_and_runs(tmp_path):
    """``vaedmp report --from-existing`` rebuilds a page in the experiment's order, not A-Z."""
    from vaedmp.report import experiment_page

    r = C.ExperimentResult(
        name="x",
        title="X",
        tables={"Main result": "|a|", "Ablation": "|b|"},
        figures={"Fig. 4 generation": "g.png", "Fig. 4 reconstruction": "r.png", "A": "a.png"},
        metrics={"z": 1.0, "a": 2.0},
        claim="c",
        measured="m",
        mode="full",
        runs={"vae_dmp": "1", "ae_dmp": "2"},
        recordings={"second": "b.rrd", "first": "a.rrd"},
    )
    r.save(tmp_path)
    back = C.ExperimentResult.load(tmp_path)
    for key in ("tables", "figures", "metrics", "runs", "recordings"):
        assert list(getattr(back, key)) == list(getattr(r, key)), key
    assert experiment_page(back, tmp_path) == experiment_page(r, tmp_path)


def test_run_config_is_valid_for_every_family():
    """The run config of every family passes the config's validation (model keys too) and comes
    back as it was given, in the experiment's MLflow experiment."""
    from vaedmp.train.config import load_config

    for family in ("vae_dmp", "vae_dmp_single", "ae_dmp", "joint_dmp"):
        cfg = T.run_config("t", "reduced", family=family, data={"source": "deepmimic"})
        loaded = load_config(cfg).to_dict()
        assert loaded["model"] == cfg["model"] and loaded["model"]["family"] == family
        assert loaded["data"]["source"] == "deepmimic"
        assert loaded["name"] == loaded["tracking"]["experiment"] == "experiment-t"


def test_run_config_base_applies_to_every_trained_family(tmp_path):
    """-c gives sizes, data and trainer of every model; the experiment's design keys win."""
    from vaedmp.train.config import load_config

    base = tmp_path / "base.yaml"
    base.write_text(
        "name: mine\nmodel: {family: ae_dmp, latent_dim: 9, hidden: 33, h: 4, n_basis: 7}\n"
        "data: {source: deepmimic, n_steps: 31, l_sub: 4}\ntrainer: {max_epochs: 3, lr: 0.01}\n"
    )
    for family in ("vae_dmp", "vae_dmp_single", "ae_dmp", "vae"):
        cfg = T.run_config("x", "full", family=family, model={"latent_dim": 2}, base=base)
        m = cfg["model"]
        assert m["family"] == family and m["latent_dim"] == 2 and m["hidden"] == 33
        assert ("h" in m) == (
            family not in ("vae", "ae_dmp")
        )  # keys the family does not take are dropped
        assert cfg["data"]["n_steps"] == 31 and cfg["trainer"]["max_epochs"] == 3
        assert cfg["trainer"]["lr"] == 0.01 and cfg["tracking"]["experiment"] == "experiment-x"
        load_config(cfg)
    # without -c: the mode's sizes, and the trainer's single-thread default is kept
    full = T.run_config("x", "full", model={"latent_dim": 5})
    assert full["model"]["hidden"] == 200 and full["model"]["n_basis"] == 50
    assert "num_threads" not in full["trainer"] and load_config(full).trainer.num_threads == 1
    assert T.run_config("x", "reduced")["trainer"]["max_epochs"] < full["trainer"]["max_epochs"]
    dmp = T.run_config("x", "full", family="joint_dmp", base=base)
    assert dmp["model"] == {"family": "joint_dmp", "n_basis": 7}
    assert dmp["trainer"]["grad_clip"] is None and dmp["trainer"]["max_epochs"] == 1
    with pytest.raises(Exception, match="mode"):
        T.run_config("x", "huge")


def test_single_movement_models_have_their_own_epoch_cap_which_c_overrides(tmp_path):
    """Full mode: the models of one movement type (Fig. 4's single rows, the rhythmic walking
    models) train up to their own, higher cap; the all-in-one models keep the common one; a -c
    trainer section sets the cap of every model."""
    from vaedmp.experiments import learning

    jobs = learning.jobs_for("full", ["walking", "kicking"], None, None)
    caps = {role: cfg["trainer"]["max_epochs"] for cfg, role, _ in jobs}
    singles = {r: c for r, c in caps.items() if r.startswith("single_")}
    others = {r: c for r, c in caps.items() if not r.startswith("single_")}
    assert len(singles) == 2 * 2 * len(learning.SINGLES) and others
    assert set(singles.values()) == {T.ONE_TYPE_TRAINER["full"]["max_epochs"]}
    assert set(others.values()) == {T.TRAINER["full"]["max_epochs"]}
    assert T.ONE_TYPE_TRAINER["full"]["max_epochs"] > T.TRAINER["full"]["max_epochs"]
    # the rest of a single model's trainer section is the common one
    single_t = jobs[-1][0]["trainer"]
    assert {k: v for k, v in single_t.items() if k != "max_epochs"} == {
        k: v for k, v in T.TRAINER["full"].items() if k != "max_epochs"
    }
    base = tmp_path / "base.yaml"
    base.write_text("trainer: {max_epochs: 7}\n")
    mine = learning.jobs_for("full", ["walking"], str(base), None)
    assert {cfg["trainer"]["max_epochs"] for cfg, _, _ in mine} == {7}
    from vaedmp.experiments import rhythmic

    assert {c["trainer"]["max_epochs"] for c in rhythmic.job_configs("full").values()} == {
        T.ONE_TYPE_TRAINER["full"]["max_epochs"]
    }
    reduced = learning.jobs_for("reduced", ["walking"], None, None)
    assert {cfg["trainer"]["max_epochs"] for cfg, _, _ in reduced} == {
        T.TRAINER["reduced"]["max_epochs"]
    }


def test_joint_dmp_for_uses_the_config_basis_and_reconstructs():
    from vaedmp.data.demos import Demonstrations

    t = np.linspace(0, 1, 30)
    values = np.stack([np.stack([np.sin(3 * t + p), np.cos(2 * t + p)], -1) for p in (0, 0.5)])
    demos = Demonstrations("t", values=values, dt=0.02, joint_names=["a", "b"], labels=["u", "v"])
    from vaedmp.models.base import predict

    coarse = T.joint_dmp_for(demos, {"model": {"n_basis": 3}})
    dmp = T.joint_dmp_for(demos, {"model": {"n_basis": 20}})
    err = ((predict(dmp, demos).gen - values) ** 2).mean()
    err_c = ((predict(coarse, demos).gen - values) ** 2).mean()
    assert err < 1e-3 * values.var() and err < err_c  # the basis size was used


@pytest.mark.slow  # trains in worker processes
def test_train_all_in_processes_equals_training_one_after_another(tmp_path, monkeypatch, caplog):
    """Two runs trained side by side in worker processes give the weights of the same runs
    trained in this process, and come back with their MLflow run ids and demonstrations; each
    finished worker run is a progress line (k of n, elapsed, remaining)."""
    import logging

    caplog.set_level(logging.INFO, logger="vaedmp.progress")
    monkeypatch.chdir(tmp_path)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    jobs = []
    for seed in (0, 1):
        cfg = T.run_config(
            "learning",
            "reduced",
            model={"latent_dim": 2},
            seed=seed,
            tracking_uri=uri,
            data=T.humanoid_data("reduced", ["walking", "jogging"]),
        )
        jobs.append((cfg, f"vae_dmp_2d_s{seed}"))
    par = T.train_all(jobs, tracking_uri=uri, workers=2, out_dir=tmp_path / "p")
    done = [r.getMessage() for r in caplog.records if r.name == "vaedmp.progress"]
    words = [line.split() for line in done]
    assert [w[2] for w in words] == ["1/2", "2/2"] and {w[0] for w in words} == {"training"}
    assert sorted(w[4] for w in words) == ["vae_dmp_2d_s0:", "vae_dmp_2d_s1:"]
    assert all(w[6:9] == ["epochs,", "fixed", "epochs"] for w in words)
    assert "remaining ~" in done[0] and done[1].endswith("remaining 0s")
    assert all("; elapsed " in line for line in done)
    seq = T.train_all(jobs, tracking_uri=uri, workers=1, out_dir=tmp_path / "s")
    assert set(par) == set(seq) == {"vae_dmp_2d_s0", "vae_dmp_2d_s1"}
    for role in par:
        assert par[role].run_id != seq[role].run_id
        a, b = par[role].model.state_dict(), seq[role].model.state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)
        assert par[role].demos.content_hash() == seq[role].demos.content_hash()
    # different seeds give different models
    w0 = par["vae_dmp_2d_s0"].model.state_dict()
    w1 = par["vae_dmp_2d_s1"].model.state_dict()
    assert not all(torch.equal(w0[k], w1[k]) for k in w0)
    # a role given in runs is loaded, not trained again
    again = T.train_all(
        jobs,
        runs={"vae_dmp_2d_s0": par["vae_dmp_2d_s0"].run_id},
        workers=2,
        tracking_uri=uri,
        out_dir=tmp_path / "q",
    )
    assert again["vae_dmp_2d_s0"].run_id == par["vae_dmp_2d_s0"].run_id


def test_train_all_rejects_duplicate_roles():
    cfg = T.run_config("learning", "reduced")
    with pytest.raises(VaedmpError, match="its own role"):
        T.train_all([(cfg, "a"), (cfg, "a")])


@pytest.mark.slow  # a kill fault test
def test_train_all_workers_end_with_a_killed_parent(tmp_path):
    """kill -9 of the experiment process takes its training workers with it."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import psutil

    script = tmp_path / "job.py"
    script.write_text(
        "from vaedmp.experiments import training as T\n"
        "if __name__ == '__main__':\n"
        f"    uri = 'sqlite:///{tmp_path / 'mlflow.db'}'\n"
        "    jobs = [(T.run_config('learning', 'reduced', seed=s, tracking_uri=uri,"
        " trainer={'max_epochs': 100000}), f'r{s}') for s in (0, 1)]\n"
        "    T.train_all(jobs, tracking_uri=uri, workers=2)\n"
    )
    # two runs, two worker processes: seeds that differ only in seed would form one ensemble
    env = {**os.environ, "VAEDMP_ENSEMBLES": "0"}
    parent = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path, env=env)
    try:
        deadline = time.monotonic() + 120
        workers: list[psutil.Process] = []
        while time.monotonic() < deadline and len(workers) < 2:
            time.sleep(0.5)
            kids = psutil.Process(parent.pid).children(recursive=True)
            workers = [k for k in kids if "spawn_main" in " ".join(k.cmdline())]
        assert len(workers) == 2, "the two training workers did not start"
        while time.monotonic() < deadline and min(w.cpu_times().user for w in workers) < 5:
            time.sleep(0.5)  # both are training (imports done, initializer run)
        os.kill(parent.pid, signal.SIGKILL)
        parent.wait(timeout=10)

        def running(p: psutil.Process) -> bool:
            try:
                return p.status() != psutil.STATUS_ZOMBIE
            except psutil.NoSuchProcess:
                return False

        end = time.monotonic() + 20
        while time.monotonic() < end and any(running(w) for w in workers):
            time.sleep(0.2)
        alive = [w.pid for w in workers if running(w)]
        assert not alive, f"workers outlived their parent: {alive}"
    finally:
        if parent.poll() is None:
            parent.kill()
        for k in psutil.Process().children(recursive=True):
            k.kill()


@pytest.mark.parametrize("mode", ["reduced", "full"])
def test_runs_shared_in_a_report_have_the_same_config(mode):
    """A report run hands one experiment's model to another: only where both would train the
    very same model (model, data, trainer and seed sections equal)."""
    import importlib

    from vaedmp.experiments import EXPERIMENTS
    from vaedmp.report import SHARED_RUNS

    def configs(name):
        module = importlib.import_module(EXPERIMENTS[name][0])
        if hasattr(module, "job_configs"):
            return module.job_configs(mode)
        return {}

    checked = 0
    for name, pairs in SHARED_RUNS.items():
        mine = configs(name)
        for source, source_role, role in pairs:
            theirs = configs(source)
            if role not in mine or source_role not in theirs:  # not in this mode, or taken as given
                continue
            a, b = theirs[source_role], mine[role]
            for key in ("seed", "model", "data", "trainer"):
                assert a[key] == b[key], (name, role, source, source_role, key)
            checked += 1
    assert checked >= (3 if mode == "reduced" else 7)


class _PlaneDecoder(torch.nn.Module):
    """encode x -> x A (D -> Z), decode z -> z B (Z -> D): a latent plane in the joint space."""

    def __init__(self, dim: int, z: int = 2):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.a = torch.nn.Parameter(torch.randn(dim, z, generator=g, dtype=torch.float64) / dim)
        self.b = torch.nn.Parameter(torch.randn(z, dim, generator=g, dtype=torch.float64))

    def encode(self, x):
        return x @ self.a

    def decode(self, z):
        return z @ self.b


@pytest.mark.parametrize("z", [2, 3])  # the paper's latent size, and the ablation's
def test_decoder_reach_is_a_global_bound_of_the_latent_search(z):
    from vaedmp.data.sources import load_demonstrations
    from vaedmp.experiments.goal_changing import REACH_MARGIN, decoder_reach
    from vaedmp.generalize.task_space import limit_penalty, normalised_bounds, task_fk

    d = load_demonstrations("kuka", n_steps=20)
    dec = _PlaneDecoder(d.n_dims, z=z)
    fk, bounds = task_fk(d), normalised_bounds(d, dec)
    with torch.no_grad():
        zf = dec.encode(torch.as_tensor(d.normalised().reshape(-1, d.n_dims)))
        lo, hi = zf.min(0).values, zf.max(0).values
        # tools of random latent points within the grid's box and within the limits
        u = torch.rand(400, z, generator=torch.Generator().manual_seed(1), dtype=torch.float64)
        z = lo - REACH_MARGIN * (hi - lo) + u * (1 + 2 * REACH_MARGIN) * (hi - lo)
        x = dec.decode(z)
        p = fk(x)[limit_penalty(x, bounds) <= 0]
    assert p.shape[0] > 10
    far = np.array([[1.5, -1.5, 2.0]])
    reach = decoder_reach(dec, d, np.concatenate([p[:1].numpy(), far]))
    assert reach.shape == (2,)
    assert reach[0] < 0.05  # a decoded tool position is (nearly) on the grid
    # no point of the box comes closer to the far goal than the grid's minimum (grid spacing)
    assert reach[1] <= float((p - torch.as_tensor(far)).norm(dim=-1).min()) + 0.05
    assert reach[1] > 0.5
    assert decoder_reach(_PlaneDecoder(d.n_dims, z=4), d, far) is None  # no grid in 4D


def test_the_cli_names_every_experiment():
    """The light CLI keeps its own list of names (fast --help): it must match the registry."""
    from vaedmp.cli.experiments import EXPERIMENT_NAMES
    from vaedmp.experiments import EXPERIMENTS

    assert tuple(EXPERIMENT_NAMES) == tuple(EXPERIMENTS)


def _seed_numbers(task: float, residual: float, reach: float, limits: int = 0) -> dict:
    """One seed's goal-changing metrics for goal p7 (every VAE-DMP mode alike but the task)."""
    from vaedmp.experiments.goal_changing import VAE_MODES, metric_key

    m: dict[str, float] = {"p7/decoder_reach_m": reach}
    for label, _, _ in VAE_MODES:
        k = metric_key("p7", label)
        m.update({f"{k}/final_error_m": 0.3, f"{k}/max_dev_m": 0.1})
        m[f"{k}/limit_violation_steps"] = limits
    k = metric_key("p7", "VAE-DMP task")
    m.update({f"{k}/final_error_m": task, f"{k}/goal_residual_m": residual})
    return m


def test_goal_changing_over_seeds_gives_each_seed_and_mean_sd_min_max():
    from vaedmp.experiments.goal_changing import _seed_metrics, _seed_table

    per_seed = {0: _seed_numbers(0.03, 0.03, 0.029), 1: _seed_numbers(0.06, 0.06, 0.064, 3)}
    stats = _seed_metrics(per_seed, ["p7"])
    key = "p7/VAE-DMP/task/final_error_m"
    assert stats[f"seeds/s1/{key}"] == 0.06 and f"seeds/s0/{key}" not in stats  # seed 0: main
    assert stats[f"seeds/{key}/mean"] == pytest.approx(0.045)
    assert stats[f"seeds/{key}/sd"] == pytest.approx(np.std([0.03, 0.06], ddof=1))
    assert (stats[f"seeds/{key}/min"], stats[f"seeds/{key}/max"]) == (0.03, 0.06)
    assert stats["seeds/p7/decoder_reach_m/max"] == 0.064
    table = _seed_table(per_seed, {0: {"epochs": 314, "converged": True}}, ["p7"], stats)
    rows = [r for r in table.splitlines() if r.startswith("| ")][1:]
    assert rows[0].startswith("| 0 | p7 | 314 (converged) |") and rows[1].startswith(
        "| 1 | p7 | - |"
    )
    assert rows[1].rstrip(" |").endswith("9")  # 3 limit steps in each of the three modes
    assert "0.0450 ± 0.0212" in rows[2] and rows[2].startswith("| mean ± SD (2 seeds) | p7 |")


@pytest.mark.parametrize(
    "residuals, says",
    [
        (
            (0.028, 0.05),
            "it is the seed's decoder that does not reach it",
        ),  # the search beat the grid
        ((0.0302, 0.0645), "ends within 0.001 m of the grid's closest"),
        ((0.05, 0.064), "ends up to 0.021 m beyond the grid's closest"),  # the search falls short
    ],
)
def test_goal_changing_over_seeds_names_the_decoder_or_the_search(residuals, says):
    from vaedmp.experiments.goal_changing import _seeds_text

    per_seed = {
        0: _seed_numbers(residuals[0], residuals[0], 0.029),
        1: _seed_numbers(residuals[1], residuals[1], 0.064),
    }
    text = _seeds_text(per_seed, ["p7"])
    assert text.startswith(" Over 2 seeds of the KR5 VAE-DMP")
    assert "within 0.01 m for 0 of 2 seeds" in text and "lies 0.029-0.064 m from it" in text
    assert says in text, text
    assert ("falls short" in text) == says.startswith("ends up to")
    assert _seeds_text({0: per_seed[0]}, ["p7"]) == ""  # one seed: nothing over seeds


def _task_numbers(final: float, dev: float, limits: int = 0, reach: float | None = None) -> dict:
    """One seed's VAE-DMP task metrics at goal p7 (the latent-size ablation's numbers)."""
    from vaedmp.experiments.goal_changing import metric_key

    k = metric_key("p7", "VAE-DMP task")
    m = {f"{k}/final_error_m": final, f"{k}/max_dev_m": dev, f"{k}/limit_violation_steps": limits}
    return m if reach is None else {**m, "p7/decoder_reach_m": reach}


def test_the_latent_size_ablation_counts_the_seeds_meeting_each_target():
    """Per latent size: the seeds within 1 cm, within half the joint DMP's deviation, without a
    limit step and meeting all three; the page says which size reaches and which stays straight."""
    from vaedmp.experiments.goal_changing import _latent_counts, _latent_table, _latent_text

    per_latent = {  # d' = 2 straight but short of p7; d' = 3 at p7 but bent, one seed both
        2: {0: _task_numbers(0.03, 0.10, reach=0.029), 1: _task_numbers(0.06, 0.12, reach=0.06)},
        3: {0: _task_numbers(0.004, 0.30), 1: _task_numbers(0.008, 0.15, limits=2)},
    }
    counts = _latent_counts(per_latent, ["p7"], {"p7": 0.36})  # target: <= 0.18 m
    assert (counts[(2, "p7")]["final"], counts[(2, "p7")]["deviation"]) == (0, 2)
    assert (counts[(3, "p7")]["final"], counts[(3, "p7")]["deviation"]) == (2, 1)
    assert (counts[(3, "p7")]["limits"], counts[(3, "p7")]["all"]) == (1, 0)
    text = _latent_text(counts, ["p7"])
    assert "d' = 2 ends within 0.01 m in 0 of 2 seeds (range 0.030-0.060 m; its decoder " in text
    assert "comes within 0.01 m in 0), keeps its max deviation within the target in 2" in text
    assert "d' = 3 ends within 0.01 m in 2 of 2 seeds (range 0.004-0.008 m), keeps" in text
    assert "no latent size tried meets every target in any seed" in text
    assert (
        "d' = 3 reaches the goal in more seeds than d' = 2 but keeps within the deviation "
        "target in fewer" in text
    )
    rows = [r for r in _latent_table(counts).splitlines() if r.startswith("| ")][1:]
    assert rows[0].startswith("| 2 (paper) | p7 | 0.0450 ± 0.0212 | 0 of 2 |")
    assert rows[0].rstrip(" |").endswith("0.029-0.060") and rows[1].rstrip(" |").endswith("-")
    # seed 1 of d' = 3 without its limit steps meets every target: the page says so
    per_latent[3][1] = _task_numbers(0.008, 0.15)
    text = _latent_text(_latent_counts(per_latent, ["p7"], {"p7": 0.36}), ["p7"])
    assert "meets every target in 1: d' = 3 meets every target in more seeds" in text
    # a larger latent that reaches p7 as straight as d' = 2: no cost to the line is claimed
    per_latent[3] = {0: _task_numbers(0.004, 0.10), 1: _task_numbers(0.008, 0.12)}
    text = _latent_text(_latent_counts(per_latent, ["p7"], {"p7": 0.36}), ["p7"])
    assert "meets every target in 2: d' = 3 meets every target in more seeds" in text
    assert "cost of the straight path" not in text
