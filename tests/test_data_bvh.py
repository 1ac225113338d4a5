"""BVH reader and the mocap preprocessing: real CMU file, own small files, malformed files."""

import os
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vaedmp.data import mocap
from vaedmp.data.bvh import read_bvh
from vaedmp.errors import DataError


def shared_file(rel: str) -> Path:
    """A file under the shared folder: $VAEDMP_SHARED_DIR, else ../shared next to the repo root."""
    roots = []
    if os.environ.get("VAEDMP_SHARED_DIR"):
        roots.append(Path(os.environ["VAEDMP_SHARED_DIR"]))
    repo = Path(__file__).resolve().parents[1]
    roots += [repo.parent / "shared", repo / "shared"]
    for r in roots:
        if (r / rel).is_file():
            return r / rel
    pytest.skip(f"{rel} not found under {[str(r) for r in roots]} (set VAEDMP_SHARED_DIR)")


CMU = "data/cmu/131_01.bvh"

TWO_JOINT = """HIERARCHY
ROOT Base
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT LeftHip
  {
    OFFSET 1 0 0
    CHANNELS 3 Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -2 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.1
5 6 7 0 0 0 0 0 0
5 6 7 90 0 0 0 0 90
1 2 3 0 0 0 0 0 0
"""


def write(tmp_path, text, name="m.bvh"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_cmu_file_structure():
    clip = read_bvh(shared_file(CMU))
    s = clip.skeleton
    joints = [n for n in s.names if not n.endswith("_end")]
    assert len(joints) == 31 and clip.frames.shape == (994, 6 + 30 * 3)
    assert abs(1 / clip.frame_time - 120) < 0.01
    assert s.channels[0][:3] == ["Xposition", "Yposition", "Zposition"]
    assert s.names[s.parents[s.names.index("LeftKnee")]] == "LeftHip"
    assert np.allclose(s.offsets[s.names.index("LeftKnee")], [2.49329, -6.85026, 0.0])
    assert len(s.names) - len(joints) == 7  # end sites


def test_cmu_preprocessing_and_bone_lengths():
    d = mocap.load_mocap([shared_file(CMU)], n_steps=70)
    assert d.values.shape[:2] == (1, 70)
    assert not any(n.startswith("Hips_") for n in d.joint_names)  # root removed
    assert "LeftKnee_Xrotation" in d.joint_names
    assert np.all(np.ptp(d.values[0], axis=0) > 1e-6)  # only moving channels kept
    assert np.isclose(d.dt * 69, 993 / 120, rtol=1e-4)
    # radians, unwrapped in time (no 2 pi jumps), whole turns removed from each channel's mean
    assert np.all(np.abs(d.values.mean(axis=(0, 1))) <= np.pi)
    raw = np.deg2rad(read_bvh(shared_file(CMU)).frames)
    assert np.abs(np.diff(d.values[0], axis=0)).max() < np.abs(np.diff(raw, axis=0)).max()
    pos = mocap.skeleton_fk(d.pose, d.values[0])  # (70, J, 3)
    assert np.allclose(pos[:, 0], 0)
    offsets = np.asarray(d.pose["offsets"])
    for a, b in mocap.skeleton_bones(d.pose):
        length = np.linalg.norm(pos[:, b] - pos[:, a], axis=1)
        assert np.allclose(length, np.linalg.norm(offsets[b]), atol=1e-9)
    # keeping constants adds channels but gives the same poses
    d2 = mocap.load_mocap([shared_file(CMU)], n_steps=70, keep_constant=True)
    assert d2.n_dims > d.n_dims
    assert np.allclose(mocap.skeleton_fk(d2.pose, d2.values[0]), pos, atol=1e-9)


def test_fk_matches_raw_file_frames_with_root_removed():
    path = shared_file(CMU)
    clip = read_bvh(path)
    d = mocap.load_mocap([path], n_steps=clip.n_frames)  # own length: frames are reproduced
    full = clip.radians()
    full[:, :6] = 0
    ref = mocap.forward_kinematics(
        clip.skeleton.names,
        clip.skeleton.parents,
        clip.skeleton.offsets,
        clip.skeleton.channels,
        full,
    )
    assert np.allclose(mocap.skeleton_fk(d.pose, d.values[0]), ref, atol=1e-9)


def test_two_joint_positions_by_hand(tmp_path):
    clip = read_bvh(write(tmp_path, TWO_JOINT))
    s = clip.skeleton
    assert s.names == ["Base", "LeftHip", "LeftHip_end"] and s.parents == [-1, 0, 1]
    full = clip.radians()
    pos = mocap.forward_kinematics(s.names, s.parents, s.offsets, s.channels, full)
    # frame 0: root at (5,6,7), identity: hip at (6,6,7), end at (6,4,7)
    assert np.allclose(pos[0], [[5, 6, 7], [6, 6, 7], [6, 4, 7]])
    # frame 1: root Rz(90): hip offset (1,0,0) -> (0,1,0); hip Rz(90) too: end offset (0,-2,0)
    # rotated by Rz(180) -> (0,2,0)
    assert np.allclose(pos[1], [[5, 6, 7], [5, 7, 7], [5, 9, 7]])
    # through load_mocap the root is removed and the moving channels are kept
    d = mocap.load_mocap([write(tmp_path, TWO_JOINT)], n_steps=3)
    assert d.joint_names == ["LeftHip_Zrotation"]
    p = mocap.skeleton_fk(d.pose, d.values[0])
    assert np.allclose(p[1], [[0, 0, 0], [1, 0, 0], [3, 0, 0]])


def test_other_naming_and_channel_order(tmp_path):
    text = TWO_JOINT.replace("LeftHip", "LeftUpLeg").replace(
        "CHANNELS 3 Xrotation Yrotation Zrotation", "CHANNELS 3 Yrotation Zrotation Xrotation"
    )
    clip = read_bvh(write(tmp_path, text))
    assert clip.skeleton.names[1] == "LeftUpLeg"
    assert clip.skeleton.channels[1] == ["Yrotation", "Zrotation", "Xrotation"]
    assert clip.frames.shape == (3, 9)


def _err(tmp_path, text):
    p = write(tmp_path, text, "bad.bvh")
    with pytest.raises(DataError) as e:
        read_bvh(p)
    assert e.value.path == str(p) and str(p) in str(e.value)
    return e.value


def test_truncated_motion(tmp_path):
    e = _err(tmp_path, TWO_JOINT.rsplit("\n", 2)[0] + "\n")
    assert "only 2 frame lines" in e.message and e.line is not None


def test_wrong_value_count(tmp_path):
    e = _err(tmp_path, TWO_JOINT.replace("5 6 7 90 0 0 0 0 90", "5 6 7 90 0 0 0 0"))
    assert "expected 9 values" in e.message and e.line == 20


def test_non_numeric(tmp_path):
    e = _err(tmp_path, TWO_JOINT.replace("1 2 3 0 0 0", "1 2 x 0 0 0"))
    assert "'x'" in e.message and e.line == 21
    e = _err(tmp_path, TWO_JOINT.replace("OFFSET 1 0 0", "OFFSET 1 zero 0"))
    assert e.line == 8


def test_unknown_channel(tmp_path):
    e = _err(
        tmp_path,
        TWO_JOINT.replace("Xrotation Yrotation Zrotation", "Xrotation Wrotation Zrotation"),
    )
    assert "'Wrotation'" in e.message and e.line == 9


def test_unbalanced_braces(tmp_path):
    e = _err(tmp_path, TWO_JOINT.replace("      OFFSET 0 -2 0\n    }\n", "      OFFSET 0 -2 0\n"))
    assert "unbalanced braces" in e.message and e.line == 15
    e = _err(tmp_path, TWO_JOINT.replace("}\nMOTION", "}\n}\nMOTION"))
    assert "unbalanced" in e.message and e.line == 16


def test_different_layouts_rejected(tmp_path):
    a = write(tmp_path, TWO_JOINT, "a.bvh")
    b = write(tmp_path, TWO_JOINT.replace("LeftHip", "LeftUpLeg"), "b.bvh")
    with pytest.raises(DataError, match="channel layout differs"):
        mocap.load_mocap([a, b])


def _local_rotation_jumps(clip):
    """(F - 1, J) geodesic angle (rad) between consecutive frames of each joint's own rotation."""
    full = clip.radians()
    out, col = [], 0
    for chs in clip.skeleton.channels:
        rot = [(col + k, c[0].upper()) for k, c in enumerate(chs) if c.lower().endswith("rotation")]
        col += len(chs)
        if not rot:
            out.append(np.zeros(clip.n_frames - 1))
            continue
        r = Rotation.from_euler("".join(a for _, a in rot), full[:, [c for c, _ in rot]])
        out.append((r[1:] * r[:-1].inv()).magnitude())
    return np.stack(out, axis=1)


def test_cmu_angles_continuous_at_frame_rate_and_fk_unchanged():
    path = shared_file(CMU)
    clip = read_bvh(path)
    d = mocap.load_mocap([path], n_steps=clip.n_frames)
    v = d.values[0]  # (994, D), 8.3 ms apart
    step, span = np.abs(np.diff(v, axis=0)), np.ptp(v, axis=0)
    worst = d.joint_names[int(np.argmax(span))]
    assert span.max() <= 2 * np.pi, f"max span {span.max():.3f} rad ({worst})"
    # a step > pi/2 only where the file's own joint rotation jumps by > 2.5 rad in one frame
    # (RThumb: its bone reverses in 8 ms, 8 times): no equivalent triple can avoid those
    jumps = _local_rotation_jumps(clip)  # (F - 1, J)
    joint_of = [d.pose["names"].index(n.rsplit("_", 1)[0]) for n in d.joint_names]
    big_t, big_c = np.nonzero(step > np.pi / 2)
    glitch = jumps[big_t, np.asarray(joint_of)[big_c]]
    assert np.all(glitch > 2.5), (
        f"steps > pi/2 without a jump of the file's rotation: max step "
        f"{step.max():.3f} rad, at {[(int(t), d.joint_names[c]) for t, c in zip(big_t, big_c)]}"
    )
    assert {d.joint_names[c].split("_")[0] for c in big_c} <= {"RThumb"}
    assert len(set(big_t.tolist())) == 8
    rest = np.delete(step, sorted(set(big_t.tolist())), axis=0)
    assert rest.max() <= np.pi / 2, f"max step outside the glitch frames {rest.max():.3f} rad"
    # forward kinematics of the converted angles = that of the file's frames (root removed)
    full = clip.radians()
    full[:, :6] = 0
    s = clip.skeleton
    ref = mocap.forward_kinematics(s.names, s.parents, s.offsets, s.channels, full)
    err = np.abs(mocap.skeleton_fk(d.pose, v) - ref).max()
    assert err <= 1e-6, f"FK differs by {err:.2e} file units"


def test_twin_and_wrapped_triples_become_continuous(tmp_path):
    # frames 2 and 3: the same rotation written as its twin (a + 180, 180 - b, c + 180), wrapped
    text = TWO_JOINT.replace("Frames: 3", "Frames: 4").replace(
        "1 2 3 0 0 0 0 0 0\n",
        "1 2 3 0 0 0 170 100 -175\n1 2 3 0 0 0 -15 76 10\n",
    )
    text = text.replace("5 6 7 90 0 0 0 0 90", "5 6 7 0 0 0 0 85 0")
    text = text.replace("5 6 7 0 0 0 0 0 0", "5 6 7 0 0 0 -5 80 0", 1)
    p = write(tmp_path, text)
    clip = read_bvh(p)
    d = mocap.load_mocap([p], n_steps=4, keep_constant=True)
    v = np.rad2deg(d.values[0])
    step = np.abs(np.diff(v, axis=0)).max()
    assert step <= 20, f"max step {step:.1f} deg:\n{v}"
    full = clip.radians()
    full[:, :6] = 0
    s = clip.skeleton
    ref = mocap.forward_kinematics(s.names, s.parents, s.offsets, s.channels, full)
    assert np.abs(mocap.skeleton_fk(d.pose, d.values[0]) - ref).max() <= 1e-9


@pytest.mark.parametrize("count", ["-5", "99999999999999"])
def test_bad_frame_count(tmp_path, count):
    e = _err(tmp_path, TWO_JOINT.replace("Frames: 3", f"Frames: {count}"))
    assert f"Frames: {count}" in e.message and len(str(e).splitlines()) == 1, str(e)
    assert e.line == (17 if count == "-5" else 21), str(e)


def test_nan_reported_at_its_file_line(tmp_path):
    e = _err(tmp_path, TWO_JOINT.replace("5 6 7 90 0 0 0 0 90", "5 6 7 90 0 0 nan 0 90"))
    assert e.line == 20 and "frame 1" in e.message and "'nan'" in e.message, str(e)
    # through load_demonstrations too: the file's line, not a step of the resampled grid
    from vaedmp.data.sources import load_demonstrations

    with pytest.raises(DataError) as e2:
        load_demonstrations(str(tmp_path / "bad.bvh"), n_steps=70, use_cache=False)
    assert e2.value.line == 20 and "step" not in e2.value.message
