"""fetch_cmu against a local HTTP server on 127.0.0.1 (never the internet)."""

import functools
import http.server
import threading

import pytest

from vaedmp.data.fetch import fetch_cmu, list_trials
from vaedmp.errors import ConfigError, VaedmpError


@pytest.fixture
def server(tmp_path):
    root = tmp_path / "srv"
    (root / "subjects" / "07").mkdir(parents=True)
    payload = {
        "07.asf": b":version 1.10\n" + bytes(range(256)) * 50,
        "07_01.amc": b"1\nroot 0 0 0 0 0 0\n" * 400,
        "07_02.amc": b"1\nroot 1 1 1 1 1 1\n" * 300,
    }
    for name, data in payload.items():
        (root / "subjects" / "07" / name).write_bytes(data)
    requests = []

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            requests.append(self.path)

    httpd = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Handler, directory=str(root))
    )
    thread = threading.Thread(target=httpd.serve_forever, daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{httpd.server_address[1]}/subjects/{{subject:02d}}/"
    try:
        yield base, payload, requests
    finally:
        httpd.shutdown()
        httpd.server_close()


def test_downloads_intact_then_skips(server, tmp_path):
    base, payload, requests = server
    dest = tmp_path / "out"
    paths = fetch_cmu(7, [1, 2], dest, base_url=base)
    assert [p.name for p in paths] == ["07.asf", "07_01.amc", "07_02.amc"]
    for p in paths:
        assert p.read_bytes() == payload[p.name]
    assert sorted(x.name for x in dest.iterdir()) == ["07.asf", "07_01.amc", "07_02.amc"]
    n = len(requests)
    again = fetch_cmu(7, [1, 2], dest, base_url=base)
    assert again == paths and len(requests) == n  # nothing fetched the second time


def test_all_trials_from_index(server, tmp_path):
    base, _, _ = server
    assert list_trials(7, base) == [1, 2]
    paths = fetch_cmu(7, None, tmp_path / "all", base_url=base, formats=("amc",))
    assert [p.name for p in paths] == ["07_01.amc", "07_02.amc"]


def test_404_names_url_and_leaves_no_partial_file(server, tmp_path):
    base, _, _ = server
    dest = tmp_path / "out"
    with pytest.raises(VaedmpError, match=r"HTTP 404.*07_09\.amc"):
        fetch_cmu(7, [9], dest, base_url=base)
    assert sorted(x.name for x in dest.iterdir()) == ["07.asf"]  # no 07_09.amc, no temp file


def test_connection_refused_names_url(tmp_path):
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()  # nothing listens on this port now
    url = f"http://127.0.0.1:{port}/subjects/{{subject:02d}}/"
    with pytest.raises(
        VaedmpError, match=rf"cannot reach http://127.0.0.1:{port}/subjects/07/07.asf"
    ):
        fetch_cmu(7, [1], tmp_path, base_url=url, timeout=5)
    assert list(tmp_path.iterdir()) == []


def test_bad_arguments(tmp_path):
    with pytest.raises(ConfigError):
        fetch_cmu(0, [1], tmp_path)
    with pytest.raises(ConfigError):
        fetch_cmu(7, [1], tmp_path, formats=("bvh",))
