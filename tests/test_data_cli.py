"""``vaedmp data list | show | fetch-cmu``: in-process and through the real console entry point."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from vaedmp.cli import main

CMU_BVH = Path("/work/shared/data/cmu/131_01.bvh")
PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _run(args: list[str], tmp_path: Path, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "VAEDMP_CACHE_DIR": str(tmp_path / "cache"), "MPLBACKEND": "Agg"}
    return subprocess.run(
        [sys.executable, "-m", "vaedmp.cli", *args],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        env=env,
        timeout=timeout,
    )


def _assert_image(path: Path, min_px: int = 200) -> None:
    import matplotlib.image as mpimg

    assert path.is_file(), path
    assert path.read_bytes()[:8] == PNG_MAGIC
    img = mpimg.imread(path)  # (H, W, 4)
    assert img.shape[0] >= min_px and img.shape[1] >= min_px
    assert img[..., :3].std() > 0.01  # something is drawn


def test_data_list(capsys: pytest.CaptureFixture) -> None:
    assert main(["data", "list"]) == 0
    out = capsys.readouterr().out
    for word in ("kuka", "deepmimic", ".npz", ".bvh", ".csv", "walk", "jogging", "frames"):
        assert word in out


def test_data_show_user_arrays_in_process(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    path = tmp_path / "mine.npz"
    rng = np.random.default_rng(0)
    np.savez(path, values=np.cumsum(rng.normal(size=(4, 30, 3)), 1), labels=np.array(list("abab")))
    out = tmp_path / "figs"
    code = main(
        ["data", "show", str(path), "--out-dir", str(out), "--cache-dir", str(tmp_path / "c"),
         "--n-steps", "15", "-s", "dt=0.1"]
    )  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "N=4 demonstrations x T=15 steps x D=3 dims" in text
    assert "no pose spec" in text
    assert "assumed" not in text  # dt=0.1 was given
    assert f"wrote {out / 'trajectories.png'}" in text
    _assert_image(out / "trajectories.png")
    assert not (out / "poses.png").exists()


def test_data_show_names_the_channels_it_left_out(tmp_path: Path, capsys) -> None:
    code = main(
        ["data", "show", str(CMU_BVH), "--out-dir", str(tmp_path), "--cache-dir",
         str(tmp_path / "c"), "--n-steps", "10", "-s", 'drop_joints=["LeftHip"]']
    )  # fmt: skip
    assert code == 0
    text = capsys.readouterr().out
    assert "left out   24 (never move): LHipJoint_Zrotation" in text
    assert "left out   1 (drop_joints): LeftHip" in text
    assert "D=63 dims" in text  # 66 moving channels less LeftHip's 3


def test_old_flag_spellings_still_work_with_one_deprecation_line_each(
    tmp_path: Path, capsys: pytest.CaptureFixture
) -> None:
    path = tmp_path / "mine.npz"
    np.savez(path, values=np.cumsum(np.random.default_rng(1).normal(size=(2, 20, 2)), 1))
    out = tmp_path / "old"
    code = main(
        ["data", "show", str(path), "--out", str(out), "--cache-dir", str(tmp_path / "c"),
         "-o", "dt=0.25", "--option", 'joint_names=["hip", "knee"]', "-o", "dt=0.5"]
    )  # fmt: skip
    assert code == 0
    captured = capsys.readouterr()
    assert "dt         0.5 s" in captured.out  # the last -o wins, like --set
    assert "hip" in captured.out and "knee" in captured.out  # --option appended, not replaced
    _assert_image(out / "trajectories.png")  # --out is --out-dir
    assert captured.err.splitlines() == [
        "vaedmp data show: warning: --out is deprecated and goes in the next release; "
        "use --out-dir",
        "vaedmp data show: warning: -o is deprecated and goes in the next release; use --set",
        "vaedmp data show: warning: --option is deprecated and goes in the next release; use --set",
    ]
    # the new spellings print nothing on stderr
    assert main(["data", "show", str(path), "--out-dir", str(out), "--cache-dir",
                 str(tmp_path / "c"), "--set", "dt=0.5"]) == 0  # fmt: skip
    assert capsys.readouterr().err == ""


@pytest.mark.slow  # builds the KR5 set in a subprocess; the DeepMimic case is the quick check
def test_data_show_kuka_console_script(tmp_path: Path) -> None:
    res = _run(["data", "show", "kuka", "--set", "test_goals=false"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "data set   kuka" in res.stdout
    assert "N=5 demonstrations x T=76 steps x D=6 dims" in res.stdout
    out = tmp_path / "outputs" / "data" / "kuka"
    _assert_image(out / "trajectories.png")
    _assert_image(out / "poses.png")
    assert f"wrote {Path('outputs/data/kuka/poses.png')}" in res.stdout
    assert "Traceback" not in res.stderr


def test_data_show_deepmimic_console_script(tmp_path: Path) -> None:
    pytest.importorskip("vaedmp.data.deepmimic")
    res = _run(["data", "show", "deepmimic", "--out-dir", "figs", "--demo", "3"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "data set   deepmimic" in res.stdout
    assert "x T=70 steps x D=28 dims" in res.stdout
    assert "walking" in res.stdout
    _assert_image(tmp_path / "figs" / "trajectories.png")
    _assert_image(tmp_path / "figs" / "poses.png")


@pytest.mark.slow  # a second console-script run; the DeepMimic case is the quick check
def test_data_show_cmu_bvh_console_script(tmp_path: Path) -> None:
    pytest.importorskip("vaedmp.data.mocap")
    res = _run(["data", "show", str(CMU_BVH), "--n-steps", "40"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "N=1 demonstrations x T=40 steps" in res.stdout
    # the 24 channels that never move in this file are named, not dropped in silence
    assert "left out   24 (never move): LHipJoint_Zrotation" in res.stdout
    out = tmp_path / "outputs" / "data" / "131_01"
    _assert_image(out / "trajectories.png")
    _assert_image(out / "poses.png")


@pytest.mark.parametrize(
    "make, needle",
    [
        (lambda d: d / "missing.npz", "missing.npz: no such file"),
        (lambda d: (d / "broken.npz").write_bytes(b"PK\x03\x04garbage") and d / "broken.npz",
         "broken.npz: not a readable .npz"),
        (lambda d: "nosuchsource", "unknown data source 'nosuchsource'"),
    ],
    ids=["missing", "malformed", "unknown"],
)  # fmt: skip
def test_bad_inputs_exit_2_with_one_line(tmp_path: Path, capsys, make, needle: str) -> None:
    source = str(make(tmp_path))
    code = main(
        ["data", "show", source, "--cache-dir", str(tmp_path / "c"), "--out-dir", str(tmp_path)]
    )
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert needle in err and err.startswith("vaedmp data: error: ")


def test_bad_input_through_the_console_script_has_no_traceback(tmp_path: Path) -> None:
    (tmp_path / "bad.csv").write_text("a,b\n1,2\n3,x\n")
    res = _run(["data", "show", "bad.csv"], tmp_path)
    assert res.returncode == 2
    assert "Traceback" not in res.stderr
    assert res.stderr.strip().splitlines() == [res.stderr.strip()]
    assert "bad.csv:3:" in res.stderr and "'x' is not a number" in res.stderr
    res = _run(["data", "show", "kuka", "--set", "nope"], tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr and "KEY=VALUE" in res.stderr


def test_unknown_option_and_bad_demo_index(tmp_path: Path, capsys) -> None:
    cache = str(tmp_path / "c")
    assert main(["data", "show", "kuka", "-s", "speed=3", "--cache-dir", cache]) == 2
    assert "'speed'" in capsys.readouterr().err
    code = main(
        ["data", "show", "kuka", "--demo", "9", "--cache-dir", cache, "--out-dir", str(tmp_path)]
    )
    assert code == 2
    assert "--demo" in capsys.readouterr().err


def test_parse_options_json_and_strings() -> None:
    from vaedmp.cli.data import parse_options

    opts = parse_options(["windows=2", 'clips=["walk"]', "name=abc", "test-goals=false"])
    assert opts == {"windows": 2, "clips": ["walk"], "name": "abc", "test_goals": False}


def test_data_help_builds_without_heavy_imports() -> None:
    code = (
        "import sys\n"
        "from vaedmp.cli import build_parser\n"
        "p = build_parser()\n"
        "p.parse_args(['data', 'show', 'kuka'])\n"
        "heavy = [m for m in ('torch', 'matplotlib', 'roboticstoolbox', 'pybullet') "
        "if m in sys.modules]\n"
        "print(','.join(heavy))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == ""
    res = subprocess.run(
        [sys.executable, "-m", "vaedmp.cli", "data", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0 and "fetch-cmu" in res.stdout and "show" in res.stdout


@pytest.fixture
def cmu_server(tmp_path: Path):
    """A local HTTP server (127.0.0.1) with CMU's folder layout: subjects/07/07.asf, 07_0N.amc."""
    import functools
    import http.server
    import threading

    from test_data_sources import ASF, _amc

    root = tmp_path / "www"
    folder = root / "subjects" / "07"
    folder.mkdir(parents=True)
    (folder / "07.asf").write_text(ASF)
    (folder / "07_01.amc").write_text(_amc(30, 0.0))
    (folder / "07_02.amc").write_text(_amc(40, 1.0))

    class Quiet(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args) -> None:
            pass

    handler = functools.partial(Quiet, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    yield f"http://127.0.0.1:{server.server_address[1]}/subjects/{{subject:02d}}/"
    server.shutdown()
    server.server_close()


def test_fetch_cmu_then_show_the_folder(tmp_path: Path, cmu_server: str, capsys) -> None:
    dest = tmp_path / "cmu"
    assert main(["data", "fetch-cmu", "7", "--out-dir", str(dest), "--base-url", cmu_server]) == 0
    out = capsys.readouterr().out
    assert f"wrote {dest / '07.asf'}" in out and f"wrote {dest / '07_02.amc'}" in out
    assert sorted(p.name for p in dest.iterdir()) == ["07.asf", "07_01.amc", "07_02.amc"]
    figs = tmp_path / "figs"
    code = main(["data", "show", str(dest), "--n-steps", "20", "--cache-dir", str(tmp_path / "c"),
                 "--out-dir", str(figs), "--demo", "1"])  # fmt: skip
    assert code == 0
    assert "N=2 demonstrations x T=20 steps" in capsys.readouterr().out
    _assert_image(figs / "poses.png")
    # a trial the server does not have: exit 2, one line naming the URL
    code = main(["data", "fetch-cmu", "7", "9", "--out-dir", str(dest), "--base-url", cmu_server])
    assert code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "07_09.amc" in err and "404" in err


def test_library_progress_lines_reach_stderr_once(capsys) -> None:
    import logging

    from vaedmp.cli import _StderrHandler

    assert main(["data", "list"]) == 0
    assert main(["data", "list"]) == 0  # a second command adds no second handler
    logger = logging.getLogger("vaedmp")
    assert sum(isinstance(h, _StderrHandler) for h in logger.handlers) == 1
    assert not any(isinstance(h, _StderrHandler) for h in logging.getLogger().handlers)
    capsys.readouterr()
    logging.getLogger("vaedmp.experiments").info("epoch 3 of 9")
    logging.getLogger("vaedmp.experiments").debug("not shown")
    captured = capsys.readouterr()
    assert captured.err == "epoch 3 of 9\n" and captured.out == ""
