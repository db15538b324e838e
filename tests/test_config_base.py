"""Configs merged over a base: a bundled config's name or a path, chains of bases, and the
one-line refusals (a missing or unknown base, a cycle, an incomplete config)."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from conftest import TWO_SECTIONS
from hstid.config import (
    config_from_toml,
    config_template,
    config_text_with_effects,
    default_config,
    default_config_path,
    load_config,
    load_config_chain,
    toml_text,
)
from hstid.errors import ConfigError

STAGE_SECTIONS = (
    ("ingest", "gearbox", "campaign", "sensors"),
    ("filter",),
    ("pump", "motor", "torque"),
)


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")
    return path


def test_a_config_of_its_base_alone_is_the_bundled_config_hash_and_skip_keys(tmp_path):
    bundled = default_config()
    partial = load_config(_write(tmp_path / "my.toml", 'base = "valmet-840"\n'))
    assert partial == bundled
    assert partial.to_json() == bundled.to_json()
    assert partial.hash() == bundled.hash()
    for sections in STAGE_SECTIONS:
        assert partial.section_hash(*sections) == bundled.section_hash(*sections)
    assert partial.source == str(tmp_path / "my.toml")


def test_a_partial_config_restating_base_values_has_the_bundled_hash(tmp_path):
    text = 'base = "valmet-840"\n[filter.channels.p]\ncutoff_hz = 25\n[gearbox]\ngear = "low"\n'
    assert load_config(_write(tmp_path / "my.toml", text)).hash() == default_config().hash()


def test_changing_one_cutoff_changes_only_that_key_and_the_filter_skip_key(tmp_path):
    bundled = default_config()
    text = 'base = "valmet-840"\n\n[filter.channels.p]\ncutoff_hz = 12.5\n'
    changed = load_config(_write(tmp_path / "my.toml", text))
    assert changed.filter.channels.p.cutoff_hz == 12.5
    assert changed.filter.channels.p.order == bundled.filter.channels.p.order
    want = bundled.to_dict()
    want["filter"]["channels"]["p"]["cutoff_hz"] = 12.5
    assert changed.to_dict() == want
    assert changed.hash() != bundled.hash()
    assert changed.section_hash("filter") != bundled.section_hash("filter")
    for sections in (STAGE_SECTIONS[0], STAGE_SECTIONS[2]):
        assert changed.section_hash(*sections) == bundled.section_hash(*sections)


def test_a_list_replaces_the_base_list(tmp_path):
    text = 'base = "valmet-840"\n[campaign]\nhigh_gear_runs = ["test_3"]\n'
    c = load_config(_write(tmp_path / "my.toml", text))
    assert c.campaign.high_gear_runs == ["test_3"]
    assert c.campaign.low_gear_runs == default_config().campaign.low_gear_runs


def test_a_relative_base_is_read_from_the_config_folder_and_chains(tmp_path, monkeypatch):
    _write(tmp_path / "site" / "columns.toml", 'base = "valmet-840"\n' + TWO_SECTIONS)
    child = _write(
        tmp_path / "site" / "runs" / "cutoff.toml",
        'base = "../columns.toml"\n[filter.channels.p]\ncutoff_hz = 20.0\n',
    )
    monkeypatch.chdir(_write(tmp_path / "elsewhere" / "x", "").parent)
    c, chain = load_config_chain(child)
    assert (c.ingest.columns.p, c.ingest.column_units.i_p) == ("P_high", "mA")
    assert c.filter.channels.p.cutoff_hz == 20.0
    assert c.filter.channels.n_p == default_config().filter.channels.n_p
    assert chain == [str(child), str(tmp_path / "site" / "columns.toml"), "valmet-840"]


def test_an_absolute_base_path(tmp_path):
    parent = _write(tmp_path / "a" / "parent.toml", 'base = "valmet-840"\n[hose]\nlength = 2.0\n')
    c = load_config(_write(tmp_path / "b" / "c.toml", f"base = {str(parent)!r}\n"))
    assert c.hose.length == 2.0


@pytest.mark.parametrize(
    ("files", "message"),
    [
        (
            {"my.toml": 'base = "nowhere/parent.toml"\n'},
            'base file "nowhere/parent.toml" not found',
        ),
        (
            {"my.toml": 'base = "valmet840"\n'},
            'base = "valmet840" is neither a bundled config (valmet-840) nor a file',
        ),
        (
            {"my.toml": 'base = "b.toml"\n', "b.toml": 'base = "my.toml"\n'},
            "the base chain {d}/my.toml -> {d}/b.toml -> {d}/my.toml comes back to a file",
        ),
        ({"my.toml": 'base = "my.toml"\n'}, "the base chain {d}/my.toml -> {d}/my.toml"),
        ({"my.toml": "base = 840\n"}, "key 'base' must be a string naming a bundled config"),
        (
            {"my.toml": 'base = "virtual-840"\n'},
            "base = \"virtual-840\" is a 'hstid.virtual/1' file, not a 'hstid.config/1' one",
        ),
        (
            {"my.toml": 'base = "b.toml"\n', "b.toml": "[hose\n"},
            "{d}/b.toml (base of {d}/my.toml): not valid TOML",
        ),
        (
            {"my.toml": 'base = "valmet-840"\n[hose]\nlenght = 2.0\n'},
            "my.toml (over valmet-840): unknown key 'hose.lenght'",
        ),
        (
            {"my.toml": 'base = "valmet-840"\n[hose]\nlength = "long"\n'},
            "my.toml (over valmet-840): key 'hose.length' must be a number",
        ),
    ],
)
def test_a_bad_base_is_one_line(tmp_path, files, message):
    for name, text in files.items():
        _write(tmp_path / name, text)
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "my.toml")
    text = str(err.value)
    assert message.format(d=tmp_path) in text
    assert str(tmp_path / "my.toml") in text
    assert "\n" not in text


def test_an_incomplete_config_names_every_missing_key_and_the_base_in_one_line(tmp_path):
    path = _write(tmp_path / "my.toml", TWO_SECTIONS)
    with pytest.raises(ConfigError) as err:
        load_config(path)
    text = str(err.value)
    assert "\n" not in text
    assert text.startswith(f"{path}: missing schema, machine, pump, ")
    assert "(21 keys)" in text  # 16 tables and schema, 4 keys of the [ingest] given
    assert 'start it with base = "valmet-840"' in text and "hstid config init" in text


def test_a_chain_ending_in_an_incomplete_file_says_so(tmp_path):
    _write(tmp_path / "columns.toml", TWO_SECTIONS)
    with pytest.raises(ConfigError, match=r"ends in an incomplete file; end it with base = "):
        load_config(_write(tmp_path / "my.toml", 'base = "columns.toml"\n'))


def test_a_complete_config_without_base_is_read_as_it_is(tmp_path):
    text = default_config_path().read_text(encoding="utf-8")
    c, chain = load_config_chain(_write(tmp_path / "full.toml", text))
    assert c.hash() == default_config().hash() and chain == [str(tmp_path / "full.toml")]


def test_the_template_loads_as_its_base_and_shows_its_values(tmp_path):
    text = config_template("valmet-840", default_config())
    assert load_config(_write(tmp_path / "t.toml", text)).hash() == default_config().hash()
    assert tomllib.loads(text) == {"base": "valmet-840"}
    for line in (
        "# [ingest.columns]",
        '# i_p = "A"',
        "# [filter.channels.p]",
        "# cutoff_hz = 25.0",
    ):
        assert any(row.startswith(line) for row in text.splitlines()), line
    # Uncommenting a table and one key overrides that key alone.
    lines = text.splitlines()
    at = next(i for i, row in enumerate(lines) if row.startswith("# [filter.channels.p]"))
    assert lines[at + 2] == "# cutoff_hz = 25.0"
    lines[at], lines[at + 2] = lines[at][2:], "cutoff_hz = 9.0"
    edited = "\n".join(lines) + "\n"
    changed = load_config(_write(tmp_path / "e.toml", edited))
    assert changed.filter.channels.p.cutoff_hz == 9.0
    assert changed.filter.channels.p_return == default_config().filter.channels.p_return


def test_toml_text_reads_back_as_the_config():
    c = default_config()
    assert config_from_toml(c.to_toml()).hash() == c.hash()
    assert tomllib.loads(toml_text({"a": {"b c": 'x"y', "n": [1, 2.5]}})) == {
        "a": {"b c": 'x"y', "n": [1, 2.5]}
    }


def test_effects_are_written_into_a_partial_config(tmp_path):
    path = _write(tmp_path / "cfg" / "my.toml", 'base = "../parent.toml"\n')
    _write(tmp_path / "parent.toml", 'base = "valmet-840"\n')
    effects = {"relief_valve": {"p_crack_bar": 260.0, "gain": 1.4e-9}}
    text = config_text_with_effects(path.read_text(), effects, source=str(path))
    written = load_config(_write(path, text))
    assert written.greybox.effects == effects
    rest = written.to_dict()
    del rest["greybox"]["effects"]
    assert rest == default_config().to_dict()
