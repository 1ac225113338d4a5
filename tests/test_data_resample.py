"""Resampling: endpoints kept, own length reproduces the input, slerp stays on the sphere."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vaedmp.data.resample import (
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
