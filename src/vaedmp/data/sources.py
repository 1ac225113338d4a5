"""One entry point for every data source: ``load_demonstrations("deepmimic" | "kuka" | path)``.

A source is a built-in name or a file path; the reader is picked by name or extension:

========================  ==========================================================
``deepmimic``             DeepMimic humanoid clips shipped in ``pybullet_data``
``kuka``                  the KUKA KR5 goal-changing set (IK along straight lines)
``.bvh``                  a BVH motion capture file (hierarchy from the file)
``.amc``                  a CMU AMC motion file; its ``.asf`` skeleton lies beside it
``.asf,.amc``             an ASF skeleton and AMC motions, comma-separated
``.npz .npy .mat .csv``   the user's own arrays (:mod:`vaedmp.data.arrays`)
a folder                  every ``.bvh`` / ``.amc`` file in it (one demonstration each)
``a.bvh,b.bvh``           several motion capture files, comma-separated
========================  ==========================================================

A folder source with the option ``movements`` (e.g. ``{walking: ["35_01", "35_02"], kicking:
["74_03"]}``) reads exactly the named trial files of the folder (``.amc`` when no extension is
given), each labelled with its movement type; ``classes`` then keeps some movement types only
(as for DeepMimic). A named file that is missing is an error naming it and the
``vaedmp data fetch-cmu`` command that downloads it (see ``configs/cmu_paper.yaml``).

The converted :class:`Demonstrations` are cached on disk (:mod:`vaedmp.data.cache`), keyed by
the source (file paths with size and content hash), ``n_steps`` and the options.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from vaedmp.data.demos import Demonstrations
from vaedmp.errors import ConfigError, DataError

#: built-in data sets: name -> one-line description
BUILTIN_SOURCES: dict[str, str] = {
    "deepmimic": "DeepMimic humanoid clips from pybullet_data (walk, run, kick, punch, ...), "
    "28 joint angles (exponential maps + hinge angles), body centre fixed",
    "kuka": "KUKA KR5 goal-changing set: tool along straight lines p0 -> p1..p5 at z = 0.3 m, "
    "6 joint angles by seeded IK, with the test goals p6, p7",
}
#: accepted file types: extension -> one-line description
FILE_TYPES: dict[str, str] = {
    ".bvh": "BVH motion capture (hierarchy and channels from the file)",
    ".amc": "CMU AMC motion (its .asf skeleton beside it, or given as 'skel.asf,motion.amc')",
    ".asf": "CMU ASF skeleton, together with .amc motions ('skel.asf,motion.amc')",
    ".npz": "numpy archive: 'values' (N, T, D), optional labels, joint_names, dt, joint_limits",
    ".npy": "numpy array (N, T, D) or (T, D)",
    ".mat": "MATLAB file: the same keys as .npz",
    ".csv": "one row a step: header of joint names, optional demo / label / time columns",
}
MOCAP_EXTENSIONS = (".bvh", ".amc", ".asf")
ARRAY_EXTENSIONS = (".npz", ".npy", ".mat", ".csv")


@dataclass(frozen=True)
class SourceInfo:
    """One line of ``vaedmp data list``: a built-in name or a file type."""

    name: str
    kind: str  # "builtin" or "file"
    description: str


def list_sources() -> list[SourceInfo]:
    """The built-in data sets and the accepted file types."""
    return [SourceInfo(k, "builtin", v) for k, v in BUILTIN_SOURCES.items()] + [
        SourceInfo(k, "file", v) for k, v in FILE_TYPES.items()
    ]


@dataclass(frozen=True)
class ResolvedSource:
    """What a source string names: the reader (``kind``) and the files, if any."""

    kind: str  # "deepmimic" | "kuka" | "mocap" | "arrays"
    paths: tuple[Path, ...] = ()
    folder: Path | None = None  # set when the source was one folder

    @property
    def name(self) -> str:
        """A short name for output folders: the built-in name, file stem or folder name."""
        if self.folder is not None:
            return self.folder.name
        if not self.paths:
            return self.kind
        if len(self.paths) == 1:
            return self.paths[0].stem
        return f"{self.paths[0].stem}+{len(self.paths) - 1}"


def _unknown(source: str) -> DataError:
    return DataError(
        f"unknown data source {source!r}; expected a built-in name ({', '.join(BUILTIN_SOURCES)}) "
        f"or a file path ending in one of {', '.join(FILE_TYPES)} (or a folder of .bvh/.amc files)"
    )


def resolve_source(source: str | Path | list[str | Path]) -> ResolvedSource:
    """Which reader and which files a source names; checks that the files exist.

    Raises:
        DataError: an unknown name or extension, a missing file, an empty folder, or a list mixing
            motion capture and array files.
    """
    if isinstance(source, (list, tuple)):
        parts = [str(p) for p in source]
    else:
        text = str(source).strip()
        if text in BUILTIN_SOURCES:
            return ResolvedSource(text)
        parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise _unknown(str(source))
    paths: list[Path] = []
    for part in parts:
        p = Path(part).expanduser()
        if p.is_dir():
            found = sorted(f.resolve() for f in p.iterdir() if f.suffix.lower() in (".bvh", ".amc"))
            if not found:
                raise DataError("folder holds no .bvh or .amc files", p)
            asf = sorted(f.resolve() for f in p.iterdir() if f.suffix.lower() == ".asf")
            paths.extend(asf + found if any(f.suffix.lower() == ".amc" for f in found) else found)
            continue
        ext = p.suffix.lower()
        if ext not in FILE_TYPES:
            if not p.exists() and len(parts) == 1 and "/" not in part and "." not in part:
                raise _unknown(part)
            raise DataError(
                f"unknown file type {p.suffix or '(no extension)'!r}; expected one of "
                f"{', '.join(FILE_TYPES)} or a built-in name ({', '.join(BUILTIN_SOURCES)})",
                p,
            )
        if not p.is_file():
            raise DataError("no such file", p)
        paths.append(p.resolve())
    exts = {p.suffix.lower() for p in paths}
    if exts <= set(ARRAY_EXTENSIONS):
        if len(paths) != 1:
            raise DataError(
                f"array files are read one at a time, got {len(paths)}: "
                + ", ".join(str(p) for p in paths)
            )
        return ResolvedSource("arrays", tuple(paths))
    if exts <= set(MOCAP_EXTENSIONS):
        if exts == {".asf"}:
            raise DataError("an .asf skeleton needs .amc motions ('skel.asf,motion.amc')", paths[0])
        single = Path(parts[0]).expanduser()
        folder = single.resolve() if len(parts) == 1 and single.is_dir() else None
        return ResolvedSource("mocap", tuple(paths), folder)
    raise DataError(
        "a source list mixes motion capture and array files: " + ", ".join(str(p) for p in paths)
    )


def _reader(kind: str) -> tuple[Callable[..., Demonstrations], tuple[str, ...]]:
    """The loader function of a source kind and the modules whose code defines its output."""
    if kind == "deepmimic":
        from vaedmp.data.deepmimic import load_deepmimic

        return load_deepmimic, ("vaedmp.data.deepmimic", "vaedmp.data.resample")
    if kind == "kuka":
        from vaedmp.data.kuka import load_kuka

        return load_kuka, ("vaedmp.data.kuka",)
    if kind == "mocap":
        from vaedmp.data.mocap import load_mocap

        return load_mocap, (
            "vaedmp.data.mocap",
            "vaedmp.data.bvh",
            "vaedmp.data.asf_amc",
            "vaedmp.data.resample",
        )
    from vaedmp.data.arrays import load_arrays

    return load_arrays, ("vaedmp.data.arrays", "vaedmp.data.resample")


def _check_options(kind: str, loader: Callable[..., Any], options: dict[str, Any]) -> None:
    params = inspect.signature(loader).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    accepted = [
        n
        for n, p in params.items()
        if n not in ("n_steps", "path", "paths")
        and p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    ]
    for key, value in options.items():
        if key not in accepted:
            raise ConfigError(key, value, f"an option of the {kind} source: one of {accepted}")


def _trial_of(path: Path) -> tuple[int, int] | None:
    """(subject, trial) of a CMU file name ``35_01.amc``; None for another name."""
    from vaedmp.data.fetch import cmu_trial

    try:
        return cmu_trial(path.name)
    except ConfigError:
        return None


def _missing(path: Path, subject: int | None, folder: Path, files: list[Path]) -> DataError:
    """The error for a file of a ``movements`` option (or its skeleton) that is not there.

    Names the file and the ``fetch-cmu`` command that downloads the subject's missing trials
    (all its named trials when the skeleton is missing).
    """
    from vaedmp.data.fetch import fetch_command

    what = "no such file (named by the movements option)"
    if subject is None:
        return DataError(what, path)
    asf = path.suffix.lower() == ".asf"
    trials = sorted(
        {
            st[1]
            for f in files
            if (st := _trial_of(f)) is not None and st[0] == subject and (asf or not f.is_file())
        }
    )
    return DataError(
        f"{what}; fetch it with: {fetch_command(subject, trials, folder)} "
        "(or every file of a config: vaedmp data fetch-cmu --config CONFIG)",
        path,
    )


def _trial_file(folder: Path, name: str) -> Path:
    """The file of a ``movements`` entry.

    ``name`` (``.amc`` when it has no extension) as given if it exists, else CMU's zero-padded
    name, as ``fetch-cmu`` writes it (``35_1`` -> ``35_01.amc``).
    """
    given = folder / (name if Path(name).suffix else name + ".amc")
    trial = _trial_of(given)
    if given.is_file() or trial is None:
        return given
    return given.with_name(f"{trial[0]:02d}_{trial[1]:02d}{given.suffix}")


def movement_files(
    source: str | Path, movements: Any, classes: Any = None
) -> tuple[ResolvedSource, list[str]]:
    """The trial files of a folder source that ``movements`` names, and their labels.

    Args:
        source: the folder (e.g. ``data/cmu``).
        movements: {movement type: [trial name or file name, ...]}; a name without an
            extension is an ``.amc`` file; an ``.amc`` file needs its subject's ``.asf`` beside it.
        classes: None, or the movement types to keep (a subset of ``movements``).

    Returns:
        The resolved source (the files in the order given) and one label per file.

    Raises:
        ConfigError: a bad ``movements`` or ``classes`` option, or a source that is not one folder.
        DataError: a named file or its skeleton is missing (with the fetch command).
    """
    from vaedmp.data.fetch import check_movements

    moves = check_movements(movements)
    if classes is not None:
        if isinstance(classes, str) or not all(c in moves for c in classes):
            raise ConfigError("classes", classes, f"a list of movement types among {list(moves)}")
        moves = {c: moves[c] for c in classes}
    if isinstance(source, (list, tuple)) or "," in str(source) or Path(source).suffix:
        raise ConfigError("source", source, "one folder when the movements option is given")
    folder = Path(source).expanduser()
    files = [_trial_file(folder, f) for fs in moves.values() for f in fs]
    labels = [c for c, fs in moves.items() for _ in fs]
    for f in files:
        trial = _trial_of(f)
        subject = None if trial is None else trial[0]
        if not f.is_file():
            raise _missing(f, subject, folder, files)
        skel = f.with_name(f.stem.split("_")[0] + ".asf")
        if f.suffix.lower() == ".amc" and not (f.with_suffix(".asf").is_file() or skel.is_file()):
            raise _missing(skel, subject, folder, files)
    paths = tuple(f.resolve() for f in files)
    return ResolvedSource("mocap", paths, folder.resolve()), labels


def _lone_skeleton(resolved: ResolvedSource) -> Path | None:
    """The one ``.asf`` that a source's ``.amc`` files share, or None (each finds its own).

    A listed skeleton (``skel.asf,motion.amc``) is shared. In a folder, its only ``.asf`` is
    shared unless it is a CMU subject's (``35.asf``): that one belongs to trials ``35_*`` alone.
    """
    skeletons = [p for p in resolved.paths if p.suffix.lower() == ".asf"]
    if len(skeletons) != 1 or (resolved.folder is not None and skeletons[0].stem.isdigit()):
        return None
    return skeletons[0]


def _files_read(
    resolved: ResolvedSource, options: dict[str, Any], lone_asf: Path | None
) -> list[Path]:
    """Every file that loading reads, so that the cache sees a change to any of them.

    The source's files, the skeleton each ``.amc`` finds beside it and the files an option
    names (``asf=``, DeepMimic ``clips=`` given as paths).
    """
    from vaedmp.data.mocap import skeleton_of

    files = list(resolved.paths)
    if resolved.kind == "mocap" and lone_asf is None and "asf" not in options:
        files += [
            skel
            for p in resolved.paths
            if p.suffix.lower() == ".amc" and (skel := skeleton_of(p)) is not None
        ]
    for value in options.values():
        for item in value if isinstance(value, (list, tuple)) else [value]:
            if isinstance(item, (str, Path)) and Path(item).expanduser().is_file():
                files.append(Path(item).expanduser())
    return list(dict.fromkeys(f.resolve() for f in files))


def load_demonstrations(
    source: str | Path | list[str | Path],
    *,
    n_steps: int | None = None,
    cache_dir: str | Path | None = None,
    use_cache: bool = True,
    **options: Any,
) -> Demonstrations:
    """Load a data set by built-in name or file path, converted to (N, T, D) joint angles.

    Args:
        source: ``"deepmimic"``, ``"kuka"``, a file path (see the module table), a folder of
            ``.bvh``/``.amc`` files, a comma-separated list of motion capture files, or a list.
        n_steps: T steps per demonstration (resampled), or None for the reader's default (70 for
            motion capture, 76 for the KR5, the file's own length for arrays).
        cache_dir: the cache folder (default ``$VAEDMP_CACHE_DIR`` or ``~/.cache/vaedmp``).
        use_cache: read and write the on-disk cache.
        **options: passed to the reader (``load_deepmimic``, ``load_kuka``, ``load_mocap``,
            ``load_arrays``); an option the reader does not take raises ConfigError.

    Returns:
        Demonstrations (values in radians), with ``meta["source"]`` and ``meta["cache_key"]``.
    """
    from vaedmp.data.cache import cache_key, cached, code_fingerprint, file_fingerprint

    key_options = dict(options)
    if "movements" in options:
        if "labels" in options:
            raise ConfigError(
                "labels", options["labels"], "no labels with movements (its keys are)"
            )
        resolved, labels = movement_files(
            source, options.pop("movements"), options.pop("classes", None)
        )
        options["labels"] = labels
    else:
        resolved = resolve_source(source)
    loader, modules = _reader(resolved.kind)
    _check_options(resolved.kind, loader, options)
    if n_steps is not None and (int(n_steps) != n_steps or n_steps < 2):
        raise ConfigError("n_steps", n_steps, "an integer >= 2")

    lone_asf = _lone_skeleton(resolved) if "asf" not in options else None
    key = cache_key(
        {
            "source": resolved.kind,
            "files": [file_fingerprint(p) for p in _files_read(resolved, options, lone_asf)],
            "n_steps": n_steps,
            "options": key_options,
            "code": code_fingerprint(modules),
        }
    )

    def build() -> Demonstrations:
        kwargs = dict(options)
        if n_steps is not None:
            kwargs["n_steps"] = int(n_steps)
        if resolved.kind == "arrays":
            demos = loader(resolved.paths[0], **kwargs)
        elif resolved.kind == "mocap":
            motions = [str(p) for p in resolved.paths if p.suffix.lower() != ".asf"]
            if lone_asf is not None:
                kwargs["asf"] = str(lone_asf)  # else each .amc finds its .asf beside it
            demos = loader(motions, **kwargs)
        else:
            demos = loader(**kwargs)
        demos.meta = {
            **demos.meta,
            "source": {
                "kind": resolved.kind,
                "paths": [str(p) for p in resolved.paths],
                "n_steps": n_steps,
                "options": {k: repr(v) for k, v in key_options.items()},
            },
        }
        return demos

    return cached(key, build, cache_dir=cache_dir, use_cache=use_cache)
