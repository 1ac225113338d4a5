"""Goal modes of goal changing (encode / invert / task), settling, and the differentiable KR5
forward kinematics, on a small VAE-DMP trained for seconds on a synthetic KR5 fan of joint
movements (no inverse kinematics needed)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from vaedmp import generalize as G
from vaedmp.data.batch import Batch
from vaedmp.data.demos import Demonstrations
from vaedmp.data.kuka import KR5_JOINT_NAMES, KR5_LIMITS, kr5_fk, kr5_fk_torch
from vaedmp.errors import ConfigError, DataError, VaedmpError
from vaedmp.models.joint_dmp import JointDMP, JointDMPConfig
from vaedmp.models.vae_dmp import VAEDMP, VAEDMPConfig

T = 30
#: start configuration of every movement (radians): elbow up, tool roughly down
Q_START = np.array([0.0, -0.9, 0.6, 0.0, 0.9, 0.0])


def _goal_config(swing: float, reach: float) -> np.ndarray:
    """A goal configuration of the fan: q1 swings the arm, q2/q3 reach out or in."""
    return Q_START + np.array([swing, reach, -0.8 * reach, 0.0, -0.2 * reach, 0.0])


def _movement(q_goal: np.ndarray) -> np.ndarray:
    """(T, 6) minimum-jerk joint movement from Q_START to q_goal."""
    s = np.linspace(0.0, 1.0, T)[:, None]
    phase = 10 * s**3 - 15 * s**4 + 6 * s**5
    return Q_START + phase * (q_goal - Q_START)


def kr5_fan() -> Demonstrations:
    """6 KR5 movements to a 3 x 2 grid of goals (swing x reach), KR5 pose and joint limits."""
    goals = [_goal_config(a, r) for a in (-0.5, 0.0, 0.5) for r in (-0.25, 0.25)]
    return Demonstrations(
        name="kr5-fan",
        values=np.stack([_movement(g) for g in goals]),
        dt=0.04,
        joint_names=list(KR5_JOINT_NAMES),
        labels=[f"g{i}" for i in range(len(goals))],
        joint_limits=KR5_LIMITS.copy(),
        pose={"kind": "kr5"},
    )


pytestmark = pytest.mark.usefixtures("one_thread")


@pytest.fixture(scope="module")
def trained():
    """A 2D VAE-DMP trained for 250 Adam steps on the fan (a few seconds on one thread)."""
    torch.set_num_threads(1)
    d = kr5_fan()
    x = torch.tensor(d.normalised(), dtype=torch.float32)
    torch.manual_seed(0)
    m = VAEDMP(
        VAEDMPConfig(
            n_dims=6,
            n_steps=T,
            latent_dim=2,
            hidden=32,
            h=5,
            n_basis=10,
            g_hidden=16,
            noise_hidden=32,
            goal_scaling="delta",
        )
    )
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    gen = torch.Generator().manual_seed(0)
    steps = 250
    for i in range(steps):
        loss, _ = m.loss(random_batch(x, gen), c=min(1.0, 0.01 + i / 125))
        opt.zero_grad()
        loss.backward()
        opt.step()
    m.eval()
    return m, d


def random_batch(demos: torch.Tensor, gen: torch.Generator, b: int = 32, l_sub: int = 6) -> Batch:
    """B random subsequences of l_sub steps of the demonstrations (N, T, D)."""
    n, t_len, _ = demos.shape
    idx = torch.randint(0, n, (b,), generator=gen)
    t = torch.randint(0, t_len - l_sub + 1, (b,), generator=gen)[:, None] + torch.arange(l_sub)
    dem = demos[idx]  # (B, T, D)
    x = dem[torch.arange(b)[:, None], t]  # (B, L, D)
    return Batch(
        x=x, t=t, x_start=dem[:, 0], x_goal=dem[:, -1], demo=dem, demo_index=idx, label=idx
    )


def _residual(m, x_goal: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return (m.decode(z) - x_goal).norm(dim=-1)


# ------------------------------------------------------------------------------ forward kinematics
def test_torch_fk_equals_numpy_fk_in_float64():
    rng = np.random.default_rng(0)
    q = rng.uniform(KR5_LIMITS[:, 0], KR5_LIMITS[:, 1], size=(200, 6))
    ref = kr5_fk(q)  # (200, 7, 3)
    got = kr5_fk_torch(torch.tensor(q, dtype=torch.float64))
    assert got.dtype == torch.float64 and got.shape == (200, 7, 3)
    np.testing.assert_allclose(got.numpy(), ref, atol=1e-9, rtol=0)
    # any batch shape, one configuration too
    np.testing.assert_allclose(
        kr5_fk_torch(torch.tensor(q.reshape(10, 20, 6))).numpy(),
        ref.reshape(10, 20, 7, 3),
        atol=1e-9,
    )
    np.testing.assert_allclose(kr5_fk_torch(torch.tensor(q[0])).numpy(), ref[0], atol=1e-9)


def test_torch_fk_is_differentiable():
    q = torch.tensor(_goal_config(0.3, 0.1)[None], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda v: kr5_fk_torch(v)[..., -1, :], (q,))


def test_torch_fk_bad_shape_is_a_data_error():
    with pytest.raises(DataError, match=r"\(\.\.\., 6\)"):
        kr5_fk_torch(torch.zeros(3, 5))


# ------------------------------------------------------------------------------ invert
def test_invert_lowers_the_decoder_residual_and_never_raises_it(trained):
    m, d = trained
    q_goals = np.stack(
        [
            _goal_config(0.25, 0.0),  # inside the fan
            _goal_config(0.9, 0.45),  # beyond it
            _goal_config(-0.8, -0.4),  # beyond it, other side
            d.values[2, -1],  # a demonstration's own goal
        ]
    )
    x_goal = torch.tensor(d.to_normalised(q_goals), dtype=torch.float32)
    with torch.no_grad():
        z_enc = m.encode(x_goal)
    lg = G.invert_decoder(m, x_goal, steps=300)
    enc, inv = _residual(m, x_goal, z_enc), _residual(m, x_goal, lg.z)
    assert torch.allclose(lg.z_init, z_enc)
    assert (inv <= enc + 1e-6).all()  # never worse than its start (the encoding)
    assert (lg.loss <= lg.loss_init).all()
    assert inv.mean() < 0.8 * enc.mean()
    assert inv[1] < enc[1] and inv[2] < enc[2]  # beyond the fan it helps
    # deterministic
    again = G.invert_decoder(m, x_goal, steps=300)
    assert torch.equal(again.z, lg.z)
    # zero steps: the encoding itself
    assert torch.equal(G.invert_decoder(m, x_goal, steps=0).z, z_enc)


def test_invert_mode_in_the_wrapper_reports_its_residuals(trained):
    m, d = trained
    q_goal = _goal_config(0.9, 0.45)
    enc = G.generate_goal(m, d, q_goal, G.GoalOptions(goal_mode="encode"))
    inv = G.generate_goal(m, d, q_goal, G.GoalOptions(goal_mode="invert"))
    assert inv.meta["goal_mode"] == "invert" and enc.meta["goal_mode"] == "encode"
    assert inv.meta["goal_residual_start"][0] == pytest.approx(enc.meta["goal_residual"][0])
    assert inv.meta["goal_residual"][0] < enc.meta["goal_residual"][0]
    assert inv.x.shape == enc.x.shape == (1, T, 6)


# ------------------------------------------------------------------------------ task
def test_task_mode_brings_the_tool_closer_to_the_cartesian_goal(trained):
    m, d = trained
    fk = G.task_fk(d)
    for q_goal in (_goal_config(0.25, 0.0), _goal_config(-0.3, 0.15)):
        p_goal = kr5_fk(q_goal)[0, -1]  # (3,) metres
        enc = G.generate_goal(m, d, q_goal, G.GoalOptions(goal_mode="encode"))
        task = G.generate_goal(m, d, p_goal, G.GoalOptions(goal_mode="task"))
        assert task.meta["goal_space"] == "task" and task.meta["goal"] == [p_goal.tolist()]
        with torch.no_grad():
            z_enc = torch.tensor(enc.meta["z_goal"], dtype=torch.float32)
            z_task = torch.tensor(task.meta["z_goal"], dtype=torch.float32)
            err_enc = float((fk(m.decode(z_enc)) - torch.tensor(p_goal)).norm())
            err_task = float((fk(m.decode(z_task)) - torch.tensor(p_goal)).norm())
        assert task.meta["goal_residual"][0] == pytest.approx(err_task, abs=1e-6)
        assert err_task < err_enc
        assert task.meta["goal_residual"][0] <= task.meta["goal_residual_start"][0]


def test_task_mode_with_a_joint_space_dmp_is_inverse_kinematics():
    """decode is the identity: the task search moves the joint goal itself onto the point."""
    d = kr5_fan()
    m = JointDMP(JointDMPConfig(n_dims=6, n_steps=T, n_basis=10, goal_scaling="delta"))
    m.fit_closed_form(torch.tensor(d.normalised(), dtype=torch.float32))
    p_goal = kr5_fk(_goal_config(0.2, 0.1))[0, -1]
    out = G.generate_goal(m, d, p_goal, G.GoalOptions(goal_mode="task", settle=True, steps=500))
    assert out.meta["goal_residual"][0] < 5e-3
    assert np.linalg.norm(kr5_fk(out.x[0, -1])[0, -1] - p_goal) < 1e-2
    assert G.limit_violations(out.x, d.joint_limits)["steps"] == 0


def test_task_search_keeps_the_joint_limits_with_the_penalty(trained):
    m, d = trained
    fk = G.task_fk(d)
    bounds = G.normalised_bounds(d, m)
    # the normalised bounds are the limits minus the mean
    np.testing.assert_allclose(bounds[0].numpy(), KR5_LIMITS[:, 0] - d.mean, rtol=1e-6)
    x = torch.zeros(2, 6)
    x[1, 1] = float(bounds[1][1]) + 0.5  # q2 0.5 rad above its upper limit
    pen = G.limit_penalty(x, bounds)
    assert float(pen[0]) == 0.0 and float(pen[1]) == pytest.approx(0.25, rel=1e-5)
    assert fk(torch.tensor(d.normalised()[:, -1], dtype=torch.float32)).shape == (6, 3)


# ------------------------------------------------------------------------------ settle
def test_settle_extends_the_rollout_until_the_latent_speed_is_below_tol(trained):
    m, d = trained
    q_goal = _goal_config(0.25, 0.0)
    plain = G.generate_goal(m, d, q_goal, G.GoalOptions(goal_mode="invert"))
    tol = 1e-2
    settle = G.GoalOptions(goal_mode="invert", settle=True, settle_tol=tol, settle_max_steps=3 * T)
    out = G.generate_goal(m, d, q_goal, settle)
    st = out.meta["settle"]
    n = out.x.shape[1]
    assert n > T and st["steps"] == n and st["extra_steps"] == n - T and st["settled"]
    assert out.z.shape[1] == n and out.times.shape == (n,)
    np.testing.assert_allclose(out.times, np.arange(n) * d.dt)  # time stamps continue
    np.testing.assert_allclose(out.x[:, :T], plain.x, atol=1e-5)  # the first T steps unchanged
    speed = np.linalg.norm(out.z[0, 1:] - out.z[0, :-1], axis=-1) / m.dt  # (n - 1,)
    assert speed[-1] < tol and st["final_speed"] == pytest.approx(speed[-1], rel=1e-4)
    assert speed[T - 2] >= tol  # it had not settled at T
    # the settled movement ends at its latent goal
    z_goal = np.asarray(out.meta["z_goal"][0])
    assert np.linalg.norm(out.z[0, -1] - z_goal) < np.linalg.norm(plain.z[0, -1] - z_goal)


def test_settle_cap_and_bad_settings(trained):
    m, d = trained
    q_goal = _goal_config(0.25, 0.0)
    capped = G.generate_goal(
        m, d, q_goal, G.GoalOptions(settle=True, settle_tol=1e-12, settle_max_steps=5)
    )
    assert capped.x.shape[1] == T + 5 and capped.meta["settle"]["settled"] is False
    none = G.generate_goal(m, d, q_goal, G.GoalOptions(settle=True, settle_max_steps=0))
    assert none.x.shape[1] == T
    for kw, key in (({"settle_tol": 0.0}, "settle_tol"), ({"settle_max_steps": -1}, "settle_max")):
        with pytest.raises(ConfigError, match=key):
            G.generate_goal(m, d, q_goal, G.GoalOptions(settle=True, **kw))


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize(
    "goal,options,kw,error,message",
    [
        (Q_START, {"goal_mode": "fly"}, {}, ConfigError, r"one of \['encode', 'invert', 'task'\]"),
        ([0.8, 0.8], {"goal_mode": "task"}, {}, DataError, "expected 3"),
        ([0.8, 0.8, 0.3, 0.1], {"goal_mode": "task"}, {}, DataError, "expected 3"),
        ([0.8, math.nan, 0.3], {"goal_mode": "task"}, {}, DataError, "NaN"),
        (Q_START[:4], {"goal_mode": "invert"}, {}, DataError, "expected D = 6"),
        (Q_START, {"goal_mode": "task"}, {"task_start": "x"}, ConfigError, "task_start"),
        (Q_START, {"goal_mode": "invert", "steps": -1}, {}, ConfigError, "steps"),
    ],
)
def test_bad_goal_input_is_a_one_line_error(trained, tmp_path, goal, options, kw, error, message):
    m, d = trained
    with pytest.raises(error, match=message) as exc:
        out = G.generate_goal(m, d, goal, G.GoalOptions(**options), **kw)
        G.export_trajectories(tmp_path / "o.npz", out.times, out.x, out.joint_names)
    assert "\n" not in str(exc.value)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("pose", [{"kind": "deepmimic"}, None])
def test_task_mode_on_a_source_without_forward_kinematics(trained, pose):
    m, _ = trained
    other = kr5_fan()
    other.pose = pose
    assert not G.has_task_space(other)
    with pytest.raises(DataError, match="needs a forward kinematics") as exc:
        G.generate_goal(m, other, [0.8, 0.8, 0.3], G.GoalOptions(goal_mode="task"))
    assert "\n" not in str(exc.value) and isinstance(exc.value, VaedmpError)
