"""``vaedmp data list | show | fetch-cmu``: look at the data sources.

The readers, numpy and matplotlib are imported inside the command functions so that
``vaedmp data --help`` answers fast.
"""

from __future__ import annotations

import argparse

from vaedmp.cli.flags import add_deprecated, add_out_dir

#: the default folder of `fetch-cmu` (configs/cmu_paper.yaml reads it)
CMU_DIR = "data/cmu"


def register(subparsers: argparse._SubParsersAction) -> None:
    """Add the ``data`` command group to the ``vaedmp`` parser."""
    data = subparsers.add_parser(
        "data",
        help="list, inspect and fetch demonstration data",
        description="List the data sources, show a data set (summary and figures), fetch CMU files.",
    )
    sub = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND")

    p = sub.add_parser("list", help="the built-in sources, accepted file types and DeepMimic clips")
    p.set_defaults(func=cmd_list)

    p = sub.add_parser(
        "show",
        help="print a data set's summary and plot its trajectories and poses",
        description="Load SOURCE (a built-in name or a file path), print its summary, write "
        "trajectories.png and poses.png.",
    )
    p.add_argument("source", metavar="SOURCE", help="'deepmimic', 'kuka' or a file path")
    p.add_argument("--n-steps", type=int, default=None, help="resample to N steps")
    add_out_dir(p, None, "folder of the PNGs (default ./outputs/data/<name>/)", old=("--out",))
    p.add_argument(
        "-s",
        "--set",
        dest="options",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="set a reader option (value parsed as JSON if it can be, e.g. windows=2, "
        "clips='[\"humanoid3d_walk\"]'); repeatable",
    )
    add_deprecated(p, "--option", "-o", new="--set", dest="options", append=True)
    p.add_argument("--demo", type=int, default=0, help="demonstration index for the pose strip")
    p.add_argument("--no-cache", action="store_true", help="do not read or write the data cache")
    p.add_argument(
        "--cache-dir",
        default=None,
        help="cache folder (default $VAEDMP_CACHE_DIR, else ~/.cache/vaedmp)",
    )
    p.set_defaults(func=cmd_show)

    p = sub.add_parser(
        "fetch-cmu",
        help="download CMU motion capture files (needs internet)",
        description="Download a CMU subject's ASF skeleton and AMC trials into --out-dir, or "
        "(--config) exactly the trials a run config's data.options.movements names, into its "
        "data.source folder: 'vaedmp data fetch-cmu --config configs/cmu_paper.yaml'.",
    )
    p.add_argument(
        "subject", type=int, nargs="?", metavar="SUBJECT", help="CMU subject number, e.g. 35"
    )
    p.add_argument(
        "trials",
        type=int,
        nargs="*",
        metavar="TRIAL",
        help="trial numbers, e.g. 1 2 (default: all)",
    )
    p.add_argument(
        "-c",
        "--config",
        action="append",
        default=[],
        metavar="FILE",
        help="a run config (e.g. configs/cmu_paper.yaml): fetch the subjects' skeletons and the "
        "trials its data.options.movements names into its data.source folder; repeatable",
    )
    add_out_dir(
        p,
        CMU_DIR,
        "folder the files go to (default data/cmu; with --config its data.source)",
        old=("--dest",),
    )
    p.add_argument(
        "--base-url",
        default=None,
        help="subject folder URL pattern with {subject}, e.g. 'http://host/subjects/{subject:02d}/' "
        "(default CMU's server)",
    )
    p.add_argument("--timeout", type=float, default=30.0, help="seconds per request")
    p.set_defaults(func=cmd_fetch)

    data.set_defaults(func=lambda args: _help(data))


def _help(parser: argparse.ArgumentParser) -> int:
    parser.print_help()
    return 0


def parse_options(items: list[str]) -> dict:
    """``["key=value", ...]`` -> dict; a value is JSON when it parses as JSON, else a string."""
    import json

    from vaedmp.errors import ConfigError

    out: dict = {}
    for item in items:
        key, sep, value = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key.isidentifier():
            raise ConfigError("--set", item, "KEY=VALUE with KEY a name")
        try:
            out[key] = json.loads(value)
        except ValueError:
            out[key] = value
    return out


def cmd_list(args: argparse.Namespace) -> int:
    """Print the built-in sources, the accepted file types and the DeepMimic clips."""
    from vaedmp.data.sources import list_sources

    sources = list_sources()
    print("built-in sources:")
    for s in sources:
        if s.kind == "builtin":
            print(f"  {s.name:<12} {s.description}")
    print("file types (a path, a folder of .bvh/.amc files, or paths separated by commas):")
    for s in sources:
        if s.kind == "file":
            print(f"  {s.name:<12} {s.description}")
    from vaedmp.data.deepmimic import list_clips

    clips = list_clips()
    print("DeepMimic clips (source 'deepmimic', option clips=[...]):")
    print(f"  {'clip':<32}{'frames':>7}{'dt s':>10}  {'loop':<6}class")
    for c in clips:
        loop = c.loop if isinstance(c.loop, str) else ("wrap" if c.loop else "none")
        print(f"  {c.name:<32}{c.frames:>7}{c.dt:>10.4f}  {loop:<6}{c.movement or '-'}")
    return 0


def _out_name(name: str) -> str:
    import re

    stem = name.rsplit("/", 1)[-1]
    for ext in (".npz", ".npy", ".mat", ".csv", ".bvh", ".amc", ".asf"):
        if stem.lower().endswith(ext):
            stem = stem[: -len(ext)]
    return re.sub(r"[^A-Za-z0-9_.+-]+", "_", stem) or "data"


def cmd_show(args: argparse.Namespace) -> int:
    """Print a data set's summary and write its trajectory and pose figures."""
    from pathlib import Path

    from vaedmp.data.sources import load_demonstrations, resolve_source
    from vaedmp.errors import ConfigError

    options = parse_options(args.options)
    demos = load_demonstrations(
        args.source,
        n_steps=args.n_steps,
        cache_dir=args.cache_dir,
        use_cache=not args.no_cache,
        **options,
    )
    if not 0 <= args.demo < demos.n_demos:
        raise ConfigError("--demo", args.demo, f"an index in [0, {demos.n_demos - 1}]")
    print(demos.summary())
    out = (
        Path(args.out_dir)
        if args.out_dir
        else Path("outputs") / "data" / _out_name(resolve_source(args.source).name)
    )
    from vaedmp.viz.data_plots import plot_poses, plot_trajectories

    written = [plot_trajectories(demos, out / "trajectories.png")]
    if demos.pose is not None:
        written.append(plot_poses(demos, out / "poses.png", demo=args.demo))
    else:
        print("poses      (no pose spec for this source: no pose strip)")
    for path in written:
        print(f"wrote {path}")
    return 0


def cmd_fetch(args: argparse.Namespace) -> int:
    """Download a CMU subject's skeleton and trials, each verified; print what became of each.

    Each file gets one line, ``wrote``, ``skipped`` or ``failed``, as soon as it is done; a
    failure ends the command with one error line and exit code 2 after every file was tried.
    """
    from vaedmp.data.fetch import check_base_url, fetch_cmu
    from vaedmp.errors import ConfigError

    kwargs = {"timeout": args.timeout, "report": lambda r: print(r.line, flush=True)}
    if args.base_url is not None:
        kwargs["base_url"] = check_base_url(args.base_url, key="--base-url")
    if args.config:
        if args.subject is not None or args.out_dir != CMU_DIR:
            raise ConfigError(
                "--config",
                args.config,
                "no SUBJECT, TRIAL or --out-dir with it (the config names the trials and the folder)",
            )
        for path in args.config:
            _fetch_config(path, kwargs)
        return 0
    if args.subject is None:
        raise ConfigError("SUBJECT", None, "a CMU subject number (e.g. 35), or --config FILE")
    fetch_cmu(args.subject, list(args.trials) or None, args.out_dir, **kwargs)
    return 0


def _fetch_config(path: str, kwargs: dict) -> None:
    """Fetch the trials that the run config at ``path`` names into its data.source folder."""
    from pathlib import Path

    from vaedmp.data.fetch import fetch_movements
    from vaedmp.errors import ConfigError
    from vaedmp.train.config import load_config

    data = load_config(path, check_model_keys=False).data
    movements = data.options.get("movements")
    if movements is None:
        raise ConfigError(
            "data.options.movements",
            None,
            f"the trials to fetch in {path}, e.g. {{walking: ['35_01', '35_02']}} "
            "(see configs/cmu_paper.yaml)",
        )
    if "," in data.source or Path(data.source).suffix:
        raise ConfigError("data.source", data.source, f"the folder the trials go to, in {path}")
    fetch_movements(movements, data.source, **kwargs)
