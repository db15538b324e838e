"""Polynomial NARX by FROLS: term recovery, ERR bookkeeping, simulation, prediction, storage.

The reference system (Billings 2013, ch. 3 style example, our coefficients):

    y(k) = 0.5 y(k-1) + 0.8 u(k-1) − 0.3 u(k-1)·y(k-1) + 0.1 u(k-2)² + e(k)

driven by uniform white noise on [-1, 1] (not ±1: u² of a binary input is the constant).
"""

from __future__ import annotations

from itertools import combinations_with_replacement

import numpy as np
import pytest

from hstid.estimators._base import Model
from hstid.estimators.narx import NarxModel, narx

TRUE = {"y(k-1)": 0.5, "u(k-1)": 0.8, "y(k-1)*u(k-1)": -0.3, "u(k-2)^2": 0.1}


def true_step(y: np.ndarray, u: np.ndarray, k: int, c: dict[str, float] = TRUE) -> float:
    """The reference model written out by hand (u is 1-D)."""
    return (
        c["y(k-1)"] * y[k - 1]
        + c["u(k-1)"] * u[k - 1]
        + c["y(k-1)*u(k-1)"] * u[k - 1] * y[k - 1]
        + c["u(k-2)^2"] * u[k - 2] ** 2
    )


def true_system(u: np.ndarray, e: np.ndarray) -> np.ndarray:
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = true_step(y, u, k) + e[k]
    return y


def experiments(noise: float, n: int = 400, seed: int = 0):
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        u = rng.uniform(-1, 1, n)
        out.append((u[:, None], true_system(u, noise * rng.standard_normal(n))))
    return out


def fit(data, **kw):
    kw = {"input_names": ["u"], "output_name": "y", "ny": 2, "nu": 2, "nk": 1, "degree": 2} | kw
    return narx(data, **kw)


@pytest.fixture(scope="module")
def noisy():
    data = experiments(noise=1e-3)
    return data, fit(data, criterion="bic")


def test_frols_recovers_terms_and_coefficients(noisy):
    data, r = noisy
    assert set(r.param_names) == set(TRUE)
    assert r.info["stopped_by"] == "bic"
    est = dict(zip(r.param_names, r.params))
    for name, value in TRUE.items():
        # Noise std 1e-3 over 796 rows gives standard errors near 1e-4: 5e-4 is ~5 sigma.
        assert est[name] == pytest.approx(value, abs=5e-4)
        assert abs(est[name] - value) < 6 * r.std_errors[r.param_names.index(name)]
    assert r.family == "narx" and isinstance(r.model, Model)
    assert r.covariance.shape == (4, 4)
    assert r.noise_variance == pytest.approx(1e-6, rel=0.2)


def test_rows_never_straddle_experiments():
    data = experiments(noise=0.0, n=200)
    r = fit(data, n_terms=4, criterion=None)
    assert r.n_samples == 2 * (200 - 2)
    # Noise-free: every row satisfies the model exactly. A row built across the junction
    # (exp 2 starts from zero, exp 1 ends elsewhere) would not, and would bias the fit.
    assert dict(zip(r.param_names, r.params)) == pytest.approx(TRUE, abs=1e-10)
    assert r.criteria["loss"] < 1e-20
    # The same data glued into one run does contain straddling rows, and no exact fit.
    glued = (np.vstack([d[0] for d in data]), np.concatenate([d[1] for d in data]))
    assert fit(glued, n_terms=4, criterion=None).criteria["loss"] > 1e-8


def test_err_values_sum_below_one_ordered_and_greedy(noisy):
    data, r = noisy
    err = np.array(r.info["err"])
    assert np.all(err > 0)
    assert err.sum() <= 1.0
    assert r.info["esr"] == pytest.approx(1.0 - err.sum())
    assert np.all(np.diff(err) <= 0)  # true for this system, not in general
    # The first term is the single candidate with the largest ERR, computed here by hand.
    rows = []
    for u, y in data:
        u = u[:, 0]
        regs = {"y(k-1)": y[1:-1], "y(k-2)": y[:-2], "u(k-1)": u[1:-1], "u(k-2)": u[:-2]}
        rows.append((regs, y[2:]))
    names = list(rows[0][0])
    target = np.concatenate([t for _, t in rows])
    best, best_err = None, -1.0
    for d in (1, 2):
        for combo in combinations_with_replacement(range(4), d):
            col = np.concatenate(
                [np.prod([reg[names[i]] for i in combo], axis=0) for reg, _ in rows]
            )
            e = (col @ target) ** 2 / (col @ col) / (target @ target)
            if e > best_err:
                best, best_err = combo, e
    assert r.param_names[0] == "u(k-1)" and best == (2,)
    assert err[0] == pytest.approx(best_err, rel=1e-12)


def test_stopping_rules():
    data = experiments(noise=1e-3)
    r = fit(data, err_tol=1e-4, criterion=None)
    assert r.info["stopped_by"] == "err_tol" and set(r.param_names) == set(TRUE)
    r = fit(data, n_terms=2, criterion=None)
    assert r.info["stopped_by"] == "n_terms" and r.param_names == ("u(k-1)", "y(k-1)")
    r = fit(data, n_terms=3, criterion="aic")
    assert len(r.param_names) == 3  # AIC still improving: the cap stops first
    path = fit(data, criterion="aic").info["criterion_path"]
    assert np.all(np.diff(path) < 0)  # accepted terms each lowered the criterion


def test_candidates_restrict_and_parse():
    data = experiments(noise=1e-3)
    cands = ["y(k-1)", "u(k-1)", "u(k-1) * y(k-1)", "u(k-2)*u(k-2)", "const"]
    r = fit(data, candidates=cands, criterion="bic")
    assert set(r.param_names) == set(TRUE)
    assert r.info["n_candidates"] == 5
    r = fit(data, candidates=["y(k-2)", "u(k-2)"], n_terms=2, criterion=None)
    assert set(r.param_names) == {"y(k-2)", "u(k-2)"}


def test_multi_input_names_and_zero_delay():
    rng = np.random.default_rng(3)
    n = 300
    u = rng.uniform(-1, 1, (n, 2))
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = 0.4 * y[k - 1] + 0.7 * u[k, 1] + 0.2 * y[k - 1] * u[k - 1, 0] + 0.3
    r = narx(
        (u, y),
        input_names=["Dp", "Dm"],
        output_name="dp",
        ny=1,
        nu=[1, 1],
        nk=[1, 0],
        degree=2,
        n_terms=4,
        criterion=None,
    )
    assert set(r.param_names) == {"dp(k-1)", "Dm(k)", "dp(k-1)*Dp(k-1)", "const"}
    np.testing.assert_allclose(r.model.simulate(u, y), y, atol=1e-10)


def test_simulation_equals_hand_loop(noisy):
    data, r = noisy
    c = dict(zip(r.param_names, r.params))
    rng = np.random.default_rng(7)
    u = rng.uniform(-1, 1, 500)
    for y_init, start in (
        (None, np.zeros(2)),
        (np.array([0.3, -0.2, 99.0]), np.array([0.3, -0.2])),
    ):
        ref = np.zeros(u.size)
        ref[:2] = start
        for k in range(2, u.size):
            ref[k] = true_step(ref, u, k, c)
        np.testing.assert_allclose(
            r.model.simulate(u[:, None], y_init), ref, rtol=1e-13, atol=1e-14
        )


def test_one_step_prediction_is_the_regression(noisy):
    data, r = noisy
    u, y = data[1]
    c = dict(zip(r.param_names, r.params))
    yhat = r.model.predict(u, y, horizon=1)
    ref = np.array([true_step(y, u[:, 0], k, c) for k in range(2, y.size)])
    np.testing.assert_array_equal(yhat[:2], y[:2])
    np.testing.assert_allclose(yhat[2:], ref, rtol=1e-12, atol=1e-14)
    resid = np.concatenate([d[1][2:] - r.model.predict(*d)[2:] for d in data])
    assert np.mean(resid**2) == pytest.approx(r.criteria["loss"], rel=1e-9)


@pytest.mark.parametrize("horizon", [2, 5])
def test_k_step_prediction_equals_brute_force(noisy, horizon):
    data, r = noisy
    u, y = data[0][0][:120], data[0][1][:120]
    c = dict(zip(r.param_names, r.params))
    ref = y.copy()
    for k in range(2, y.size):
        buf = y.copy()
        for j in range(max(k - horizon + 1, 2), k + 1):
            buf[j] = true_step(buf, u[:, 0], j, c)
        ref[k] = buf[k]
    np.testing.assert_allclose(r.model.predict(u, y, horizon), ref, rtol=1e-12, atol=1e-14)
    # Before the first measured output after the initial state, it is the simulation.
    sim = r.model.simulate(u, y)
    np.testing.assert_allclose(
        r.model.predict(u, y, horizon)[: 2 + horizon], sim[: 2 + horizon], rtol=1e-13
    )
    np.testing.assert_array_equal(r.model.predict(u, y, 10_000), sim)


def test_round_trip_through_arrays(noisy):
    _, r = noisy
    arrays, desc = r.model.to_arrays(), r.model.describe()
    assert all(isinstance(a, np.ndarray) for a in arrays.values())
    rebuilt = NarxModel.from_arrays(arrays, desc)
    assert rebuilt.term_names == list(r.param_names) == desc["terms"]
    u = np.random.default_rng(1).uniform(-1, 1, (300, 1))
    np.testing.assert_array_equal(rebuilt.simulate(u), r.model.simulate(u))
    bad = dict(desc, terms=list(reversed(desc["terms"])))
    with pytest.raises(ValueError, match="term names"):
        NarxModel.from_arrays(arrays, bad)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"ny": -1}, "ny"),
        ({"nu": [1, 2]}, "nu has 2 entries"),
        ({"nk": -1}, "nk"),
        ({"degree": 0}, "degree"),
        ({"criterion": None}, "stopping rule"),
        ({"criterion": "fpe"}, "criterion"),
        ({"candidates": ["u(k-7)"]}, "unknown regressor"),
        ({"candidates": ["u(k-1)^3"]}, "outside"),
        ({"candidates": ["u[k-1]"]}, "cannot parse"),
        ({"ny": 0, "nu": 0}, "no regressor"),
        ({"input_names": ["y"]}, "distinct"),
    ],
)
def test_bad_arguments_raise(kw, match):
    with pytest.raises(ValueError, match=match):
        fit(experiments(noise=0.0, n=50), **kw)


def test_bad_shapes_raise(noisy):
    _, r = noisy
    with pytest.raises(ValueError, match="shape"):
        r.model.simulate(np.zeros((10, 2)))
    with pytest.raises(ValueError, match="y_init"):
        r.model.simulate(np.zeros((10, 1)), np.zeros(1))
    with pytest.raises(ValueError, match="horizon"):
        r.model.predict(np.zeros((10, 1)), np.zeros(10), 0)
