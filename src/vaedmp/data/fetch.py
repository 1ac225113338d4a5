"""`vaedmp data fetch-cmu`: download CMU motion capture files (ASF skeleton, AMC trials) over HTTP.

Every download is verified before it gets its final name: the body is streamed into a temp file
in the destination folder, an empty body is refused, the byte count must equal the response's
``Content-Length`` (when the server sends one: a chunked response cannot be checked), and only
then is the temp file renamed (``os.replace``). A failed or interrupted download never leaves a
partial file under the final name.

A file already present is not trusted: a HEAD request asks the server for its size, and the file
is skipped only when it is non-empty and exactly that size. Otherwise (a different size, an
empty file, a server that gives no size) it is downloaded again and verified as above. A size
check cannot tell two files of one size apart; CMU publishes no checksums to do better.

Each file is reported as ``wrote``, ``skipped`` or ``failed``; after all files were tried, a
failure raises :class:`FetchError`. Only the standard library (urllib) is used.

CMU's layout: ``http://mocap.cs.cmu.edu/subjects/07/07.asf`` and ``.../07/07_01.amc``. Data from
mocap.cs.cmu.edu, created with funding from NSF EIA-0196217.
"""

from __future__ import annotations

import http.client
import re
import string
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

from vaedmp.data.demos import atomic_file
from vaedmp.errors import ConfigError, VaedmpError

CMU_BASE_URL = "http://mocap.cs.cmu.edu/subjects/{subject:02d}/"
FORMATS = ("asf", "amc", "c3d")
_TEMPLATE = "an http(s) URL pattern with the one placeholder {subject}, e.g. "
_EXAMPLE = "'http://host/subjects/{subject:02d}/'"


@dataclass(frozen=True)
class Fetched:
    """What happened to one file: ``status`` is ``"wrote"``, ``"skipped"`` or ``"failed"``.

    Attributes:
        path: the file's final path.
        url: where it comes from.
        status: ``"wrote"`` (downloaded and verified now), ``"skipped"`` (present and of the
            size the server announces) or ``"failed"``.
        detail: the sizes checked, or why it failed.
    """

    path: Path
    url: str
    status: str
    detail: str

    @property
    def line(self) -> str:
        """One line for the user: ``wrote PATH (...)``, ``failed PATH: reason``."""
        sep = ": " if self.status == "failed" else " "
        detail = self.detail if self.status == "failed" else f"({self.detail})"
        return f"{self.status} {self.path}{sep}{detail}"


class FetchError(VaedmpError):
    """Some files failed to download (the others were written or skipped).

    Args:
        results: every file's :class:`Fetched`, in order.
    """

    def __init__(self, results: list[Fetched]):
        self.results = results
        failed = [r for r in results if r.status == "failed"]
        more = f" (first of {len(failed)} failures)" if len(failed) > 1 else ""
        super().__init__(f"{len(failed)} of {len(results)} files failed: {failed[0].detail}{more}")


def check_base_url(base_url: str, key: str = "base_url") -> str:
    """Check a subject folder URL pattern; returns it.

    Args:
        base_url: the pattern, e.g. ``"http://host/subjects/{subject:02d}/"``.
        key: the name of the setting, for the error (``--base-url`` on the command line).

    Raises:
        ConfigError: no ``{subject}`` placeholder, another placeholder, a bad format spec or
            brace, or not an http(s) URL.
    """
    try:
        fields = {f for _, f, _, _ in string.Formatter().parse(base_url) if f is not None}
        url = base_url.format(subject=1)
    except KeyError as exc:
        raise ConfigError(
            key, base_url, f"{_TEMPLATE}{_EXAMPLE}: unknown placeholder {exc}"
        ) from None
    except (ValueError, IndexError, AttributeError, TypeError) as exc:
        raise ConfigError(key, base_url, f"{_TEMPLATE}{_EXAMPLE}: {exc}") from None
    if "subject" not in fields:
        raise ConfigError(key, base_url, f"{_TEMPLATE}{_EXAMPLE}: no {{subject}} placeholder")
    other = sorted(fields - {"subject"})
    if other:
        raise ConfigError(key, base_url, f"{_TEMPLATE}{_EXAMPLE}: unknown placeholder {other}")
    parts = urllib.parse.urlsplit(url)
    if parts.scheme not in ("http", "https") or not parts.netloc:
        raise ConfigError(key, base_url, f"{_TEMPLATE}{_EXAMPLE}: not an http(s) URL")
    return base_url


def _truncated(url: str, got: int, announced: int | None, left: int | None) -> VaedmpError:
    """The error for a body that ended early.

    ``announced`` is the Content-Length (None: not given), ``left`` the bytes the HTTP layer
    still expected (None in a chunked body that broke off).
    """
    if announced is None and left is not None:
        announced = got + left
    if announced is None:
        return VaedmpError(
            f"download failed: truncated, the connection closed after {got} bytes, in the "
            f"middle of a chunked body, from {url}"
        )
    return VaedmpError(
        f"download failed: truncated, received {got} of the {announced} bytes "
        f"announced (Content-Length) from {url}"
    )


def _failure(url: str, exc: Exception) -> VaedmpError:
    if isinstance(exc, urllib.error.HTTPError):
        return VaedmpError(f"download failed: HTTP {exc.code} {exc.reason} for {url}")
    if isinstance(exc, http.client.IncompleteRead):
        return _truncated(url, len(exc.partial), None, exc.expected)
    if isinstance(exc, http.client.HTTPException):
        return VaedmpError(f"download failed: broken HTTP response from {url} ({exc!r})")
    reason = getattr(exc, "reason", exc)
    return VaedmpError(f"download failed: cannot reach {url} ({reason})")


_NET_ERRORS = (urllib.error.URLError, OSError, http.client.HTTPException, ValueError)


def _length(resp) -> int | None:
    try:
        value = int(resp.headers.get("Content-Length", ""))
    except ValueError:
        return None
    return value if value >= 0 else None


def _get(url: str, timeout: float) -> bytes:
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            return resp.read()
    except _NET_ERRORS as exc:
        raise _failure(url, exc) from exc


def _stream(url: str, fh: BinaryIO, timeout: float) -> tuple[int, int | None]:
    """Copy the body of ``url`` into ``fh``: (bytes received, announced size or None).

    The bytes received are verified non-zero and equal to the announced size.
    """
    received, expected = 0, None
    try:
        with urllib.request.urlopen(url, timeout=timeout) as resp:
            expected = _length(resp)
            while chunk := resp.read(1 << 16):
                fh.write(chunk)
                received += len(chunk)
    except http.client.IncompleteRead as exc:
        raise _truncated(url, received + len(exc.partial), expected, exc.expected) from exc
    except _NET_ERRORS as exc:
        raise _failure(url, exc) from exc
    if received == 0:
        raise VaedmpError(f"download failed: empty body from {url}")
    if expected is not None and received != expected:
        raise VaedmpError(
            f"download failed: truncated, received {received} of the {expected} bytes "
            f"announced (Content-Length) from {url}"
        )
    return received, expected


def _download(url: str, dest: Path, timeout: float) -> tuple[int, int | None]:
    """Download ``url`` to a temp file beside ``dest``, verify it, rename it (see _stream)."""
    with atomic_file(dest, suffix=".part") as fh:
        return _stream(url, fh, timeout)


def _announced(url: str, timeout: float) -> int | None:
    """The size the server announces for ``url`` (HEAD); None when it does not say."""
    try:
        req = urllib.request.Request(url, method="HEAD")
        with urllib.request.urlopen(req, timeout=timeout) as resp:
            return _length(resp)
    except urllib.error.HTTPError as exc:
        if exc.code in (405, 501):  # no HEAD: the GET verifies instead
            return None
        raise _failure(url, exc) from exc
    except _NET_ERRORS as exc:
        raise _failure(url, exc) from exc


def _fetch_one(url: str, path: Path, timeout: float) -> Fetched:
    try:
        before = ""
        if path.is_file():
            size = path.stat().st_size
            announced = _announced(url, timeout)
            if size > 0 and announced == size:
                return Fetched(path, url, "skipped", f"present, {size} bytes as announced")
            said = "no size" if announced is None else f"{announced} bytes"
            before = f"; the file present had {size} bytes, the server announces {said}"
        size, expected = _download(url, path, timeout)
        checked = "as announced" if expected is not None else "the server announced no size"
        return Fetched(path, url, "wrote", f"{size} bytes, {checked}{before}")
    except VaedmpError as exc:
        return Fetched(path, url, "failed", str(exc))
    except OSError as exc:
        return Fetched(path, url, "failed", f"cannot write {path} ({exc.strerror or exc})")


def list_trials(subject: int, base_url: str = CMU_BASE_URL, timeout: float = 30) -> list[int]:
    """Trial numbers of ``subject`` found as ``<subject>_<trial>.amc`` links in the folder's index.

    Raises:
        ConfigError: a bad ``base_url`` pattern.
        VaedmpError: the index cannot be read, or lists no trial.
    """
    url = check_base_url(base_url).format(subject=subject)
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
    report: Callable[[Fetched], None] | None = None,
) -> list[Fetched]:
    """Download a CMU subject's skeleton and trials into ``dest``, each verified.

    Args:
        subject: CMU subject number (e.g. 35).
        trials: trial numbers; None for every trial listed in the subject's folder index.
        dest: destination folder (created).
        base_url: folder URL pattern with ``{subject}`` (CMU's by default); a local server in tests.
        formats: any of ``"asf"`` (``<subject>.asf``), ``"amc"`` and ``"c3d"``
            (``<subject>_<trial>.<fmt>``).
        timeout: seconds per request.
        report: called with each file's :class:`Fetched` as soon as it is done.

    Returns:
        One :class:`Fetched` per requested file (all ``wrote`` or ``skipped``).

    Raises:
        ConfigError: a bad subject, trial, format, timeout, destination (a file) or ``base_url``
            pattern (nothing is written).
        FetchError: some files failed (an HTTP error, an unreachable server, an empty or
            truncated body), after every file was tried; it names the first failure's URL.
        VaedmpError: the folder index (``trials=None``) cannot be read.
    """
    if not isinstance(subject, int) or subject < 1:
        raise ConfigError("subject", subject, "a positive CMU subject number")
    bad = [f for f in formats if f not in FORMATS]
    if bad or not formats:
        raise ConfigError("formats", formats, f"a non-empty subset of {FORMATS}")
    if trials is not None and any(not isinstance(t, int) or t < 1 for t in trials):
        raise ConfigError("trials", trials, "positive trial numbers")
    if not timeout > 0:
        raise ConfigError("timeout", timeout, "seconds per request, > 0")
    dest = Path(dest)
    if dest.exists() and not dest.is_dir():
        raise ConfigError("out_dir", str(dest), "a folder (this is a file)")
    url = check_base_url(base_url).format(subject=subject)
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
    dest.mkdir(parents=True, exist_ok=True)
    results = []
    for name in names:
        results.append(_fetch_one(url + name, dest / name, timeout))
        if report is not None:
            report(results[-1])
    if any(r.status == "failed" for r in results):
        raise FetchError(results)
    return results


# ------------------------------------------------------------------ the trials a data set names
_TRIAL = re.compile(r"^(\d+)_(\d+)(\.amc)?$", re.IGNORECASE)
_MOVEMENTS_EXAMPLE = (
    "a mapping movement type -> CMU trial names, e.g. {walking: ['35_01', '35_02']}"
)


def cmu_trial(name: str) -> tuple[int, int]:
    """``"35_01"`` or ``"35_01.amc"`` -> (35, 1).

    Raises:
        ConfigError: not a CMU trial name ``<subject>_<trial>``.
    """
    m = _TRIAL.match(str(name).strip())
    if m is None:
        raise ConfigError("movements", name, "a CMU trial name <subject>_<trial>, e.g. 35_01")
    return int(m.group(1)), int(m.group(2))


def check_movements(movements: object) -> dict[str, list[str]]:
    """Check a ``movements`` option: {movement type: [trial file, ...]}, each list non-empty.

    Raises:
        ConfigError: not a mapping of names to non-empty lists of names, or a file listed twice.
    """
    if not isinstance(movements, dict) or not movements:
        raise ConfigError("movements", movements, _MOVEMENTS_EXAMPLE)
    seen: dict[str, str] = {}
    for label, files in movements.items():
        if not isinstance(files, list) or not files or not all(isinstance(f, str) for f in files):
            raise ConfigError(
                f"movements.{label}",
                files,
                'a non-empty list of trial names, quoted in YAML ("35_01": unquoted, YAML reads '
                "35_01 as the number 3501)",
            )
        for f in files:
            if f in seen:
                raise ConfigError(f"movements.{label}", f, f"a trial not already in {seen[f]!r}")
            seen[f] = str(label)
    return {str(k): list(v) for k, v in movements.items()}


def trials_by_subject(movements: dict[str, list[str]]) -> dict[int, list[int]]:
    """The CMU trials a ``movements`` option names, per subject: {35: [1, 2], 74: [3]}."""
    out: dict[int, set[int]] = {}
    for files in check_movements(movements).values():
        for f in files:
            subject, trial = cmu_trial(f)
            out.setdefault(subject, set()).add(trial)
    return {s: sorted(t) for s, t in sorted(out.items())}


def fetch_command(subject: int, trials: list[int], dest: str | Path) -> str:
    """The ``vaedmp data fetch-cmu`` command that downloads these trials into ``dest``."""
    return f"vaedmp data fetch-cmu {subject} {' '.join(map(str, trials))} --out-dir {dest}"


def fetch_movements(
    movements: dict[str, list[str]],
    dest: str | Path,
    base_url: str = CMU_BASE_URL,
    timeout: float = 30,
    report: Callable[[Fetched], None] | None = None,
) -> list[Fetched]:
    """Download the skeleton and trials of every subject a ``movements`` option names.

    Each subject's ``<subject>.asf`` and the named ``<subject>_<trial>.amc`` files go into
    ``dest`` (the folder the data source reads), verified as by :func:`fetch_cmu`.

    Raises:
        ConfigError: a bad ``movements`` option or ``base_url``.
        FetchError: some files failed, after every subject's files were tried.
    """
    check_base_url(base_url)
    results: list[Fetched] = []
    for subject, trials in trials_by_subject(movements).items():
        try:
            results += fetch_cmu(subject, trials, dest, base_url, timeout=timeout, report=report)
        except FetchError as exc:
            results += exc.results
    if any(r.status == "failed" for r in results):
        raise FetchError(results)
    return results
