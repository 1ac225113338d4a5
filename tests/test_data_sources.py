"""The source factory, its on-disk cache (hits, misses, corruption, interrupted writes) and poses."""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np
import pytest

import vaedmp.data.arrays as arrays_mod
import vaedmp.data.cache as cache_mod
import vaedmp.data.demos as demos_mod
from conftest import asf_text
from vaedmp.data import pose
from vaedmp.data.sources import (
    BUILTIN_SOURCES,
    FILE_TYPES,
    list_sources,
    load_demonstrations,
    resolve_source,
)
from vaedmp.errors import ConfigError, DataError

CMU_BVH = Path("/work/shared/data/cmu/131_01.bvh")


@pytest.fixture
def npz(tmp_path: Path) -> Path:
    rng = np.random.default_rng(1)
    path = tmp_path / "data" / "mine.npz"
    path.parent.mkdir()
    np.savez(path, values=np.cumsum(rng.normal(size=(3, 20, 2)), axis=1), dt=0.05)
    return path


@pytest.fixture
def counted(monkeypatch: pytest.MonkeyPatch) -> list[int]:
    """Count the calls of the array reader behind load_demonstrations."""
    calls: list[int] = []
    real = arrays_mod.load_arrays

    @functools.wraps(real)
    def counting(*args, **kwargs):
        calls.append(1)
        return real(*args, **kwargs)

    monkeypatch.setattr(arrays_mod, "load_arrays", counting)
    return calls


def _cache_files(cache: Path) -> list[Path]:
    return sorted(p for p in cache.rglob("*") if p.is_file()) if cache.exists() else []


def test_second_load_hits_the_cache(npz: Path, tmp_path: Path, counted: list[int]) -> None:
    cache = tmp_path / "cache"
    first = load_demonstrations(str(npz), cache_dir=cache)
    second = load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 1
    assert len(_cache_files(cache)) == 1
    np.testing.assert_array_equal(first.values, second.values)
    assert first.content_hash() == second.content_hash()
    assert second.meta["cache_key"] == first.meta["cache_key"]
    assert second.meta["source"]["kind"] == "arrays"


def test_changing_an_option_or_n_steps_misses(
    npz: Path, tmp_path: Path, counted: list[int]
) -> None:
    cache = tmp_path / "cache"
    load_demonstrations(str(npz), cache_dir=cache)
    d = load_demonstrations(str(npz), cache_dir=cache, dt=0.2)
    assert len(counted) == 2 and d.dt == 0.2
    d = load_demonstrations(str(npz), cache_dir=cache, n_steps=10)
    assert len(counted) == 3 and d.n_steps == 10
    load_demonstrations(str(npz), cache_dir=cache, dt=0.2)
    assert len(counted) == 3  # that one is cached now
    assert len(_cache_files(cache)) == 3


def test_changing_the_file_misses(npz: Path, tmp_path: Path, counted: list[int]) -> None:
    cache = tmp_path / "cache"
    before = load_demonstrations(str(npz), cache_dir=cache)
    np.savez(npz, values=np.zeros((2, 5, 2)) + 1.0)
    after = load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 2
    assert after.values.shape == (2, 5, 2) and before.values.shape == (3, 20, 2)


def test_large_files_are_keyed_by_mtime(
    npz: Path, tmp_path: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(cache_mod, "CONTENT_HASH_LIMIT", 0)
    cache = tmp_path / "cache"
    load_demonstrations(str(npz), cache_dir=cache)
    load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 1
    st = npz.stat()
    os.utime(npz, ns=(st.st_atime_ns, st.st_mtime_ns + 5_000_000_000))
    load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 2


def test_use_cache_false_neither_reads_nor_writes(
    npz: Path, tmp_path: Path, counted: list[int]
) -> None:
    cache = tmp_path / "cache"
    load_demonstrations(str(npz), cache_dir=cache, use_cache=False)
    load_demonstrations(str(npz), cache_dir=cache, use_cache=False)
    assert len(counted) == 2 and _cache_files(cache) == []


def test_default_cache_dir_from_environment(
    npz: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("VAEDMP_CACHE_DIR", str(tmp_path / "envcache"))
    assert cache_mod.default_cache_dir() == tmp_path / "envcache"
    load_demonstrations(str(npz))
    assert len(_cache_files(tmp_path / "envcache")) == 1


def test_a_corrupt_cache_file_is_deleted_and_rebuilt(
    npz: Path, tmp_path: Path, counted: list[int]
) -> None:
    cache = tmp_path / "cache"
    good = load_demonstrations(str(npz), cache_dir=cache)
    (entry,) = _cache_files(cache)
    entry.write_bytes(entry.read_bytes()[:100])  # truncated
    again = load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 2
    np.testing.assert_array_equal(again.values, good.values)
    assert demos_mod.Demonstrations.load(entry).content_hash() == good.content_hash()
    # a readable file stored under another key is not trusted either
    other = good.subset([0])
    other.meta = {**other.meta, "cache_key": "not-this-one"}
    other.save(entry)
    third = load_demonstrations(str(npz), cache_dir=cache)
    assert len(counted) == 3 and third.n_demos == 3


def test_an_interrupted_write_leaves_no_file(
    npz: Path, tmp_path: Path, counted: list[int], monkeypatch: pytest.MonkeyPatch
) -> None:
    cache = tmp_path / "cache"

    def interrupted(fd: int) -> None:
        raise KeyboardInterrupt  # the process is stopped after the bytes, before the rename

    monkeypatch.setattr(demos_mod.os, "fsync", interrupted)
    with pytest.raises(KeyboardInterrupt):
        load_demonstrations(str(npz), cache_dir=cache)
    assert _cache_files(cache) == []

    def disk_full(fd: int) -> None:
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(demos_mod.os, "fsync", disk_full)
    with pytest.warns(UserWarning, match="cannot write the data cache"):
        d = load_demonstrations(str(npz), cache_dir=cache)
    assert d.n_demos == 3 and _cache_files(cache) == []
    monkeypatch.undo()
    load_demonstrations(str(npz), cache_dir=cache)
    assert len(_cache_files(cache)) == 1


def test_kuka_through_the_factory_is_cached(tmp_path: Path) -> None:
    first = load_demonstrations("kuka", cache_dir=tmp_path)
    second = load_demonstrations("kuka", cache_dir=tmp_path)
    assert first.values.shape == (5, 76, 6)
    np.testing.assert_array_equal(first.values, second.values)
    np.testing.assert_array_equal(first.extras["test_joints"], second.extras["test_joints"])
    assert second.pose == {"kind": "kr5"}
    short = load_demonstrations("kuka", cache_dir=tmp_path, n_steps=20, test_goals=False)
    assert short.values.shape == (5, 20, 6) and "test_joints" not in short.extras


# ---------------------------------------------------------------------- resolving sources
def test_unknown_source_lists_builtins_and_extensions() -> None:
    with pytest.raises(DataError) as err:
        load_demonstrations("walking")
    msg = str(err.value)
    for name in [*BUILTIN_SOURCES, *FILE_TYPES]:
        assert name in msg


def test_missing_file_and_unknown_extension_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(DataError, match="no such file") as err:
        load_demonstrations(str(tmp_path / "gone.bvh"), cache_dir=tmp_path)
    assert err.value.path == str(tmp_path / "gone.bvh")
    (tmp_path / "x.xyz").write_text("")
    with pytest.raises(DataError, match="unknown file type '.xyz'") as err:
        load_demonstrations(str(tmp_path / "x.xyz"), cache_dir=tmp_path)
    assert err.value.path == str(tmp_path / "x.xyz")


def test_resolve_source_kinds(tmp_path: Path, npz: Path) -> None:
    assert resolve_source("kuka").kind == "kuka"
    assert resolve_source("deepmimic").kind == "deepmimic"
    assert resolve_source(str(npz)).kind == "arrays"
    bvh = tmp_path / "a.bvh"
    bvh.write_text("HIERARCHY\n")
    amc, asf = tmp_path / "b.amc", tmp_path / "s.asf"
    amc.write_text(""), asf.write_text("")
    both = resolve_source(f"{bvh},{amc}")
    assert both.kind == "mocap" and both.paths == (bvh.resolve(), amc.resolve())
    folder = resolve_source(str(tmp_path))
    assert folder.kind == "mocap" and set(folder.paths) == {bvh, amc, asf}
    assert folder.name == tmp_path.name and both.name == "a+1"
    with pytest.raises(DataError, match="mixes"):
        resolve_source(f"{bvh},{npz}")
    with pytest.raises(DataError, match="one at a time"):
        resolve_source(f"{npz},{npz}")
    with pytest.raises(DataError, match="needs .amc"):
        resolve_source(str(asf))
    with pytest.raises(DataError, match="no .bvh or .amc"):
        resolve_source(str(npz.parent))


def test_unknown_option_is_a_config_error(npz: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="'speed'"):
        load_demonstrations(str(npz), cache_dir=tmp_path, speed=2)
    with pytest.raises(ConfigError, match="n_steps"):
        load_demonstrations(str(npz), cache_dir=tmp_path, n_steps=1)


def test_list_sources_covers_builtins_and_file_types() -> None:
    infos = list_sources()
    assert {s.name for s in infos if s.kind == "builtin"} == set(BUILTIN_SOURCES)
    assert {s.name for s in infos if s.kind == "file"} == set(FILE_TYPES)
    assert all(s.description for s in infos)


# ---------------------------------------------------------------------- pose dispatch
def test_pose_kr5_dispatch_matches_kr5_fk() -> None:
    from vaedmp.data.kuka import KR5_BONES, KR5_POINTS, kr5_fk

    q = np.random.default_rng(0).uniform(-1, 1, size=(5, 6))
    spec = {"kind": "kr5"}
    np.testing.assert_array_equal(pose.joint_positions(spec, q), kr5_fk(q))
    assert pose.bones(spec) == KR5_BONES
    assert pose.point_names(spec) == KR5_POINTS
    assert pose.joint_positions(spec, q[0]).shape == (1, 7, 3)


def test_pose_deepmimic_dispatch(tmp_path: Path) -> None:
    deepmimic = pytest.importorskip("vaedmp.data.deepmimic")
    d = load_demonstrations("deepmimic", cache_dir=tmp_path, n_steps=10, clips=["walk"])
    pts = pose.joint_positions(d.pose, d.values[0])
    np.testing.assert_allclose(pts, deepmimic.humanoid_fk(d.values[0]))
    assert pts.shape == (10, len(pose.point_names(d.pose)), 3)
    assert all(0 <= a < pts.shape[1] and 0 <= b < pts.shape[1] for a, b in pose.bones(d.pose))


def test_pose_errors() -> None:
    with pytest.raises(DataError, match="no pose spec"):
        pose.joint_positions(None, np.zeros((2, 6)))
    with pytest.raises(DataError, match="unknown pose kind 'robot'"):
        pose.bones({"kind": "robot"})
    with pytest.raises(DataError, match="'kind'"):
        pose.point_names({"joints": []})
    with pytest.raises(DataError, match=r"\(T, D\)"):
        pose.joint_positions({"kind": "kr5"}, np.zeros((2, 3, 6)))


# ---------------------------------------------------------------------- ASF + AMC through the factory
def _leg_bone(number: int, name: str, dof: str, limits: list[str]) -> str:
    """One ASF bone of the two-bone test leg: 7 units long, pointing down."""
    lines = ["  begin", f"    id {number}", f"    name {name}", "    direction 0 -1 0"]
    lines += ["    length 7", "    axis 0 0 20 XYZ", f"    dof {dof}"]
    lines += [("    limits " if k == 0 else " " * 11) + lim for k, lim in enumerate(limits)]
    return "\n".join([*lines, "  end", ""])


ASF_BONES = _leg_bone(
    1, "lfemur", "rx ry rz", ["(-160.0 20.0)", "(-70.0 70.0)", "(-60.0 70.0)"]
) + _leg_bone(2, "ltibia", "rx", ["(-10.0 170.0)"])
ASF = asf_text(
    "tiny", "two-bone test leg", ASF_BONES, "  begin\n    root lfemur\n    lfemur ltibia\n  end\n"
)


def _amc(n: int, phase: float) -> str:
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for i in range(n):
        a = 30 * np.sin(2 * np.pi * i / n + phase)
        lines += [
            str(i + 1),
            "root 0 0 0 0 0 0",
            f"lfemur {a:.4f} {a / 3:.4f} 0",
            f"ltibia {abs(a):.4f}",
        ]
    return "\n".join(lines) + "\n"


def test_asf_and_amc_files_through_the_factory(tmp_path: Path) -> None:
    pytest.importorskip("vaedmp.data.mocap")
    folder = tmp_path / "cmu"
    folder.mkdir()
    (folder / "07.asf").write_text(ASF)
    (folder / "07_01.amc").write_text(_amc(30, 0.0))
    (folder / "07_02.amc").write_text(_amc(50, 1.0))
    cache = tmp_path / "cache"
    pair = load_demonstrations(
        f"{folder / '07.asf'},{folder / '07_01.amc'}", n_steps=12, cache_dir=cache
    )
    assert pair.values.shape[:2] == (1, 12)
    assert pair.pose["kind"] == "skeleton"
    one = load_demonstrations(str(folder / "07_01.amc"), n_steps=12, cache_dir=cache)
    np.testing.assert_allclose(one.values, pair.values)
    both = load_demonstrations(str(folder), n_steps=12, cache_dir=cache)
    assert both.n_demos == 2 and both.labels == ["07_01", "07_02"]
    pts = pose.joint_positions(both.pose, both.values[1])
    assert pts.shape[0] == 12 and pts.shape[1] == len(pose.point_names(both.pose))
    # the knee's distance to the hip is the femur's length whatever the angles
    names = pose.point_names(both.pose)
    hip, knee = names.index("lfemur"), names.index("ltibia")
    seg = np.linalg.norm(pts[:, knee] - pts[:, hip], axis=1)
    assert np.ptp(seg) < 1e-9 and seg[0] > 0


def _leg_folder(tmp_path: Path) -> Path:
    folder = tmp_path / "legs"
    folder.mkdir()
    (folder / "07.asf").write_text(ASF)
    (folder / "07_01.amc").write_text(_amc(30, 0.0))
    return folder


def test_the_cache_sees_an_edit_of_the_skeleton_an_amc_finds_beside_it(tmp_path: Path) -> None:
    """The .asf is read but not named by the source: editing it must rebuild the entry."""
    folder, cache = _leg_folder(tmp_path), tmp_path / "cache"
    before = load_demonstrations(str(folder / "07_01.amc"), n_steps=8, cache_dir=cache)
    moves = {"movements": {"walking": ["07_01"]}}
    by_moves = load_demonstrations(str(folder), n_steps=8, cache_dir=cache, **moves)
    (folder / "07.asf").write_text(ASF.replace("length 0.45", "length 1.0"))
    after = load_demonstrations(str(folder / "07_01.amc"), n_steps=8, cache_dir=cache)
    assert before.pose["scale_to_metres"] == pytest.approx(0.0254 / 0.45)
    assert after.pose["scale_to_metres"] == pytest.approx(0.0254)
    again = load_demonstrations(str(folder), n_steps=8, cache_dir=cache, **moves)
    assert by_moves.pose["scale_to_metres"] != again.pose["scale_to_metres"]


def test_the_cache_sees_an_edit_of_a_deepmimic_clip_given_as_a_path(tmp_path: Path) -> None:
    import json

    from vaedmp.data.deepmimic import _clip_files

    clip = tmp_path / "myclip.txt"
    data = json.loads(_clip_files()["walk"].read_text())
    clip.write_text(json.dumps(data))
    first = load_demonstrations("deepmimic", clips=[str(clip)], n_steps=8, cache_dir=tmp_path)
    for frame in data["Frames"]:
        frame[0] *= 2  # every frame lasts twice as long
    clip.write_text(json.dumps(data))
    second = load_demonstrations("deepmimic", clips=[str(clip)], n_steps=8, cache_dir=tmp_path)
    assert second.dt == pytest.approx(2 * first.dt)


def test_a_folder_s_only_subject_skeleton_is_not_lent_to_another_subject(tmp_path: Path) -> None:
    folder = _leg_folder(tmp_path)
    (folder / "74_03.amc").write_text(_amc(20, 0.5))  # subject 74, whose 74.asf is missing
    with pytest.raises(DataError, match=r"74_03\.amc.*no skeleton for this AMC file"):
        load_demonstrations(str(folder), n_steps=8, cache_dir=tmp_path / "c")
    (folder / "74_03.amc").unlink()
    generic = tmp_path / "generic"
    generic.mkdir()
    (generic / "skel.asf").write_text(ASF)  # a skeleton named for no subject is shared
    (generic / "run.amc").write_text(_amc(20, 0.5))
    assert load_demonstrations(str(generic), n_steps=8, cache_dir=tmp_path / "c").n_demos == 1


def test_movements_find_the_zero_padded_files_fetch_cmu_writes(tmp_path: Path) -> None:
    folder = _leg_folder(tmp_path)
    d = load_demonstrations(
        str(folder), n_steps=8, cache_dir=tmp_path / "c", movements={"walking": ["7_1"]}
    )
    assert d.sources == [f"mocap:{folder.resolve() / '07_01.amc'}"]


@pytest.mark.parametrize(
    ("source", "options", "key"),
    [
        ("deepmimic", {"classes": "walking"}, "'classes'"),
        ("deepmimic", {"clips": "walk"}, "'clips'"),
        (str(CMU_BVH), {"labels": "walk"}, "'labels'"),
    ],
)
def test_a_string_for_a_list_of_names_is_refused_not_split(tmp_path, source, options, key):
    with pytest.raises(ConfigError, match=rf"{key} = '\w+': expected a list of names"):
        load_demonstrations(source, n_steps=8, cache_dir=tmp_path, **options)
