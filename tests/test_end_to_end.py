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

ROOT = Path(__file__).resolve().parents[1]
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
    result = runner.invoke(app, ["ingest", *files, "--workdir", str(work), "--json"])
    assert result.exit_code == 0, result.output
    ingested = {r["run"]: r for r in json.loads(result.stdout)}
    assert sorted(ingested) == RUNS
    truth = read_header(DATA / "truth.h5", "truth").attrs["runs"]
    for run in RUNS:
        meta = read_run(work / run / "ingest.h5").meta
        assert meta["gear"] == truth[run]["gear"] == ("high" if run >= "run_10" else "low")
        # Every missed reflex the simulator planted is found and repaired, and nothing else.
        for channel in ("n_p", "n_m"):
            assert meta["reflex_repairs"][channel]["events"] == _events(truth[run][f"missed_reflex_rows_{channel}"]), (run, channel)
    assert runner.invoke(app, ["filter", "--workdir", str(work)]).exit_code == 0
    assert runner.invoke(app, ["torque", "--workdir", str(work)]).exit_code == 0
    for run in RUNS:
        filtered = read_run(work / run / "filter.h5")
        assert filtered.fs == pytest.approx(100.0)
        assert filtered.n_samples == len(range(0, ingested[run]["samples"] - 1000, 10))
        torque = read_run(work / run / "torque.h5")
        assert np.all(np.isfinite(torque.signals["T_d"]))
    info = json.loads(runner.invoke(app, ["inspect", str(work / "run_09" / "torque.h5"), "--json"]).stdout)
    assert [n["status"] for n in info["lineage"]] == ["root", "ok", "ok", "ok"]


def test_bundled_campaign_regenerates_byte_for_byte():
    script = ROOT / "scripts" / "make_virtual_campaign.py"
    done = subprocess.run([sys.executable, str(script), "--check"], capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "identical" in done.stdout
