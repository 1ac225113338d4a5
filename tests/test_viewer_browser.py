"""`vaedmp view --web` opened in a real browser: Debian's `chromium`, driven by Playwright (PyPI
`playwright`, launched with the installed chromium, no browser download), on a comparison
recording of small real models on the DeepMimic clips, as the quickstart writes it.

Headless Chromium has no GPU: WebGL goes through ANGLE on SwiftShader (``--use-gl=angle
--use-angle=swiftshader --enable-unsafe-swiftshader``) and the viewer is told to use WebGL
(``&renderer=webgl``); its WebGPU path on SwiftShader fails to allocate buffers and crashes the
viewer. The viewer draws everything into one canvas, so the test reads the screenshot's pixels:
the skeletons' method colours must be on screen. The screenshot is kept in the test's tmp folder
and, when ``VAEDMP_TEST_ARTIFACTS`` names a folder, as ``viewer.png`` there.

Chromium is installed with apt-get when missing and CI is true (or VAEDMP_INSTALL_CHROMIUM=1),
else the test is skipped. Run with ``pytest -m browser``.
"""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from vaedmp.viz.style import METHOD_COLORS

pytestmark = [pytest.mark.browser, pytest.mark.slow]

VAEDMP = Path(sys.executable).parent / "vaedmp"
#: Chromium flags that give the headless browser a software WebGL
GL_FLAGS = ["--use-gl=angle", "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
LOAD_S = 300.0  # at most: the viewer loads and lays out slowly on a software renderer


def _chromium() -> str | None:
    for name in ("chromium", "chromium-browser"):
        if path := shutil.which(name):
            return path
    return None


@pytest.fixture(scope="module")
def chromium() -> str:
    """The path of Debian's chromium, installed with apt-get in CI when it is missing."""
    path = _chromium()
    if path is None and (
        os.environ.get("CI") == "true" or os.environ.get("VAEDMP_INSTALL_CHROMIUM") == "1"
    ):
        sudo = [] if os.geteuid() == 0 else ["sudo"]
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        for cmd in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium"]):
            proc = subprocess.run(sudo + cmd, capture_output=True, text=True, env=env, timeout=900)
            if proc.returncode != 0:
                pytest.fail(f"{' '.join(cmd)} failed: {proc.stderr[-2000:]}")
        path = _chromium()
    if path is None:
        pytest.skip(
            "chromium is not installed and CI is not true: apt-get install chromium, "
            "or run with CI=true to let the test install it"
        )
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_port(port: int, proc: subprocess.Popen, timeout: float = 30.0) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if proc.poll() is not None:
            pytest.fail(f"vaedmp view --web exited with {proc.returncode}: {proc.stderr.read()}")
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return
        time.sleep(0.2)
    pytest.fail(f"the web viewer did not listen on 127.0.0.1:{port} within {timeout} s")


@pytest.fixture(scope="module")
def quickstart_rrd(tmp_path_factory) -> Path:
    """A comparison recording like the quickstart's: VAE-DMP and a DMP on DeepMimic clips."""
    import torch

    from vaedmp.data.deepmimic import load_deepmimic
    from vaedmp.models.factory import build_model
    from vaedmp.viz.compare import record_models

    # two clips, short: the software renderer of a shared CI machine ingests a few thousand
    # chunks in minutes, a few hundred in seconds
    d = load_deepmimic(clips=["humanoid3d_walk", "humanoid3d_kick"], n_steps=40)
    n, t, dims = d.values.shape
    torch.manual_seed(0)
    dmp = build_model("joint_dmp", n_dims=dims, n_steps=t)
    dmp.fit_closed_form(torch.as_tensor(d.normalised(), dtype=torch.float32))
    models = {"vae_dmp": build_model("vae_dmp", n_dims=dims, n_steps=t, latent_dim=2), "DMP": dmp}
    path = tmp_path_factory.mktemp("viewer") / "quickstart.rrd"
    return record_models(path, d, models, metadata={"run_id": "browser"})


@pytest.fixture
def web_viewer(quickstart_rrd):
    """``vaedmp view --web`` serving the recording on free ports; stopped with SIGTERM."""
    port, grpc = _free_port(), _free_port()
    cmd = [str(VAEDMP), "view", "--web", str(quickstart_rrd), "--port", str(port)]
    proc = subprocess.Popen(
        [*cmd, "--grpc-port", str(grpc)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        _wait_port(port, proc)
        _wait_port(grpc, proc)
        yield f"http://127.0.0.1:{port}/?url=rerun%2Bhttp%3A%2F%2F127.0.0.1%3A{grpc}%2Fproxy"
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)  # vaedmp stops the viewer's own process group
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=10)


def _near(img: np.ndarray, rgb, tol: int = 12) -> int:
    """How many pixels of ``img`` (H, W, 3) are within ``tol`` of ``rgb`` in every channel."""
    return int((np.abs(img.astype(int) - np.array(rgb)) <= tol).all(-1).sum())


SHOWN = ("ground_truth", "vae-dmp", "dmp")


def _skeletons_shown(img: np.ndarray) -> bool:
    return all(_near(img, METHOD_COLORS[k]) > 150 for k in SHOWN)


def test_web_viewer_shows_the_recording(chromium, web_viewer, tmp_path):
    sync_api = pytest.importorskip("playwright.sync_api")
    from PIL import Image

    errors: list[str] = []
    with sync_api.sync_playwright() as pw:
        browser = pw.chromium.launch(executable_path=chromium, headless=True, args=GL_FLAGS)
        try:
            page = browser.new_page(viewport={"width": 1440, "height": 900})
            page.on("pageerror", lambda e: errors.append(str(e)))
            page.goto(web_viewer + "&renderer=webgl", timeout=60_000)
            page.wait_for_selector("canvas", state="attached", timeout=60_000)
            shot = tmp_path / "viewer.png"
            end = time.monotonic() + LOAD_S
            while True:  # no DOM event marks "loaded": poll the canvas for the skeletons
                time.sleep(15)
                # a software-rendered frame of many views takes seconds on a busy machine
                page.screenshot(path=str(shot), timeout=180_000)
                img = np.asarray(Image.open(shot).convert("RGB"))
                if _skeletons_shown(img) or time.monotonic() > end:
                    break
            title = page.title()
            body = page.inner_text("body")
        finally:
            browser.close()
    if out := os.environ.get("VAEDMP_TEST_ARTIFACTS"):
        Path(out).mkdir(parents=True, exist_ok=True)
        shutil.copy(shot, Path(out) / "viewer.png")
    assert "crashed" not in title.lower() and "crashed" not in body.lower(), (title, body[:500])
    assert not errors, errors
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 200  # not a blank or one-colour page
    # the skeletons, their labels and curves in the methods' colours
    assert _skeletons_shown(img), {k: _near(img, METHOD_COLORS[k]) for k in SHOWN}
