"""``vaedmp report``: reports/index.md and one Markdown page per experiment.

Each page puts the paper's claim beside the measured result, then the figures and tables the
experiment wrote into ``<out>/<name>/``. ``build_report(from_existing=True)`` only rebuilds the
pages from the ``result.json`` files already there.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Sequence
from pathlib import Path

from vaedmp.errors import DataError, VaedmpError, file_in_the_way

REGENERATE = "vaedmp report --mode {mode} --out-dir {out}"
#: experiments that reuse another experiment's models in a report run:
#: {name: [(source experiment, its role, the role here)]}. The configs of each pair are the same
#: by construction (tests/test_experiments_parts.py checks it): the latent experiment's 2D and 3D
#: VAE-DMP are the learning experiment's seed-0 models, smoothness and postures analyse that 2D
#: model, the ablations compare against the learning experiment's VAE-DMP 5D and reuse its 2D
#: models and the latent experiment's VAE for the per-seed latent figures.
SHARED_RUNS: dict[str, list[tuple[str, str, str]]] = {
    "latent": [
        ("learning", "vae_dmp_2d_s0", "vae_dmp_2d"),
        ("learning", "vae_dmp_3d_s0", "vae_dmp_3d"),
    ],
    "smoothness": [("latent", "vae_dmp_2d", "vae_dmp_2d")],
    "obstacle": [("goal_changing", "vae_dmp_kuka", "vae_dmp_kuka")],
    "postures": [("latent", "vae_dmp_2d", "vae_dmp_2d")],
    "ablations": [
        ("learning", "vae_dmp_5d_s0", "vae_dmp_5d_s0"),
        ("learning", "vae_dmp_5d_s1", "vae_dmp_5d_s1"),
        ("learning", "vae_dmp_2d_s0", "vae_dmp_2d"),
        ("learning", "vae_dmp_2d_s1", "vae_dmp_2d_s1"),
        ("latent", "vae_2d", "vae_2d"),
    ],
}
MODE_TEXT = {
    "full": "full mode (the paper's network sizes, 2 CPU cores)",
    "reduced": "reduced mode (tiny sizes, 2 epochs: shows the pipeline, not the accuracy)",
}


def experiment_page(result, folder: Path) -> str:
    """The Markdown page of one experiment (links relative to the report folder)."""
    lines = [
        f"# {result.title}",
        "",
        f"Produced in **{MODE_TEXT.get(result.mode, result.mode)}** · wall time "
        f"{result.elapsed_s:.0f} s · regenerate: "
        f"`vaedmp experiment {result.name} --mode {result.mode}`",
        "",
        f"Convergence: {result.convergence_summary()}.",
        "",
        "| the paper | measured here |",
        "|---|---|",
        f"| {result.claim} | {result.measured} |",
        "",
    ]
    for title, table in result.tables.items():
        lines += [f"## {title}", "", table, ""]
    lines += ["## Figures", ""]
    for caption, name in result.figures.items():
        lines += [f"![{caption}]({folder.name}/{name})", "", f"*{caption}*", ""]
    if result.recordings:
        lines += ["## Rerun recordings", ""]
        for caption, name in result.recordings.items():
            lines += [f"- {caption}: `rerun {folder.as_posix()}/{name}`"]
        lines += [
            "",
            "(the `.rrd` files are written by the command above and logged to the experiment's "
            "MLflow run; they are not committed)",
            "",
        ]
    if result.notes:
        lines += ["## Notes", ""] + [f"- {n}" for n in result.notes] + [""]
    if result.runs:
        lines += ["## MLflow runs", "", "| role | run id |", "|---|---|"]
        lines += [f"| {k} | `{v}` |" for k, v in result.runs.items()]
        if result.mlflow_run_id:
            lines += [
                f"| experiment record (experiment-{result.name}) | `{result.mlflow_run_id}` |"
            ]
        lines.append("")
    return "\n".join(lines)


def _shared_runs(name: str, mode: str, out: Path, results: dict) -> dict[str, str]:
    """{role: run id} that experiment ``name`` reuses from earlier ones (:data:`SHARED_RUNS`).

    A source experiment not run in this call is read from an earlier report run in ``out``
    when that one was in the same mode.
    """
    from vaedmp.experiments.common import ExperimentResult

    runs: dict[str, str] = {}
    for source, source_role, role in SHARED_RUNS.get(name, []):
        if source not in results and (out / source / "result.json").is_file():
            earlier = ExperimentResult.load(out / source)  # from an earlier report run
            if earlier.mode == mode:
                results[source] = earlier
        if source in results and source_role in results[source].runs:
            runs[role] = results[source].runs[source_role]
    return runs


def _results(names: Sequence[str], out: Path, mode: str, from_existing: bool, tracking_uri):
    """{name: ExperimentResult}: run (or read back) the experiments ``names``.

    Each experiment run is a step of a :class:`vaedmp.progress.Progress` (``report k/n``).
    """
    from vaedmp.experiments import run_experiment
    from vaedmp.experiments.common import ExperimentResult
    from vaedmp.progress import Progress

    results = {}
    progress = Progress(len(names), "report")  # steps only for experiments run here
    for name in names:
        if from_existing:
            if not (out / name / "result.json").is_file():
                raise VaedmpError(
                    f"no result of experiment {name!r} in {out}/{name}/ (run "
                    f"`vaedmp experiment {name}` first or drop --from-existing)"
                )
            results[name] = ExperimentResult.load(out / name)
            continue
        runs = _shared_runs(name, mode, out, results)
        results[name] = run_experiment(
            name, mode=mode, runs=runs or None, out_dir=out, tracking_uri=tracking_uri
        )
        if runs:
            shared = ", ".join(f"{role} (run {rid})" for role, rid in runs.items())
            results[name].notes.append(
                f"Reuses models trained by earlier experiments of this report: {shared}; "
                "their training time is counted there."
            )
            results[name].save(out / name)
        progress.step(f"experiment {name} done ({results[name].elapsed_s:.0f} s)")
    return results


def _index(results: dict, out_dir, mode: str, names: Sequence[str], elapsed: float | None) -> str:
    """The text of index.md; ``elapsed``: the wall time of this call (None: pages only)."""
    from vaedmp.experiments import EXPERIMENTS

    modes = sorted({r.mode for r in results.values()})
    shown_mode = modes[0] if len(modes) == 1 else mode
    lines = [
        "# VAE-DMP: the paper's experiments, rerun, with a verdict on each claim",
        "",
        "Regenerate this report (every experiment, figures, tables, pages) with:",
        "",
        "```",
        REGENERATE.format(mode=shown_mode, out=out_dir),
        "```",
        "",
        f"Mode: **{', '.join(modes)}** · generated {time.strftime('%Y-%m-%d %H:%M')} on "
        f"{platform.machine()} with Python {platform.python_version()} from the embedded data "
        "(DeepMimic clips in pybullet_data; the KUKA KR5 set by IK).",
        "",
        "| experiment | paper | the paper says | measured here | mode | wall time |",
        "|---|---|---|---|---|---|",
    ]
    for name, (_, figs) in EXPERIMENTS.items():
        if name in results:
            r = results[name]
            lines.append(
                f"| [{r.title}]({name}.md) | {figs} | {r.claim} | {r.measured} | {r.mode} | "
                f"{r.elapsed_s:.0f} s |"
            )
    total = sum(r.elapsed_s for r in results.values())
    lines += [
        "",
        f"Sum of the experiments' wall times: {total:.0f} s ({total / 60:.1f} min)"
        + (
            ""
            if elapsed is None
            else f"; the last `vaedmp report` call ({', '.join(names)}) took {elapsed:.0f} s"
        )
        + f" on {os.cpu_count()} CPU core(s), torch with one thread per training run.",
        "Each experiment's own command (`vaedmp experiment NAME --mode MODE`) is on its page; "
        "its Rerun recordings open with the `rerun` command listed there.",
        "",
        "Reduced mode trains for a few epochs at small sizes (for tests); its numbers "
        "show the pipeline, not the paper's accuracy. Full mode uses the paper's sizes.",
        "",
    ]
    return "\n".join(lines)


def check_out_dir(out: Path) -> Path:
    """``out`` where the report can write its folder: not a file, no file above it.

    Checked before any experiment runs: the experiments would otherwise train first and fail
    with a traceback on ``mkdir``, and ``--from-existing`` would only say that no result is there.

    Raises:
        DataError: naming the folder and the file in its way.
    """
    blocking = file_in_the_way(out)
    if blocking is not None:
        where = "it is" if blocking == out else f"{blocking} is"
        raise DataError(f"the report folder cannot be written: {where} a file, not a folder", out)
    return out


def build_report(
    out_dir: str | Path = "reports",
    mode: str = "full",
    *,
    from_existing: bool = False,
    only: Sequence[str] | None = None,
    tracking_uri: str | None = None,
) -> Path:
    """Run the experiments (or reuse their results) and write the pages; returns index.md."""
    from vaedmp.experiments import EXPERIMENTS
    from vaedmp.experiments.common import ExperimentResult, check_mode

    check_mode(mode)
    t0 = time.perf_counter()
    out = check_out_dir(Path(out_dir))
    names = list(only or EXPERIMENTS)
    results = _results(names, out, mode, from_existing, tracking_uri)
    # pages for every result present (also ones run earlier, when --only narrows the run)
    for name in EXPERIMENTS:
        if name not in results and (out / name / "result.json").is_file():
            results[name] = ExperimentResult.load(out / name)
    for name, res in results.items():
        (out / f"{name}.md").write_text(experiment_page(res, out / name))
    elapsed = None if from_existing else time.perf_counter() - t0
    index = out / "index.md"
    out.mkdir(parents=True, exist_ok=True)
    index.write_text(_index(results, out_dir, mode, names, elapsed))
    return index
