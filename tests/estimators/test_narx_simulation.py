"""Polynomial NARX for simulation: simulation-error re-estimation, output_degree, the capped
free run, and the torque data of the virtual campaign (run 9 estimates, run 5 validates).

Fit % = 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖) of the free-run simulation (measured initial outputs).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest

from hstid.estimators import Normalisation
from hstid.estimators.narx import NarxModel, narx
from hstid.estimators.neural import NeuralNarxModel
from hstid.stages import prepare_runs, read_run
from hstid.estimators.families import experiment_of

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"

#: x(k) = 0.9 x(k-1) + 0.5 u(k-1) + 0.2 u(k-1)² (noise-free state), y = x + v (measured).
TRUE = {"y(k-1)": 0.9, "u(k-1)": 0.5, "u(k-1)^2": 0.2}
CANDIDATES = list(TRUE)


def fit_percent(y: np.ndarray, yhat: np.ndarray, skip: int) -> float:
    y, yhat = y[skip:], yhat[skip:]
    return 100.0 * (1.0 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))


def output_error_data(n: int = 1500, noise: float = 0.5, seed: int = 0):
    """Two experiments of the TRUE system, held random inputs, white measurement noise on y."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(2):
        u = np.repeat(rng.uniform(-1, 1, n // 10 + 1), 10)[:n]
        x = np.zeros(n)
        for k in range(1, n):
            x[k] = (
                TRUE["y(k-1)"] * x[k - 1]
                + TRUE["u(k-1)"] * u[k - 1]
                + TRUE["u(k-1)^2"] * u[k - 1] ** 2
            )
        out.append((u[:, None], x + noise * rng.standard_normal(n)))
    return out


def fit(data, **kw):
    kw = {"input_names": ["u"], "output_name": "y", "ny": 1, "nu": 1, "nk": 1, "degree": 2} | kw
    return narx(data, **kw)


def test_simulation_focus_removes_the_output_noise_bias():
    data = output_error_data()
    kw = dict(candidates=CANDIDATES, n_terms=3, criterion=None)
    one = fit(data, focus="prediction", **kw)
    sim = fit(data, focus="simulation", selection="frols", **kw)
    c_one, c_sim = dict(zip(one.param_names, one.params)), dict(zip(sim.param_names, sim.params))
    # Measurement noise on the regressor y(k-1) biases the one-step pole towards zero
    # (errors-in-variables): measured 0.81 here against the true 0.9.
    assert c_one["y(k-1)"] < 0.85
    # The simulation-error estimate is consistent: measured 0.899, 0.502, 0.201 (noise std
    # 0.5 on 2 x 1500 samples); standard errors 0.001-0.004, so 0.02 is several sigma.
    for name, value in TRUE.items():
        assert c_sim[name] == pytest.approx(value, abs=0.02)
        assert abs(c_sim[name] - value) < abs(c_one[name] - value)
    assert sim.info["focus"] == "simulation" and sim.info["simulation_bounded"]
    assert sim.covariance.shape == (3, 3) and np.all(sim.std_errors < 0.02)
    # The noise variance is that of the simulation error: the measurement noise, 0.25.
    assert sim.noise_variance == pytest.approx(0.25, rel=0.1)
    # Its free run is the better one on noise-free data from the true system.
    clean = output_error_data(noise=0.0, seed=5)[0]
    assert fit_percent(clean[1], sim.model.simulate(*clean), 1) > 99.0
    assert fit_percent(clean[1], one.model.simulate(*clean), 1) < 95.0


def test_simulation_selection_builds_a_free_run_model():
    data = output_error_data(seed=1)
    r = fit(data, ny=2, nu=2, focus="simulation", criterion="bic", n_terms=8)
    assert r.info["selection"] == "simulation" and r.info["stopped_by"] == "bic"
    # Greedy forward search on the simulation error; with inputs held for 10 samples it
    # measured u(k-2), y(k-2), u(k-1)^2, u(k-1), u(k-2)^2 — an exact two-step rewrite of
    # the true recursion (0.81 = 0.9²), not the true terms — so the free run is asserted.
    assert len(r.param_names) <= 6
    clean = output_error_data(noise=0.0, seed=5)[0]
    assert fit_percent(clean[1], r.model.simulate(*clean), 2) > 98.0
    path = r.info["criterion_path"]
    assert np.all(np.diff(path) < 0) and len(path) == len(r.param_names) + 1
    # Pruning on the simulation error never raises the criterion.
    p = fit(data, ny=2, nu=2, focus="simulation", criterion="bic", n_terms=8, prune=True)
    assert p.criteria["bic"] <= r.criteria["bic"] + 1e-9


def test_output_degree_restricts_candidates():
    rng = np.random.default_rng(0)
    u = rng.uniform(-1, 1, 300)
    y = np.convolve(u, [0.0, 1.0, 0.5])[:300] + 0.1 * rng.standard_normal(300)
    kw = dict(ny=2, nu=2, err_tol=0.0, criterion=None)
    # 4 regressors y1 y2 u1 u2: const + 4 + 10 products = 15 candidates.
    names = {d: set(fit((u, y), output_degree=d, **kw).param_names) for d in (0, 1, 2)}
    assert len(names[2]) == 15
    assert len(names[1]) == 12 and names[1] == names[2] - {"y(k-1)^2", "y(k-1)*y(k-2)", "y(k-2)^2"}
    assert "y(k-1)*u(k-1)" in names[1] and "y(k-1)" in names[1]
    assert names[0] == {"const", "u(k-1)", "u(k-2)", "u(k-1)^2", "u(k-1)*u(k-2)", "u(k-2)^2"}
    assert (
        fit((u, y), ny=2, nu=2, n_terms=3).info["n_candidates"] == 12
    )  # output_degree=1 is the default
    with pytest.raises(ValueError, match="output_degree"):
        fit((u, y), ny=2, nu=2, n_terms=2, candidates=["y(k-1)", "y(k-1)^2"])
    with pytest.raises(ValueError, match="output_degree"):
        fit((u, y), ny=2, nu=2, n_terms=2, output_degree=3)


def test_diverging_free_run_is_nan_without_warnings():
    # y(k) = 2 y(k-1) + u(k-1): explodes.
    model = NarxModel(
        [2.0, 1.0],
        [[0], [1]],
        [[1], [1]],
        ny=1,
        nu=[1],
        nk=[1],
        degree=1,
        input_names=["u"],
        output_name="y",
        output_range=(-1.0, 1.0),
    )
    u = np.ones((3000, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        y = model.simulate(u, np.array([0.5]))
        first = int(np.argmax(np.isnan(y)))
        assert 0 < first < 40  # 2^k passes 1 + 2e6 near k = 21
        assert np.all(np.isnan(y[first:])) and np.all(np.abs(y[:first]) <= 1 + 2e6)
        # Without a known range only non-finite samples are cut: no inf, no overflow warning.
        free = NarxModel(
            model.theta,
            model.term_vars,
            model.term_lags,
            ny=1,
            nu=[1],
            nk=[1],
            degree=1,
            input_names=["u"],
            output_name="y",
        )
        y = free.simulate(u, np.array([0.5]))
        assert not np.any(np.isinf(y)) and np.isnan(y[-1]) and np.isfinite(y[1000])
    # The range travels with the model's arrays.
    rebuilt = NarxModel.from_arrays(model.to_arrays(), model.describe())
    assert rebuilt.output_range == (-1.0, 1.0)


def test_fit_reports_whether_its_free_run_stayed_bounded():
    # A unit-root-like system sampled fast: one-step estimates that run away.
    data = output_error_data(noise=0.5, seed=2)
    unstable = fit(data, candidates=["y(k-1)", "u(k-1)"], n_terms=2, criterion=None)
    assert unstable.info["simulation_bounded"] is True  # 0.62 < 1: bounded
    model = NarxModel(
        [1.05], [[0]], [[1]], ny=1, nu=[1], nk=[1], degree=1, input_names=["u"], output_name="y"
    )
    assert np.isnan(model.simulate(np.zeros((20000, 1)), np.array([1.0]))[-1])


@pytest.fixture(scope="module")
def torque_slices(tmp_path_factory):
    if not (DATA / "run_09.csv.gz").exists():
        pytest.skip("bundled virtual-840 campaign not present")
    files = [DATA / f"run_{k:02d}.csv.gz" for k in (5, 9)]
    runs = {
        c[2].run: read_run(c[2].path)
        for c in prepare_runs(files, tmp_path_factory.mktemp("w"), through="torque")
    }
    est = experiment_of(runs["run_09"], ["D_p", "dp"], "T_d")
    val = experiment_of(runs["run_05"], ["D_p", "dp"], "T_d")
    est, val = (type(est)(e.u[2000:5000], e.y[2000:5000]) for e in (est, val))
    norm = Normalisation.of([est])
    return norm.apply([est])[0], norm.apply([val])[0]


def test_simulation_focus_beats_one_step_on_torque_data(torque_slices):
    est, val = torque_slices
    kw = dict(input_names=["D_p", "dp"], output_name="T_d", ny=2, nu=2, nk=1, degree=2, n_terms=8)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a diverging one-step free run must stay quiet
        one = narx(est, focus="prediction", **kw)
        sim = narx(est, focus="simulation", **kw)
        f_one = fit_percent(val.y, one.model.simulate(val.u, val.y), 2)
        f_sim = fit_percent(val.y, sim.model.simulate(val.u, val.y), 2)
    # The one-step fit's free run may diverge (NaN) on oversampled torque data; the simulation
    # focus must run free at least as well.
    assert not (f_one > f_sim)  # also true when f_one is NaN
    assert f_sim > 50.0
    assert sim.info["simulation_bounded"]
    assert fit_percent(est.y, sim.model.simulate(est.u, est.y), 2) > 70.0


def test_diverging_network_free_run_is_nan_without_warnings():
    # relu network y(k) = 2 relu(y(k-1)): explodes from a positive start.
    model = NeuralNarxModel(
        [np.array([[2.0, 0.0]]), np.array([[1.0]])],
        [np.zeros(1), np.zeros(1)],
        u_mean=np.zeros(1),
        u_std=np.ones(1),
        y_mean=0.0,
        y_std=1.0,
        ny=1,
        nu=[1],
        nk=[1],
        activation="relu",
    )
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        y = model.simulate(np.zeros((200, 1)), np.array([1.0]))
    first = int(np.argmax(np.isnan(y)))
    assert 20 < first < 30 and np.all(np.isnan(y[first:])) and y[first - 1] == 2.0 ** (first - 1)
