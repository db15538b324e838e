"""The compiled extended Kalman filter and RTS smoother against exact linear-Gaussian answers:
the textbook matrix-form Kalman filter, the joint Gaussian density of all readings, the
conditional mean of all states given all readings, and the discrete Riccati equation."""

import numpy as np
import pytest
from numba import njit
from scipy.linalg import solve_discrete_are
from scipy.stats import multivariate_normal

from hstid.estimators.kalman import kalman_filter, linear_transition, rts_smoother

A = np.array([[0.95, 0.08], [-0.12, 0.90]])
B = np.array([[0.0], [0.1]])
Q = np.array([[0.02, 0.004], [0.004, 0.01]])
H = np.array([[1.0, 0.0], [0.3, 1.0]])
R = np.array([0.05, 0.2])
X0 = np.array([0.5, -0.2])
P0 = np.array([[0.3, 0.05], [0.05, 0.2]])


def _simulate(n, seed, u=None):
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 1)) if u is None else u
    x = rng.multivariate_normal(X0, P0)
    xs, ys = [], []
    for k in range(n):
        xs.append(x)
        ys.append(H @ x + rng.standard_normal(2) * np.sqrt(R))
        x = A @ x + B @ u[k] + rng.multivariate_normal(np.zeros(2), Q)
    return np.array(xs), np.array(ys), u


def _textbook(y, u, mask):
    """The matrix-form Kalman filter (all sensors of a sample at once)."""
    x, P = X0.copy(), P0.copy()
    xf, Pf, nll = [], [], 0.0
    for k in range(len(y)):
        rows = np.flatnonzero(mask[k])
        if rows.size:
            h, r = H[rows], np.diag(R[rows])
            s = h @ P @ h.T + r
            e = y[k, rows] - h @ x
            gain = P @ h.T @ np.linalg.inv(s)
            x = x + gain @ e
            P = (np.eye(2) - gain @ h) @ P
            nll += 0.5 * (np.log(np.linalg.det(2 * np.pi * s)) + e @ np.linalg.solve(s, e))
        xf.append(x)
        Pf.append(P)
        x, P = A @ x + B @ u[k], A @ P @ A.T + Q
    return np.array(xf), np.array(Pf), nll


def _joint(n, u):
    """Mean and covariance of all states (2n) and all readings (2n) stacked."""
    mean_x, cov_x = np.zeros((n, 2)), np.zeros((2 * n, 2 * n))
    phi = [np.eye(2)]
    m = X0.copy()
    for k in range(n):
        mean_x[k] = m
        m = A @ m + B @ u[k]
    powers = [np.linalg.matrix_power(A, i) for i in range(n)]
    for i in range(n):
        for j in range(n):
            c = powers[i] @ P0 @ powers[j].T
            for t in range(min(i, j)):
                c = c + powers[i - 1 - t] @ Q @ powers[j - 1 - t].T
            cov_x[2 * i : 2 * i + 2, 2 * j : 2 * j + 2] = c
    del phi
    big_h = np.kron(np.eye(n), H)
    mean_y = (big_h @ mean_x.ravel()).reshape(n, 2)
    cov_y = big_h @ cov_x @ big_h.T + np.diag(np.tile(R, n))
    return mean_x, cov_x, mean_y, cov_y, big_h


def test_filter_equals_the_textbook_kalman_filter():
    _, y, u = _simulate(400, seed=1)
    mask = np.ones_like(y, dtype=bool)
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y)
    xf, Pf, nll = _textbook(y, u, mask)
    np.testing.assert_allclose(res.x_filt, xf, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(res.P_filt, Pf, rtol=1e-7, atol=1e-10)
    assert res.neg_log_likelihood == pytest.approx(nll, rel=1e-9)
    assert res.valid == 400 and res.n_readings == 800


def test_forward_differences_give_the_same_filter_on_a_linear_map():
    _, y, u = _simulate(200, seed=5)
    mask = np.ones_like(y, dtype=bool)
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y, jacobian="forward")
    xf, Pf, nll = _textbook(y, u, mask)
    # forward differences of a linear map are exact up to rounding of the step (1e-6 relative)
    np.testing.assert_allclose(res.x_filt, xf, rtol=1e-6, atol=1e-8)
    np.testing.assert_allclose(res.P_filt, Pf, rtol=1e-6, atol=1e-9)
    assert res.neg_log_likelihood == pytest.approx(nll, rel=1e-7)
    with pytest.raises(ValueError, match="jacobian"):
        kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y, jacobian="backward")


def test_multi_rate_readings_equal_the_filter_without_the_missing_rows():
    _, y, u = _simulate(300, seed=2)
    mask = np.ones_like(y, dtype=bool)
    mask[:, 1] = np.arange(300) % 10 == 3  # the second sensor reads at a tenth of the rate
    y_held = y.copy()
    y_held[~mask] = 1e9  # what a sensor shows between readings must not matter
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y_held, mask)
    xf, _, nll = _textbook(y, u, mask)
    np.testing.assert_allclose(res.x_filt, xf, rtol=1e-7, atol=1e-9)
    assert res.neg_log_likelihood == pytest.approx(nll, rel=1e-9)
    assert np.all(np.isnan(res.innovations[~mask])) and np.all(np.isfinite(res.innovations[mask]))


def test_likelihood_is_the_joint_gaussian_density_of_the_readings():
    n = 20
    _, y, u = _simulate(n, seed=3)
    _, _, mean_y, cov_y, _ = _joint(n, u)
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y)
    assert res.neg_log_likelihood == pytest.approx(
        -multivariate_normal(mean_y.ravel(), cov_y).logpdf(y.ravel()), rel=1e-9
    )


def test_smoother_is_the_conditional_mean_of_the_states_given_every_reading():
    n = 20
    _, y, u = _simulate(n, seed=4)
    mean_x, cov_x, mean_y, cov_y, big_h = _joint(n, u)
    gain = cov_x @ big_h.T @ np.linalg.inv(cov_y)
    post_mean = mean_x.ravel() + gain @ (y.ravel() - mean_y.ravel())
    post_cov = cov_x - gain @ big_h @ cov_x
    xs, Ps = rts_smoother(kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y))
    np.testing.assert_allclose(xs.ravel(), post_mean, rtol=1e-7, atol=1e-9)
    for k in range(n):
        np.testing.assert_allclose(
            Ps[k], post_cov[2 * k : 2 * k + 2, 2 * k : 2 * k + 2], rtol=1e-6, atol=1e-10
        )


def test_predicted_covariance_settles_at_the_riccati_solution():
    n = 600
    _, y, u = _simulate(n, seed=5)
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y)
    p_inf = solve_discrete_are(A.T, H.T, Q, np.diag(R))
    np.testing.assert_allclose(res.P_pred[-1], p_inf, rtol=1e-8)


def test_two_sigma_bands_cover_the_true_state():
    x_true, y, u = _simulate(6000, seed=6)
    res = kalman_filter(linear_transition, (A, B, u), X0, P0, Q, H, R, y)
    inside = np.abs(x_true - res.x_filt) <= 2 * res.std_filt
    assert 0.935 < inside.mean() < 0.965


@njit(cache=True)
def _runaway(x, k, args):
    return x * args[0]


def test_a_diverging_transition_stops_the_filter():
    y = np.full((200, 1), np.nan)  # no readings: nothing pulls the state back
    res = kalman_filter(
        _runaway, (1e30,), np.array([1.0]), np.eye(1), np.eye(1), np.ones((1, 1)), np.ones(1), y
    )
    assert res.neg_log_likelihood == np.inf
    assert 0 < res.valid < 200
    assert np.all(np.isnan(res.x_filt[res.valid :])) and np.all(
        np.isfinite(res.x_filt[: res.valid])
    )
    xs, _ = rts_smoother(res)
    assert np.all(np.isfinite(xs[: res.valid])) and np.all(np.isnan(xs[res.valid :]))


def test_shapes_are_checked():
    y = np.zeros((10, 2))
    with pytest.raises(ValueError, match="H must be"):
        kalman_filter(linear_transition, (A, B, np.zeros((10, 1))), X0, P0, Q, H[:1], R, y)
    with pytest.raises(ValueError, match="positive sensor variances"):
        kalman_filter(
            linear_transition, (A, B, np.zeros((10, 1))), X0, P0, Q, H, np.array([1.0, 0.0]), y
        )
