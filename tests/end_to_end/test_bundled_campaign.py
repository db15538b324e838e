"""End-to-end checks on the bundled virtual campaign (slow: run with ``pytest -m slow``)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.io.artifacts import read_header
from hstid.stages import read_run

pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"
RUNS = [f"run_{k:02d}" for k in range(1, 13)]
runner = CliRunner()


def _events(rows: list[int], hold: int = 100) -> int:
    """Missed reflexes in consecutive 10 Hz samples are one event."""
    rows = sorted(rows)
    return sum(1 for i, r in enumerate(rows) if i == 0 or r - rows[i - 1] > hold)


def test_bundled_campaign_through_ingest_filter_torque(tmp_path):
    work = tmp_path / "work"
    files = [str(DATA / f"{r}.csv.gz") for r in RUNS]
    result = runner.invoke(app, ["ingest", *files, "--workdir", str(work), "--json", "-"])
    assert result.exit_code == 0, result.output
    ingested = {r["run"]: r for r in json.loads(result.stdout)}
    assert sorted(ingested) == RUNS
    truth = read_header(DATA / "truth.h5", "truth").attrs["runs"]
    for run in RUNS:
        meta = read_run(work / run / "ingest.h5").meta
        assert meta["gear"] == truth[run]["gear"] == ("high" if run >= "run_10" else "low")
        # Every missed reflex the simulator planted is found and repaired, and nothing else.
        for channel in ("n_p", "n_m"):
            assert meta["reflex_repairs"][channel]["events"] == _events(
                truth[run][f"missed_reflex_rows_{channel}"]
            ), (run, channel)
    assert runner.invoke(app, ["filter", "--workdir", str(work)]).exit_code == 0
    assert runner.invoke(app, ["torque", "--workdir", str(work)]).exit_code == 0
    for run in RUNS:
        filtered = read_run(work / run / "filter.h5")
        assert filtered.fs == pytest.approx(100.0)
        assert filtered.n_samples == len(
            range(500, ingested[run]["samples"] - 1000, 10)
        )  # [filter] trims 500 + 1000
        torque = read_run(work / run / "torque.h5")
        assert np.all(np.isfinite(torque.signals["T_d"]))
    info = json.loads(
        runner.invoke(app, ["inspect", str(work / "run_09" / "torque.h5"), "--json", "-"]).stdout
    )
    assert [n["status"] for n in info["lineage"]] == ["root", "ok", "ok", "ok"]


def test_bundled_campaign_regenerates_byte_for_byte():
    script = ROOT / "scripts" / "make_virtual_campaign.py"
    done = subprocess.run(
        [sys.executable, str(script), "--check"], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "identical" in done.stdout


def test_campaign_fit_and_validate_reach_the_reported_numbers(tmp_path):
    """The numbers docs/results.md reports for the bundled campaign (estimated on run 9)."""
    work = tmp_path / "work"
    files = [str(DATA / f"{r}.csv.gz") for r in RUNS]
    fit_json, val_json = tmp_path / "fit.json", tmp_path / "validate.json"
    result = runner.invoke(app, ["fit", *files, "-w", str(work), "--json", str(fit_json)])
    assert result.exit_code == 0, result.output
    scores = json.loads(fit_json.read_text())["scores"]
    # The Td model estimated on run 9 scores > 80 % on run 5 (thesis Figure 6.13: "good").
    best_td = max(v["fit_percent"] for v in scores["run_05"]["T_d"].values() if v["stable"])
    assert best_td > 80.0
    assert scores["run_05"]["T_d"]["armax"]["fit_percent"] > 80.0
    # TL stays poor, as in the thesis (Figure 6.15): no model reaches 75 % on run 5.
    assert max(v["fit_percent"] for v in scores["run_05"]["T_L"].values() if v["stable"]) < 75.0
    result = runner.invoke(
        app, ["validate", *files, "--train", "run_09", "-w", str(work), "--json", str(val_json)]
    )
    assert result.exit_code == 0, result.output
    val = json.loads(val_json.read_text())
    assert val.pop("horizons_s") == [0.1, 0.5, 1.0]
    held = [v for r, v in val.items() if r != "run_09"]
    assert all(v["stable"] for v in val.values())
    median_p = float(np.median([v["p"] for v in held]))
    assert median_p > 50.0  # docs/results.md gives the measured median
