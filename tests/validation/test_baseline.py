"""``hstid compare``: every score side by side, a regression fails."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from hstid.cli import app
from hstid.validation.baseline import collect_scores, compare_scores

runner = CliRunner()

VALIDATE = {
    "run_05": {"p": 90.0, "n_p": 60.0, "n_m": 85.0, "rmse": {"p": 5.0}, "initial_state": "measured"}
}
FIT = {
    "scores": {
        "run_05": {
            "T_d": {
                "armax": {"fit_percent": 80.0, "rmse": 9.0},
                "oe": {"fit_percent": None, "rmse": None},
            }
        }
    }
}


def test_collect_finds_fit_percent_and_signal_scores_only():
    assert collect_scores(VALIDATE) == {"run_05/p": 90.0, "run_05/n_p": 60.0, "run_05/n_m": 85.0}
    assert collect_scores(FIT) == {
        "scores/run_05/T_d/armax/fit_percent": 80.0,
        "scores/run_05/T_d/oe/fit_percent": None,
    }


def test_drop_beyond_margin_is_a_regression_and_within_is_not():
    new = json.loads(json.dumps(VALIDATE))
    new["run_05"]["p"] = 89.5
    new["run_05"]["n_m"] = 80.0
    changes = {c.path: c for c in compare_scores(VALIDATE, new, max_drop=1.0)}
    assert not changes["run_05/p"].regression
    assert changes["run_05/n_m"].regression and changes["run_05/n_m"].change == -5.0


def test_missing_or_unstable_score_is_a_regression():
    new = {"run_05": {"p": None, "n_p": 61.0}}
    changes = {c.path: c for c in compare_scores(VALIDATE, new)}
    assert changes["run_05/p"].regression and changes["run_05/n_m"].regression
    assert not changes["run_05/n_p"].regression


def test_cli_exit_codes(tmp_path):
    base, same, worse = (tmp_path / f"{n}.json" for n in ("base", "same", "worse"))
    base.write_text(json.dumps(VALIDATE))
    same.write_text(json.dumps(VALIDATE))
    w = json.loads(json.dumps(VALIDATE))
    w["run_05"]["n_p"] = 50.0
    worse.write_text(json.dumps(w))
    ok = runner.invoke(app, ["compare", str(base), str(same)])
    assert ok.exit_code == 0 and "no regression among 3 scores" in ok.stdout
    bad = runner.invoke(app, ["compare", str(base), str(worse), "--max-drop", "2"])
    assert bad.exit_code == 3 and "REGRESSION" in bad.stdout and "run_05/n_p" in bad.stdout
    assert runner.invoke(app, ["compare", str(base), str(worse), "--max-drop", "20"]).exit_code == 0
    result = runner.invoke(app, ["compare", str(base), str(worse), "--json", "-"])
    assert json.loads(result.stdout)["regressions"] == 1
    (tmp_path / "bad.json").write_text("{not json")
    err = runner.invoke(app, ["compare", str(base), str(tmp_path / "bad.json")])
    assert err.exit_code == 2 and "not valid JSON" in err.stderr


def test_compare_refuses_what_cannot_be_compared(tmp_path):
    base, empty, other = (tmp_path / f"{n}.json" for n in ("base", "empty", "other"))
    base.write_text(json.dumps(VALIDATE))
    empty.write_text("{}")
    other.write_text(json.dumps(FIT))
    for args, message in [
        ([str(empty), str(base)], "the baseline holds no score"),
        ([str(base), str(other)], "share no score"),
        ([str(base), str(base), "--max-drop", "nan"], "finite number"),
        ([str(base), str(base), "--max-drop", "-1"], "finite number"),
    ]:
        result = runner.invoke(app, ["compare", *args])
        assert result.exit_code == 2 and message in result.stderr, result.stderr


def test_a_nan_score_is_a_regression():
    changes = {
        c.path: c
        for c in compare_scores(VALIDATE, {"run_05": {"p": float("nan"), "n_p": 60.0, "n_m": 85.0}})
    }
    assert changes["run_05/p"].regression and not changes["run_05/n_p"].regression
