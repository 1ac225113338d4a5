"""``vaedmp record`` and ``vaedmp view``: a recording of a real (tiny) MLflow run, verified by
``rerun rrd verify``; the web viewer bound to 127.0.0.1 and stopped without orphans."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vaedmp.cli import main
from vaedmp.cli.viz import stop_process_group
from vaedmp.errors import DataError
from vaedmp.viz.rerun_io import check_rrd, verify_rrd

pytest.importorskip("rerun")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def answers(port: int) -> bool:
    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0


def _stat(pid: int | str) -> list[str] | None:
    """The fields of /proc/PID/stat after the command name (state, ppid, pgid, ...); None if gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (FileNotFoundError, ProcessLookupError):
        return None


def alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie waiting for its parent to reap it does not count)."""
    fields = _stat(pid)
    return fields is not None and fields[0] != "Z"


def group_members(pgid: int) -> list[int]:
    """Running (non-zombie) processes of process group ``pgid``."""
    procs = (int(d.name) for d in Path("/proc").iterdir() if d.name.isdigit())
    return [pid for pid in procs if (f := _stat(pid)) and int(f[2]) == pgid and f[0] != "Z"]


@pytest.fixture
def rrd(tmp_path):
    from conftest import make_demos
    from vaedmp.viz.compare import MethodTrack, write_recording

    d = make_demos(n_steps=10)
    return write_recording(tmp_path / "r.rrd", d, [MethodTrack("A", d.values + 0.1)])


def test_missing_or_non_rrd_file_is_a_clear_error(tmp_path, capsys):
    with pytest.raises(DataError, match="no such recording"):
        check_rrd(tmp_path / "nope.rrd")
    bad = tmp_path / "fake.rrd"
    bad.write_text("hello")
    with pytest.raises(DataError, match="not a Rerun recording"):
        check_rrd(bad)
    assert main(["view", str(bad)]) == 2
    assert "fake.rrd" in capsys.readouterr().err


def test_verify_rrd_accepts_a_recording_and_rejects_a_truncated_one(rrd, tmp_path):
    verify_rrd(rrd)
    cut = tmp_path / "cut.rrd"
    cut.write_bytes(rrd.read_bytes()[: len(rrd.read_bytes()) // 2])
    with pytest.raises(DataError, match="verify"):
        verify_rrd(cut)


def test_view_web_serves_on_localhost_and_stops_its_group(rrd):
    port, grpc = free_port(), free_port()
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "vaedmp.cli",
            "view",
            "--web",
            str(rrd),
            "--port",
            str(port),
            "--grpc-port",
            str(grpc),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        start_new_session=True,
    )
    viewer = None
    try:
        line = proc.stdout.readline()
        assert f"http://127.0.0.1:{port}" in line
        viewer = int(line.split("viewer pid ")[1].split(";")[0])
        deadline = time.monotonic() + 30
        while not answers(port):
            assert time.monotonic() < deadline, "the web viewer did not answer"
            assert proc.poll() is None
            time.sleep(0.1)
        assert answers(grpc)
        # bound to 127.0.0.1 only: the port is not open on another local address
        out = subprocess.run(["ss", "-ltn"], capture_output=True, text=True).stdout
        assert f"127.0.0.1:{port}" in out and f"0.0.0.0:{port}" not in out
        viewer_group = os.getpgid(viewer)
        assert viewer_group != os.getpgid(proc.pid)  # the viewer has its own group
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=15) == 0
        deadline = time.monotonic() + 5
        while alive(viewer) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(viewer)
        assert group_members(viewer_group) == []  # nothing of the group remains
        assert not answers(port)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        if viewer is not None and alive(viewer):  # never leave a spinning viewer behind
            os.killpg(os.getpgid(viewer), signal.SIGKILL)


def test_stop_process_group_kills_children_too(tmp_path):
    # a leader with a child of its own, in its own session, as the viewer is started
    pidfile = tmp_path / "child.pid"
    leader = subprocess.Popen(
        ["sh", "-c", f"sleep 60 & echo $! > {pidfile}; wait"], start_new_session=True
    )
    deadline = time.monotonic() + 5
    while not (pidfile.exists() and pidfile.read_text().strip()):
        assert time.monotonic() < deadline
        time.sleep(0.02)
    child = int(pidfile.read_text())
    group = os.getpgid(leader.pid)
    assert os.getpgid(child) == group
    stop_process_group(leader, timeout=2)
    assert leader.returncode is not None
    deadline = time.monotonic() + 5
    while group_members(group) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert group_members(group) == [] and not alive(child)


@pytest.mark.slow  # trains two runs; tests/test_recording.py checks record_runs quickly
def test_record_command_on_a_trained_run(tmp_path, mlflow_uri, capsys):
    from rerun.chunk import RrdReader

    from vaedmp.train.api import train

    cfg = {
        "model": {"family": "vae_dmp", "latent_dim": 2, "hidden": 16},
        "data": {"source": "kuka", "n_steps": 30, "l_sub": 5, "batch_size": 64},
        "trainer": {"max_epochs": 1, "accelerator": "cpu"},
        "tracking": {"record": False, "log_checkpoint": False},
    }
    run = train(cfg, tracking_uri=mlflow_uri, progress=False, out_dir=tmp_path / "out")
    cfg["model"] = {"family": "joint_dmp"}
    cfg["trainer"]["grad_clip"] = None  # fitted in closed form: no gradient clipping
    run2 = train(cfg, tracking_uri=mlflow_uri, progress=False, out_dir=tmp_path / "out")
    out = tmp_path / "cmp.rrd"
    code = main(
        [
            "record",
            "--run",
            run.run_id,
            "--compare",
            run2.run_id,
            "--tracking-uri",
            mlflow_uri,
            "--demos",
            "0,4",
            "-o",
            str(out),
        ]
    )
    assert code == 0, capsys.readouterr().err
    assert str(out) in capsys.readouterr().out
    verify_rrd(out)
    ents = {c.entity_path for c in RrdReader(out).stream().to_chunks()}
    assert {
        "/error/vae-dmp/d4",
        "/error/dmp/d0",
        "/latent/vae-dmp/d0/now",
        "/joints/q2/d4/ground_truth",
        "/pose/dmp/d0/ee_path",
    } <= ents
    gt = []
    for c in RrdReader(out).stream().filter(content="/joints/q2/d4/ground_truth", is_static=False):
        gt += [v[0] for v in c.to_record_batch().column("Scalars:scalars").to_pylist()]
    np.testing.assert_allclose(gt, run.demos.values[4, :, 1])
    meta = {}
    for c in RrdReader(out).stream().filter(content="/meta", is_static=True):
        for row in c.to_record_batch().to_pylist():
            meta.update({k: v for k, v in row.items() if v is not None})
    assert meta["run_id"] == [run.run_id] and run2.run_id in meta["runs"][0]
    # a bad index list is a one-line error
    assert (
        main(
            [
                "record",
                "--run",
                run.run_id,
                "--tracking-uri",
                mlflow_uri,
                "--demos",
                "0,x",
                "-o",
                str(out),
            ]
        )
        == 2
    )


@pytest.mark.parametrize(
    "name, message",
    [
        ("folder.rrd", "folder.rrd: it is a folder; expected the name of a .rrd file"),
        ("afile/x.rrd", "x.rrd: cannot write below .*afile: it is a file, not a folder"),
        ("out.txt", "config key '--output' = '.*out.txt': expected a file name ending in .rrd"),
    ],
)
def test_record_checks_the_output_path_before_loading_a_run(
    name, message, tmp_path, mlflow_uri, capsys
):
    """A bad -o is the one-line error, before the run (here not even its store) is looked up."""
    import re

    (tmp_path / "folder.rrd").mkdir()
    (tmp_path / "afile").write_text("")
    out = tmp_path / name
    code = main(["record", "--run", "nosuchrun", "--tracking-uri", mlflow_uri, "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert re.search(message, err[0]), err[0]
    assert not (tmp_path / "mlflow.db").exists()  # no store created either
    assert list((tmp_path / "folder.rrd").iterdir()) == []
