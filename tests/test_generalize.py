"""Properties of the generalisation functions (sec. II-F, II-G): eq. 23 blend, goals, continuity,
joint limits, export, and bad input that writes nothing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from vaedmp import generalize as G
from vaedmp.data.demos import Demonstrations
from vaedmp.errors import VaedmpError
from vaedmp.models.joint_dmp import JointDMP, JointDMPConfig


def _demos() -> Demonstrations:
    """Two smooth movement types, 40 steps, 3 joints, with joint limits."""
    t = np.linspace(0, 1, 40)[:, None]
    walk = np.concatenate([np.sin(2 * np.pi * t + p) * 0.4 for p in (0.0, 0.5, 1.0)], 1)
    jog = np.concatenate([0.8 * np.sin(4 * np.pi * t + p) - 0.2 for p in (0.2, 0.9, 1.3)], 1)
    values = np.stack([walk, walk * 0.9, jog, jog * 1.1])
    return Demonstrations(
        name="toy",
        values=values,
        dt=0.02,
        joint_names=["a", "b", "c"],
        labels=["walking", "walking", "jogging", "jogging"],
        joint_limits=np.array([[-1.5, 1.5]] * 3),
    )


@pytest.fixture(scope="module")
def fitted():
    d = _demos()
    m = JointDMP(JointDMPConfig(n_dims=3, n_steps=40, n_basis=20))
    x = torch.tensor(d.normalised(), dtype=torch.float32)
    m.fit_closed_form(x)
    return m, d, x


@pytest.mark.parametrize("start,end", [(0, 39), (5, 6), (10, 30)])
def test_eta_blend_is_convex(start, end):
    torch.manual_seed(0)
    w_a, w_b = torch.randn(2, 7, 3), torch.randn(2, 7, 3)
    g_a, g_b = torch.randn(2, 3), torch.randn(2, 3)
    w, g, eta = G.switch_weights(w_a, w_b, g_a, g_b, start, end, 40)
    assert w.shape == (2, 39, 7, 3) and g.shape == (2, 39, 3) and eta.shape == (39, 2)
    assert torch.allclose(eta.sum(-1), torch.ones(39))
    assert (eta >= 0).all() and (eta <= 1).all()
    # eta^A goes 1 -> 0, eta^B 0 -> 1, monotone
    assert eta[-1, 1] == 1.0 and (start == 0 or eta[0, 0] == 1.0)
    assert (eta[1:, 1] >= eta[:-1, 1]).all()
    assert (eta[:start, 1] == 0).all() and (eta[end - 1 :, 1] == 1).all()
    # blended values lie between the endpoints, elementwise
    lo, hi = torch.minimum(w_a, w_b)[:, None], torch.maximum(w_a, w_b)[:, None]
    assert (w >= lo - 1e-6).all() and (w <= hi + 1e-6).all()
    assert torch.allclose(
        w, eta[None, :, 0, None, None] * w_a[:, None] + eta[None, :, 1, None, None] * w_b[:, None]
    )
    glo, ghi = torch.minimum(g_a, g_b)[:, None], torch.maximum(g_a, g_b)[:, None]
    assert (g >= glo - 1e-6).all() and (g <= ghi + 1e-6).all()


def test_goal_only_keeps_weights_of_a():
    w_a, w_b = torch.randn(1, 5, 2), torch.randn(1, 5, 2)
    g_a, g_b = torch.zeros(1, 2), torch.ones(1, 2)
    w, g, _ = G.switch_weights(w_a, w_b, g_a, g_b, 3, 8, 12, mode="goal_only")
    assert torch.equal(w, w_a[:, None].expand_as(w))
    assert torch.allclose(g[:, -1], g_b)


@pytest.mark.parametrize("start,end", [(-1, 10), (10, 10), (12, 5), (0, 40), (30, 99)])
def test_switch_window_outside_raises(start, end):
    with pytest.raises(VaedmpError, match="switch window"):
        G.check_switch_window(start, end, 40)


def test_switched_trajectory_is_continuous_and_follows_target(fitted):
    m, d, x = fitted
    ia, ib = d.labels.index("walking"), d.labels.index("jogging")
    out = G.generate_switch(m, d, "walking", "jogging", 10, 25)
    demo_step = np.abs(np.diff(d.values, axis=1)).max()
    assert np.abs(np.diff(out.x, axis=1)).max() <= demo_step
    tail = slice(30, None)
    err_b = np.abs(out.x[0, tail] - d.values[ib, tail]).mean()
    err_a = np.abs(out.x[0, tail] - d.values[ia, tail]).mean()
    assert err_b < err_a
    # before the switch it is movement A
    assert np.abs(out.x[0, :10] - d.values[ia, :10]).max() < 0.05
    # "goal only" follows B less well than blending weights and goals
    only = G.generate_switch(m, d, "walking", "jogging", 10, 25, mode="goal_only")
    assert np.abs(only.x[0, tail] - d.values[ib, tail]).mean() > err_b


def test_new_goal_is_reached(fitted):
    m, d, _ = fitted
    goal = np.array([[0.3, -0.4, 0.6], [-0.9, 0.2, 0.1]])
    out = G.generate_goal(m, d, goal, movement="jogging")
    assert out.x.shape == (2, 40, 3) and out.times.shape == (40,)
    np.testing.assert_allclose(out.x[:, -1], goal, atol=2e-2)
    assert np.allclose(out.times, np.arange(40) * d.dt)


def test_goal_validation(fitted):
    m, d, _ = fitted
    with pytest.raises(VaedmpError, match="expected D = 3"):
        G.generate_goal(m, d, [0.1, 0.2])
    with pytest.raises(VaedmpError, match="outside its limits"):
        G.generate_goal(m, d, [0.1, 2.0, 0.0])
    with pytest.raises(VaedmpError, match=r"unknown movement 'running'.*\['jogging', 'walking'\]"):
        G.generate_goal(m, d, [0.1, 0.2, 0.0], movement="running")


def test_limits_are_checked():
    lim = np.array([[-1.0, 1.0], [0.0, 2.0]])
    x = np.zeros((2, 5, 2)) + [0.0, 1.0]
    assert G.limit_violations(x, lim)["values"] == 0
    x[1, 3, 0] = 1.25
    x[0, 1, 1] = -0.5
    v = G.limit_violations(x, lim)
    assert v["values"] == 2 and v["steps"] == 2 and v["per_joint"] == [1, 1]
    assert v["max_excess"] == pytest.approx(0.5)
    assert G.limit_violations(x, None)["values"] == 0


def test_samples_are_finite_and_seeded(fitted):
    m, d, _ = fitted
    a = G.generate_samples(m, d, 5, seed=3)
    b = G.generate_samples(m, d, 5, seed=3)
    c = G.generate_samples(m, d, 5, seed=4)
    assert a.x.shape == (5, 40, 3) and np.isfinite(a.x).all()
    np.testing.assert_array_equal(a.x, b.x)
    assert not np.allclose(a.x, c.x)
    # sigma = 0 with lam mixing: starts where a demonstration starts
    s = G.generate_samples(m, d, 4, sigma=0.0, seed=1)
    starts = d.values[:, 0]
    assert all(np.abs(starts - s.x[k, 0]).max(1).min() < 1e-5 for k in range(4))


@pytest.mark.parametrize("suffix", [".npz", ".csv"])
def test_export_round_trip(tmp_path, fitted, suffix):
    m, d, _ = fitted
    out = G.generate_switch(m, d, "walking", "jogging", 5, 20)
    path = G.export_trajectories(
        tmp_path / f"o{suffix}", out.times, out.x, out.joint_names, labels=out.labels
    )
    back = G.read_trajectories(path)
    np.testing.assert_allclose(back["x"], out.x, rtol=1e-12)
    np.testing.assert_allclose(back["times"], out.times)
    assert back["joint_names"] == d.joint_names and back["labels"] == out.labels
    assert [p.name for p in tmp_path.iterdir()] == [f"o{suffix}"]  # no temp file left


def test_export_bad_input_writes_nothing(tmp_path):
    with pytest.raises(VaedmpError, match="output format"):
        G.export_trajectories(tmp_path / "o.txt", np.arange(3.0), np.zeros((1, 3, 2)), ["a", "b"])
    with pytest.raises(VaedmpError, match="NaN"):
        G.export_trajectories(
            tmp_path / "o.npz", np.arange(3.0), np.full((1, 3, 2), np.nan), ["a", "b"]
        )
    with pytest.raises(VaedmpError, match="joint names"):
        G.export_trajectories(tmp_path / "o.csv", np.arange(3.0), np.zeros((1, 3, 2)), ["a"])
    assert list(tmp_path.iterdir()) == []


def test_change_goal_modes_on_the_pure_functions(fitted):
    """encode is the default and the paper's; invert starts at the encoding (for the joint-space
    DMP decode is the identity: nothing to improve); a bad mode names the modes."""
    m, d, x = fitted
    goal = torch.tensor(d.to_normalised(np.array([[0.3, -0.4, 0.6]] * 4)), dtype=x.dtype)
    enc = G.change_goal(m, x, goal)
    assert torch.equal(G.change_goal(m, x, goal, G.GoalOptions(goal_mode="encode")).x, enc.x)
    with torch.no_grad():
        z_goal = m.encode(goal)
    given = G.change_goal_detailed(m, x, G.LatentGoal.given(z_goal))
    assert torch.equal(given.rollout.x, enc.x) and given.goal.mode == "latent"
    inv = G.change_goal_detailed(m, x, goal, G.GoalOptions(goal_mode="invert", steps=20))
    assert torch.allclose(inv.rollout.x, enc.x, atol=1e-6)
    assert (inv.goal.loss <= inv.goal.loss_init).all() and float(inv.goal.loss_init.max()) < 1e-12
    with pytest.raises(VaedmpError, match=r"one of \['encode', 'invert', 'task'\]"):
        G.change_goal(m, x, goal, G.GoalOptions(goal_mode="nearest"))
    with pytest.raises(VaedmpError, match="forward kinematics"):
        G.change_goal(m, x, goal, G.GoalOptions(goal_mode="task"))


def test_settled_rollout_continues_the_plain_one(fitted):
    m, d, x = fitted
    goal = torch.tensor(d.to_normalised(np.array([[0.3, -0.4, 0.6]] * 4)), dtype=x.dtype)
    plain = G.change_goal(m, x, goal)
    settle = G.GoalOptions(settle=True, settle_tol=1e-3, settle_max_steps=200)
    res = G.change_goal_detailed(m, x, goal, settle)
    n = res.rollout.x.shape[1]
    assert n == res.settle["steps"] > 40 and res.settle["settled"]
    torch.testing.assert_close(res.rollout.x[:, :40], plain.x, atol=1e-5, rtol=0)
    speed = (res.rollout.z[:, -1] - res.rollout.z[:, -2]).norm(dim=-1).max() / m.dt
    assert float(speed) < 1e-3
    # the settled end is closer to the goal than the end at T
    err_settled = (res.rollout.x[:, -1] - goal).abs().max()
    assert err_settled <= (plain.x[:, -1] - goal).abs().max() + 1e-6
    out = G.generate_goal(m, d, [0.3, -0.4, 0.6], G.GoalOptions(settle=True, settle_tol=1e-3))
    np.testing.assert_allclose(out.times, np.arange(out.x.shape[1]) * d.dt)
    assert out.meta["settle"]["steps"] == out.x.shape[1]


def test_a_rhythmic_model_refuses_switching_in_one_line(fitted):
    from vaedmp.models.joint_dmp_rhythmic import JointRhythmicDMP, JointRhythmicDMPConfig

    _, d, x = fitted
    m = JointRhythmicDMP(JointRhythmicDMPConfig(n_dims=3, n_steps=40, n_basis=10))
    m.fit_closed_form(x)
    with pytest.raises(VaedmpError, match="joint_dmp_rhythmic model cannot switch movements"):
        G.generate_switch(m, d, "walking", "jogging", 5, 20)


def test_goal_inputs_numpy_indices_and_shapes(fitted):
    m, d, x = fitted
    goal = [0.3, -0.4, 0.6]
    by_np = G.generate_goal(m, d, goal, movement=np.int64(2))  # a numpy index is an index
    np.testing.assert_array_equal(by_np.x, G.generate_goal(m, d, goal, movement=2).x)
    with pytest.raises(VaedmpError, match="holds no goal"):
        G.generate_goal(m, d, np.zeros((0, 3)))
    with pytest.raises(VaedmpError, match=r"2 demonstration\(s\) but goals of shape \(3, 3\)"):
        G.change_goal(m, x[:2], torch.zeros(3, 3))
    with pytest.raises(VaedmpError, match="'sigma'.*finite"):
        G.generate_samples(m, d, 2, sigma=float("inf"))


def test_read_trajectories_reads_predict_files_and_refuses_others(tmp_path):
    np.savez(
        tmp_path / "p.npz",
        x=np.zeros((1, 4, 2)),
        t=np.arange(4.0),
        joint_names=np.array(["a", "b"]),
        labels=np.array(["w"]),
        mode=np.array("generate"),
        run_id=np.array("abc"),
    )  # the layout of vaedmp predict
    back = G.read_trajectories(tmp_path / "p.npz")
    np.testing.assert_array_equal(back["times"], np.arange(4.0))
    assert back["meta"] == {"run_id": "abc", "mode": "generate"}
    np.savez(tmp_path / "q.npz", values=np.zeros((1, 4, 2)))
    with pytest.raises(VaedmpError, match="not a trajectory file"):
        G.read_trajectories(tmp_path / "q.npz")
    for text in ("", "a,b\n1,2\n"):
        (tmp_path / "e.csv").write_text(text)
        with pytest.raises(VaedmpError, match="not a trajectory file"):
            G.read_trajectories(tmp_path / "e.csv")
