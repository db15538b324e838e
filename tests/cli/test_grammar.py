"""One grammar for every command: readable ``--help`` at 80 columns, ``--workdir`` defaulting
to ``work``, ``--json FILE`` with ``-`` for stdout, ``--quiet`` and ``--verbose``."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from hstid.cli import COMMANDS, _load, app
from hstid.cli import _common
from hstid.cli._common import output_mode, steps

from conftest import synthetic_run, write_csv

runner = CliRunner()

#: typer's type labels, which the help must not show.
TYPE_LABELS = re.compile(r"<(bool|int|float|str|path|list\b|list\[)")

#: A config section named in a help text: ``[fit]``, ``[greybox.effects]``.
SECTION = re.compile(r"\[([a-z][a-z_]*(?:\.[a-z_]+)*)\]")


def _commands() -> list[tuple[list[str], object]]:
    """Every command line that has its own help: the command's words and its click command."""
    out = []
    for name in COMMANDS:
        command = _load(name)
        if isinstance(command, typer.core.TyperGroup):
            out.append(([name], command))
            out += [([name, sub], c) for sub, c in command.commands.items()]
        else:
            out.append(([name], command))
    return out


COMMAND_LINES = _commands()
IDS = [" ".join(words) for words, _ in COMMAND_LINES]


def _help(words: list[str]) -> str:
    result = runner.invoke(app, [*words, "--help"], env={"COLUMNS": "80"})
    assert result.exit_code == 0, result.output
    return result.output


def _flat(text: str) -> str:
    """The help's words in one line, without the panels' frames."""
    return " ".join(re.sub(r"[│╭╮╰╯─]", " ", text).split())


def _source_texts(command) -> list[str]:
    """The help texts as written in the source (the help shows them with ``[`` escaped)."""
    texts = [command.help or ""] + [getattr(p, "help", None) or "" for p in command.params]
    return [t.replace("\\[", "[") for t in texts]


@pytest.mark.parametrize(("words", "command"), COMMAND_LINES, ids=IDS)
def test_help_shows_no_type_labels_and_every_config_section(words, command):
    shown = _help(words)
    assert not TYPE_LABELS.search(shown), TYPE_LABELS.search(shown).group(0)
    assert max(len(line) for line in shown.splitlines()) <= 80
    flat = _flat(shown)
    for text in _source_texts(command):
        for section in SECTION.findall(text):
            assert f"[{section}]" in flat, (section, words)


def test_the_sections_the_help_names_are_seen_where_rich_markup_would_swallow_them():
    flat = _flat(_help(["ingest"]))
    assert "the config's [campaign] lists, then [gearbox] gear" in flat
    assert "[greybox.effects]" in _flat(_help(["discover"]))


def test_arguments_and_options_read_as_typer_names_them():
    fit = _flat(_help(["fit"]))
    assert "hstid fit [OPTIONS] {FILE}..." in fit
    for shown in ("FILE...", "--workdir -w DIR", "--train NAME[,NAME...]", "--json FILE"):
        assert shown in fit
    assert "--horizon S[,S...]" in _flat(_help(["validate"]))


def _options(command) -> dict[str, object]:
    return {o: p for p in command.params for o in getattr(p, "opts", ())}


@pytest.mark.parametrize(("words", "command"), COMMAND_LINES, ids=IDS)
def test_every_workdir_defaults_to_work_and_every_json_takes_a_file(words, command):
    options = _options(command)
    if "--workdir" in options:
        assert options["--workdir"].default == Path("work")
    if "--json" in options:
        assert not options["--json"].is_flag and options["--json"].metavar == "FILE"
    if words != ["config"]:
        assert {"--quiet", "--verbose"} <= set(options)


@pytest.fixture
def raw(tmp_path, monkeypatch) -> Path:
    """A synthetic run file in a fresh working folder."""
    monkeypatch.chdir(tmp_path)
    return write_csv(synthetic_run(3000), tmp_path / "run_01.csv")


def test_ingest_filter_torque_use_work_without_a_workdir(raw):
    for args in (["ingest", str(raw)], ["filter"], ["torque"]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
    for stage in ("ingest", "filter", "torque"):
        assert (Path("work") / "run_01" / f"{stage}.h5").is_file()


def test_json_to_a_file_and_to_stdout_hold_the_same(raw):
    to_file = runner.invoke(app, ["ingest", str(raw), "--json", "ingest.json"])
    assert to_file.exit_code == 0, to_file.output
    assert "run_01:" in to_file.stdout  # the results printed beside the file
    to_stdout = runner.invoke(app, ["ingest", str(raw), "--json", "-"])
    assert to_stdout.exit_code == 0, to_stdout.output
    written, printed = json.loads(Path("ingest.json").read_text()), json.loads(to_stdout.stdout)
    assert [r["run"] for r in printed] == [r["run"] for r in written] == ["run_01"]
    assert printed[0]["skipped"] and not written[0]["skipped"]  # the second call reused it


def test_quiet_prints_nothing_but_the_json(raw):
    quiet = runner.invoke(app, ["ingest", str(raw), "-q"])
    assert quiet.exit_code == 0, quiet.output
    assert quiet.stdout == "" and quiet.stderr == ""
    piped = runner.invoke(app, ["filter", "--quiet", "--json", "-"])
    assert piped.exit_code == 0, piped.output
    assert json.loads(piped.stdout)[0]["run"] == "run_01" and piped.stderr == ""


def test_quiet_still_prints_errors(raw):
    result = runner.invoke(app, ["torque", "run_02", "-q"])
    assert result.exit_code == 2
    assert result.stderr.startswith("hstid: error: ") and result.stdout == ""


def test_verbose_names_the_config_every_artifact_and_the_total_time(raw):
    result = runner.invoke(app, ["ingest", str(raw), "--verbose"])
    assert result.exit_code == 0, result.output
    assert "config: the bundled one (hash " in result.stderr
    assert "total time: " in result.stderr
    assert "ingested 1 run(s)" in result.stderr  # what the command says anyway


def test_quiet_and_verbose_together_are_refused(raw):
    result = runner.invoke(app, ["ingest", str(raw), "-q", "-v"])
    assert result.exit_code == 2
    assert "give --quiet or --verbose, not both" in result.stderr
    assert not Path("work").exists()


def test_steps_show_progress_on_a_terminal_and_each_step_with_verbose(capsys, monkeypatch):
    monkeypatch.setattr(output_mode, "verbose", True)
    with steps("discover") as step:
        step("round 1: screening 9 candidates")
    assert "discover: round 1: screening 9 candidates" in capsys.readouterr().err
    monkeypatch.setenv("FORCE_COLOR", "1")  # stderr taken for a terminal: the live display
    monkeypatch.setattr(output_mode, "verbose", False)
    with steps("discover") as step:
        step("round 2: refitting relief_valve")
    shown = capsys.readouterr().err
    assert "discover: round 2: refitting relief_valve" in shown and "step 1" in shown


def test_a_long_command_ends_with_its_total_time_and_a_short_one_only_when_verbose(
    raw, monkeypatch
):
    short = runner.invoke(app, ["ingest", str(raw)])
    assert short.exit_code == 0, short.output
    assert "total time:" not in short.stderr
    verbose = runner.invoke(app, ["filter", "--verbose"])
    assert verbose.exit_code == 0 and verbose.stderr.count("total time:") == 1
    monkeypatch.setattr(_common, "LONG_COMMAND_SECONDS", 0.0)
    long = runner.invoke(app, ["torque"])
    assert long.exit_code == 0, long.output
    assert long.stderr.strip().splitlines()[-1].startswith("total time:")
    assert "total time:" not in runner.invoke(app, ["filter", "--force", "-q"]).stderr
