"""Residual whiteness and input-independence tests (MATLAB resid)."""

import numpy as np
import pytest
from scipy.signal import lfilter

from hstid.estimators.arx import arx
from hstid.validation.residuals import resid


def test_bounds_and_white_residual_passes():
    rng = np.random.default_rng(0)
    e = rng.standard_normal(4000)
    u = rng.standard_normal((4000, 2))
    res = resid(e, u, max_lag=25)
    assert res.bound == pytest.approx(2.58 / np.sqrt(4000))
    assert res.autocorr[0] == pytest.approx(1.0)
    assert res.autocorr.shape == (26,) and res.crosscorr.shape == (2, 51)
    assert res.k_allowed_auto == 2  # 99 % quantile of Binomial(25, 0.01)
    assert res.whiteness_pass and all(res.independence_pass) and res.passed
    assert res.p_auto > 0.01


def test_coloured_residual_detected():
    rng = np.random.default_rng(1)
    e = lfilter([1.0], [1, -0.5], rng.standard_normal(4000))  # AR(1): r(1) = 0.5
    res = resid(e, max_lag=25)
    assert not res.whiteness_pass
    assert 1 in res.auto_outside
    assert res.autocorr[1] == pytest.approx(0.5, abs=0.05)
    assert res.crosscorr.shape == (0, 51)


def test_input_correlation_detected_at_the_right_lag():
    rng = np.random.default_rng(2)
    u = rng.standard_normal(4000)
    e = rng.standard_normal(4000)
    e[2:] += 0.5 * u[:-2]  # eps(t) contains u(t-2): missing dynamics at tau = +2
    res = resid(e, u, max_lag=10)
    assert res.independence_pass == [False]
    assert 2 in res.cross_outside[0]
    assert res.crosscorr[0, list(res.cross_lags).index(2)] > 0.3


def test_model_residuals_true_vs_underfitted_order():
    rng = np.random.default_rng(3)
    n = 5000
    u = rng.standard_normal(n)
    a = [1, -1.5, 0.7]
    y = lfilter([0, 1.0, 0.5], a, u) + lfilter([1.0], a, 0.1 * rng.standard_normal(n))
    uv = rng.standard_normal(n)
    yv = lfilter([0, 1.0, 0.5], a, uv) + lfilter([1.0], a, 0.1 * rng.standard_normal(n))
    good = resid(arx((u, y), 2, 2, 1).model, uv, yv)
    bad = resid(arx((u, y), 1, 1, 1).model, uv, yv)
    assert good.passed
    assert not bad.whiteness_pass and not bad.independence_pass[0]
    assert good.n_samples == n - 2


def test_to_dict_and_to_pandas():
    rng = np.random.default_rng(4)
    res = resid(rng.standard_normal(500), rng.standard_normal(500), max_lag=5)
    d = res.to_dict()
    assert d["confidence"] == 0.99 and len(d["whiteness"]["autocorr"]) == 6
    assert d["independence"][0]["input"] == 0
    df = res.to_pandas()
    assert len(df) == 6 + 11
    assert set(df.columns) == {"test", "input", "lag", "value", "bound", "outside"}


def test_resid_rejects_bad_arguments():
    with pytest.raises(ValueError, match="max_lag"):
        resid(np.zeros(100), max_lag=0)
    with pytest.raises(ValueError, match="too few"):
        resid(np.random.default_rng(0).standard_normal(20), max_lag=25)
    with pytest.raises(ValueError, match="constant"):
        resid(np.ones(100), max_lag=5)
    with pytest.raises(ValueError, match="give u and y"):
        resid(arx((np.arange(50.0), np.arange(50.0) ** 0.5), 1, 1, 1).model)
