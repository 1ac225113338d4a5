"""On-disk cache of converted demonstrations, keyed by the source and its options.

A cache entry is one ``Demonstrations.save`` ``.npz`` file named by the sha256 of a JSON key
document: the source (a built-in name, or each file's resolved path with its size and either a
content hash (files up to ``CONTENT_HASH_LIMIT`` bytes) or its modification time), the options,
``n_steps``, :data:`CACHE_FORMAT_VERSION` and a hash of the reader code that converts the source
(so editing a reader invalidates its entries). Entries are written atomically (temp file + rename):
a reader sees no file or a whole one. A file that cannot be read back, or whose stored key differs,
is deleted and rebuilt, never trusted.

The cache folder is ``cache_dir``, else ``$VAEDMP_CACHE_DIR``, else ``~/.cache/vaedmp``.
"""

from __future__ import annotations

import hashlib
import json
import os
import warnings
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

from vaedmp.data.demos import Demonstrations, atomic_write_bytes
from vaedmp.errors import DataError

#: bump when the stored layout or the meaning of a key changes
CACHE_FORMAT_VERSION = 1
#: files up to this size are identified by their content hash, larger ones by size + mtime
CONTENT_HASH_LIMIT = 16 * 1024 * 1024


def default_cache_dir() -> Path:
    """``$VAEDMP_CACHE_DIR`` if set, else ``~/.cache/vaedmp``."""
    env = os.environ.get("VAEDMP_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "vaedmp"


def file_fingerprint(path: str | Path) -> dict[str, Any]:
    """What identifies a file's version: resolved path, size and content hash (or mtime)."""
    path = Path(path).resolve()
    st = path.stat()
    info: dict[str, Any] = {"path": str(path), "size": st.st_size}
    if st.st_size <= CONTENT_HASH_LIMIT:
        info["sha256"] = hashlib.sha256(path.read_bytes()).hexdigest()
    else:
        info["mtime_ns"] = st.st_mtime_ns
    return info


def code_fingerprint(modules: Iterable[str]) -> str:
    """sha256 of the source files of the named modules (the reader code behind an entry)."""
    import importlib.util

    h = hashlib.sha256()
    for name in sorted(modules):
        spec = importlib.util.find_spec(name)
        origin = getattr(spec, "origin", None) if spec is not None else None
        h.update(name.encode())
        if origin and os.path.isfile(origin):
            h.update(Path(origin).read_bytes())
    return h.hexdigest()


def cache_key(document: dict[str, Any]) -> str:
    """sha256 hex of the canonical JSON of ``document`` plus the cache format version."""
    doc = {"cache_format": CACHE_FORMAT_VERSION, **document}
    text = json.dumps(doc, sort_keys=True, default=repr, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


class DemoCache:
    """A folder of cached :class:`Demonstrations`, one ``<key>.npz`` file an entry."""

    def __init__(self, cache_dir: str | Path | None = None):
        self.dir = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()

    def path(self, key: str) -> Path:
        """The file of the entry ``key``."""
        return self.dir / f"demos-{key}.npz"

    def get(self, key: str) -> Demonstrations | None:
        """The entry for ``key``, or None; a corrupt or mismatched entry is deleted."""
        path = self.path(key)
        if not path.is_file():
            return None
        try:
            demos = Demonstrations.load(path)
        except DataError:
            path.unlink(missing_ok=True)
            return None
        if demos.meta.get("cache_key") != key:
            path.unlink(missing_ok=True)
            return None
        return demos

    def put(self, key: str, demos: Demonstrations) -> Path:
        """Store ``demos`` under ``key`` atomically; returns the file."""
        self.dir.mkdir(parents=True, exist_ok=True)
        path = self.path(key)
        atomic_write_bytes(path, demos.to_npz_bytes())
        return path


def cached(
    key: str,
    build: Callable[[], Demonstrations],
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
) -> Demonstrations:
    """``build()``'s result, from the cache when ``use_cache`` and an entry for ``key`` exists.

    The built data set gets ``meta["cache_key"] = key`` before it is stored, so a cached copy
    and a fresh build are the same object in content.
    """
    store = DemoCache(cache_dir)
    if use_cache:
        hit = store.get(key)
        if hit is not None:
            return hit
    demos = build()
    demos.meta = {**demos.meta, "cache_key": key}
    if use_cache:
        try:
            store.put(key, demos)
        except OSError as exc:  # an unwritable cache folder costs speed, not correctness
            warnings.warn(f"vaedmp: cannot write the data cache {store.dir}: {exc}", stacklevel=2)
    return demos
