"""The Demonstrations container: validation, normalisation, selection, storage."""

from __future__ import annotations

import numpy as np
import pytest

from vaedmp.data.demos import Demonstrations
from vaedmp.errors import DataError


def make(n=3, t=20, d=4, **kw) -> Demonstrations:
    rng = np.random.default_rng(0)
    args = {
        "name": "synthetic",
        "values": rng.normal(size=(n, t, d)) + np.arange(d),
        "dt": 0.05,
        "joint_names": [f"j{i}" for i in range(d)],
        "labels": ["a", "b", "a"][:n],
    }
    args.update(kw)
    return Demonstrations(**args)


def test_normalised_has_zero_mean_per_joint_and_maps_back_exactly():
    demos = make()
    x = demos.normalised()
    np.testing.assert_allclose(x.reshape(-1, demos.n_dims).mean(0), 0.0, atol=1e-12)
    np.testing.assert_allclose(demos.to_original(x), demos.values, atol=1e-12)
    np.testing.assert_allclose(demos.to_normalised(demos.values), x, atol=1e-12)


@pytest.mark.parametrize(
    ("kw", "needle"),
    [
        ({"values": np.zeros((3, 20))}, "rank 3"),
        ({"values": np.full((3, 20, 4), np.nan)}, "NaN/inf"),
        ({"dt": 0.0}, "dt must be a positive"),
        ({"joint_names": ["a"]}, "joint names"),
        ({"labels": ["a"]}, "labels"),
        ({"joint_limits": np.zeros((3, 2))}, "joint_limits"),
    ],
)
def test_bad_input_is_rejected_with_a_message_naming_the_data_set(kw, needle):
    with pytest.raises(DataError, match=needle) as info:
        make(**kw)
    assert "synthetic" in str(info.value)


def test_nan_error_names_demonstration_step_and_dim():
    values = np.zeros((3, 20, 4))
    values[2, 7, 1] = np.inf
    with pytest.raises(DataError, match="demonstration 2, step 7, dim 1"):
        make(values=values)


def test_subset_keeps_statistics_and_slices_only_per_demo_extras():
    demos = make(
        extras={"path": np.arange(3 * 5).reshape(3, 5), "goals": np.ones((3, 2))},
        meta={"per_demo_extras": ["path"]},
    )
    sub = demos.subset([2, 0])
    assert sub.labels == ["a", "a"]
    np.testing.assert_array_equal(sub.mean, demos.mean)
    np.testing.assert_array_equal(sub.extras["path"], demos.extras["path"][[2, 0]])
    assert sub.extras["goals"].shape == (3, 2)  # not per demonstration: kept whole


def test_select_unknown_label_lists_the_classes():
    with pytest.raises(DataError, match=r"\['a', 'b'\]"):
        make().select(["jogging"])


def test_save_load_round_trip_and_hash(tmp_path):
    demos = make(joint_limits=np.tile([-1.0, 1.0], (4, 1)), pose={"kind": "kr5"})
    path = demos.save(tmp_path / "d.npz")
    back = Demonstrations.load(path)
    np.testing.assert_array_equal(back.values, demos.values)
    assert back.labels == demos.labels and back.pose == demos.pose
    assert back.content_hash() == demos.content_hash()
    changed = make(values=demos.values + 1e-9)
    assert changed.content_hash() != demos.content_hash()


def test_load_of_a_foreign_file_is_a_data_error(tmp_path):
    bad = tmp_path / "x.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(DataError, match="x.npz"):
        Demonstrations.load(bad)
