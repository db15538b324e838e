"""The summary tables at 80 columns (piped output, CI logs): no cell cut (``candi…``), no value
split over lines (``97.0 (0.3`` / ``bar)``); tables too wide are stacked rows. fit, greybox and
validate run on 20 s of two bundled runs with a short grey-box estimate; discover's table is
printed from a report made here."""

from __future__ import annotations

import json
import re
from types import SimpleNamespace

import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.cli.discover import _print as print_discovery
from hstid.complete.discovery import CandidateRecord, DiscoveryReport

from conftest import short_bundled_runs, short_greybox_config

runner = CliRunner()


#: The lines of prose beside the tables, left to the terminal to wrap (soft wrap: no breaks
#: in a copied line).
PROSE = ("initial state", "criterion:", "accepted:", "note:", "effects switched on", "warning:")


def _check_80_columns(out: str) -> None:
    """Every line of a table within 80 columns, no cell cut, no value split over two lines (a
    line with an unclosed parenthesis)."""
    assert out.strip()
    for line in out.splitlines():
        if line.startswith(PROSE):
            continue
        assert len(line) <= 80, line
        assert "…" not in line, line
        assert line.count("(") == line.count(")"), line


@pytest.fixture(scope="module")
def outputs(tmp_path_factory) -> dict[str, tuple[str, dict]]:
    """Per command (fit, greybox, validate): its stdout at 80 columns and its JSON."""
    base = tmp_path_factory.mktemp("tables")
    files = short_bundled_runs(base / "runs")
    common = [*files, "--train", "run_09", "-w", str(base / "w"), "-c", short_greybox_config(base)]
    extra = {"fit": ["--models", "arx,oe"], "greybox": [], "validate": ["--horizon", "0.1"]}
    out = {}
    for command, more in extra.items():
        json_file = base / f"{command}.json"
        result = runner.invoke(
            app, [command, *common, *more, "--json", str(json_file)], env={"COLUMNS": "80"}
        )
        assert result.exit_code == 0, result.output
        out[command] = result.stdout, json.loads(json_file.read_text())
    return out


@pytest.mark.parametrize("command", ["fit", "greybox", "validate"])
def test_summary_tables_fit_80_columns(outputs, command):
    _check_80_columns(outputs[command][0])


def test_fit_shows_every_score_whole(outputs):
    out, report = outputs["fit"]
    cells = [
        f"{s['fit_percent']:.1f} ({s['rmse']:.0f})"
        for targets in report["scores"].values()
        for families in targets.values()
        for s in families.values()
    ]
    assert len(cells) == 8  # 2 runs, 2 torques, 2 families
    for cell in cells:
        assert cell in out


def test_greybox_names_every_free_parameter_whole(outputs):
    out, report = outputs["greybox"]
    for name in report["names"]:
        assert re.search(rf"(^|\s){re.escape(name)}\s", out, re.M), name


def test_validate_keeps_each_fit_and_its_rmse_on_one_line(outputs):
    out, _ = outputs["validate"]
    assert "median (held out)" in out
    assert len(re.findall(r"\d+\.\d \(\d+\.\d bar\)", out)) >= 3  # run_05, run_09, the median


def _record(name: str, round_no: int, accepted: bool, improvement: float | None) -> CandidateRecord:
    test = (
        None
        if improvement is None
        else SimpleNamespace(improvement=improvement, p_value=3e-7, delta_bic=-212.0)
    )
    return CandidateRecord(
        name=name,
        round=round_no,
        score=0.412,
        regressor_corr=0.3,
        identifiable=True,
        params={
            "p_crack_bar": {"value": 260.004, "std_error": 0.71, "unit": "bar"},
            "gain": {"value": 1.43e-9, "std_error": 2.1e-11, "unit": "m^3/(s*Pa)"},
        }
        if improvement is not None
        else {},
        test=test,
        accepted=accepted,
        effect_only={"gain": 1.4e-9} if improvement is not None else {},
        effect_only_gain=0.213,
    )


def test_discover_tables_fit_80_columns_and_name_every_candidate_whole(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "80")
    names = ["relief_valve", "displacement_sag", "coulomb_friction_motor"]
    report = DiscoveryReport(
        accepted=["relief_valve"],
        effects=["relief_valve:p_crack_bar=260.004,gain=1.43e-09"],
        candidates=[
            _record(names[0], 1, True, 0.372),
            _record(names[1], 1, False, 0.011),
            _record(names[2], 2, False, None),
        ],
        rounds=[],
        fit_before={
            "run_05": {"p": 81.2, "n_p": 88.0, "n_m": 90.1},
            "run_09": dict(p=85.0, n_p=90.0, n_m=93.3),
        },
        fit_after={
            "run_05": {"p": 97.0, "n_p": 88.4, "n_m": 90.6},
            "run_09": dict(p=96.1, n_p=90.2, n_m=93.5),
        },
        train=["run_09"],
        held_out=["run_05"],
        localisation={},
        localisation_after={},
        signature=None,
        notes=[],
        time=12.0,
    )
    print_discovery(report)
    out = capsys.readouterr().out
    _check_80_columns(out)
    for name in names:
        assert re.search(rf"(^|\s){name}(\s|$)", out, re.M), name
    assert "81.2 → 97.0" in out
    assert "p_crack_bar=260±0.71 bar" in out
