"""One flag vocabulary: -o/--output a file, --out-dir a folder, help on every option.

The whole parser tree of ``vaedmp`` is walked from :func:`vaedmp.cli.build_parser`, the forms of
``vaedmp sweep`` included.
"""

from __future__ import annotations

import argparse
import subprocess
import sys

import pytest

from vaedmp.cli import build_parser, main
from vaedmp.cli.flags import DeprecatedAlias

#: the commands that write a folder and those that write one file
OUT_DIR_COMMANDS = {
    "data show",
    "data fetch-cmu",
    "fit",
    "quickstart",
    "experiment",
    "report",
    "sweep run",
}
OUTPUT_COMMANDS = {"predict", "generate", "record"}
OLD_SPELLINGS = {"--out", "--dest", "--option"}


def _walk(parser: argparse.ArgumentParser, path: tuple[str, ...] = ()):
    """(command path, parser) for every parser under ``parser``, the sweep forms included."""
    yield " ".join(path), parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _walk(sub, (*path, name))
    for name, sub in parser._defaults.get("_forms", {}).items():
        yield from _walk(sub, (*path, name))


def _visible_options(parser: argparse.ArgumentParser) -> set[str]:
    return {s for a in parser._actions if a.help is not argparse.SUPPRESS for s in a.option_strings}


def test_every_option_has_help_and_only_deprecated_aliases_are_hidden() -> None:
    parsers = dict(_walk(build_parser()))
    assert {"data show", "fit", "sweep", "sweep run", "sweep status", "sweep dashboard"} <= set(
        parsers
    )
    missing, hidden = [], []
    for path, parser in parsers.items():
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            name = f"{path} {'/'.join(action.option_strings) or action.dest}"
            if isinstance(action, argparse._SubParsersAction):
                missing += [f"{path} {c.dest}" for c in action._choices_actions if not c.help]
            elif action.help is argparse.SUPPRESS:
                if not isinstance(action, DeprecatedAlias):
                    hidden.append(name)
            elif not (isinstance(action.help, str) and action.help.strip()):
                missing.append(name)
    assert missing == [], f"options without help: {missing}"
    assert hidden == [], f"hidden options that are not deprecated aliases: {hidden}"


def test_one_output_vocabulary_on_every_command() -> None:
    parsers = dict(_walk(build_parser()))
    for path, parser in parsers.items():
        visible = _visible_options(parser)
        assert not visible & OLD_SPELLINGS, (path, visible & OLD_SPELLINGS)
        if "-o" in visible:  # -o is always --output, a file
            action = parser._option_string_actions["-o"]
            assert action.option_strings == ["-o", "--output"], path
    for path in OUT_DIR_COMMANDS:
        assert "--out-dir" in _visible_options(parsers[path]), path
    for path in OUTPUT_COMMANDS:
        assert {"-o", "--output"} <= _visible_options(parsers[path]), path


@pytest.mark.parametrize(
    "argv, dest, value",
    [
        (["data", "fetch-cmu", "7", "--dest", "d"], "out_dir", "d"),
        (["experiment", "latent", "--out", "d"], "out_dir", "d"),
        (["report", "--out", "d"], "out_dir", "d"),
        (["quickstart", "--out", "d"], "out_dir", "d"),
        (["data", "show", "kuka", "-o", "a=1", "--option", "b=2"], "options", ["a=1", "b=2"]),
    ],
)
def test_old_spellings_parse_to_the_new_dest(capsys, argv, dest, value) -> None:
    args = build_parser().parse_args(argv)
    assert getattr(args, dest) == value
    err = capsys.readouterr().err.splitlines()
    assert err and all("is deprecated" in line and "use --" in line for line in err)


@pytest.mark.parametrize("command", sorted(OUT_DIR_COMMANDS))
@pytest.mark.parametrize("below", [False, True], ids=["a-file", "below-a-file"])
def test_out_dir_naming_a_file_is_one_line_before_any_work(tmp_path, capsys, command, below):
    afile = tmp_path / "results.csv"
    afile.write_text("kept")
    out = afile / "run1" if below else afile
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    with pytest.raises(SystemExit) as exit_:
        main([*command.split(), "--out-dir", str(out), "--tracking-uri", uri])
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_.value.code == 2
    what = f"lies under the file {afile}" if below else "is a file"
    assert err[-1].endswith(f"argument --out-dir: {str(out)!r} {what}; expected a folder"), err
    assert afile.read_text() == "kept" and sorted(p.name for p in tmp_path.iterdir()) == [
        afile.name
    ]


def test_new_spellings_keep_their_defaults() -> None:
    parser = build_parser()
    assert parser.parse_args(["data", "fetch-cmu", "7"]).out_dir == "data/cmu"
    assert parser.parse_args(["report"]).out_dir == "reports"
    assert parser.parse_args(["quickstart"]).out_dir == "quickstart_out"
    assert parser.parse_args(["data", "show", "kuka"]).options == []


def test_sweep_help_lists_the_run_options_and_the_forms(capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["sweep", "--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for word in (
        "--storage",
        "--n-trials",
        "--workers",
        "--timeout",
        "--tracking-uri",
        "--out-dir",
        "--seed-offset",
        "vaedmp sweep status",
        "vaedmp sweep dashboard",
        "--json",
        "--port",
    ):
        assert word in out, word
    # a form's own help still works and parses that form
    with pytest.raises(SystemExit):
        main(["sweep", "status", "--help"])
    assert "--json" in capsys.readouterr().out


def test_sweep_help_through_the_console_script() -> None:
    res = subprocess.run(
        [sys.executable, "-m", "vaedmp.cli", "sweep", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert "--n-trials N" in res.stdout and "--workers K" in res.stdout
    assert "[target]" not in res.stdout
