"""CMU ASF/AMC: a CMU-like skeleton written here, FK against an independent Acclaim reference,
limits, the paper's preprocessing and malformed files with line numbers."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from conftest import asf_text
from vaedmp.data import mocap
from vaedmp.data.asf_amc import read_amc, read_asf
from vaedmp.errors import DataError

ASF_BONES = """\
  begin
     id 1
     name lhipjoint
     direction 0.692024 -0.648617 0.316857
     length 2.40337
     axis 0 0 0  XYZ
  end
  begin
     id 2
     name lfemur
     direction 0.34202 -0.939693 0
     length 7.1578
     axis 0 0 20  XYZ
    dof rx ry rz
    limits (-160.0 20.0)
           (-70.0 70.0)
           (-60.0 70.0)
  end
  begin
     id 3
     name ltibia
     direction 0.34202 -0.939693 0
     length 7.46061
     axis 0 0 20  XYZ
    dof rx
    limits (-10.0 170.0)
  end
  begin
     id 4
     name lowerback
     direction 0.0127 0.9999 -0.0052
     length 2.0627
     axis 0 0 0  XYZ
    dof rx ry rz
    limits (-20.0 45.0)
           (-30.0 30.0)
           (-30.0 30.0)
  end
  begin
     id 5
     name upperback
     direction 0.0011 0.9999 0.0124
     length 2.0785
     axis 10 0 -5  XYZ
    dof rx ry rz
    limits (-20.0 45.0)
           (-30.0 30.0)
           (-30.0 30.0)
  end
"""
ASF_HIERARCHY = """\
  begin
    root lhipjoint lowerback
    lhipjoint lfemur
    lfemur ltibia
    lowerback upperback
  end
"""
ASF = "# AST/ASF file generated using VICON BodyLanguage\n" + asf_text(
    "VICON", ".ast/.asf automatically generated from VICON data", ASF_BONES, ASF_HIERARCHY
)


def amc(frames):
    lines = [":FULLY-SPECIFIED", ":DEGREES"]
    for i, f in enumerate(frames, start=1):
        lines += [
            str(i),
            "root " + " ".join(f"{v:.12g}" for v in f["root"]),
            "lfemur " + " ".join(f"{v:.12g}" for v in f["lfemur"]),
            "ltibia " + " ".join(f"{v:.12g}" for v in f["ltibia"]),
            "lowerback " + " ".join(f"{v:.12g}" for v in f["lowerback"]),
            "upperback " + " ".join(f"{v:.12g}" for v in f["upperback"]),
        ]
    return "\n".join(lines) + "\n"


def random_frames(n=12, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        s = np.sin(i / 3)
        out.append(
            {
                "root": [1 + s, 17, -3, 5 * s, 40 + s, -2],
                "lfemur": list(rng.uniform(-30, 30, 3)),
                "ltibia": [40 + 20 * s],
                "lowerback": [10 * s, 0.0, 0.0],  # ry, rz never move
                "upperback": list(rng.uniform(-10, 10, 3)),
            }
        )
    return out


@pytest.fixture
def files(tmp_path):
    (tmp_path / "07.asf").write_text(ASF)
    (tmp_path / "07_01.amc").write_text(amc(random_frames()))
    (tmp_path / "07_02.amc").write_text(amc(random_frames(9, seed=1)))
    return tmp_path


def acclaim_reference(asf_bones, frame):
    """Acclaim FK as CMU's player computes it: M = M_parent C R C^-1, end = start + L M d."""

    def euler(v):  # rx, ry, rz applied in this order: M = Rz Ry Rx
        return Rotation.from_euler("xyz", v, degrees=True).as_matrix()

    ends = {"root": np.zeros(3)}
    mats = {"root": euler(frame["root"][3:])}
    order = ["lhipjoint", "lfemur", "ltibia", "lowerback", "upperback"]
    for b in order:
        parent, d, length, axis, dof = asf_bones[b]
        c = euler(axis)
        vals = dict(zip(dof, frame.get(b, [])))
        r = euler([vals.get("rx", 0), vals.get("ry", 0), vals.get("rz", 0)])
        mats[b] = mats[parent] @ c @ r @ c.T
        ends[b] = ends[parent] + length * mats[b] @ np.asarray(d)
    return ends


BONES = {
    "lhipjoint": ("root", [0.692024, -0.648617, 0.316857], 2.40337, [0, 0, 0], []),
    "lfemur": ("lhipjoint", [0.34202, -0.939693, 0], 7.1578, [0, 0, 20], ["rx", "ry", "rz"]),
    "ltibia": ("lfemur", [0.34202, -0.939693, 0], 7.46061, [0, 0, 20], ["rx"]),
    "lowerback": ("root", [0.0127, 0.9999, -0.0052], 2.0627, [0, 0, 0], ["rx", "ry", "rz"]),
    "upperback": ("lowerback", [0.0011, 0.9999, 0.0124], 2.0785, [10, 0, -5], ["rx", "ry", "rz"]),
}


def test_read_asf(files):
    s = read_asf(files / "07.asf")
    assert s.names[:4] == ["root", "lhipjoint", "lfemur", "ltibia"]
    assert "ltibia_end" in s.names and "upperback_end" in s.names
    assert s.channels[s.names.index("lfemur")] == ["rz", "ry", "rx"]  # Acclaim order reversed
    assert s.channels[s.names.index("lhipjoint")] == []
    assert np.isclose(s.scale_to_metres, 0.0254 / 0.45)
    lim = s.limits[s.names.index("lfemur")]
    assert lim == [(-60.0, 70.0), (-70.0, 70.0), (-160.0, 20.0)]


def test_fk_matches_acclaim_reference(files):
    s = read_asf(files / "07.asf")
    clip = read_amc(files / "07_01.amc", s)
    assert clip.frames.shape == (12, 6 + 3 + 1 + 3 + 3) and np.isclose(clip.frame_time, 1 / 120)
    full = clip.radians()
    full[:, :3] = 0  # root translation off; its orientation stays
    pos = mocap.forward_kinematics(s.names, s.parents, s.offsets, s.channels, full, s.pre_rotations)
    for t, frame in enumerate(random_frames()):
        frame = dict(frame, root=[0, 0, 0] + frame["root"][3:])
        ref = acclaim_reference(BONES, frame)
        for bone, end in ref.items():
            if bone == "root":
                continue
            kids = [j for j, p in enumerate(s.parents) if p == s.names.index(bone)]
            # the end of a bone is where its children (or its end site) start
            for k in kids:
                assert np.allclose(pos[t, k], end, atol=1e-9), (t, bone)


def test_load_mocap_from_amc(files):
    d = mocap.load_mocap([files / "07_01.amc", files / "07_02.amc"], n_steps=20, labels=["a", "b"])
    assert d.values.shape == (2, 20, 3 + 1 + 1 + 3)
    assert "lowerback_ry" not in d.joint_names and "lowerback_rx" in d.joint_names
    assert not any(n.startswith("root_") for n in d.joint_names)
    j = d.joint_names.index("ltibia_rx")
    assert np.allclose(d.joint_limits[j], np.deg2rad([-10, 170]))
    assert np.isclose(d.dt, np.mean([11 / 120, 8 / 120]) / 19)
    assert d.pose["kind"] == "skeleton" and d.pose["units"] == "inches/0.45"
    # the dropped lowerback ry/rz are filled back: FK equals the reference with the root removed
    own = mocap.load_mocap([files / "07_01.amc"], n_steps=12)
    pos = mocap.skeleton_fk(own.pose, own.values[0])
    ref = acclaim_reference(BONES, dict(random_frames()[5], root=[0] * 6))
    k = own.pose["names"].index("upperback_end")
    assert np.allclose(pos[5, k], ref["upperback"] * 0.0254 / 0.45, atol=1e-9)


def test_explicit_and_missing_asf(tmp_path, files):
    other = tmp_path / "elsewhere"
    other.mkdir()
    (other / "x.amc").write_text(amc(random_frames(3)))
    with pytest.raises(DataError, match="no skeleton"):
        mocap.load_mocap([other / "x.amc"])
    d = mocap.load_mocap([other / "x.amc"], asf=files / "07.asf", n_steps=5)
    assert d.values.shape[:2] == (1, 5)


def _amc_error(files, text):
    p = files / "bad.amc"
    p.write_text(text)
    with pytest.raises(DataError) as e:
        read_amc(p, read_asf(files / "07.asf"))
    assert e.value.path == str(p) and f"{p}:{e.value.line}" in str(e.value)
    return e.value


def test_amc_bad_dof_count(files):
    lines = amc(random_frames(3)).splitlines()
    lines[4] = "lfemur 1 2"  # line 5
    e = _amc_error(files, "\n".join(lines))
    assert "expected 3 values" in e.message and e.line == 5


def test_amc_unknown_bone(files):
    lines = amc(random_frames(3)).splitlines()
    lines.insert(9, "rfemur 1 2 3")
    e = _amc_error(files, "\n".join(lines))
    assert "unknown bone 'rfemur'" in e.message and e.line == 10


def test_amc_truncated(files):
    lines = amc(random_frames(3)).splitlines()
    e = _amc_error(files, "\n".join(lines[:-2]) + "\n")
    assert "lacks bone(s)" in e.message and "frame 3" in e.message
    cut = lines[:-1] + [" ".join(lines[-1].split()[:3])]  # last line cut after 2 values
    e = _amc_error(files, "\n".join(cut))
    assert "expected 3 values" in e.message and e.line == len(lines)


def _asf_error(tmp_path, text):
    p = tmp_path / "bad.asf"
    p.write_text(text)
    with pytest.raises(DataError) as e:
        read_asf(p)
    assert e.value.path == str(p)
    return e.value


def test_asf_errors(tmp_path):
    e = _asf_error(
        tmp_path,
        ASF.replace(
            "direction 0.34202 -0.939693 0\n     length 7.1578",
            "direction 0.34202 x 0\n     length 7.1578",
        ),
    )
    line = [i for i, t in enumerate(ASF.splitlines(), 1) if "0.34202 -0.939693" in t][0]
    assert "direction" in e.message and e.line == line
    e = _asf_error(tmp_path, ASF.replace("    lfemur ltibia\n", "    lfemur ltibia rtibia\n"))
    assert (
        "unknown bone 'rtibia'" in e.message
        and e.line == ASF.splitlines().index("    lfemur ltibia") + 1
    )
    e = _asf_error(
        tmp_path,
        ASF.replace("           (-70.0 70.0)\n           (-60.0 70.0)\n  end\n", "  end\n", 1),
    )
    assert "limits" in e.message
    e = _asf_error(tmp_path, ASF[: ASF.index(":hierarchy") - 10])
    assert "truncated" in e.message or "hierarchy" in e.message


def _line_of(text, needle):
    return [i for i, t in enumerate(text.splitlines(), 1) if needle in t][0]


def test_asf_tree_errors_name_the_bone_and_line(tmp_path):
    orphan = ASF_BONES + (
        "  begin\n     id 6\n     name orphan\n     direction 1 0 0\n     length 1\n"
        "     axis 0 0 0  XYZ\n    dof rx\n    limits (-10.0 10.0)\n  end\n"
    )

    def skeleton(bones, hierarchy):
        return asf_text("VICON", "test", bones, hierarchy)

    text = skeleton(orphan, ASF_HIERARCHY)  # defined in :bonedata, never in :hierarchy
    e = _asf_error(tmp_path, text)
    assert "'orphan' is not below the root" in e.message
    assert e.line == _line_of(text, "name orphan") - 2  # its begin line
    looped = ASF_HIERARCHY.replace("  end\n", "    ltibia orphan\n    orphan lfemur\n  end\n")
    text = skeleton(orphan, looped)  # a loop back to lfemur: a second parent
    e = _asf_error(tmp_path, text)
    assert "bone 'lfemur' has a second parent 'orphan'" in e.message
    assert e.line == _line_of(text, "orphan lfemur")
    text = skeleton(orphan, ASF_HIERARCHY.replace("  end\n", "    orphan orphan\n  end\n"))
    assert "'orphan' is not below the root" in _asf_error(tmp_path, text).message  # a self-loop
    text = ASF.replace("axis 0 0 20  XYZ", "axis 0 0 20  XYQ", 1)
    e = _asf_error(tmp_path, text)
    assert "axis order 'XYQ'" in e.message and e.line == _line_of(text, "XYQ")
    text = ASF.replace("  angle deg", "  angle grad")
    e = _asf_error(tmp_path, text)
    assert "units angle" in e.message and e.line == _line_of(text, "angle grad")


def test_limits_in_the_asf_unit_whatever_the_amc_says(files):
    """An AMC in radians with an ASF in degrees: the limits stay the ASF's degrees."""
    rad = amc(random_frames()).replace(":DEGREES", ":RADIANS")
    (files / "07_03.amc").write_text(rad)
    d = mocap.load_mocap([files / "07_03.amc"], n_steps=5)
    j = d.joint_names.index("ltibia_rx")
    np.testing.assert_allclose(d.joint_limits[j], np.deg2rad([-10.0, 170.0]))


def _twin(v):  # the same Acclaim rotation rx ry rz (M = Rz Ry Rx): (rx + 180, 180 - ry, rz + 180)
    return [v[0] + 180, 180 - v[1], v[2] + 180 - 360]


def test_twin_frames_continuous_and_fk_unchanged(files):
    frames = random_frames(12)
    for i in (4, 5, 9):  # frames written as their twin, as exporters do
        frames[i] = dict(frames[i], lfemur=_twin(frames[i]["lfemur"]))
    (files / "07_03.amc").write_text(amc(frames))
    d = mocap.load_mocap([files / "07_03.amc"], n_steps=12, keep_constant=True)
    ref = mocap.load_mocap([files / "07_01.amc"], n_steps=12, keep_constant=True)
    v = d.values[0]
    step, span = np.abs(np.diff(v, axis=0)).max(), np.ptp(v, axis=0).max()
    assert step <= np.pi / 2 and span <= 2 * np.pi, f"max step {step:.3f}, span {span:.3f} rad"
    assert np.allclose(v, ref.values[0], atol=1e-9)  # the twins are read back as the originals
    err = np.abs(mocap.skeleton_fk(d.pose, v) - mocap.skeleton_fk(ref.pose, ref.values[0])).max()
    assert err <= 1e-6, f"FK differs by {err:.2e} m"
    # the fixtures themselves meet the goal at their frame rate
    for name in ("07_01.amc", "07_02.amc"):
        v = mocap.load_mocap([files / name], n_steps=12 if name == "07_01.amc" else 9).values[0]
        step, span = np.abs(np.diff(v, axis=0)).max(), np.ptp(v, axis=0).max()
        assert step <= np.pi / 2 and span <= 2 * np.pi, f"{name}: step {step:.3f}, span {span:.3f}"


def test_amc_nan_reported_at_its_line(files):
    lines = amc(random_frames(3)).splitlines()
    lines[10] = "lfemur 1 nan 3"  # line 11, in frame 2
    e = _amc_error(files, "\n".join(lines))
    assert "frame 2" in e.message and "'nan'" in e.message and e.line == 11, str(e)
