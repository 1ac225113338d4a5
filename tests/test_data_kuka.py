"""The KR5 goal-changing data set: IK along straight lines, limits, tool orientation, FK."""

from __future__ import annotations

import numpy as np
import pytest

from vaedmp.data.demos import Demonstrations
from vaedmp.data.kuka import (
    KR5_BONES,
    KR5_GOALS,
    KR5_LIMITS,
    KR5_POINTS,
    KR5_START,
    KR5_TEST_GOALS,
    KR5_Z,
    ik_line,
    kr5_fk,
    kr5_fk_frames,
    line_points,
    load_kuka,
)
from vaedmp.errors import DataError


@pytest.fixture(scope="module")
def kuka() -> Demonstrations:
    return load_kuka()


def _all_trajectories(d: Demonstrations) -> tuple[np.ndarray, list[tuple[float, float]]]:
    """(N + 2, T, 6) demonstrations and test trajectories, with their goals."""
    goals = [tuple(d.meta["goals"][k]) for k in d.labels] + list(KR5_TEST_GOALS.values())
    return np.concatenate([d.values, d.extras["test_joints"]]), goals


def test_shapes_names_and_metadata(kuka: Demonstrations) -> None:
    assert kuka.values.shape == (5, 76, 6)
    assert kuka.labels == ["p1", "p2", "p3", "p4", "p5"]
    assert kuka.joint_names == ["q1", "q2", "q3", "q4", "q5", "q6"]
    assert kuka.pose == {"kind": "kr5"}
    assert kuka.dt > 0
    assert kuka.extras["ee_path"].shape == (5, 76, 3)
    assert kuka.extras["test_joints"].shape == (2, 76, 6)
    assert kuka.extras["test_ee_path"].shape == (2, 76, 3)
    assert kuka.meta["p0"] == list(KR5_START)
    assert set(kuka.meta["test_goals"]) == {"p6", "p7"}
    np.testing.assert_allclose(kuka.joint_limits, KR5_LIMITS)


def test_every_step_within_the_joint_limits(kuka: Demonstrations) -> None:
    q, _ = _all_trajectories(kuka)
    assert np.all(q >= KR5_LIMITS[:, 0]) and np.all(q <= KR5_LIMITS[:, 1])


def test_tool_tracks_the_straight_line_to_1mm(kuka: Demonstrations) -> None:
    q, goals = _all_trajectories(kuka)
    for qi, goal in zip(q, goals):
        ee = kr5_fk(qi)[:, -1]  # (T, 3)
        line = line_points(KR5_START, goal, 76)
        assert np.abs(ee - line).max() < 1e-3
        np.testing.assert_allclose(ee[-1, :2], goal, atol=1e-3)
        np.testing.assert_allclose(ee[:, 2], KR5_Z, atol=1e-3)
    np.testing.assert_allclose(kuka.extras["ee_path"], [kr5_fk(v)[:, -1] for v in kuka.values])


def test_tool_points_down(kuka: Demonstrations) -> None:
    q, _ = _all_trajectories(kuka)
    for qi in q:
        z_axis = kr5_fk_frames(qi)[:, -1, :3, 2]  # (T, 3) tool z axis in the base frame
        np.testing.assert_allclose(z_axis, np.tile([0.0, 0.0, -1.0], (76, 1)), atol=1e-3)


def test_consecutive_joint_steps_are_small(kuka: Demonstrations) -> None:
    q, _ = _all_trajectories(kuka)
    step = np.abs(np.diff(q, axis=1))  # (N, T - 1, 6)
    assert np.rad2deg(step.max()) < 5.0


def test_every_demonstration_starts_in_the_same_configuration(kuka: Demonstrations) -> None:
    q, _ = _all_trajectories(kuka)
    np.testing.assert_allclose(q[:, 0], np.broadcast_to(q[0, 0], q[:, 0].shape), atol=1e-9)
    # and the goals differ: the demonstrations end in different configurations
    assert np.ptp(kuka.values[:, -1], axis=0).max() > 0.3


def test_kr5_fk_matches_roboticstoolbox() -> None:
    from roboticstoolbox.models.DH import KR5

    robot = KR5()
    rng = np.random.default_rng(0)
    q = rng.uniform(robot.qlim[0], robot.qlim[1], size=(20, 6))
    ours = kr5_fk_frames(q)  # (T, 7, 4, 4)
    for i in range(len(q)):
        frames = robot.fkine_all(q[i])
        np.testing.assert_allclose(ours[i], np.stack([f.A for f in frames]), atol=1e-9)
        np.testing.assert_allclose(ours[i, -1], robot.fkine(q[i]).A, atol=1e-9)
    assert kr5_fk(q).shape == (20, len(KR5_POINTS), 3)
    np.testing.assert_allclose(KR5_LIMITS, robot.qlim.T)
    assert all(0 <= a < len(KR5_POINTS) and 0 <= b < len(KR5_POINTS) for a, b in KR5_BONES)


def test_ik_line_is_reusable_for_a_new_goal() -> None:
    q0 = ik_line(KR5_START, KR5_GOALS["p1"], 20)[0]
    q = ik_line(KR5_START, (0.6, 0.2), 30, seed=q0)
    assert q.shape == (30, 6)
    np.testing.assert_allclose(q[0], q0, atol=1e-6)
    np.testing.assert_allclose(kr5_fk(q)[-1, -1], [0.6, 0.2, KR5_Z], atol=1e-3)


def test_unreachable_goal_raises_a_clear_error() -> None:
    with pytest.raises(DataError, match="no IK solution .* joint limits"):
        ik_line(KR5_START, (2.5, 2.5), 400)
    with pytest.raises(DataError, match="within reach"):
        ik_line((3.0, 0.0), (0.5, 0.5), 10)


def test_a_branch_jump_between_coarse_steps_is_reported() -> None:
    with pytest.raises(DataError, match=r"jumps .* degrees"):
        ik_line(KR5_START, (2.5, 2.5), 20)


def test_custom_goals_and_steps() -> None:
    d = load_kuka(n_steps=30, goals={"a": (0.7, 0.2), "b": (0.8, 0.0)}, test_goals=False)
    assert d.values.shape == (2, 30, 6)
    assert d.labels == ["a", "b"]
    assert "test_joints" not in d.extras
    np.testing.assert_allclose(d.extras["ee_path"][1, -1], [0.8, 0.0, KR5_Z], atol=1e-3)
    with pytest.raises(DataError, match="goal"):
        load_kuka(goals={"bad": (1.0, 2.0, 3.0)})


def test_save_and_load_keep_the_ground_truth(kuka: Demonstrations, tmp_path) -> None:
    back = Demonstrations.load(kuka.save(tmp_path / "kuka.npz"))
    np.testing.assert_array_equal(back.values, kuka.values)
    np.testing.assert_array_equal(back.extras["test_joints"], kuka.extras["test_joints"])
    assert back.meta["test_goals"] == kuka.meta["test_goals"]
    assert back.pose == {"kind": "kr5"}


@pytest.mark.parametrize(
    ("options", "needle"),
    [
        ({"start": [0.9]}, "start must be a finite"),
        ({"start": "p0"}, "start must be a finite"),
        ({"goals": "p1"}, "goals must be"),
        ({"goals": [[0.8, "x"]]}, "goal 1 must be a finite"),
        ({"goals": {"a": [0.8, 0.1, 0.2]}}, "goal 'a' must be a finite"),
    ],
)
def test_bad_start_and_goals_are_one_line_errors(options, needle) -> None:
    with pytest.raises(DataError, match=needle):
        load_kuka(n_steps=10, test_goals=False, **options)
