"""fetch_cmu and `vaedmp data fetch-cmu` against a local HTTP server on 127.0.0.1 (never the
internet): intact, truncated and empty bodies, broken and good files already present, bad
``--base-url`` templates."""

import functools
import http.server
import threading

import pytest

from vaedmp.cli import main
from vaedmp.data.fetch import FetchError, check_base_url, fetch_cmu, list_trials
from vaedmp.errors import ConfigError, VaedmpError

NAMES = ["07.asf", "07_01.amc", "07_02.amc"]


@pytest.fixture
def server(tmp_path):
    """(base URL, payload, requests, faults): ``faults[name]`` makes the server misbehave for a
    file: "truncated" (announces 100000 bytes, sends 50), "empty" (200, Content-Length 0),
    "empty-close" (200, no Content-Length, no body), "chunked-cut" (a chunked body: one whole chunk of 70000
    bytes, then the connection drops inside the next); ``faults["HEAD"] = "unsupported"`` answers HEAD with 501."""
    root = tmp_path / "srv"
    (root / "subjects" / "07").mkdir(parents=True)
    payload = {
        "07.asf": b":version 1.10\n" + bytes(range(256)) * 50,
        "07_01.amc": b"1\nroot 0 0 0 0 0 0\n" * 400,
        "07_02.amc": b"1\nroot 1 1 1 1 1 1\n" * 300,
    }
    for name, data in payload.items():
        (root / "subjects" / "07" / name).write_bytes(data)
    requests, faults = [], {}

    class Handler(http.server.SimpleHTTPRequestHandler):
        def log_message(self, *args):
            pass

        def _fault(self):
            requests.append((self.command, self.path.rsplit("/", 1)[-1]))
            fault = faults.get(self.path.rsplit("/", 1)[-1])
            if fault == "truncated":
                self.send_response(200)
                self.send_header("Content-Length", "100000")
                self.end_headers()
                if self.command == "GET":
                    self.wfile.write(b"x" * 50)
                self.close_connection = True
                return True
            if fault == "chunked-cut":  # a chunked body whose connection drops mid-chunk
                self.protocol_version = "HTTP/1.1"
                self.send_response(200)
                self.send_header("Transfer-Encoding", "chunked")
                self.end_headers()
                if self.command == "GET":
                    self.wfile.write(b"%x\r\n%s\r\n" % (70000, b"y" * 70000))
                    self.wfile.write(b"%x\r\n%s" % (5000, b"y" * 1200))
                self.close_connection = True
                return True
            if fault in ("empty", "empty-close"):
                self.send_response(200)
                if fault == "empty":
                    self.send_header("Content-Length", "0")
                self.end_headers()
                self.close_connection = True
                return True
            return False

        def do_GET(self):
            if not self._fault():
                super().do_GET()

        def do_HEAD(self):
            if faults.get("HEAD") == "unsupported":
                requests.append((self.command, self.path.rsplit("/", 1)[-1]))
                self.send_error(501)
            elif not self._fault():
                super().do_HEAD()

    httpd = http.server.ThreadingHTTPServer(
        ("127.0.0.1", 0), functools.partial(Handler, directory=str(root))
    )
    thread = threading.Thread(target=httpd.serve_forever, args=(0.05,), daemon=True)
    thread.start()
    base = f"http://127.0.0.1:{httpd.server_address[1]}/subjects/{{subject:02d}}/"
    try:
        yield base, payload, requests, faults
    finally:
        httpd.shutdown()
        httpd.server_close()


def _listing(dest):
    return sorted(x.name for x in dest.iterdir())  # a leftover .part file would show here


def test_downloads_intact_then_skips(server, tmp_path):
    base, payload, requests, _ = server
    dest = tmp_path / "out"
    seen = []
    results = fetch_cmu(7, [1, 2], dest, base_url=base, report=seen.append)
    assert seen == results and [r.status for r in results] == ["wrote"] * 3
    assert [r.path.name for r in results] == NAMES
    for r in results:
        assert r.path.read_bytes() == payload[r.path.name]
        assert f"{len(payload[r.path.name])} bytes, as announced" in r.detail
    assert _listing(dest) == NAMES
    n = len(requests)
    again = fetch_cmu(7, [1, 2], dest, base_url=base)
    assert [r.status for r in again] == ["skipped"] * 3
    assert [r.path for r in again] == [r.path for r in results]
    assert requests[n:] == [("HEAD", name) for name in NAMES]  # verified, not downloaded


def test_all_trials_from_index(server, tmp_path):
    base, _, _, _ = server
    assert list_trials(7, base) == [1, 2]
    results = fetch_cmu(7, None, tmp_path / "all", base_url=base, formats=("amc",))
    assert [r.path.name for r in results] == ["07_01.amc", "07_02.amc"]


def test_404_names_url_tries_the_rest_and_leaves_no_partial_file(server, tmp_path):
    base, _, _, _ = server
    dest = tmp_path / "out"
    seen = []
    with pytest.raises(FetchError, match=r"1 of 3 files failed: .*HTTP 404.*07_09\.amc") as info:
        fetch_cmu(7, [9, 1], dest, base_url=base, report=seen.append)
    assert (
        [r.status for r in info.value.results]
        == ["wrote", "failed", "wrote"]
        == [r.status for r in seen]
    )
    assert _listing(dest) == ["07.asf", "07_01.amc"]  # no 07_09.amc, no temp file


def test_truncated_body_is_refused_and_not_kept(server, tmp_path):
    base, payload, _, faults = server
    faults["07_01.amc"] = "truncated"
    dest = tmp_path / "out"
    with pytest.raises(FetchError, match=r"truncated, received 50 of the 100000 bytes .*07_01"):
        fetch_cmu(7, [1, 2], dest, base_url=base)
    assert _listing(dest) == ["07.asf", "07_02.amc"]
    del faults["07_01.amc"]  # the server recovers: a rerun downloads only the missing file
    results = fetch_cmu(7, [1, 2], dest, base_url=base)
    assert [r.status for r in results] == ["skipped", "wrote", "skipped"]
    assert (dest / "07_01.amc").read_bytes() == payload["07_01.amc"]


def test_chunked_body_cut_off_is_refused_and_the_rest_still_fetched(server, tmp_path):
    base, payload, _, faults = server
    faults["07_01.amc"] = "chunked-cut"
    dest = tmp_path / "out"
    seen = []
    with pytest.raises(
        FetchError, match=r"closed after 70000 bytes, in the middle of a chunked body.*07_01"
    ) as info:
        fetch_cmu(7, [1, 2], dest, base_url=base, report=seen.append)
    assert [r.status for r in info.value.results] == ["wrote", "failed", "wrote"]
    assert _listing(dest) == ["07.asf", "07_02.amc"]  # nothing of 07_01, no temp file


def test_downloads_get_the_umask_mode_not_mkstemp_0600(server, tmp_path):
    import os
    import stat

    base, _, _, _ = server
    old = os.umask(0o022)
    try:
        results = fetch_cmu(7, [1], tmp_path / "out", base_url=base)
    finally:
        os.umask(old)
    assert {stat.S_IMODE(r.path.stat().st_mode) for r in results} == {0o644}


@pytest.mark.parametrize("fault", ["empty", "empty-close"])
def test_empty_200_is_refused(server, tmp_path, fault):
    base, _, _, faults = server
    faults["07.asf"] = fault
    with pytest.raises(FetchError, match=r"empty body from http://127\.0\.0\.1:\d+/.*07\.asf"):
        fetch_cmu(7, [1], tmp_path / "out", base_url=base)
    assert _listing(tmp_path / "out") == ["07_01.amc"]


@pytest.mark.parametrize("broken", [b"", b"1\nroot 0 0"])
def test_broken_file_present_is_downloaded_again(server, tmp_path, broken):
    base, payload, _, _ = server
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "07_01.amc").write_bytes(broken)  # e.g. left by an earlier, unverified version
    results = fetch_cmu(7, [1], dest, base_url=base)
    assert [r.status for r in results] == ["wrote", "wrote"]
    assert f"the file present had {len(broken)} bytes" in results[1].detail
    assert (dest / "07_01.amc").read_bytes() == payload["07_01.amc"]


def test_good_file_present_is_skipped_untouched(server, tmp_path):
    base, payload, requests, _ = server
    dest = tmp_path / "out"
    dest.mkdir()
    good = dest / "07_02.amc"
    good.write_bytes(payload["07_02.amc"])
    mtime = good.stat().st_mtime_ns
    results = fetch_cmu(7, [2], dest, base_url=base, formats=("amc",))
    assert [(r.status, r.detail) for r in results] == [
        ("skipped", f"present, {len(payload['07_02.amc'])} bytes as announced")
    ]
    assert good.stat().st_mtime_ns == mtime and requests == [("HEAD", "07_02.amc")]


def test_present_file_when_the_server_gives_no_size_is_downloaded_again(server, tmp_path):
    base, payload, requests, faults = server
    faults["HEAD"] = "unsupported"
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "07.asf").write_bytes(payload["07.asf"][:-1])
    results = fetch_cmu(7, [], dest, base_url=base, formats=("asf",))
    assert results[0].status == "wrote" and "server announces no size" in results[0].detail
    assert requests == [("HEAD", "07.asf"), ("GET", "07.asf")]
    assert (dest / "07.asf").read_bytes() == payload["07.asf"]


def test_present_broken_file_and_a_failing_server_is_failed(server, tmp_path):
    base, _, _, faults = server
    faults["07.asf"] = "truncated"
    dest = tmp_path / "out"
    dest.mkdir()
    (dest / "07.asf").write_bytes(b"x" * 10)
    with pytest.raises(FetchError, match="truncated"):
        fetch_cmu(7, [], dest, base_url=base, formats=("asf",))
    assert _listing(dest) == ["07.asf"]  # no temp file; a rerun tries the file again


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
    for timeout in (0, -1.0):
        with pytest.raises(ConfigError, match="'timeout'"):
            fetch_cmu(7, [1], tmp_path, timeout=timeout)
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    with pytest.raises(ConfigError, match="'out_dir'.*a folder"):
        fetch_cmu(7, [1], a_file)


BAD_TEMPLATES = [
    ("http://127.0.0.1:1/subjects/07/", "no {subject} placeholder"),
    ("http://127.0.0.1:1/{subj}/", "unknown placeholder 'subj'"),
    ("http://127.0.0.1:1/{subject}/{trial}/", "unknown placeholder"),
    ("http://127.0.0.1:1/{}/", "Replacement index 0"),
    ("http://127.0.0.1:1/{subject:zz}/", "for object of type 'int'"),
    ("http://127.0.0.1:1/{subject/", "expected '}'"),
    ("127.0.0.1/subjects/{subject}/", "not an http(s) URL"),
]


@pytest.mark.parametrize(("template", "why"), BAD_TEMPLATES)
def test_bad_base_url_template(tmp_path, template, why):
    dest = tmp_path / "out"
    with pytest.raises(ConfigError, match="'base_url'") as info:
        fetch_cmu(7, [1], dest, base_url=template)
    assert why in str(info.value)
    with pytest.raises(ConfigError, match="'--base-url'"):
        check_base_url(template, key="--base-url")
    assert not dest.exists()  # nothing written


def test_cli_bad_base_url_is_one_line(tmp_path, capsys):
    dest = tmp_path / "out"
    code = main(
        ["data", "fetch-cmu", "7", "1", "--out-dir", str(dest), "--base-url", "http://h/x/"]
    )
    captured = capsys.readouterr()
    assert code == 2 and captured.out == "" and not dest.exists()
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "'--base-url'" in err[0] and "no {subject} placeholder" in err[0]


def test_cli_prints_wrote_failed_skipped_truthfully(server, tmp_path, capsys):
    base, _, _, faults = server
    faults["07_01.amc"] = "truncated"
    dest = tmp_path / "out"
    argv = ["data", "fetch-cmu", "7", "1", "2", "--out-dir", str(dest), "--base-url", base]
    assert main(argv) == 2
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert [line.split()[0] for line in out] == ["wrote", "failed", "wrote"]
    assert out[1].startswith(f"failed {dest / '07_01.amc'}: download failed: truncated")
    err = captured.err.strip().splitlines()
    assert len(err) == 1 and "1 of 3 files failed" in err[0] and "07_01.amc" in err[0]
    del faults["07_01.amc"]
    assert main(argv) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == ["skipped", "wrote", "skipped"]
