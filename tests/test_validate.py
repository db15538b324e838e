"""``hstid greybox`` and ``hstid validate`` through the CLI (fast: two runs)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from hstid.cli import app
from hstid.io.artifacts import read_artifact

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT / "datasets" / "virtual-840"
runner = CliRunner()


def test_validate_scores_every_run_and_writes_artifacts(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "validate.json"
    result = runner.invoke(app, ["validate", *files, "--train", "run_09", "-w", str(tmp_path / "w"), "--json", str(out)])
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    assert sorted(scores) == ["run_05", "run_09"]
    for run, s in scores.items():
        assert s["stable"] is True
        assert {"p", "n_p", "n_m"} <= set(s)
        assert set(s["rmse"]) == {"p_bar", "n_p_rpm", "n_m_rpm"}
        assert "measurement at the first sample" in s["initial_state"]
    # The estimated complete model beats a constant at the mean on its own training run.
    assert scores["run_09"]["p"] > 0 and scores["run_09"]["n_m"] > 0
    greybox = read_artifact(tmp_path / "w" / "run_09" / "greybox.h5", "greybox")
    est = greybox.attrs["estimation"]["estimates"]
    assert set(est) == {"V_over_beta", "pump_gain", "pump_offset", "eta_vm_scale", "J_mw", "mu_m"}
    assert all(v["std_error"] >= 0 for v in est.values())
    assert greybox["cost_history"][-1] <= greybox["cost_history"][0]
    validate = read_artifact(tmp_path / "w" / "run_09" / "validate.h5", "validate")
    assert validate.units["run_05/p"] == "Pa"
    assert (tmp_path / "w" / "run_09" / "plots" / "complete_run_05.png").exists()
    assert "median (held" in result.stdout  # the table row of held-out medians


def test_validate_with_an_unknown_training_run_is_a_clear_error(tmp_path):
    result = runner.invoke(app, ["validate", str(DATA / "run_05.csv.gz"), "--train", "run_09", "-w", str(tmp_path)])
    assert result.exit_code == 2
    assert "training run 'run_09' is not among the runs given" in result.stderr


def test_a_tl_model_in_the_loop_replaces_the_back_calculated_tl(tmp_path):
    """``tl_source = "model"``: the TL model is fitted, stored and run in the loop."""
    from hstid.config import default_config_path

    cfg = tmp_path / "tl.toml"
    text = default_config_path().read_text()
    assert 'tl_source = "consistent"' in text
    cfg.write_text(text.replace('tl_source = "consistent"', 'tl_source = "model"').replace("max_evaluations = 60", "max_evaluations = 8"))
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "v.json"
    result = runner.invoke(app, ["validate", *files, "--train", "run_09", "-w", str(tmp_path / "w"), "-c", str(cfg), "--json", str(out)])
    assert result.exit_code == 0, result.output
    greybox = read_artifact(tmp_path / "w" / "run_09" / "greybox.h5", "greybox")
    assert greybox.attrs["estimation"]["info"]["tl"] == "model"
    assert greybox.attrs["T_L"]["inputs"] == ["D_m", "dp"] and "armax" in greybox.attrs["T_L"]["source"]
    assert "tl_model/model/a" in greybox.datasets and "tl_model/normalisation/u_mean" in greybox.datasets
    consistent = runner.invoke(app, ["validate", *files, "--train", "run_09", "-w", str(tmp_path / "w2"), "--json", str(tmp_path / "c.json")])
    assert consistent.exit_code == 0
    # Without the measured Δp reaching the model through TL, the held-out pressure is far worse.
    assert json.loads(out.read_text())["run_05"]["p"] < json.loads((tmp_path / "c.json").read_text())["run_05"]["p"] - 20
