"""``hstid greybox`` and ``hstid validate`` through the CLI (fast: two runs)."""

from __future__ import annotations

import json
from pathlib import Path

from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import default_config_path
from hstid.io.artifacts import read_artifact, read_header

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"
runner = CliRunner()


def test_validate_scores_every_run_and_writes_artifacts(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "validate.json"
    result = runner.invoke(
        app,
        ["validate", *files, "--train", "run_09", "-w", str(tmp_path / "w"), "--json", str(out)],
    )
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    assert scores.pop("horizons_s") == [0.1, 0.5, 1.0]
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
    assert all(s["greybox_skipped"] is False for s in scores.values())
    # Called again: greybox.h5 is up to date, so the model is read back, not estimated, and
    # every score (and the printed table) is the same to the last digit.
    again = tmp_path / "again.json"
    second = runner.invoke(
        app,
        ["validate", *files, "--train", "run_09", "-w", str(tmp_path / "w"), "--json", str(again)],
    )
    assert second.exit_code == 0, second.output
    assert "greybox: up to date, skipped" in second.stderr
    assert (
        read_header(tmp_path / "w" / "run_09" / "greybox.h5").header == greybox.header
    )  # not rewritten
    rescored = json.loads(again.read_text())
    assert rescored.pop("horizons_s") == [0.1, 0.5, 1.0]
    assert all(s.pop("greybox_skipped") is True for s in rescored.values())
    assert rescored == {
        run: {k: v for k, v in s.items() if k != "greybox_skipped"} for run, s in scores.items()
    }
    assert second.stdout == result.stdout


def _small_config(tmp_path, max_evaluations: int) -> str:
    cfg = tmp_path / f"max{max_evaluations}.toml"
    text = default_config_path().read_text()
    assert "max_evaluations = 60" in text
    cfg.write_text(text.replace("max_evaluations = 60", f"max_evaluations = {max_evaluations}"))
    return str(cfg)


def test_greybox_reuses_its_artifact_until_the_config_changes_or_force(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    work = tmp_path / "w"

    def greybox(config: str, *extra: str) -> tuple[str, dict]:
        out = tmp_path / "g.json"
        result = runner.invoke(
            app,
            [
                "greybox",
                *files,
                "--train",
                "run_09",
                "-w",
                str(work),
                "-c",
                config,
                "--json",
                str(out),
                *extra,
            ],
        )
        assert result.exit_code == 0, result.output
        return result.stderr, json.loads(out.read_text())

    first_err, first = greybox(_small_config(tmp_path, 6))
    assert first["skipped"] is False and "skipped" not in first_err
    err, again = greybox(_small_config(tmp_path, 6))
    assert again["skipped"] is True and "greybox: up to date, skipped" in err
    assert {**again, "skipped": False} == first  # the stored estimation record, unchanged
    # An edit of [greybox] max_evaluations estimates again ...
    err, changed = greybox(_small_config(tmp_path, 5))
    assert changed["skipped"] is False and "skipped" not in err
    # ... and so does --force, on a config the artifact is up to date with.
    out = tmp_path / "v.json"
    validated = runner.invoke(
        app,
        [
            "validate",
            *files,
            "--train",
            "run_09",
            "-w",
            str(work),
            "-c",
            _small_config(tmp_path, 5),
            "--force",
            "--json",
            str(out),
        ],
    )
    assert validated.exit_code == 0, validated.output
    runs = {k: v for k, v in json.loads(out.read_text()).items() if k != "horizons_s"}
    assert not any(s["greybox_skipped"] for s in runs.values())
    assert "skipped" not in validated.stderr


def test_validate_with_an_unknown_training_run_is_a_clear_error(tmp_path):
    result = runner.invoke(
        app, ["validate", str(DATA / "run_05.csv.gz"), "--train", "run_09", "-w", str(tmp_path)]
    )
    assert result.exit_code == 2
    assert "training run 'run_09' is not among the runs given" in result.stderr


def test_a_tl_model_in_the_loop_replaces_the_back_calculated_tl(tmp_path):
    """``tl_source = "model"``: the TL model is fitted, stored and run in the loop."""
    cfg = tmp_path / "tl.toml"
    text = default_config_path().read_text()
    assert 'tl_source = "consistent"' in text
    cfg.write_text(
        text.replace('tl_source = "consistent"', 'tl_source = "model"').replace(
            "max_evaluations = 60", "max_evaluations = 8"
        )
    )
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "v.json"
    result = runner.invoke(
        app,
        [
            "validate",
            *files,
            "--train",
            "run_09",
            "-w",
            str(tmp_path / "w"),
            "-c",
            str(cfg),
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    greybox = read_artifact(tmp_path / "w" / "run_09" / "greybox.h5", "greybox")
    assert greybox.attrs["estimation"]["info"]["tl"] == "model"
    assert (
        greybox.attrs["tl_model"]["inputs"] == ["D_m", "dp"]
        and greybox.attrs["tl_model"]["family"] == "armax"
    )
    assert "armax TL model in the loop" in greybox.attrs["T_L"]
    assert (
        "tl_model/model/a" in greybox.datasets
        and "tl_model/normalisation/u_mean" in greybox.datasets
    )
    consistent = runner.invoke(
        app,
        [
            "validate",
            *files,
            "--train",
            "run_09",
            "-w",
            str(tmp_path / "w2"),
            "--json",
            str(tmp_path / "c.json"),
        ],
    )
    assert consistent.exit_code == 0
    # Without the measured Δp reaching the model through TL, the held-out pressure is far worse.
    assert (
        json.loads(out.read_text())["run_05"]["p"]
        < json.loads((tmp_path / "c.json").read_text())["run_05"]["p"] - 20
    )
