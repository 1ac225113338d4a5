"""`vaedmp data fetch-cmu`: download CMU motion capture files (ASF skeleton, AMC trials) over HTTP.

Files are written atomically (a temp file in the destination folder, then ``os.replace``), so an
interrupted download never leaves a partial file under the final name; files already present are
skipped. Only the standard library (urllib) is used.

CMU's layout: ``http://mocap.cs.cmu.edu/subjects/07/07.asf`` and ``.../07/07_01.amc``. Data from
mocap.cs.cmu.edu, created with funding from NSF EIA-0196217.
"""

from __future__ import annotations

import os
import re
import tempfile
import urllib.error
import urllib.request
from pathlib import Path

from vaedmp.errors import ConfigError, VaedmpError

CMU_BASE_URL = "http://mocap.cs.cmu.edu/subjects/{subject:02d}/"
FORMATS = ("asf", "amc", "c3d")


def _get(url: str, timeout: float) -> bytes:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            return resp.read()
    except urllib.error.HTTPError as exc:
        raise VaedmpError(f"download failed: HTTP {exc.code} {exc.reason} for {url}") from exc
    except (urllib.error.URLError, OSError) as exc:
        reason = getattr(exc, "reason", exc)
        raise VaedmpError(f"download failed: cannot reach {url} ({reason})") from exc


def _download(url: str, dest: Path, timeout: float) -> None:
    fd, tmp = tempfile.mkstemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent)
    try:
        try:
            with urllib.request.urlopen(url, timeout=timeout) as resp, os.fdopen(fd, "wb") as fh:
                while chunk := resp.read(1 << 16):
                    fh.write(chunk)
                fh.flush()
                os.fsync(fh.fileno())
        except urllib.error.HTTPError as exc:
            raise VaedmpError(f"download failed: HTTP {exc.code} {exc.reason} for {url}") from exc
        except (urllib.error.URLError, OSError) as exc:
            reason = getattr(exc, "reason", exc)
            raise VaedmpError(f"download failed: cannot reach {url} ({reason})") from exc
        os.replace(tmp, dest)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def list_trials(subject: int, base_url: str = CMU_BASE_URL, timeout: float = 30) -> list[int]:
    """Trial numbers of ``subject`` found as ``<subject>_<trial>.amc`` links in the folder's index."""
    url = base_url.format(subject=subject)
    page = _get(url, timeout).decode("utf-8", errors="replace")
    found = {int(m) for m in re.findall(rf"\b{subject:02d}_(\d+)\.amc\b", page)}
    if not found:
        raise VaedmpError(f"no {subject:02d}_NN.amc trials listed at {url}")
    return sorted(found)


def fetch_cmu(
    subject: int,
    trials: list[int] | None,
    dest: str | Path,
    base_url: str = CMU_BASE_URL,
    formats: tuple[str, ...] = ("asf", "amc"),
    timeout: float = 30,
) -> list[Path]:
    """Download a CMU subject's skeleton and trials into ``dest``.

    Args:
        subject: CMU subject number (e.g. 35).
        trials: trial numbers; None for every trial listed in the subject's folder index.
        dest: destination folder (created).
        base_url: folder URL pattern with ``{subject}`` (CMU's by default); a local server in tests.
        formats: any of ``"asf"`` (``<subject>.asf``), ``"amc"`` and ``"c3d"``
            (``<subject>_<trial>.<fmt>``).
        timeout: seconds per request.

    Returns:
        The paths of all requested files (downloaded now or already present).

    Raises:
        ConfigError: a bad subject, trial or format.
        VaedmpError: an HTTP error (404 ...) or an unreachable server, naming the URL.
    """
    if not isinstance(subject, int) or subject < 1:
        raise ConfigError("subject", subject, "a positive CMU subject number")
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ConfigError("formats", formats, f"a non-empty subset of {FORMATS}")
    if trials is not None and any(not isinstance(t, int) or t < 1 for t in trials):
        raise ConfigError("trials", trials, "positive trial numbers")
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    url = base_url.format(subject=subject)
    if not url.endswith("/"):
        url += "/"
    names = []
    if "asf" in formats:
        names.append(f"{subject:02d}.asf")
    per_trial = [f for f in formats if f != "asf"]
    if per_trial:
        if trials is None:
            trials = list_trials(subject, base_url, timeout)
        names += [f"{subject:02d}_{t:02d}.{f}" for t in trials for f in per_trial]
    out = []
    for name in names:
        path = dest / name
        if not path.is_file():
            _download(url + name, path, timeout)
        out.append(path)
    return out
