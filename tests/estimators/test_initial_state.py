"""The "measured" initial-state policy of models with input denominators (F ≠ 1).

ARX/ARMAX are seeded exactly with the first ``max_lag`` measured outputs; OE (and any F ≠ 1)
estimate the initial state of every branch ``B_j/F_j`` (and of ``1/A``) by least squares over
an initial window, as MATLAB ``compare(..., InitialCondition='estimate')``. Seeding a common
denominator ``ΠF_j`` with measured outputs instead was catastrophic on the forwarder's engine
torque (F roots 0.9996 and 0.99997, B ≈ b(1 − q⁻¹)): fit −2e8 % against 84.6 % from zero.
"""

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import lfilter, lfiltic

from hstid.estimators import Normalisation, ScaledModel, oe
from hstid.estimators.armax import armax
from hstid.estimators.arx import arx
from hstid.estimators.polynomial import PolynomialModel
from hstid.stages import prepare_runs, read_run
from hstid.estimators.families import experiment_of
from hstid.validation.metrics import compare, fit_percent

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"

# The OE model hstid fits to the forwarder's normalised engine torque (run_09, inputs D_p and
# dp, oe(nb=[2, 2], nf=[2, 2], nk=[1, 1])), rounded: near-integrators nearly cancelled by B.
FORWARDER_LIKE = PolynomialModel(
    [1.0],
    [[0.0509, -0.0509], [0.0134, -0.0134]],
    [1, 1],
    f=[
        [1, -1.92858832, 0.92861765],
        [1, -1.97397545, 0.97397625],
    ],  # roots 0.99959, 0.929 / 0.99997, 0.974
    family="oe",
)


def _away_from_rest(model, seed, n, n_before=3000, noise=0.0):
    """Inputs and outputs of ``model`` over ``n`` samples that start in a non-zero state:
    a zero-state run of ``n_before + n`` samples with its first ``n_before`` cut off."""
    rng = np.random.default_rng(seed)
    u = lfilter([1.0], [1, -0.98], rng.standard_normal((n_before + n, model.n_inputs)), axis=0)
    y_true = model.simulate(u)[n_before:]
    return u[n_before:], y_true, y_true + noise * rng.standard_normal(n)


def _common_denominator_seeding(model, u, y):
    """The old realisation, for reference: A·ΠF_j y = Σ_j B_j·Π_{i≠j}F_i u_j seeded with
    the first max_lag measured outputs."""
    den = model.a
    for fj in model.f:
        den = np.convolve(den, fj)
    x = np.zeros(len(y))
    for j in range(model.n_inputs):
        num = model.b_poly(j)
        for i, fi in enumerate(model.f):
            if i != j:
                num = np.convolve(num, fi)
        x += lfilter(num, [1.0], u[:, j])
    m = model.max_lag
    zi = lfiltic([1.0], den, y[:m][::-1][: len(den) - 1])
    return np.r_[y[:m], lfilter([1.0], den, x[m:], zi=zi)[0]]


# ----------------------------------------------------------------------------- synthetic OE
def test_estimated_initial_state_tracks_true_output_from_the_first_samples():
    u, y_true, y = _away_from_rest(FORWARDER_LIKE, seed=1, n=6000, noise=0.05)
    m = FORWARDER_LIKE.max_lag
    assert abs(y_true[0]) > 1.0  # really away from rest (y std ~ 4)
    est = FORWARDER_LIKE.simulate(u, y)
    zero = FORWARDER_LIKE.simulate(u)
    err_est, err_zero = np.abs(est - y_true)[m:50], np.abs(zero - y_true)[m:50]
    # Measured: first-50-sample error 0.004 (estimated) vs 4.5 (zero state); fits against the
    # noise-free output 99.98 % vs 95.6 %.
    assert err_est.max() < 0.05, err_est.max()
    assert err_zero.max() > 1.0, err_zero.max()
    assert fit_percent(y_true[m:], est[m:]) > 99.5
    assert fit_percent(y_true[m:], est[m:]) > fit_percent(y_true[m:], zero[m:]) + 3.0
    # The common-denominator seeding this replaces: measured -9e6 %.
    assert fit_percent(y_true[m:], _common_denominator_seeding(FORWARDER_LIKE, u, y)[m:]) < -1e3


def test_estimated_initial_state_is_exact_on_noise_free_data():
    # Near-integrators (cond(Φ) ~ 5e3, the ridge biases by ~2e-7) and a general structure with
    # A, several F and an FIR branch (F = 1) beside them.
    general = PolynomialModel(
        [1, -0.5], [[0.4, 0.2], [1.0, -0.3, 0.2]], [1, 0], f=[[1, -1.6, 0.7], [1.0]]
    )
    assert general.family == "polynomial"
    for model, atol in ((FORWARDER_LIKE, 1e-5), (general, 1e-8)):
        u, y_true, _ = _away_from_rest(model, seed=2, n=4000)
        np.testing.assert_allclose(model.simulate(u, y_true), y_true, atol=atol)
        # The same from a short window: the state is identifiable from a few samples.
        np.testing.assert_allclose(
            model.simulate(u, y_true, window=60)[:500], y_true[:500], atol=1e3 * atol
        )


def test_window_follows_slowest_mode_and_record_length():
    fast = PolynomialModel([1.0], [[1.0]], [1], f=[[1, -0.5]])
    assert fast.initial_window == 50  # max(10 * max_lag, 50)
    assert PolynomialModel([1.0], [[1.0]], [8], f=[[1, -0.5]]).initial_window == 80  # max_lag 8
    slow = PolynomialModel([1.0], [[1.0]], [1], f=[[1, -0.999]])
    assert slow.initial_window == int(np.ceil(-5 / np.log(0.999)))  # 5 time constants, 4998
    assert FORWARDER_LIKE.initial_window > 100_000  # tau ~ 33 000 samples: whole records
    # Noise in a window shorter than the slowest mode extrapolates badly (why the 5 tau):
    u, y_true, y = _away_from_rest(FORWARDER_LIKE, seed=1, n=6000, noise=0.05)
    m = FORWARDER_LIKE.max_lag
    short = fit_percent(y_true[m:], FORWARDER_LIKE.simulate(u, y, window=50)[m:])
    full = fit_percent(y_true[m:], FORWARDER_LIKE.simulate(u, y)[m:])
    assert full > short + 20.0, (full, short)  # measured 99.98 % vs 45 %
    with pytest.raises(ValueError, match="window"):
        FORWARDER_LIKE.simulate(u, y, window=0)


def test_compare_hands_the_record_to_the_model_and_scores_from_max_lag():
    u, y_true, y = _away_from_rest(FORWARDER_LIKE, seed=3, n=3000, noise=0.05)
    m = FORWARDER_LIKE.max_lag
    meas = compare(FORWARDER_LIKE, u, y)
    zero = compare(FORWARDER_LIKE, u, y, initial="zero")
    assert meas.start == m and meas.stable
    np.testing.assert_array_equal(meas.y_hat[:m], y[:m])
    np.testing.assert_allclose(meas.y_hat, FORWARDER_LIKE.simulate(u, y))
    assert meas.fit_percent > zero.fit_percent + 1.0, (meas.fit_percent, zero.fit_percent)


# ----------------------------------------------------------------------------- ARX / ARMAX unchanged
def test_arx_armax_seeding_reads_only_max_lag_outputs():
    rng = np.random.default_rng(4)
    u = rng.standard_normal((800, 2))
    y = lfilter([0, 1.0, 0.5], [1, -1.5, 0.7], u[:, 0]) + lfilter([0, 0.3], [1, -1.5, 0.7], u[:, 1])
    y = y + lfilter([1.0, 0.4], [1, -1.5, 0.7], 0.2 * rng.standard_normal(800))
    for model in (arx((u, y), 2, [2, 1], [1, 1]).model, armax((u, y), 2, [2, 1], 1, [1, 1]).model):
        m = model.max_lag
        full = model.simulate(u, y)
        np.testing.assert_array_equal(full, model.simulate(u, y[:m]))
        scrambled = y.copy()
        scrambled[m:] = 1e3  # samples after max_lag play no part
        np.testing.assert_array_equal(full, model.simulate(u, scrambled))
        # The difference equation, seeded with the measured outputs.
        ref = y[:m].tolist()
        a, b1, b2 = model.a, model.b[0], model.b[1]
        for t in range(m, 800):
            ref.append(
                -a[1] * ref[t - 1]
                - a[2] * ref[t - 2]
                + b1[0] * u[t - 1, 0]
                + b1[1] * u[t - 2, 0]
                + b2[0] * u[t - 1, 1]
            )
        np.testing.assert_allclose(full, ref, rtol=1e-10, atol=1e-10)


# ----------------------------------------------------------------------------- k-step prediction
def test_oe_k_step_prediction_equals_estimated_initial_simulation():
    # OE: H = 1, so every k-step predictor is the simulation with the same initial state.
    u, _, y = _away_from_rest(FORWARDER_LIKE, seed=5, n=2000, noise=0.05)
    sim = FORWARDER_LIKE.simulate(u, y)
    for k in (1, 5, 100, 1999, len(y), np.inf):
        np.testing.assert_allclose(FORWARDER_LIKE.predict(u, y, horizon=k), sim, atol=1e-12)
    assert compare(FORWARDER_LIKE, u, y, mode=10).fit_percent == pytest.approx(
        compare(FORWARDER_LIKE, u, y).fit_percent, abs=1e-9
    )


def test_bj_k_step_prediction_converges_to_simulation():
    # Box-Jenkins: F ≠ 1 with a noise model; large horizons approach simulate(u, y) and the
    # horizon beyond the record equals it exactly.
    truth = PolynomialModel([1.0], [[0.5]], [1], c=[1, 0.5], d=[1, -0.8], f=[[1, -0.95]])
    assert truth.family == "bj"
    rng = np.random.default_rng(6)
    n = 1500
    u = rng.standard_normal((n + 500, 1))
    y = (
        truth.simulate(u)[500:]
        + lfilter(truth.c, truth.d, 0.1 * rng.standard_normal(n + 500))[500:]
    )
    u = u[500:]
    m = truth.max_lag
    sim = truth.simulate(u, y)
    np.testing.assert_allclose(truth.predict(u, y, horizon=n), sim)
    np.testing.assert_allclose(truth.predict(u, y, horizon=np.inf), sim)
    gaps = [np.abs(truth.predict(u, y, horizon=k) - sim)[m:].max() for k in (1, 10, 50, 200)]
    assert all(g2 < g1 for g1, g2 in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 1e-6 * gaps[0]
    # One-step: ŷ = y − (D/C)(y − y_sim), by hand.
    eps = lfilter(truth.d, truth.c, np.r_[np.zeros(m), (y - sim)[m:]])
    np.testing.assert_allclose(truth.predict(u, y, horizon=1), y - eps, atol=1e-12)


# ----------------------------------------------------------------------------- the forwarder
@pytest.fixture(scope="module")
def forwarder_torque(tmp_path_factory):
    if not (DATA / "run_09.csv.gz").exists():
        pytest.skip("bundled virtual-840 campaign not present")

    chains = prepare_runs(
        [DATA / "run_09.csv.gz", DATA / "run_05.csv.gz"],
        tmp_path_factory.mktemp("w"),
        through="torque",
    )
    r9, r5 = (read_run(c[2].path) for c in chains)
    est = experiment_of(r9, ["D_p", "dp"], "T_d")
    norm = Normalisation.of([est])
    e = norm.apply([est])[0]
    model = oe([e], nb=[2, 2], nf=[2, 2], nk=[1, 1]).model
    return model, e, norm, experiment_of(r5, ["D_p", "dp"], "T_d")


def test_forwarder_oe_measured_initial_state_is_not_catastrophic(forwarder_torque):
    model, e, norm, val = forwarder_torque

    zero = fit_percent(e.y[10:], model.simulate(e.u)[10:])
    measured = fit_percent(e.y[10:], model.simulate(e.u, e.y)[10:])
    # Measured: zero 84.56 %, estimated initial state 85.05 % (common-denominator seeding: -2e8 %).
    assert zero > 80.0
    assert abs(measured - zero) < 3.0 and measured >= zero - 0.1, (zero, measured)
    # Records cut so that they start away from rest: the estimated state does better.
    for k0 in (1000, 5000, 8000):
        u, y = e.u[k0:], e.y[k0:]
        assert abs(y[0]) > 0.5
        c_meas, c_zero = compare(model, u, y), compare(model, u, y, initial="zero")
        assert c_meas.fit_percent > c_zero.fit_percent, (k0, c_meas.fit_percent, c_zero.fit_percent)
    # Cross-validation on run_05 in SI units: measured 64.21 %, zero 64.17 %.
    sm = ScaledModel(model, norm)
    v_meas, v_zero = compare(sm, val.u, val.y), compare(sm, val.u, val.y, initial="zero")
    assert v_meas.stable and v_meas.fit_percent > 55.0
    assert v_meas.fit_percent >= v_zero.fit_percent - 1.0, (v_meas.fit_percent, v_zero.fit_percent)


def test_forwarder_unstable_arx_is_flagged(forwarder_torque):
    _, e, norm, val = forwarder_torque

    fitted = arx([e], 2, [2, 2], [1, 1]).model
    # The same input part with poles at 1.08 and 0.5: what one-step least squares on
    # oversampled, badly filtered data can return (it did on the thesis's filter settings).
    model = PolynomialModel([1.0, -1.58, 0.54], fitted.b, fitted.nk, input_names=fitted.input_names)
    assert not model.is_stable()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        res = compare(ScaledModel(model, norm), val.u, val.y)
    assert not res.stable and np.isnan(res.fit_percent) and np.isnan(res.rmse)
    assert json.loads(json.dumps(res.to_dict(), allow_nan=False))["fit_percent"] is None
