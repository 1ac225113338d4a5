"""DeepMimic clips: listing, loading, windows, errors and FK checked against pybullet's own FK."""

import json
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vaedmp.data import deepmimic as dm
from vaedmp.errors import DataError


def test_list_clips_has_humanoid_and_walker_clips_not_laikago():
    clips = {c.name: c for c in dm.list_clips()}
    assert "walk" in clips and "walker/turn_left0" in clips
    assert not any("laikago" in n for n in clips)
    assert len(clips) == 15 + 5
    assert clips["walk"].frames == 39 and clips["walk"].loop and clips["walk"].movement == "walking"
    assert abs(clips["run"].dt - 1 / 30) < 1e-4 and clips["kick"].movement == "kicking"
    assert not clips["punch"].loop


def test_default_set_is_multiclass():
    d = dm.load_deepmimic(n_steps=70)
    assert d.values.shape == (12, 70, 28)
    assert d.classes == ["dancing", "jogging", "kicking", "punching", "walking"]
    assert d.labels.count("walking") == 6
    assert d.joint_names[:3] == ["chest_rx", "chest_ry", "chest_rz"]
    assert d.joint_names[-4:] == ["r_knee", "r_elbow", "l_knee", "l_elbow"]
    assert d.pose == {"kind": "deepmimic", "include_root": False, "joint_names": d.joint_names}
    lim = d.joint_limits
    knee = d.joint_names.index("r_knee")
    elbow = d.joint_names.index("l_elbow")
    assert np.allclose(lim[knee], [-np.pi, 0]) and np.allclose(lim[elbow], [0, np.pi])
    # knees bend backwards, elbows forwards (the clips overshoot the URDF limits by < 0.25 rad)
    assert np.quantile(d.values[..., knee], 0.9) < 0 < np.quantile(d.values[..., elbow], 0.1)
    assert d.values[..., knee].max() < 0.25 and d.values[..., elbow].min() > -0.25
    assert np.all(np.abs(d.values) < np.pi)


def test_values_match_the_file_at_key_frames():
    clip = dm.load_clip("walk")
    d = dm.load_deepmimic(["walk"], n_steps=len(clip.times), include_root=True)
    # grid == the clip's times only if frames are equally spaced; compare at both ends and r_knee
    f = clip.frames
    v = d.values[0]
    assert d.values.shape == (1, 39, 31)
    assert np.isclose(v[0, d.joint_names.index("r_knee")], f[0, 20])
    assert np.isclose(v[-1, d.joint_names.index("l_elbow")], f[-1, 43])
    chest = Rotation.from_rotvec(v[0, 3:6])
    q = f[0, 8:12]
    assert np.isclose(abs(chest.as_quat() @ (q[[1, 2, 3, 0]] / np.linalg.norm(q))), 1.0)


def test_windows_are_phase_shifted_and_continuous():
    d = dm.load_deepmimic(["run", "kick"], n_steps=50, windows=4)
    assert d.labels == ["jogging"] * 4 + ["kicking"]  # kick does not loop: one window
    assert d.sources[0] == "deepmimic:run" and d.sources[1].startswith("deepmimic:run@")
    period = dm.load_clip("run").duration
    assert np.isclose(float(d.sources[2].split("@")[1]), period / 2, atol=1e-4)
    # window 2 starts half a period in: it equals window 0 evaluated there
    clip = dm.load_clip("run")
    mid = dm.clip_angles(clip, np.array([period / 2]))
    assert np.allclose(d.values[2, 0], mid[0])
    # no jumps bigger than a joint can move in one step (rotation vectors stay continuous)
    steps = np.abs(np.diff(d.values[:4], axis=1))
    assert steps.max() < 0.8


def test_classes_selects_and_rejects():
    d = dm.load_deepmimic(classes=["kicking", "jump"], n_steps=20)
    assert sorted(d.labels) == ["jump", "kicking", "kicking"]
    with pytest.raises(DataError, match="unknown movement class"):
        dm.load_deepmimic(classes=["taichi"])


def test_unknown_clip_lists_valid_ones():
    with pytest.raises(DataError, match=r"'moonwalk'.*walker/turn_left0"):
        dm.load_deepmimic(["moonwalk"])


def _frame(width=44):
    f = [0.0] * width
    f[0] = 0.1
    for c in (4, 8, 12, 16, 21, 25, 30, 35, 39):
        f[c] = 1.0
    return f


def test_malformed_json_names_file_and_line(tmp_path):
    p = tmp_path / "clip.txt"
    text = json.dumps({"Loop": "none", "Frames": [_frame(), _frame()]}, indent=1)
    p.write_text(text[: len(text) // 2])
    with pytest.raises(DataError) as e:
        dm.load_deepmimic([str(p)])
    assert e.value.path == str(p) and e.value.line is not None and e.value.line > 1
    assert f"{p}:{e.value.line}" in str(e.value)


def test_wrong_frame_width_names_frame(tmp_path):
    p = tmp_path / "clip.txt"
    frames = [_frame(), _frame(), _frame(43)]
    p.write_text('{"Loop": "none",\n"Frames": [\n' + ",\n".join(map(json.dumps, frames)) + "\n]}")
    with pytest.raises(DataError, match="frame 2: expected 44 numbers") as e:
        dm.read_motion_file(p)
    assert e.value.line == 5


def test_user_file_loads(tmp_path):
    p = tmp_path / "mine.txt"
    p.write_text(json.dumps({"Loop": "none", "Frames": [_frame(), _frame(), _frame()]}))
    d = dm.load_deepmimic([str(p)], n_steps=10)
    assert d.values.shape == (1, 10, 28) and np.allclose(d.values, 0) and d.labels == ["mine"]


def test_fk_rest_pose_and_bones():
    pos = dm.humanoid_fk(np.zeros((1, 28)))
    assert pos.shape == (1, len(dm.HUMANOID_POINTS), 3)
    i = dm.HUMANOID_POINTS.index
    assert np.allclose(pos[0, i("root")], 0)
    assert pos[0, i("head")][1] > pos[0, i("neck")][1] > pos[0, i("chest")][1] > 0
    assert pos[0, i("r_hip")][2] > 0 > pos[0, i("l_hip")][2]  # right is +z
    assert len(dm.HUMANOID_BONES) == len(dm.HUMANOID_POINTS) - 1
    # bone lengths are kept over a real clip
    d = dm.load_deepmimic(["walk"], n_steps=30)
    p = dm.humanoid_fk(d.values[0])
    for a, b in dm.HUMANOID_BONES:
        length = np.linalg.norm(p[:, b] - p[:, a], axis=1)
        assert np.allclose(length, length[0], atol=1e-12)


def test_fk_hinge_about_z():
    v = np.zeros((1, 28))
    v[0, dm.JOINT_NAMES.index("r_knee")] = -np.pi / 2
    p = dm.humanoid_fk(v)[0]
    i = dm.HUMANOID_POINTS.index
    shin = p[i("r_ankle")] - p[i("r_knee")]
    # rotating (0, -L, 0) by -90 deg about z gives (-L, 0, 0): the foot goes backwards
    assert np.allclose(shin, [-0.40987, 0, 0], atol=1e-9)


@pytest.mark.parametrize("include_root", [False, True])
@pytest.mark.parametrize("name", ["walk", "spinkick"])
def test_fk_matches_pybullet(name, include_root):
    p = pytest.importorskip("pybullet")
    import pybullet_data

    clip = dm.load_clip(name)
    frames = clip.frames[:: max(1, len(clip.frames) // 40)]  # (<=~40, 44)
    vals = dm.clip_angles(
        dm.MotionClip(name, clip.path, np.arange(len(frames)) * 0.1, frames, False),
        np.arange(len(frames)) * 0.1,
        include_root,
    )
    ours = dm.humanoid_fk(vals, include_root)  # (T, J, 3)
    cid = p.connect(p.DIRECT)
    try:
        urdf = os.path.join(pybullet_data.getDataPath(), "humanoid/humanoid.urdf")
        body = p.loadURDF(urdf, globalScaling=0.25, useFixedBase=True, physicsClientId=cid)
        joint = {
            p.getJointInfo(body, j, physicsClientId=cid)[1].decode(): j
            for j in range(p.getNumJoints(body, physicsClientId=cid))
        }

        def urdf_name(n):
            return n.replace("r_", "right_").replace("l_", "left_")

        def unit_xyzw(q_wxyz):  # pybullet does not normalise: give it unit quaternions
            q = np.asarray(q_wxyz)[[1, 2, 3, 0]]
            return q / np.linalg.norm(q)

        links = [n for n in dm.HUMANOID_POINTS if urdf_name(n) in joint and n != "root"]
        assert len(links) == 14
        worst = 0.0
        for t, f in enumerate(frames):
            if include_root:
                p.resetBasePositionAndOrientation(
                    body, [0, 0, 0], unit_xyzw(f[4:8]), physicsClientId=cid
                )
            for k, col in dm.SPHERICAL.items():
                p.resetJointStateMultiDof(
                    body, joint[urdf_name(k)], unit_xyzw(f[col : col + 4]), physicsClientId=cid
                )
            for k, col in dm.HINGES.items():
                p.resetJointStateMultiDof(body, joint[urdf_name(k)], [f[col]], physicsClientId=cid)
            for n in links:
                state = p.getLinkState(
                    body, joint[urdf_name(n)], computeForwardKinematics=True, physicsClientId=cid
                )
                world_link_frame = np.array(state[4])
                worst = max(
                    worst, np.abs(world_link_frame - ours[t, dm.HUMANOID_POINTS.index(n)]).max()
                )
    finally:
        p.disconnect(cid)
    assert worst < 1e-6


def test_root_of_a_turning_clip_stays_continuous():
    d = dm.load_deepmimic(["walker/turn_left1", "walk"], n_steps=70, windows=3, include_root=True)
    assert d.joint_names[:3] == dm.ROOT_NAMES and np.all(np.isinf(d.joint_limits[:3]))
    steps = np.abs(np.diff(d.values, axis=1))  # (N, T-1, D)
    assert steps.max() < 0.8
    # the rotation vectors still describe the file's rotations: compare at t = 0 of window 0
    q = dm.load_clip("walker/turn_left1").frames[0, 4:8]
    r = Rotation.from_rotvec(d.values[0, 0, :3]).as_quat()
    assert np.isclose(abs(r @ (q[[1, 2, 3, 0]] / np.linalg.norm(q))), 1.0)
