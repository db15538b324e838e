"""``hstid fit`` and ``hstid io-fit`` through the CLI (fast parts; the campaign-wide checks are slow)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.io.artifacts import read_artifact

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets" / "virtual-840"
TANKS = ROOT / "datasets" / "cascaded_tanks" / "dataBenchmark.mat"
runner = CliRunner()


def test_fit_writes_scores_models_plots_and_lineage(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "fit.json"
    result = runner.invoke(app, ["fit", *files, "-w", str(tmp_path / "w"), "--models", "arx,armax", "--json", str(out)])
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["train"] == ["run_09"]
    for run in ("run_05", "run_09"):
        for target in ("T_d", "T_L"):
            for family in ("arx", "armax"):
                score = data["scores"][run][target][family]
                assert score["mode"] == "simulation" and score["initial"] == "measured"
                assert (score["fit_percent"] is None) == (not score["stable"])
    armax = data["scores"]["run_05"]["T_d"]["armax"]
    assert armax["stable"] and armax["fit_percent"] > 50
    assert data["models"]["T_d"]["armax"]["orders"]["na"] == 3  # [fit.armax] of the bundled config
    assert {c["input"] for c in data["sanity"]["T_d"]["armax"]} == {"D_p", "dp"}
    assert all(Path(p).exists() for p in data["plots"])
    art = read_artifact(tmp_path / "w" / "run_09" / "fit.h5", "fit")
    assert any(k.startswith("models/T_d/armax/") for k in art.datasets)
    assert art.units["models/T_d/armax/normalisation/u_mean"] == "m^3/rad,Pa"  # one SI unit per input
    assert art.units["models/T_d/armax/normalisation/y_scale"] == "N*m"
    assert sorted(Path(p.path).name for p in art.parents) == ["torque.h5", "torque.h5"]
    assert "Td: free-run fit %" in result.stdout


def test_fit_refuses_an_unknown_training_run_or_family(tmp_path):
    files = [str(DATA / "run_05.csv.gz")]
    result = runner.invoke(app, ["fit", *files, "-w", str(tmp_path / "w"), "--models", "arx"])
    assert result.exit_code == 2 and "training run 'run_09' is not among the runs given" in result.stderr
    result = runner.invoke(app, ["fit", *files, "-w", str(tmp_path / "w"), "--train", "run_05", "--models", "svm"])
    assert result.exit_code == 2 and "unknown model family 'svm'" in result.stderr


def test_io_fit_on_the_cascaded_tanks_benchmark(tmp_path):
    from hstid.io.artifacts import file_sha256

    assert file_sha256(TANKS) == "cb2f88d4388be4d3f2a24c6402fba804976aac5f2e1f26cda59ea0a38d016eab"
    out = tmp_path / "tanks.json"
    args = ["io-fit", str(TANKS), "--input", "uEst", "--output", "yEst", "--test-input", "uVal", "--test-output", "yVal"]
    result = runner.invoke(app, [*args, "--models", "arx", "--na", "3", "--nb", "3", "--json", str(out)])
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    # The benchmark's README: a least-squares ARX(3,3) simulated from the validation start gives about 0.65 V.
    assert scores["arx"]["sim_rms"] == pytest.approx(0.65, abs=0.03)
    assert 0 < scores["arx"]["fit_percent"] < 100


def test_io_fit_split_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    u = rng.standard_normal(600)
    y = np.zeros(600)
    for k in range(2, 600):
        y[k] = 1.5 * y[k - 1] - 0.7 * y[k - 2] + 0.5 * u[k - 1]
    path = tmp_path / "bench.csv"
    path.write_text("u,y\n" + "\n".join(f"{a},{b}" for a, b in zip(u, y)))
    out = tmp_path / "s.json"
    result = runner.invoke(app, ["io-fit", str(path), "--input", "u", "--output", "y", "--split", "400", "--models", "arx,oe", "--json", str(out)])
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    # Noise-free ARX data: only the detrending by the estimation means (not exactly consistent
    # with the static gain on a finite record) keeps this from 100 %.
    assert scores["arx"]["fit_percent"] > 99.5
    for bad, message in [
        (["--input", "v", "--output", "y", "--split", "400"], "column 'v': no such column"),
        (["--input", "u", "--output", "y"], "say how to split the data"),
        (["--input", "u", "--output", "y", "--split", "9000"], "--split 9000 must lie between"),
        (["--input", "u", "--output", "y", "--estimate", "0:300", "--test", "x"], "sample range must look like A:B"),
    ]:
        result = runner.invoke(app, ["io-fit", str(path), *bad])
        assert result.exit_code == 2 and message in result.stderr, result.stderr
