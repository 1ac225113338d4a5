"""The user's own arrays: .npz .npy .mat .csv, resampling and every kind of bad input."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.io

from vaedmp.data.arrays import DEFAULT_DT, load_arrays
from vaedmp.errors import DataError


def _values(n: int = 3, t: int = 12, d: int = 4, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.cumsum(rng.normal(size=(n, t, d)) * 0.1, axis=1)


def _write_csv(path: Path, text: str) -> Path:
    path.write_text(text)
    return path


def test_npz_with_every_key(tmp_path: Path) -> None:
    v = _values()
    limits = np.tile([-3.0, 3.0], (4, 1))
    path = tmp_path / "mine.npz"
    np.savez(
        path,
        values=v,
        labels=np.array(["reach", "wave", "reach"]),
        joint_names=np.array(["a", "b", "c", "d"]),
        dt=0.05,
        joint_limits=limits,
    )
    d = load_arrays(path)
    np.testing.assert_array_equal(d.values, v)
    assert d.labels == ["reach", "wave", "reach"]
    assert d.joint_names == ["a", "b", "c", "d"]
    assert d.dt == 0.05
    np.testing.assert_array_equal(d.joint_limits, limits)
    assert d.pose is None
    assert d.name == "mine.npz"


def test_npz_with_one_unnamed_array_and_options_override(tmp_path: Path) -> None:
    v = _values(n=2)
    path = tmp_path / "one.npz"
    np.savez(path, v)
    d = load_arrays(path, dt=0.1, labels=["x", "y"], joint_names=["j1", "j2", "j3", "j4"])
    np.testing.assert_array_equal(d.values, v)
    assert (d.dt, d.labels, d.joint_names) == (0.1, ["x", "y"], ["j1", "j2", "j3", "j4"])
    plain = load_arrays(path)
    assert plain.dt == DEFAULT_DT and plain.meta["dt_assumed"]
    assert plain.labels == ["one", "one"]
    assert plain.joint_names == ["dim0", "dim1", "dim2", "dim3"]


def test_npy_three_and_two_dimensional(tmp_path: Path) -> None:
    v = _values()
    np.save(tmp_path / "many.npy", v)
    np.save(tmp_path / "single.npy", v[1])
    np.testing.assert_array_equal(load_arrays(tmp_path / "many.npy").values, v)
    single = load_arrays(tmp_path / "single.npy")
    assert single.values.shape == (1, 12, 4)
    np.testing.assert_array_equal(single.values[0], v[1])


def test_mat_with_char_matrix_and_cell_array_names(tmp_path: Path) -> None:
    v = _values()
    path = tmp_path / "mine.mat"
    cell = np.empty((1, 3), dtype=object)
    cell[0, :] = ["walk", "run", "walk"]
    scipy.io.savemat(
        path,
        {
            "values": v,
            "labels": cell,
            "joint_names": np.array(["hip", "knee", "ankl", "toe_"]),
            "dt": 0.02,
        },
    )
    d = load_arrays(path)
    np.testing.assert_allclose(d.values, v)
    assert d.labels == ["walk", "run", "walk"]
    assert d.joint_names == ["hip", "knee", "ankl", "toe_"]
    assert d.dt == pytest.approx(0.02)


def test_csv_with_demo_label_and_time(tmp_path: Path) -> None:
    v = _values(n=2, t=5, d=2)
    lines = ["# my demos", "demo,label,time,hip,knee"]
    for i, lab in enumerate(["reach", "wave"]):
        for k in range(5):
            lines.append(f"d{i},{lab},{k * 0.02:.2f},{float(v[i, k, 0])!r},{float(v[i, k, 1])!r}")
    d = load_arrays(_write_csv(tmp_path / "m.csv", "\n".join(lines) + "\n"))
    np.testing.assert_allclose(d.values, v)
    assert d.labels == ["reach", "wave"]
    assert d.joint_names == ["hip", "knee"]
    assert d.dt == pytest.approx(0.02)
    assert d.sources == ["m.csv:demo=d0", "m.csv:demo=d1"]


def test_csv_without_demo_column_is_one_demonstration(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "one.csv", "a,b\n0,1\n1,2\n2,3\n")
    d = load_arrays(path)
    assert d.values.shape == (1, 3, 2)
    np.testing.assert_array_equal(d.values[0, :, 1], [1, 2, 3])


def test_resampling_keeps_ends_and_duration(tmp_path: Path) -> None:
    lines = ["demo,time,x"]
    lines += [f"0,{k * 0.1:.1f},{k * k}" for k in range(11)]  # 11 steps, 1 s
    lines += [f"1,{k * 0.1:.1f},{2 * k}" for k in range(6)]  # 6 steps, 0.5 s
    path = _write_csv(tmp_path / "r.csv", "\n".join(lines) + "\n")
    with pytest.raises(DataError, match="different lengths"):
        load_arrays(path)
    d = load_arrays(path, n_steps=21)
    assert d.values.shape == (2, 21, 1)
    np.testing.assert_allclose(d.values[0, [0, -1], 0], [0, 100])
    np.testing.assert_allclose(d.values[1, [0, -1], 0], [0, 10])
    np.testing.assert_allclose(d.values[1, :, 0], np.linspace(0, 10, 21))  # linear stays linear
    np.testing.assert_allclose(d.meta["durations"], [1.0, 0.5])
    assert d.dt == pytest.approx(0.75 / 20)


def test_resampling_npz_to_the_same_length_is_identity(tmp_path: Path) -> None:
    v = _values()
    np.savez(tmp_path / "v.npz", values=v, dt=0.1)
    d = load_arrays(tmp_path / "v.npz", n_steps=12)
    np.testing.assert_allclose(d.values, v, atol=1e-12)
    assert d.dt == pytest.approx(0.1)


# ---------------------------------------------------------------------- bad input
def test_wrong_rank_names_the_shape(tmp_path: Path) -> None:
    np.save(tmp_path / "flat.npy", np.arange(10.0))
    with pytest.raises(DataError, match=r"\(10,\).*\(N demonstrations, T steps, D dims\)") as err:
        load_arrays(tmp_path / "flat.npy")
    assert err.value.path == str(tmp_path / "flat.npy")
    np.savez(tmp_path / "four.npz", values=np.zeros((2, 3, 4, 5)))
    with pytest.raises(DataError, match=r"\(2, 3, 4, 5\)"):
        load_arrays(tmp_path / "four.npz")


def test_nan_reports_demonstration_step_and_dim(tmp_path: Path) -> None:
    v = _values()
    v[2, 7, 1] = np.nan
    np.savez(tmp_path / "nan.npz", values=v)
    for n_steps in (None, 30):  # the file's step, not the resampled one
        with pytest.raises(DataError, match="1 NaN/inf .*demonstration 2, step 7, dim 1") as err:
            load_arrays(tmp_path / "nan.npz", n_steps=n_steps)
        assert err.value.path == str(tmp_path / "nan.npz")
    path = _write_csv(tmp_path / "inf.csv", "a,b\n0,1\n1,inf\n")
    with pytest.raises(DataError, match="column 'b': 'inf' is not a finite number") as err:
        load_arrays(path, n_steps=30)
    assert err.value.line == 3


def test_a_misspelt_optional_key_is_refused_other_arrays_are_not(tmp_path: Path) -> None:
    for key, known in (("label", "labels"), ("DT", "dt"), ("jointnames", "joint_names")):
        np.savez(tmp_path / "typo.npz", values=_values(), **{key: np.array(0.1)})
        with pytest.raises(DataError, match=f"key '{key}' .*did you mean '{known}'"):
            load_arrays(tmp_path / "typo.npz")
    np.savez(tmp_path / "extra.npz", values=_values(), ee_path=np.zeros((3, 12, 3)))
    assert load_arrays(tmp_path / "extra.npz").values.shape == (3, 12, 4)


def test_csv_non_numeric_cell_names_file_and_line(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "bad.csv", "# c\na,b\n0,1\n1,oops\n")
    with pytest.raises(DataError, match="'oops' is not a number") as err:
        load_arrays(path)
    assert err.value.line == 4
    assert str(err.value).startswith(f"{path}:4: ")


def test_csv_ragged_rows_and_empty_cells(tmp_path: Path) -> None:
    path = _write_csv(tmp_path / "ragged.csv", "a,b\n0,1\n1,2,3\n")
    with pytest.raises(DataError, match="ragged") as err:
        load_arrays(path)
    assert err.value.line == 3
    with pytest.raises(DataError, match="not a number") as err:
        load_arrays(_write_csv(tmp_path / "empty.csv", "a,b\n0,1\n1,\n"))
    assert err.value.line == 3


def test_csv_time_and_label_consistency(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="increase") as err:
        load_arrays(_write_csv(tmp_path / "t.csv", "time,a\n0,1\n0.1,2\n0.1,3\n"))
    assert err.value.line == 4
    with pytest.raises(DataError, match="evenly spaced") as err:
        load_arrays(_write_csv(tmp_path / "u.csv", "time,a\n0,1\n0.1,2\n0.2,2\n0.5,3\n"))
    assert err.value.line == 5
    with pytest.raises(DataError, match="changes label") as err:
        load_arrays(_write_csv(tmp_path / "l.csv", "demo,label,a\n0,x,1\n0,y,2\n"))
    assert err.value.line == 3
    with pytest.raises(DataError, match="no data columns"):
        load_arrays(_write_csv(tmp_path / "n.csv", "demo,time\n0,0\n0,1\n"))


def test_unknown_extension_and_missing_file(tmp_path: Path) -> None:
    (tmp_path / "x.txt").write_text("1 2 3")
    with pytest.raises(DataError, match=r"'\.txt'.*\.npz"):
        load_arrays(tmp_path / "x.txt")
    with pytest.raises(DataError, match="no such file") as err:
        load_arrays(tmp_path / "gone.npz")
    assert "gone.npz" in str(err.value)


def test_missing_values_key_and_pickled_objects(tmp_path: Path) -> None:
    np.savez(tmp_path / "two.npz", a=np.zeros((2, 3, 1)), b=np.zeros((2, 3, 1)))
    with pytest.raises(DataError, match="no 'values' key"):
        load_arrays(tmp_path / "two.npz")
    np.savez(tmp_path / "obj.npz", values=_values(), labels=np.array(["a", 1, None], dtype=object))
    with pytest.raises(DataError, match="pickles"):
        load_arrays(tmp_path / "obj.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file at all")
    with pytest.raises(DataError, match="not a readable .npz"):
        load_arrays(tmp_path / "junk.npz")


def test_labels_and_names_of_the_wrong_length(tmp_path: Path) -> None:
    np.savez(tmp_path / "v.npz", values=_values(), labels=np.array(["a", "b"]))
    with pytest.raises(DataError, match="2 labels for N = 3"):
        load_arrays(tmp_path / "v.npz")
    with pytest.raises(DataError, match="1 joint names for D = 4"):
        load_arrays(tmp_path / "v.npz", labels=["a", "b", "c"], joint_names=["x"])
    np.savez(tmp_path / "l.npz", values=_values(), joint_limits=np.zeros((3, 2)))
    with pytest.raises(DataError, match="joint_limits"):
        load_arrays(tmp_path / "l.npz")


@pytest.mark.parametrize(
    ("ext", "shape"),
    [(".npz", (0, 50, 3)), (".npz", (2, 1, 3)), (".npz", (2, 0, 3)), (".npy", (0, 50, 3))],
)
@pytest.mark.parametrize("n_steps", [None, 20])
def test_empty_shapes_are_one_line_errors(tmp_path: Path, ext: str, shape, n_steps) -> None:
    # (0, 50, 3) was an IndexError; (2, 1, 3) resampled was an error without the file
    path = tmp_path / f"empty{ext}"
    if ext == ".npz":
        np.savez(path, values=np.zeros(shape))
    else:
        np.save(path, np.zeros(shape))
    with pytest.raises(DataError) as ex:
        load_arrays(path, n_steps=n_steps)
    msg = str(ex.value)
    assert "\n" not in msg and msg.startswith(str(path))
    assert str(shape) in msg and "at least one demonstration" in msg and "at least 2 steps" in msg


def test_csv_without_a_header_row_is_an_error(tmp_path: Path) -> None:
    # the first data row used to become the joint names ("0.1", "0.2", "0.3")
    path = _write_csv(tmp_path / "bare.csv", "# no header\n0.1,0.2,0.3\n0.2,0.3,0.4\n0.3,0.4,0.5\n")
    with pytest.raises(DataError) as ex:
        load_arrays(path)
    msg = str(ex.value)
    assert msg.startswith(f"{path}:2: ") and "\n" not in msg
    assert "all numbers, not a header" in msg and "header row" in msg
    # a header with one numeric-looking name among names is still a header
    ok = _write_csv(tmp_path / "named.csv", "q1,2\n0.1,0.2\n0.2,0.3\n")
    assert load_arrays(ok).joint_names == ["q1", "2"]
