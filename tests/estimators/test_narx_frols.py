"""The compiled FROLS term selection against its numpy reference, and a cubic output term
recovered on long data."""

from __future__ import annotations

import numpy as np
import pytest

from hstid.estimators._base import Experiment
from hstid.estimators._frols import candidate_matrix, frols
from hstid.estimators.narx import _candidate_terms, _regressors, narx


def _duffing_like(n: int, seed: int) -> Experiment:
    """y(k) = 1.2 y(k-1) − 0.5 y(k-2) − 0.1 y(k-1)³ + 0.4 u(k-1) + 0.1 u(k-2) y(k-1) + noise."""
    rng = np.random.default_rng(seed)
    u = rng.uniform(-1.5, 1.5, n)
    y = np.zeros(n)
    for k in range(2, n):
        y[k] = (
            1.2 * y[k - 1]
            - 0.5 * y[k - 2]
            - 0.1 * y[k - 1] ** 3
            + 0.4 * u[k - 1]
            + 0.1 * u[k - 2] * y[k - 1]
        )
    return Experiment(u[:, None], y + 0.01 * rng.standard_normal(n))


def _candidates(exps, ny=2, nu=(2, 2), nk=(1, 0), degree=3, compiled=True):
    regs = _regressors(ny, nu, nk)
    terms = _candidate_terms(len(regs), degree, True, ny, degree)
    return candidate_matrix(
        exps, regs, terms, max(ny, *(a + b - 1 for a, b in zip(nu, nk))), compiled=compiled
    )


@pytest.fixture(scope="module")
def two_input_data():
    rng = np.random.default_rng(3)
    out = []
    for n in (300, 250, 2):  # the last is too short to give a row
        u = np.column_stack([rng.uniform(-1, 1, n), np.sign(rng.standard_normal(n))])
        y = np.r_[0.0, 0.5 * u[:-1, 0]] + 0.3 * u[:, 1] * u[:, 0] ** 2
        out.append(Experiment(u, y + 0.01 * rng.standard_normal(n)))
    return out


def test_compiled_candidate_matrix_equals_the_numpy_one(two_input_data):
    X, y = _candidates(two_input_data)
    X_ref, y_ref = _candidates(two_input_data, compiled=False)
    assert X.flags.f_contiguous and X.shape == X_ref.shape == (300 + 250 - 4, X.shape[1])
    np.testing.assert_array_equal(X, X_ref)
    np.testing.assert_array_equal(y, y_ref)


@pytest.mark.parametrize(
    "n_max, err_tol, criterion", [(12, None, "bic"), (30, None, "aic"), (8, 1e-3, None)]
)
def test_compiled_frols_equals_the_numpy_reference(two_input_data, n_max, err_tol, criterion):
    # The ±1 input makes u2² the constant: the dependence test must drop it in both.
    X, y = _candidates(two_input_data)
    ref = frols(X.copy(order="C"), y, n_max, err_tol, criterion, compiled=False)
    got = frols(X, y, n_max, err_tol, criterion)
    assert got[0] == ref[0] and got[2] == ref[2]
    np.testing.assert_allclose(got[1], ref[1], rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(got[3], ref[3], rtol=1e-12)


def test_the_cubic_output_term_is_recovered_on_long_data():
    data = _duffing_like(20_000, seed=1)
    r = narx(
        data,
        input_names=["u"],
        ny=2,
        nu=2,
        nk=1,
        degree=3,
        output_degree=3,
        n_terms=10,
        focus="simulation",
        selection="frols",
    )
    theta = dict(zip(r.param_names, r.params))
    assert theta["y(k-1)^3"] == pytest.approx(-0.1, abs=0.01)
    assert theta["y(k-1)*u(k-2)"] == pytest.approx(0.1, abs=0.01)
    assert theta["y(k-1)"] == pytest.approx(1.2, abs=0.02)
    assert r.info["simulation_bounded"]


def test_residuals_alone_equal_those_of_the_sensitivity_run():
    data = _duffing_like(2_000, seed=2)
    r = narx(data, input_names=["u"], ny=2, nu=2, nk=1, degree=3, output_degree=3, n_terms=6)
    sim = r.model.simulation_error([data])
    alone = sim.residuals(r.params).copy()
    sim.jacobian(r.params * 1.01)
    sim.jacobian(r.params)
    np.testing.assert_array_equal(alone, sim.residuals(r.params))
    assert sim.jacobian(r.params).shape == (alone.size, r.params.size)
