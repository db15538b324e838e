"""Linear estimators: ARX (QR least squares), ARMAX (PEM), OE, the polynomial model, order selection."""

import numpy as np
import pytest
from scipy.signal import lfilter
from statsmodels.tsa.statespace.sarimax import SARIMAX

from hstid.estimators._regressors import lag_matrix, qr_r, reflect_into_unit_circle
from hstid.estimators.armax import armax
from hstid.estimators.arx import arx
from hstid.estimators.oe import oe
from hstid.estimators.orders import select_orders
from hstid.estimators.polynomial import PolynomialModel
from hstid.validation.metrics import compare

A2 = [1.0, -1.5, 0.7]


def _arx_data(rng, n, noise=0.1):
    u = rng.standard_normal((n, 2))
    e = noise * rng.standard_normal(n)
    y = (
        lfilter([0, 1.0, 0.5], A2, u[:, 0])
        + lfilter([0, 0, 0.3, -0.2], A2, u[:, 1])
        + lfilter([1.0], A2, e)
    )
    return u, y


def _direct_regressors(u, y, na, nb, nk):
    """Row-by-row ARX regressors, written independently of hstid's vectorised builder."""
    start = max([na] + [k + b - 1 for b, k in zip(nb, nk)])
    rows, target = [], []
    for t in range(start, len(y)):
        row = [-y[t - i] for i in range(1, na + 1)]
        for j, (b, k) in enumerate(zip(nb, nk)):
            row += [u[t - k - i, j] for i in range(b)]
        rows.append(row)
        target.append(y[t])
    return np.array(rows), np.array(target)


# ----------------------------------------------------------------------------- ARX
def test_arx_equals_numpy_lstsq_multi_input_multi_experiment():
    rng = np.random.default_rng(11)
    exps = [_arx_data(rng, n) for n in (400, 250, 333)]
    na, nb, nk = 2, [2, 3], [1, 2]
    blocks = [_direct_regressors(u, y, na, nb, nk) for u, y in exps]
    phi = np.vstack([b[0] for b in blocks])
    target = np.concatenate([b[1] for b in blocks])
    expected, *_ = np.linalg.lstsq(phi, target, rcond=None)
    res = arx(exps, na, nb, nk)
    np.testing.assert_allclose(res.params, expected, rtol=1e-10, atol=1e-12)
    assert res.n_samples == phi.shape[0]
    # Covariance sigma^2 (Phi^T Phi)^-1 with sigma^2 = RSS / (N - d).
    rss = np.sum((target - phi @ expected) ** 2)
    sigma2 = rss / (phi.shape[0] - phi.shape[1])
    np.testing.assert_allclose(res.noise_variance, sigma2, rtol=1e-10)
    np.testing.assert_allclose(res.covariance, sigma2 * np.linalg.inv(phi.T @ phi), rtol=1e-8)
    assert res.param_names == ("a1", "a2", "b1_1", "b1_2", "b2_1", "b2_2", "b2_3")
    assert res.criteria["loss"] == pytest.approx(rss / phi.shape[0], rel=1e-10)


def test_no_regressor_row_straddles_two_experiments():
    # Encode (experiment, time) in the signal value: y = 1000*exp_id + t.
    lengths = (7, 5, 3, 9)
    signals = [
        [1000.0 * k + np.arange(n), -(1000.0 * k + np.arange(n))] for k, n in enumerate(lengths)
    ]
    terms = [(0, 1), (0, 3), (1, 2), (0, 0)]
    mat = lag_matrix(signals, terms, start=3)
    assert mat.shape == (sum(n - 3 for n in lengths if n > 3), 4)
    exp_id = np.floor(mat[:, 3] / 1000.0)
    for col, (sig, lag) in enumerate(terms[:-1]):
        vals = mat[:, col] if sig == 0 else -mat[:, col]
        assert np.all(np.floor(vals / 1000.0) == exp_id), "a row mixes two experiments"
        np.testing.assert_array_equal(vals, mat[:, 3] - lag)
    # And the estimate differs from the one on the naively concatenated record.
    rng = np.random.default_rng(5)
    e1, e2 = _arx_data(rng, 300), _arx_data(rng, 300)
    e2 = (e2[0], e2[1] + 50.0)  # an offset makes straddling rows visibly wrong
    joint = arx([e1, e2], 2, [2, 3], [1, 2]).params
    concat = arx((np.vstack([e1[0], e2[0]]), np.r_[e1[1], e2[1]]), 2, [2, 3], [1, 2]).params
    assert not np.allclose(joint, concat, atol=1e-3)


def test_tsqr_matches_direct_qr():
    rng = np.random.default_rng(2)
    a = rng.standard_normal((5000, 6))
    np.testing.assert_allclose(np.abs(qr_r(a)), np.abs(np.linalg.qr(a, mode="r")), atol=1e-10)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"na": -1, "nb": 2, "nk": 1}, "na"),
        ({"na": 2, "nb": [2], "nk": 1}, "nb"),
        ({"na": 2, "nb": 2, "nk": [1, -1]}, "nk"),
        ({"na": 1.5, "nb": 2, "nk": 1}, "na"),
        ({"na": 0, "nb": 0, "nk": 1}, "no parameters"),
        ({"na": 200, "nb": 2, "nk": 1}, "usable samples"),
    ],
)
def test_arx_rejects_bad_orders(kwargs, match):
    u, y = _arx_data(np.random.default_rng(0), 150)
    with pytest.raises(ValueError, match=match):
        arx((u, y), **kwargs)


def test_shape_mismatch_rejected():
    with pytest.raises(ValueError, match="samples"):
        arx((np.zeros((10, 1)), np.zeros(9)), 1, 1, 1)


# ----------------------------------------------------------------------------- polynomial model
def test_simulate_measured_and_zero_policies_match_difference_equation():
    rng = np.random.default_rng(3)
    model = PolynomialModel(A2, [[1.0, 0.5], [0.3]], [1, 2])
    u = rng.standard_normal((200, 2))
    y_init = np.array([0.7, -0.2])
    ref = np.zeros(200)
    ref[:2] = y_init
    for t in range(2, 200):
        ref[t] = (
            1.5 * ref[t - 1]
            - 0.7 * ref[t - 2]
            + u[t - 1, 0]
            + 0.5 * u[t - 2, 0]
            + 0.3 * u[t - 2, 1]
        )
    np.testing.assert_allclose(model.simulate(u, y_init), ref, rtol=1e-12, atol=1e-12)
    zero = lfilter([0, 1.0, 0.5], A2, u[:, 0]) + lfilter([0, 0, 0.3], A2, u[:, 1])
    np.testing.assert_allclose(model.simulate(u), zero, atol=1e-12)


def test_oe_model_measured_start_reproduces_noise_free_output():
    # Two inputs with different F: the estimated initial state of each branch must be exact
    # on noise-free data, from the whole record or from only max_lag samples of it.
    rng = np.random.default_rng(4)
    model = PolynomialModel([1.0], [[0.5, 0.2], [1.0]], [1, 2], f=[[1, -0.9], [1, -0.3, 0.1]])
    u = rng.standard_normal((300, 2))
    y = model.simulate(u)  # zero initial state
    m = model.max_lag
    np.testing.assert_allclose(model.simulate(u[50:], y[50:]), y[50:], atol=1e-10)
    np.testing.assert_allclose(model.simulate(u[50:], y[50 : 50 + m]), y[50:], atol=1e-8)
    np.testing.assert_allclose(model.predict(u[50:], y[50:], horizon=1), y[50:], atol=1e-10)


def test_k_step_prediction_one_step_and_limit():
    rng = np.random.default_rng(6)
    u, y = _arx_data(rng, 600, noise=0.3)
    model = armax((u, y), 2, [2, 3], 1, [1, 2]).model
    m = model.max_lag
    one = model.predict(u, y, horizon=1)
    np.testing.assert_allclose(one, y - model.prediction_errors(u, y), atol=1e-12)
    np.testing.assert_allclose(model.predict(u, y), one)
    sim = model.simulate(u, y[:m])
    np.testing.assert_allclose(model.predict(u, y, horizon=np.inf), sim)
    np.testing.assert_allclose(model.predict(u, y, horizon=len(y)), sim)
    gaps = [np.abs(model.predict(u, y, horizon=k) - sim)[m:].max() for k in (1, 5, 20, 100)]
    assert all(g2 < g1 for g1, g2 in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 1e-3 * gaps[0]


def test_two_step_predictor_by_hand():
    # First-order ARMAX: y = -a y(t-1) + b u(t-1) + e + c e(t-1);
    # yhat(t|t-2) = -a * yhat(t-1|t-2) + b u(t-1), with yhat(t-1|t-2) the one-step predictor.
    a, b, c = -0.8, 0.5, 0.4
    model = PolynomialModel([1, a], [[b]], [1], c=[1, c])
    rng = np.random.default_rng(7)
    u = rng.standard_normal(400)
    y = lfilter([0, b], [1, a], u) + lfilter([1, c], [1, a], 0.2 * rng.standard_normal(400))
    one = model.predict(u, y, 1)
    two = model.predict(u, y, 2)
    hand = -a * one[1:-1] + b * u[1:-1]
    np.testing.assert_allclose(two[2:], hand, atol=1e-12)


def test_arrays_round_trip():
    model = PolynomialModel(
        A2, [[1.0, 0.5], [0.3]], [1, 2], c=[1, 0.2], f=[[1.0], [1, -0.5]], dt=0.01
    )
    again = PolynomialModel.from_arrays(model.to_arrays(), model.describe())
    u = np.random.default_rng(8).standard_normal((100, 2))
    np.testing.assert_array_equal(again.simulate(u), model.simulate(u))
    assert again.describe() == model.describe()
    np.testing.assert_array_equal(model.with_params(model.params).params, model.params)


def test_is_stable_reports_poles_of_a_and_every_f():
    assert PolynomialModel(A2, [[1.0]], [1]).is_stable()  # poles 0.75 ± 0.37i, |p| = 0.84
    assert not PolynomialModel([1, -1.05], [[1.0]], [1]).is_stable()
    assert not PolynomialModel(
        [1, -1.0], [[1.0]], [1]
    ).is_stable()  # integrator: not strictly inside
    oe_model = PolynomialModel([1.0], [[1.0], [1.0]], [1, 1], f=[[1, -0.5], [1, -1.2]])
    assert not oe_model.is_stable()  # second branch pole 1.2
    np.testing.assert_allclose(np.sort(np.abs(oe_model.poles())), [0.5, 1.2])
    assert PolynomialModel([1.0], [[1.0, 0.5]], [0]).is_stable()  # FIR: no poles
    # A F pole of an input without B coefficients is not a pole of the simulation.
    assert PolynomialModel([1.0], [[1.0], []], [1, 1], f=[[1, -0.5], [1, -3.0]]).is_stable()


def test_arx_stability_from_oversampled_one_step_fit_is_reported():
    # One-step least squares on a slow, noisy, oversampled output can put an ARX pole
    # outside the unit circle (as on the forwarder's engine torque at 100 Hz, pole 1.077).
    model = PolynomialModel(
        np.poly([1.077, 0.191]), [[0.1], [0.1]], [1, 1]
    )  # 1 - 1.268 q^-1 + 0.2057 q^-2
    assert not model.is_stable()
    np.testing.assert_allclose(np.sort(np.abs(model.poles())), [0.191, 1.077], rtol=1e-12)
    assert model.with_params(np.r_[np.poly([0.977, 0.191])[1:], 0.1, 0.1]).is_stable()


def test_polynomial_rejects_bad_shapes():
    with pytest.raises(ValueError, match="monic"):
        PolynomialModel([2.0, 1.0], [[1.0]], [1])
    with pytest.raises(ValueError, match="nk"):
        PolynomialModel([1.0], [[1.0]], [1, 1])
    with pytest.raises(ValueError, match="shape"):
        PolynomialModel([1.0], [[1.0]], [1]).simulate(np.zeros((5, 2)))


# ----------------------------------------------------------------------------- ARMAX
ARMAX_TRUE = {"a": [1.0, -1.5, 0.7], "b1": [1.0, 0.5], "b2": [0.4, -0.3], "c": [1.0, 0.5, 0.2]}


def _armax_data(seed, n, sigma=0.3):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 2))
    e = sigma * rng.standard_normal(n)
    a, c = ARMAX_TRUE["a"], ARMAX_TRUE["c"]
    y = (
        lfilter([0, *ARMAX_TRUE["b1"]], a, u[:, 0])
        + lfilter([0, *ARMAX_TRUE["b2"]], a, u[:, 1])
        + lfilter(c, a, e)
    )
    theta = np.r_[a[1:], ARMAX_TRUE["b1"], ARMAX_TRUE["b2"], c[1:]]
    return u, y, theta


def _sarimax_armax(u, y):
    """ARMAX(2,[2,2],2) by exact Gaussian ML: statsmodels SARIMAX, MA(2) errors, lagged regressors."""
    exog = np.column_stack([-y[1:-1], -y[:-2], u[1:-1, 0], u[:-2, 0], u[1:-1, 1], u[:-2, 1]])
    fit = SARIMAX(y[2:], exog=exog, order=(0, 0, 2), trend="n").fit(disp=False)
    return np.asarray(fit.params[:8])


def test_armax_recovers_system_as_well_as_sarimax():
    u, y, theta = _armax_data(21, 3000)
    res = armax((u, y), 2, [2, 2], 2, [1, 1])
    err_hstid = np.sqrt(np.mean((res.params - theta) ** 2))
    err_sarimax = np.sqrt(np.mean((_sarimax_armax(u, y) - theta) ** 2))
    # Measured with this seed: RMS coefficient error hstid 0.01048, SARIMAX 0.01049; the two
    # estimates agree to 2e-4 (conditional vs exact Gaussian likelihood).
    assert err_hstid <= 1.05 * err_sarimax + 1e-4, (err_hstid, err_sarimax)
    assert res.info["converged"]
    # The standard errors are honest: every coefficient within 4 sigma.
    assert np.all(np.abs(res.params - theta) < 4 * res.std_errors)
    assert res.param_names == ("a1", "a2", "b1_1", "b1_2", "b2_1", "b2_2", "c1", "c2")


def test_armax_c_stability_enforced_from_unstable_start():
    rng = np.random.default_rng(9)
    n = 3000
    u = rng.standard_normal(n)
    e = 0.5 * rng.standard_normal(n)
    # The noise really has C = 1 + 2.5 q^-1 (zero at -2.5, outside the unit circle): the
    # predictor 1/C would be unstable. Its stable spectral factor is 1 + 0.4 q^-1.
    y = lfilter([0, 1.0], [1, -0.7], u) + lfilter([1, 2.5], [1, -0.7], e)
    start = np.array([-0.7, 1.0, 2.5])  # a1, b1, c1: starts exactly on the unstable C
    res = armax((u, y), 1, 1, 1, 1, init=start)
    c = res.model.c
    assert np.all(np.abs(np.roots(c)) < 1.0)
    assert c[1] == pytest.approx(0.4, abs=0.05)
    assert res.params[:2] == pytest.approx([-0.7, 1.0], abs=0.05)
    # Innovation variance of the stable factor: 0.25 * 2.5^2.
    assert res.noise_variance == pytest.approx(0.25 * 6.25, rel=0.1)
    hr = armax((u, y), 1, 1, 1, 1)  # default start gets there too
    assert np.all(np.abs(np.roots(hr.model.c)) < 1.0)


def test_reflect_into_unit_circle():
    p = np.poly([2.0, 0.5])  # roots 2 and 0.5
    out = reflect_into_unit_circle(p)
    np.testing.assert_allclose(np.sort(np.roots(out)), [0.5, 0.5])
    same = np.poly([0.3, -0.2])
    np.testing.assert_array_equal(reflect_into_unit_circle(same), same)


def test_simulation_focus_improves_simulation_fit():
    # Plant 0.5 q^-1 / (1 - 0.8 q^-1); the noise is a slow drift 1/(1 - 0.98 q^-1) e. An
    # ARMAX(1,1,1) must share its pole between plant and noise: with prediction focus the
    # pole follows the noise; the simulation focus re-fits A and B for the simulation error.
    def data(seed, n=4000):
        rng = np.random.default_rng(seed)
        u = rng.standard_normal(n)
        y0 = lfilter([0, 0.5], [1, -0.8], u)  # noise-free plant output
        return u, y0 + lfilter([1.0], [1, -0.98], 0.15 * rng.standard_normal(n)), y0

    u, y, _ = data(31)
    uv, _, yv0 = data(32)
    pred = armax((u, y), 1, 1, 1, 1, focus="prediction")
    sim = armax((u, y), 1, 1, 1, 1, focus="simulation")
    # Simulation fit against the noise-free validation output. Measured: 61.9 % vs 94.6 %.
    fit_pred = compare(pred.model, uv, yv0).fit_percent
    fit_sim = compare(sim.model, uv, yv0).fit_percent
    assert fit_sim > fit_pred + 20.0, (fit_pred, fit_sim)
    assert sim.info["focus"] == "simulation"
    assert sim.params[0] == pytest.approx(-0.8, abs=0.05)
    np.testing.assert_array_equal(sim.model.c, pred.model.c)  # C is kept


def test_armax_rejects_bad_focus():
    u, y, _ = _armax_data(1, 200)
    with pytest.raises(ValueError, match="focus"):
        armax((u, y), 2, 2, 2, 1, focus="sim")
    with pytest.raises(ValueError, match="init"):
        armax((u, y), 2, 2, 2, 1, init=np.zeros(3))


# ----------------------------------------------------------------------------- OE
def test_oe_recovers_known_system():
    rng = np.random.default_rng(41)
    n = 4000
    u = rng.standard_normal((n, 2))
    truth = PolynomialModel([1.0], [[0.5, 0.3], [1.0]], [1, 2], f=[[1, -1.2, 0.5], [1, -0.6]])
    y = truth.simulate(u) + 0.3 * rng.standard_normal(n)  # white measurement noise
    res = oe((u, y), [2, 1], [2, 1], [1, 2])
    np.testing.assert_allclose(res.params, truth.params, atol=0.03)
    assert res.param_names == ("b1_1", "b1_2", "b2_1", "f1_1", "f1_2", "f2_1")
    assert res.noise_variance == pytest.approx(0.09, rel=0.1)
    assert np.all(np.abs(res.params - truth.params) < 4 * res.std_errors)


def test_oe_beats_arx_in_simulation_with_measurement_noise():
    rng = np.random.default_rng(42)
    u = rng.standard_normal(3000)
    truth = PolynomialModel([1.0], [[0.2]], [1], f=[[1, -0.9]])
    y = truth.simulate(u) + 0.5 * rng.standard_normal(3000)
    uv = rng.standard_normal(2000)
    yv = truth.simulate(uv)
    fit_oe = compare(oe((u, y), 1, 1, 1).model, uv, yv).fit_percent
    fit_arx = compare(arx((u, y), 1, 1, 1).model, uv, yv).fit_percent
    # Measured: OE 97.6 %, ARX 21.2 % (ARX puts the measurement noise through 1/A).
    assert fit_oe > 95.0 and fit_oe > fit_arx + 20.0, (fit_oe, fit_arx)


# ----------------------------------------------------------------------------- orders
def test_order_selection_picks_true_order():
    rng = np.random.default_rng(51)
    n = 3000
    u = rng.standard_normal(n)
    y = lfilter([0, 0, 1.0, 0.5], A2, u) + lfilter(
        [1.0], A2, 0.05 * rng.standard_normal(n)
    )  # na=2, nb=2, nk=2
    uv = rng.standard_normal(n)
    yv = lfilter([0, 0, 1.0, 0.5], A2, uv) + lfilter([1.0], A2, 0.05 * rng.standard_normal(n))
    sel = select_orders((u, y), range(1, 5), range(1, 5), range(0, 4))
    assert sel.best == {"na": 2, "nb": [2], "nk": [2]}
    assert sel.criterion == "bic"
    sel_val = select_orders(
        (u, y),
        range(1, 5),
        range(1, 5),
        range(0, 4),
        validation=(uv, yv),
        validation_mode="simulation",
        criterion="bic",
    )
    table = sel_val.to_pandas()
    assert list(table.columns[:4]) == ["na", "nb", "nk", "n_params"]
    assert {"aic", "bic", "fpe", "val_loss", "val_fit_percent"} <= set(table.columns)
    assert len(table) == 4 * 4 * 4
    assert table["bic"].is_monotonic_increasing
    # The true structure simulates the validation data about as well as anything in the grid.
    true_row = table[(table.na == 2) & (table.nb == (2,)) & (table.nk == (2,))].iloc[0]
    assert true_row["val_fit_percent"] > table["val_fit_percent"].max() - 0.5


def test_order_selection_rejects_bad_criterion():
    u, y = _arx_data(np.random.default_rng(0), 200)
    with pytest.raises(ValueError, match="validation"):
        select_orders((u, y), [1], [1], [1], criterion="val_loss")


def test_armax_multi_experiment():
    (u1, y1, theta), (u2, y2, _) = _armax_data(61, 1500), _armax_data(62, 1500)
    res = armax([(u1, y1), (u2, y2)], 2, [2, 2], 2, [1, 1])
    assert res.n_samples == 2 * (1500 - 2)
    np.testing.assert_allclose(res.params, theta, atol=0.05)
    one = armax((u1, y1), 2, [2, 2], 2, [1, 1])
    assert not np.allclose(one.params, res.params)


def test_oe_f_stability_enforced_from_unstable_start():
    rng = np.random.default_rng(71)
    u = rng.standard_normal(2000)
    y = lfilter([0, 0.5], [1, -0.7], u) + 0.1 * rng.standard_normal(2000)
    res = oe((u, y), 1, 1, 1, init=np.array([0.5, -1.0 / 0.7]))  # F root at 1/0.7, outside
    assert np.all(np.abs(np.roots(res.model.f[0])) < 1.0)
    np.testing.assert_allclose(res.params, [0.5, -0.7], atol=0.02)
