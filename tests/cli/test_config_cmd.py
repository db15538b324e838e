"""``hstid config init`` and ``hstid config show``, and commands run with a partial config."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest
from typer.testing import CliRunner

from conftest import TWO_SECTIONS, synthetic_run, write_csv
from hstid.cli import app
from hstid.config import config_from_toml, default_config, load_config

runner = CliRunner()


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_init_writes_a_template_that_loads_as_the_base(tmp_path):
    out = tmp_path / "my.toml"
    result = runner.invoke(app, ["config", "init", str(out)])
    assert result.exit_code == 0, result.output
    assert load_config(out).hash() == default_config().hash()
    text = out.read_text()
    assert 'base = "valmet-840"' in text.splitlines()
    for row in ("# [ingest.column_units]", "# cutoff_hz = 2.0", '# train = ["run_09"]'):
        assert any(line.startswith(row) for line in text.splitlines()), row


def test_init_refuses_to_overwrite_without_force(tmp_path):
    out = _write(tmp_path / "my.toml", "# mine\n")
    result = runner.invoke(app, ["config", "init", str(out)])
    assert result.exit_code == 2
    assert "exists; pass --force" in result.output and len(result.output.splitlines()) == 1
    assert out.read_text() == "# mine\n"
    assert runner.invoke(app, ["config", "init", str(out), "--force"]).exit_code == 0
    assert load_config(out).hash() == default_config().hash()


def test_init_from_a_path_writes_it_relative_to_the_new_file(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "site" / "columns.toml", 'base = "valmet-840"\n' + TWO_SECTIONS)
    result = runner.invoke(app, ["config", "init", "--from", "site/columns.toml", "runs/a.toml"])
    assert result.exit_code == 0, result.output
    text = (tmp_path / "runs" / "a.toml").read_text()
    assert 'base = "../site/columns.toml"' in text
    assert '# p = "P_high"' in text  # the template shows the base's values
    assert (
        load_config(tmp_path / "runs" / "a.toml").hash()
        == load_config(tmp_path / "site" / "columns.toml").hash()
    )


@pytest.mark.parametrize(
    ("base", "message"),
    [
        ("valmet840", "--from valmet840: neither a bundled machine config (valmet-840) nor a file"),
        ("missing.toml", "--from missing.toml: neither a bundled machine config"),
    ],
)
def test_init_from_an_unknown_base_writes_nothing(tmp_path, base, message):
    out = tmp_path / "my.toml"
    result = runner.invoke(app, ["config", "init", "--from", str(base), str(out)])
    assert result.exit_code == 2
    assert message in result.output and len(result.output.splitlines()) == 1
    assert not out.exists()


def test_show_prints_the_merged_config_with_its_chain(tmp_path):
    _write(tmp_path / "columns.toml", 'base = "valmet-840"\n' + TWO_SECTIONS)
    path = _write(
        tmp_path / "my.toml", 'base = "columns.toml"\n[filter.channels.p]\ncutoff_hz = 12.5\n'
    )
    result = runner.invoke(app, ["config", "show", "--config", str(path)])
    assert result.exit_code == 0, result.output
    head = result.stdout.splitlines()[0]
    assert (
        head
        == f"# {path} merged over its bases: {path} -> {tmp_path / 'columns.toml'} -> valmet-840"
    )
    shown = tomllib.loads(result.stdout)
    assert shown["filter"]["channels"]["p"]["cutoff_hz"] == 12.5
    assert shown["ingest"]["columns"]["p"] == "P_high"
    assert shown["hose"] == default_config().to_dict()["hose"]
    assert config_from_toml(result.stdout).hash() == load_config(path).hash()
    data = json.loads(runner.invoke(app, ["config", "show", "-c", str(path), "--json", "-"]).stdout)
    assert data["chain"][-1] == "valmet-840" and data["hash"] == load_config(path).hash()
    assert data["config"]["ingest"]["column_units"]["i_p"] == "mA"


def test_show_without_config_prints_the_bundled_one():
    result = runner.invoke(app, ["config", "show"])
    assert result.exit_code == 0
    assert result.stdout.startswith("# the bundled config valmet-840, no base")
    assert config_from_toml(result.stdout).hash() == default_config().hash()


def test_a_two_section_config_is_refused_naming_what_is_missing_and_the_fix(tmp_path):
    path = _write(tmp_path / "my.toml", TWO_SECTIONS)
    result = runner.invoke(app, ["config", "show", "-c", str(path)])
    assert result.exit_code == 2
    (line,) = result.output.splitlines()
    assert line.startswith(f"hstid: error: {path}: missing schema, machine, ")
    assert 'start it with base = "valmet-840"' in line and "hstid config init" in line


@pytest.mark.parametrize(
    ("files", "message"),
    [
        ({"my.toml": 'base = "gone.toml"\n'}, 'base file "gone.toml" not found'),
        ({"my.toml": 'base = "valmet-804"\n'}, 'base = "valmet-804" is neither a bundled config'),
        ({"my.toml": 'base = "b.toml"\n', "b.toml": 'base = "my.toml"\n'}, "comes back to a file"),
    ],
)
def test_a_bad_base_stops_a_command_before_it_writes(tmp_path, files, message):
    for name, text in files.items():
        _write(tmp_path / name, text)
    raw = write_csv(synthetic_run(3000), tmp_path / "run_01.csv")
    work = tmp_path / "w"
    result = runner.invoke(
        app, ["ingest", str(raw), "-w", str(work), "-c", str(tmp_path / "my.toml")]
    )
    assert result.exit_code == 2
    (line,) = result.output.splitlines()
    assert message in line
    assert not work.exists()


def test_a_partial_config_equal_to_the_bundled_one_skips_what_the_bundled_one_made(tmp_path):
    raw = write_csv(synthetic_run(3000), tmp_path / "run_01.csv")
    work = tmp_path / "w"
    assert runner.invoke(app, ["ingest", str(raw), "-w", str(work)]).exit_code == 0
    assert runner.invoke(app, ["filter", "-w", str(work)]).exit_code == 0
    partial = _write(
        tmp_path / "my.toml", 'base = "valmet-840"\n[filter.channels.p]\ncutoff_hz = 25.0\n'
    )
    for command in (["ingest", str(raw)], ["filter"]):
        result = runner.invoke(app, [*command, "-w", str(work), "-c", str(partial)])
        assert result.exit_code == 0, result.output
        assert "up to date, skipped" in result.stdout, command
