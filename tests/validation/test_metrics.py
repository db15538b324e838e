"""Fit scores and compare (MATLAB definitions)."""

import json
import warnings

import numpy as np
import pytest
from scipy.signal import lfilter

from hstid.estimators.polynomial import PolynomialModel
from hstid.estimators.scaling import Normalisation, ScaledModel
from hstid.validation.metrics import compare, fit_percent, is_bounded, rmse


def test_fit_percent_hand_values():
    y = np.array([1.0, 2.0, 3.0, 4.0])
    y_hat = np.array([1.0, 2.0, 3.0, 5.0])
    # ||y - yhat|| = 1, ||y - mean|| = sqrt(2.25 + 0.25 + 0.25 + 2.25) = sqrt(5)
    assert fit_percent(y, y_hat) == pytest.approx(
        100 * (1 - 1 / np.sqrt(5)), abs=1e-12
    )  # 55.27864045
    assert fit_percent(y, y_hat) == pytest.approx(55.27864045, abs=1e-8)
    assert rmse(y, y_hat) == pytest.approx(0.5, abs=1e-15)  # sqrt(1/4)


def test_fit_percent_matlab_definition_known_case():
    # MATLAB: fit = 100*(1 - goodnessOfFit(yhat, y, 'NRMSE')), NRMSE = ||y - yhat|| / ||y - mean(y)||.
    # y = [0 1 0 -1], yhat = [0 0.5 0 -0.5]: ||e|| = sqrt(0.5), ||y - 0|| = sqrt(2) -> fit = 50 %.
    assert fit_percent([0, 1, 0, -1], [0, 0.5, 0, -0.5]) == pytest.approx(50.0, abs=1e-12)
    # A predictor twice as far from the data as the mean is -100 %.
    assert fit_percent([0, 1, 0, -1], [0, -1, 0, 1]) == pytest.approx(-100.0, abs=1e-12)


def test_fit_percent_perfect_and_mean():
    y = np.random.default_rng(0).standard_normal(100)
    assert fit_percent(y, y) == 100.0
    assert fit_percent(y, np.full(100, y.mean())) == pytest.approx(0.0, abs=1e-12)
    assert fit_percent(np.ones(5), np.ones(5)) == 100.0
    assert fit_percent(np.ones(5), np.zeros(5)) == -np.inf


def test_fit_percent_rejects_mismatch():
    with pytest.raises(ValueError, match="samples"):
        fit_percent(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="no samples"):
        rmse([], [])


def _model_and_data(seed=1, n=500):
    model = PolynomialModel([1, -1.5, 0.7], [[1.0, 0.5]], [1], c=[1, 0.3])
    rng = np.random.default_rng(seed)
    u = rng.standard_normal(n)
    y = lfilter([0, 1.0, 0.5], model.a, u) + lfilter(model.c, model.a, 0.2 * rng.standard_normal(n))
    return model, u, y


def test_compare_scores_only_after_max_lag_and_states_mode():
    model, u, y = _model_and_data()
    m = model.max_lag
    res = compare(model, u, y)
    assert res.mode == "simulation" and res.initial == "measured" and res.horizon is None
    assert res.start == m and res.n_scored == len(y) - m
    np.testing.assert_array_equal(res.y_hat[:m], y[:m])
    assert res.fit_percent == pytest.approx(fit_percent(y[m:], res.y_hat[m:]))
    assert res.rmse == pytest.approx(rmse(y[m:], res.y_hat[m:]))
    d = res.to_dict()
    assert d["mode"] == "simulation" and d["scored_from_sample"] == m and "max_lag" in d["note"]
    assert res.stable and d["stable"] is True and d["fit_percent"] == res.fit_percent


def test_compare_prediction_beats_simulation_and_zero_policy_differs():
    model, u, y = _model_and_data()
    sim = compare(model, u, y)
    one = compare(model, u, y, mode=1)
    five = compare(model, u, y, mode=5)
    assert one.mode == "1-step prediction" and five.horizon == 5
    assert one.fit_percent > five.fit_percent > sim.fit_percent
    zero = compare(model, u, y, initial="zero")
    assert zero.initial == "zero"
    assert zero.fit_percent != sim.fit_percent


def test_compare_rejects_bad_mode():
    model, u, y = _model_and_data()
    with pytest.raises(ValueError, match="measured"):
        compare(model, u, y, mode=2, initial="zero")
    with pytest.raises(ValueError, match="mode"):
        compare(model, u, y, mode=0)
    with pytest.raises(ValueError, match="initial"):
        compare(model, u, y, initial="estimate")


# ----------------------------------------------------------------------------- unstable models
def _unstable_cases():
    rng = np.random.default_rng(12)
    u = rng.standard_normal((3000, 2))
    y = lfilter([0, 0.5], [1, -0.9], u[:, 0]) + 0.1 * rng.standard_normal(3000)
    overflow = PolynomialModel([1, -1.5], [[1.0], [0.2]], [1, 1])  # 1.5^3000: inf, then nan
    diverging = PolynomialModel([1, -1.01], [[1.0], [0.2]], [1, 1])  # 1.01^3000 ~ 1e13: finite
    unstable_oe = PolynomialModel(
        [1.0], [[1.0], [0.2]], [1, 1], f=[[1, -0.9], [1, -1.4]], family="oe"
    )
    return u, y, [overflow, diverging, unstable_oe]


@pytest.mark.parametrize("case", [0, 1, 2])
@pytest.mark.parametrize("initial", ["measured", "zero"])
def test_compare_unstable_model_is_flagged_without_warnings(case, initial):
    u, y, models = _unstable_cases()
    model = models[case]
    assert not model.is_stable()
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # any overflow/invalid RuntimeWarning fails the test
        res = compare(model, u, y, initial=initial)
        scaled = compare(
            ScaledModel(model, Normalisation(np.zeros(2), np.ones(2), 3.0, 1e3)),
            u,
            1e3 * y + 3.0,
            initial=initial,
        )
    for r in (res, scaled):
        assert r.stable is False
        assert np.isnan(r.fit_percent) and np.isnan(r.rmse)
        d = r.to_dict()
        assert d["fit_percent"] is None and d["rmse"] is None and d["stable"] is False
        again = json.loads(json.dumps(d, allow_nan=False))  # strict JSON: no NaN/Infinity tokens
        assert again["fit_percent"] is None and again["mode"] == "simulation"
        assert r.y_hat.shape == y.shape


def test_compare_unstable_arx_one_step_prediction_is_still_scored():
    # The one-step ARX predictor is FIR in the data: bounded even for an unstable A.
    u, y, models = _unstable_cases()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = compare(models[0], u, y, mode=1)
    assert res.stable and np.isfinite(res.fit_percent) and res.to_dict()["stable"] is True


def test_is_bounded_threshold():
    y = np.array([0.0, 1.0, -1.0])  # range 2: the bound is 1e6 * 3
    assert is_bounded([0.0, 2.9e6, 0.0], y)
    assert not is_bounded([0.0, 3.1e6, 0.0], y)
    assert not is_bounded([0.0, np.inf, 0.0], y) and not is_bounded([np.nan, 0.0, 0.0], y)
    assert is_bounded(np.zeros(3), np.zeros(3))
