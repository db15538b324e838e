"""``hstid validate``'s k-step prediction scores through the CLI: the same numbers as
``hstid predict`` on the same files, training run and workdir (fast: 20 s of two runs, a
short grey-box estimate)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import default_config_path
from hstid.io.artifacts import read_artifact

from conftest import short_bundled_runs, short_greybox_config, synthetic_run, write_csv

RUNS = ("run_05", "run_09")
runner = CliRunner()


@pytest.fixture(scope="module")
def short_files(tmp_path_factory) -> list[str]:
    return short_bundled_runs(tmp_path_factory.mktemp("raw") / "runs")


@pytest.fixture(scope="module")
def reports(tmp_path_factory, short_files):
    """validate's and predict's JSON on the same files and workdir, validate's stdout, the workdir."""
    base = tmp_path_factory.mktemp("validate_predict")
    files, cfg, work = short_files, short_greybox_config(base), base / "w"
    common = [*files, "--train", "run_09", "-w", str(work), "-c", cfg]
    val = runner.invoke(
        app, ["validate", *common, "--horizon", "0.1,0.5", "--json", str(base / "v.json")]
    )
    assert val.exit_code == 0, val.output
    pred = runner.invoke(
        app, ["predict", *common, "--horizon", "0.1,0.5", "--json", str(base / "p.json")]
    )
    assert pred.exit_code == 0, pred.output
    loaded = (json.loads((base / n).read_text()) for n in ("v.json", "p.json"))
    return *loaded, val.stdout, work


def test_validate_reports_the_prediction_scores_of_predict(reports):
    validated, predicted, _, _ = reports
    assert validated["horizons_s"] == predicted["horizons_s"] == [0.1, 0.5]
    assert sorted(validated) == ["horizons_s", *RUNS]
    for run in RUNS:
        scores = validated[run]
        assert {"p", "n_p", "n_m", "rmse", "stable", "greybox_skipped"} <= set(scores)
        assert sorted(scores["prediction"]) == ["0.1", "0.5"]
        for s in scores["prediction"].values():
            assert {"p", "persistence", "blackbox", "peak_rmse_bar"} <= set(s)
        # The observer with the model validate estimated, as predict runs it from the same greybox.h5.
        assert scores["prediction"] == predicted["runs"][run]


def test_validate_prints_and_stores_the_predictions(reports):
    validated, _, stdout, work = reports
    assert "k-step prediction from the observer" in stdout
    s = validated["run_05"]["prediction"]["0.5"]
    assert f"{s['p']:.1f} / {s['persistence']:.1f}" in stdout
    art = read_artifact(work / "run_09" / "validate.h5", "validate")
    assert art.attrs["horizons_s"] == [0.1, 0.5]
    assert art.attrs["horizon_labels"] == ["0.1", "0.5"]
    assert art.attrs["horizon_samples"] == [10, 50]
    assert art.attrs["prediction"]["run_05"] == validated["run_05"]["prediction"]
    assert art.attrs["scores"]["run_05"]["p"] == validated["run_05"]["p"]
    for name in ("p", "omega_p", "omega_m", "persistence", "blackbox"):
        assert f"run_05/prediction/horizon_0.5/{name}" in art.datasets
    assert art.units["run_05/prediction/horizon_0.5/omega_m"] == "rad/s"
    assert {Path(p.path).name for p in art.parents} >= {"greybox.h5", "torque.h5", "ingest.h5"}


@pytest.mark.parametrize(
    ("horizon", "expected"),
    [
        ("0", "--horizon: '0' is not a positive number of seconds"),
        ("0.1,x", "--horizon: 'x' is not a number of seconds"),
        ("0.5,0.50", "--horizon: '0.50' is the horizon '0.5' again"),
        ("0.005", "--horizon: 0.005 s is not a positive whole number of samples of 0.01 s"),
    ],
)
def test_a_bad_horizon_is_one_clear_line(tmp_path, short_files, horizon, expected):
    work = tmp_path / "w"
    result = runner.invoke(
        app, ["validate", *short_files, "--train", "run_09", "-w", str(work), "--horizon", horizon]
    )
    assert result.exit_code == 2, result.output
    line = result.stderr.strip()
    assert "\n" not in line and expected in line
    assert not (work / "run_09" / "greybox.h5").exists()  # refused before the estimation


def test_an_effect_the_observer_cannot_carry_skips_the_predictions_with_a_reason(tmp_path):
    cfg = tmp_path / "lag.toml"
    text = default_config_path().read_text().replace("max_evaluations = 60", "max_evaluations = 3")
    cfg.write_text(text + "\n[greybox.effects]\nswashplate_lag = { tau = 0.1 }\n")
    run = write_csv(synthetic_run(n=2000), tmp_path / "run_01.csv")
    out = tmp_path / "v.json"
    result = runner.invoke(
        app,
        ["validate", str(run), "--train", "run_01", "-w", str(tmp_path / "w")]
        + ["-c", str(cfg), "--json", str(out)],
    )
    assert result.exit_code == 0, result.output
    assert "prediction: skipped: " in result.stderr and "swashplate_lag" in result.stderr
    report = json.loads(out.read_text())
    assert report["run_01"]["prediction"] is None and report["run_01"]["p"] is not None
    art = read_artifact(tmp_path / "w" / "run_01" / "validate.h5", "validate")
    assert "prediction" not in art.attrs
    assert "swashplate_lag" in art.attrs["prediction_skipped"]["every run"]
    assert "[greybox.effects] swashplate_lag" in result.stderr


def test_a_horizon_too_long_for_the_black_box_skips_it_and_keeps_the_free_run(
    tmp_path, short_files
):
    """18.4 s of the 18.5 s training run leave too few samples for the black box's fit; the
    model and persistence are still scored on the samples the horizon leaves."""
    work, out = tmp_path / "w", tmp_path / "v.json"
    common = [
        *short_files,
        "--train",
        "run_09",
        "-w",
        str(work),
        "-c",
        short_greybox_config(tmp_path),
    ]
    result = runner.invoke(app, ["validate", *common, "--horizon", "0.1,18.4", "--json", str(out)])
    assert result.exit_code == 0, result.output
    note = "prediction: blackbox at 18.4 s skipped: the training runs are too short ("
    (line,) = [x for x in result.stderr.splitlines() if x.startswith("prediction:")]
    assert line.startswith(note) and "for a 1840-step black-box predictor" in line
    report = json.loads(out.read_text())
    for run in RUNS:
        assert report[run]["p"] is not None and report[run]["stable"] is True
        long, short = report[run]["prediction"]["18.4"], report[run]["prediction"]["0.1"]
        assert long["blackbox"] is None and long["blackbox_rmse_bar"] is None
        assert long["p"] is not None and long["persistence"] is not None
        assert short["blackbox"] is not None
    art = read_artifact(work / "run_09" / "validate.h5", "validate")
    reason = art.attrs["prediction_skipped"]["blackbox at 18.4 s"]
    assert (
        line == f"prediction: blackbox at 18.4 s skipped: {reason}"
        and art.attrs["prediction_blackbox"]["18.4"] is None
    )
    assert art.attrs["scores"]["run_05"]["p"] == report["run_05"]["p"]
    refused = runner.invoke(app, ["predict", *common, "--horizon", "0.1,18.4"])
    assert refused.exit_code == 2 and "--train: the training runs are too short" in refused.stderr


def test_a_validation_of_other_horizons_goes_beside_the_earlier_one_never_over_it(
    reports, short_files, tmp_path
):
    work = reports[3]
    earlier = work / "run_09" / "validate.h5"
    before = earlier.read_bytes()
    cfg = short_greybox_config(tmp_path)
    again = runner.invoke(
        app,
        [
            "validate",
            *short_files,
            "--train",
            "run_09",
            "-w",
            str(work),
            "-c",
            cfg,
            "--horizon",
            "0.1",
        ],
    )
    assert again.exit_code == 0, again.output
    beside = [p for p in (work / "run_09").glob("validate-*.h5")]
    assert len(beside) == 1 and str(beside[0]) in again.stderr
    assert earlier.read_bytes() == before
    assert read_artifact(beside[0], "validate").attrs["horizon_labels"] == ["0.1"]
    assert read_artifact(earlier, "validate").attrs["horizon_labels"] == ["0.1", "0.5"]
