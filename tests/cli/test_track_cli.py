"""``hstid track`` through the CLI on a small fleet: the JSON's shape, a PNG per machine, the
per-run artifacts under ``W/<machine>/<run>/`` (two machines' runs of the same name apart),
reuse on a second call."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fleet") / "f"
    args = ["simulate", "--campaign", "fleet", "--machines", "1", "--weeks", "4"]
    args += ["--runs-per-week", "1", "--duration-scale", "0.1", "--seed", "5", "--out", str(out)]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    # A second machine with the first one's file names: their runs must not collide.
    shutil.copytree(out / "m001", out / "m002")
    return out


def _track(fleet: Path, work: Path, *extra: str):
    files = [str(p) for p in sorted(fleet.glob("m*/*.csv"))]
    return runner.invoke(app, ["track", *files, "--workdir", str(work), *extra])


def test_track_writes_the_json_the_plots_and_per_machine_artifacts(fleet, tmp_path):
    work = tmp_path / "w"
    r = _track(fleet, work, "--json", str(tmp_path / "t.json"))
    assert r.exit_code == 0, r.output
    report = json.loads((tmp_path / "t.json").read_text())
    assert set(report["machines"]) == {"m001", "m002"}
    for m in ("m001", "m002"):
        entry = report["machines"][m]
        assert set(entry) == {"alarms", "params"}
        assert set(entry["params"]) == {"eta_vp_scale", "leakage_coeff", "swashplate_lag"}
        for date, value, se in entry["params"]["eta_vp_scale"]:
            assert date.startswith("2026-") and 0.5 < value < 1.5 and se > 0
        assert (work / "track" / f"{m}.png").stat().st_size > 0
    assert report["machines"]["m001"]["params"] == report["machines"]["m002"]["params"]
    stems = [p.name.removesuffix(".csv") for p in sorted((fleet / "m001").glob("*.csv"))]
    for m in ("m001", "m002"):
        for stem in stems:
            assert (work / m / stem / "track.h5").exists()
    assert "rule" in report
    again = _track(fleet, work, "--json", "-", "--parameters", "leakage_coeff")
    assert again.exit_code == 0, again.output
    second = json.loads(again.stdout[again.stdout.index("{") :])
    assert set(second["machines"]["m001"]["params"]) == {"leakage_coeff"}
    assert (
        second["machines"]["m001"]["params"]["leakage_coeff"]
        == report["machines"]["m001"]["params"]["leakage_coeff"]
    )


def test_track_refuses_a_file_without_a_date_and_an_unknown_parameter(fleet, tmp_path):
    odd = tmp_path / "m009" / "run_01.csv"
    odd.parent.mkdir()
    shutil.copy(next((fleet / "m001").glob("*.csv")), odd)
    r = runner.invoke(app, ["track", str(odd), "--workdir", str(tmp_path / "w")])
    assert r.exit_code == 2 and "no date in its name" in r.output
    r = _track(fleet, tmp_path / "w", "--parameters", "beta")
    assert r.exit_code == 2 and "unknown parameter 'beta'" in r.output
