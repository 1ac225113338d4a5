"""Resampling: endpoints kept, own length reproduces the input, slerp stays on the sphere."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vaedmp.data.resample import (
    euler_continuity,
    euler_twin_map,
    resample_linear,
    resample_linear_at,
    resample_quaternions,
    resample_quaternions_at,
    rotvec_continuity,
)
from vaedmp.errors import DataError


def test_linear_own_length_is_identity_and_endpoints_kept():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(23, 5))
    assert np.array_equal(resample_linear(x, 23), x)
    y = resample_linear(x, 70)
    assert y.shape == (70, 5)
    assert np.array_equal(y[0], x[0]) and np.allclose(y[-1], x[-1])


def test_linear_is_exact_on_lines_nonuniform():
    t = np.array([0.0, 0.1, 0.35, 0.4, 1.0])
    x = np.stack([2 * t + 1, -t], axis=1)
    new = np.linspace(0, 1, 17)
    assert np.allclose(resample_linear_at(x, t, new), np.stack([2 * new + 1, -new], 1))
    assert np.array_equal(resample_linear_at(x, t, t), x)


def test_quaternions_own_length_and_unit_norm():
    q = Rotation.from_rotvec(np.linspace([0, 0, 0], [0.3, 1.2, -0.5], 11)).as_quat()
    assert np.allclose(resample_quaternions(q, 11), q, atol=1e-12)
    out = resample_quaternions(q, 40)
    assert np.allclose(np.linalg.norm(out, axis=1), 1.0)
    assert np.allclose(out[0], q[0]) and np.allclose(np.abs(out[-1] @ q[-1]), 1.0)


def test_slerp_is_constant_speed_about_one_axis():
    t = np.array([0.0, 2.0])
    q = Rotation.from_rotvec([[0, 0, 0], [0, 0, 1.0]]).as_quat()
    out = resample_quaternions_at(q, t, np.linspace(0, 2, 5))
    angles = Rotation.from_quat(out).as_rotvec()[:, 2]
    assert np.allclose(angles, [0, 0.25, 0.5, 0.75, 1.0])


def test_sign_flipped_input_gives_continuous_output():
    q = Rotation.from_rotvec(np.linspace([0, 0, 0], [0, 1, 0], 6)).as_quat()
    q[3] *= -1
    out = resample_quaternions(q, 20)
    assert np.all(np.sum(out[1:] * out[:-1], axis=1) > 0)


def test_rotvec_continuity_across_pi():
    angles = np.linspace(2.8, 3.5, 8)
    r = Rotation.from_rotvec(angles[:, None] * np.array([0, 0, 1.0])).as_rotvec()
    assert np.max(np.abs(np.diff(r[:, 2]))) > 1  # scipy jumps at pi
    fixed = rotvec_continuity(r)
    assert np.allclose(fixed[:, 2], angles)
    assert np.allclose(
        np.abs(
            np.sum(Rotation.from_rotvec(fixed).as_quat() * Rotation.from_rotvec(r).as_quat(), 1)
        ),
        1,
    )


def test_bad_inputs():
    with pytest.raises(DataError):
        resample_linear(np.zeros((5, 2)), 1)
    with pytest.raises(DataError):
        resample_linear_at(np.zeros((3, 2)), np.array([0.0, 0.0, 1.0]), np.array([0.5]))
    with pytest.raises(DataError):
        resample_quaternions(np.zeros((3, 4)), 5)


@pytest.mark.parametrize("axes", ["xyz", "zxy", "yzx", "zyx", "xzx", "yxy"])
def test_euler_twin_is_the_same_rotation(axes):
    sign, offset = euler_twin_map(axes)
    e = np.random.default_rng(1).uniform(-3, 3, size=(50, 3))
    a = Rotation.from_euler(axes.upper(), e).as_matrix()
    b = Rotation.from_euler(axes.upper(), e * sign + offset).as_matrix()
    assert np.allclose(a, b, atol=1e-12)
    assert euler_twin_map("xy") is None and euler_twin_map("xxy") is None


def test_euler_continuity_undoes_twins_and_wraps_but_not_real_jumps():
    t = np.linspace(0, 1, 40)
    e = np.stack([3.0 * t - 1.5, 1.3 + 0.2 * t, np.sin(6 * t)], axis=1)[:, None]  # (40, 1, 3)
    sign, offset = euler_twin_map("zxy")
    flipped = e.copy()
    flipped[10:20] = flipped[10:20] * sign + offset  # written as the twin
    flipped = (flipped + np.pi) % (2 * np.pi) - np.pi  # and wrapped
    out = euler_continuity(flipped, sign[None], offset[None])
    assert np.allclose(out, e, atol=1e-12), np.abs(out - e).max()
    # a jump of the rotation itself (a bone reversing) is kept, restarting in [-pi, pi)
    jump = e.copy()
    jump[25:, 0, 1] += np.pi / 1.2
    out = euler_continuity(jump, sign[None], offset[None])
    assert np.abs(np.diff(out[:, 0], axis=0)).max() > np.pi / 2
    assert np.all(np.abs(out) <= np.pi)
