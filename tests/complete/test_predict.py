"""k-step prediction (hstid.complete.predict, hstid predict): the forward runs against the exact
linear k-step prediction of a Kalman filter, persistence, the black box and the scores by hand,
and the CLI's JSON contract and artifact on a short virtual campaign."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.complete.predict import (
    BlackBoxPredictor,
    blackbox_signals,
    fit_blackbox,
    forward_predictions,
    held_readings,
    horizon_steps,
    persistence,
    score_horizon,
)
from hstid.errors import InputError
from hstid.estimators.kalman import kalman_filter, linear_transition
from hstid.stages.predict import check_horizons
from hstid.validation.metrics import fit_percent


def _linear_system(seed: int = 3, n: int = 400):
    """A stable 2-state system with one input, simulated with process and reading noise."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.95, 0.1], [-0.08, 0.9]])
    B = np.array([[0.0], [0.5]])
    u = np.sin(np.arange(n) / 15.0)[:, None] + 0.3 * rng.standard_normal((n, 1))
    x = np.zeros((n, 2))
    for k in range(n - 1):
        x[k + 1] = A @ x[k] + B @ u[k] + 0.05 * rng.standard_normal(2)
    y = x[:, :1] + 0.1 * rng.standard_normal((n, 1))
    return A, B, u, y


def test_forward_runs_are_the_exact_k_step_prediction_of_the_kalman_filter():
    A, B, u, y = _linear_system()
    args = (A, B, u)
    res = kalman_filter(
        linear_transition, args, np.zeros(2), np.eye(2), 0.0025 * np.eye(2), [[1.0, 0.0]], [0.01], y
    )
    steps = [7, 1, 3]
    out = forward_predictions(linear_transition, args, res.x_filt, steps)
    assert out.shape == (3, y.shape[0], 2)
    # one step ahead is the filter's own prediction x̂_{t|t-1}, bit for bit
    assert np.array_equal(out[1, 1:], res.x_pred[1:])
    for i, k in enumerate(steps):
        assert np.all(np.isnan(out[i, :k]))
        for t in (k, 50, 399):
            x = res.x_filt[t - k]
            for j in range(t - k, t):  # x̂_{t|t-k} = A^k x̂_{t-k|t-k} + Σ A^(t-1-j) B u_j
                x = A @ x + B @ u[j]
            np.testing.assert_allclose(out[i, t], x, rtol=1e-12, atol=1e-14)


def test_a_start_that_is_not_finite_predicts_nothing():
    A, B, u, _ = _linear_system(n=30)
    x = np.ones((30, 2))
    x[10] = np.nan
    out = forward_predictions(linear_transition, (A, B, u), x, [2])
    assert np.isnan(out[0, 12]).all() and np.isfinite(out[0, 13]).all()
    with pytest.raises(ValueError, match="at least one sample"):
        forward_predictions(linear_transition, (A, B, u), x, [0])


def test_persistence_and_held_readings():
    y = np.arange(6.0)
    assert np.array_equal(persistence(y, 2), [np.nan, np.nan, 0, 1, 2, 3], equal_nan=True)
    assert np.all(np.isnan(persistence(y, 6))) and np.all(np.isnan(persistence(y, 9)))
    mask = np.array([False, True, False, False, True, False])
    held = held_readings(10 * y, mask)
    assert np.array_equal(held, [np.nan, 10, 10, 10, 40, 40], equal_nan=True)
    both = held_readings(np.column_stack([y, -y]), np.column_stack([mask, mask]))
    assert np.array_equal(both[:, 1], -held / 10, equal_nan=True)


def test_horizons_in_samples_and_as_written():
    assert horizon_steps([0.1, 0.5, 1.0], 0.01).tolist() == [10, 50, 100]
    with pytest.raises(ValueError, match="whole number"):
        horizon_steps([0.015], 0.01)
    with pytest.raises(ValueError, match="whole number"):
        horizon_steps([0.004], 0.01)
    assert check_horizons("0.1, 0.5,1.0") == [("0.1", 0.1), ("0.5", 0.5), ("1.0", 1.0)]
    for bad, message in (
        ("", "empty"),
        ("0.5,x", "not a number"),
        ("-1", "not a positive"),
        ("0.5,0.50", "again"),
    ):
        with pytest.raises(InputError, match=message):
            check_horizons(bad)


def test_scores_by_hand_on_the_same_samples():
    rng = np.random.default_rng(0)
    n = 1000
    p = 1e7 + 1e6 * np.sin(np.arange(n) / 40.0) + 1e5 * rng.standard_normal(n)
    model = p + 2e5
    pers = persistence(p, 5)
    bb = p + 1e5 * rng.standard_normal(n)
    bb[100] = np.nan  # a sample one predictor misses is scored for none
    omega = np.column_stack([np.full(n, 150.0) + np.arange(n) / 100, np.linspace(0, 100, n)])
    s = score_horizon(p, model, pers, bb, omega, omega + 1.0)
    ok = np.isfinite(pers) & np.isfinite(bb)
    assert s["n_samples"] == ok.sum() == n - 6 and s["model_valid_fraction"] == 1.0
    assert s["p"] == round(fit_percent(p[ok], model[ok]), 3)
    assert s["persistence"] == round(fit_percent(p[ok], pers[ok]), 3)
    assert s["blackbox"] == round(fit_percent(p[ok], bb[ok]), 3)
    assert s["p_rmse_bar"] == pytest.approx(2.0) and s["peak_rmse_bar"] == pytest.approx(2.0)
    peaks = ok & (p > np.percentile(p, 99))
    assert s["n_peaks"] == peaks.sum() and 5 <= s["n_peaks"] <= 10
    expect = np.sqrt(np.mean((p[peaks] - pers[peaks]) ** 2)) / 1e5
    assert s["peak_rmse_bar_persistence"] == pytest.approx(expect, abs=1e-4)
    assert s["omega_p_rmse_rpm"] == pytest.approx(60 / (2 * np.pi), abs=1e-4)
    without = score_horizon(p, model, pers, None, omega, omega + 1.0)  # no black box
    assert without["n_samples"] == n - 5 and without["p_rmse_bar"] == pytest.approx(2.0)
    assert (
        without["blackbox"]
        is without["blackbox_rmse_bar"]
        is without["peak_rmse_bar_blackbox"]
        is None
    )
    assert sorted(without) == sorted(s)
    model[:500] = np.nan
    assert score_horizon(p, model, pers, bb, omega, omega)["model_valid_fraction"] < 0.51


def _blackbox_run(rng, n=3000, k=10):
    """p driven by Dp through a lag, with known speeds: p(t) = 0.9 p(t−k) + g Dp(t) + noise."""
    d_p = 1e-5 * (1 + 0.3 * np.sin(np.arange(n) / 70.0) + 0.05 * rng.standard_normal(n))
    d_m = np.full(n, 2e-5) + 1e-7 * rng.standard_normal(n)
    p = np.full(n, 1e7)
    for t in range(k, n):
        p[t] = 0.9 * p[t - k] + 1e11 * d_p[t] + 2e4 * rng.standard_normal()
    mask = np.arange(n) % 10 == 0
    omega = held_readings(np.column_stack([150 + 0 * p, 1e-6 * p]), np.column_stack([mask, mask]))
    return blackbox_signals(p, omega, d_p, d_m)


def test_the_black_box_recovers_a_k_step_relation_and_is_at_least_persistence():
    rng = np.random.default_rng(5)
    train, test = _blackbox_run(rng), _blackbox_run(rng)
    bb = fit_blackbox([train], 10)
    assert isinstance(bb, BlackBoxPredictor) and bb.k == 10 and bb.lags in (2, 5, 10, 20)
    y_hat = bb.predict(test)
    assert np.all(np.isnan(y_hat[: bb.max_lag])) and bb.max_lag >= 10
    ok = np.isfinite(y_hat)
    p = test[:, 0]
    assert fit_percent(p[ok], y_hat[ok]) > fit_percent(p[ok], persistence(p, 10)[ok]) + 5
    on_train = bb.predict(train)
    ok = np.isfinite(on_train) & (np.arange(p.size) >= 10)
    assert fit_percent(train[ok, 0], on_train[ok]) >= fit_percent(
        train[ok, 0], persistence(train[:, 0], 10)[ok]
    )


# --------------------------------------------------------------------------- CLI


def _app():
    from hstid.cli import app

    return app


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """Two short runs of a drawn plant: ``hstid predict --nominal`` on them, horizons 0.01 and 1.0 s."""
    base = tmp_path_factory.mktemp("predict")
    args = ["simulate", "--campaign", "thesis", "--seed", "62", "--out", str(base / "c")]
    args += [
        "--duration-scale",
        "0.1",
        "--plant-variation",
        "1",
        "--run",
        "run_09",
        "--run",
        "run_05",
    ]
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output
    files = [str(p) for p in sorted((base / "c").glob("run_*.csv"))]
    args = ["predict", *files, "--train", "run_09", "--workdir", str(base / "w"), "--nominal"]
    args += [
        "--horizon",
        "0.01,1.0",
        "--json",
        str(base / "p.json"),
        "--plots",
        str(base / "plots"),
    ]
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output
    return base, files


def test_cli_json_contract(campaign):
    base, _ = campaign
    data = json.loads((base / "p.json").read_text())
    assert data["horizons_s"] == [0.01, 1.0] and data["parameters"] == "nominal"
    assert sorted(data["runs"]) == ["run_05", "run_09"]
    for scores in data["runs"].values():
        assert sorted(scores) == ["0.01", "1.0"]  # as written on the command line
        for s in scores.values():
            assert {"p", "persistence", "blackbox", "peak_rmse_bar"} <= set(s)
            assert all(isinstance(s[k], float) for k in ("p", "persistence", "blackbox"))
    assert data["blackbox"]["1.0"]["k"] == 100
    assert sorted(p.name for p in (base / "plots").glob("*.png")) == [
        "predict_run_05.png",
        "predict_run_09.png",
    ]


def test_cli_artifact_one_step_is_the_observers_prediction_with_lineage(campaign):
    from hstid.io.artifacts import read_artifact

    base, _ = campaign
    pred = read_artifact(base / "w" / "run_05" / "predict.h5", "predict")
    obs = read_artifact(base / "w" / "run_05" / "observe.h5", "observe")
    one = pred.datasets["horizon_0.01/p"]
    assert np.isnan(one[0])
    # the model rebuilt from observe.h5's record predicts one step as the filter did
    assert np.array_equal(one[1:], obs.datasets["predicted/p"][1:])
    assert pred.attrs["horizon_samples"] == [1, 100] and pred.attrs["train"] == ["run_09"]
    parents = {(p.resolve(pred.path).parent.name, p.resolve(pred.path).name) for p in pred.parents}
    assert {("run_05", "observe.h5"), ("run_05", "torque.h5"), ("run_09", "torque.h5")} <= parents
    assert (
        pred.attrs["scores"]["1.0"]["p"]
        == json.loads((base / "p.json").read_text())["runs"]["run_05"]["1.0"]["p"]
    )


def test_cli_refuses_a_bad_horizon_before_any_work(tmp_path):
    r = CliRunner().invoke(
        _app(),
        ["predict", str(tmp_path / "x.csv"), "--horizon", "0", "--workdir", str(tmp_path / "w")],
    )
    assert r.exit_code == 2 and "--horizon" in r.output and "positive" in r.output
    assert not (tmp_path / "w").exists()


def test_cli_refuses_a_horizon_off_the_sample_grid_in_one_line(campaign, tmp_path):
    base, files = campaign
    r = CliRunner().invoke(
        _app(),
        ["predict", *files, "--train", "run_09", "--workdir", str(base / "w"), "--nominal"]
        + ["--horizon", "0.015"],
    )
    assert r.exit_code == 2
    assert "--horizon" in r.stderr and "whole number of samples" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
