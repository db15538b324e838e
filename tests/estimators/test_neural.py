"""Neural NARX: seeding, fit on held-out data, simulation loss, early stopping, storage.

Fit % = 100 (1 − ‖y − ŷ‖ / ‖y − ȳ‖) of the free-run simulation (measured initial outputs)
on an experiment not used for training, computed here so this file depends on nothing else.
"""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from hstid.estimators._base import Model
from hstid.estimators.neural import NeuralNarxModel, neural_narx


def fit_percent(y: np.ndarray, yhat: np.ndarray, skip: int) -> float:
    y, yhat = y[skip:], yhat[skip:]
    return 100.0 * (1.0 - np.linalg.norm(y - yhat) / np.linalg.norm(y - y.mean()))


def steps(rng: np.random.Generator, n: int, hold: int) -> np.ndarray:
    """Random levels on [-1, 1] held for ``hold`` samples."""
    return np.repeat(rng.uniform(-1, 1, n // hold + 1), hold)[:n]


def saturating(u: np.ndarray) -> np.ndarray:
    """y(k) = 0.6 y(k-1) − 0.1 y(k-2) + tanh(2 u(k-1)) + 0.2 u(k-2) y(k-1)."""
    y = np.zeros(u.size)
    for k in range(2, u.size):
        y[k] = 0.6 * y[k - 1] - 0.1 * y[k - 2] + np.tanh(2 * u[k - 1]) + 0.2 * u[k - 2] * y[k - 1]
    return y


def slow(u: np.ndarray) -> np.ndarray:
    """y(k) = 0.9 y(k-1) + 0.13 tanh(2 u(k-1)): a slow pole, where output noise biases
    the one-step (equation-error) fit and a free-run fit should not be biased."""
    y = np.zeros(u.size)
    for k in range(1, u.size):
        y[k] = 0.9 * y[k - 1] + 0.1 * np.tanh(2 * u[k - 1]) / 0.76
    return y


def dataset(system, n_train: int, n_val: int, hold: int, noise: float, seed: int = 1):
    """Two noisy training runs, a noisy validation run, a noise-free test run."""
    rng = np.random.default_rng(seed)
    runs = []
    for n in (n_train, n_train, n_val, n_val):
        u = steps(rng, n, hold)
        runs.append((u[:, None], system(u)))
    noisy = [(u, y + noise * rng.standard_normal(y.size)) for u, y in runs[:3]]
    return noisy[:2], noisy[2], runs[3]


SMALL = dict(ny=2, nu=2, nk=1, hidden=(8,), epochs=15, batch_size=128)


@pytest.fixture(scope="module")
def saturating_data():
    return dataset(saturating, n_train=600, n_val=400, hold=8, noise=0.02)


@pytest.fixture(scope="module")
def saturating_fit(saturating_data):
    train, val, _ = saturating_data
    return neural_narx(
        train, ny=2, nu=2, nk=1, hidden=(16,), validation=val, epochs=150, lr=1e-2, patience=20
    )


def test_same_seed_same_weights_other_seed_others(saturating_data):
    train, val, _ = saturating_data
    a = neural_narx(train, validation=val, seed=3, **SMALL).model.to_arrays()
    b = neural_narx(train, validation=val, seed=3, **SMALL).model.to_arrays()
    c = neural_narx(train, validation=val, seed=4, **SMALL).model.to_arrays()
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["W0"], c["W0"])


def test_fits_nonlinear_system_on_validation_run(saturating_data, saturating_fit):
    _, _, (u, y) = saturating_data
    r = saturating_fit
    assert r.family == "nn" and isinstance(r.model, Model) and r.covariance is None
    assert r.params.size == len(r.param_names) == (4 * 16 + 16) + (16 + 1)
    sim = r.model.simulate(u, y)
    # Measured 97.3 % free-run and 98.3 % one-step on the noise-free test run (data seed 1,
    # 150 epochs, 2 x 600 training samples with noise std 0.02).
    assert fit_percent(y, sim, 2) > 95.0
    assert fit_percent(y, r.model.predict(u, y, 1), 2) > 97.0


def test_simulation_loss_improves_free_run_with_output_noise():
    train, val, (u, y) = dataset(slow, n_train=1000, n_val=800, hold=20, noise=0.2)
    kw = dict(ny=1, nu=1, nk=1, hidden=(8,), validation=val, epochs=60, patience=10, seed=0)
    one = neural_narx(train, loss="one_step", **kw)
    sim = neural_narx(train, loss="simulation", sim_epochs=30, window=50, **kw)
    f_one = fit_percent(y, one.model.simulate(u, y), 1)
    f_sim = fit_percent(y, sim.model.simulate(u, y), 1)
    # Measured 67.4 % (one-step) and 79.6 % (simulation); data seeds 2, 3, 4 give 68/81, 71/83, 68/80.
    assert f_sim > f_one + 5.0
    assert sim.info["best_phase"] == "simulation" and sim.info["simulation_epochs"] > 0
    assert sim.info["focus"] == "simulation" and one.info["focus"] == "prediction"
    # The simulation phase starts from the one-step weights of the same seed.
    assert sim.info["one_step_epochs"] == one.info["epochs_run"]


def test_early_stopping_triggers_and_keeps_best_weights(saturating_data):
    train, val, _ = saturating_data
    # Measured: stops after 101 of 200 epochs, best at epoch 97.
    kw = dict(
        ny=2, nu=2, nk=1, hidden=(8,), loss="one_step"
    )  # early stopping of the one-step phase
    r = neural_narx(train, validation=val, epochs=200, lr=0.03, patience=4, **kw)
    info = r.info
    assert info["stopped_early"] and 4 < info["epochs_run"] < 200
    assert info["epochs_run"] - info["best_epoch"] == 4
    hist = info["history"]
    assert (
        hist["epoch"][0] == 1
        and hist["epoch"][-1] == info["epochs_run"]
        and len(hist["epoch"]) <= 101
    )
    best = hist["epoch"].index(info["best_epoch"])  # the thinned history keeps the best epoch
    assert info["validation_loss"] == min(hist["validation"]) == hist["validation"][best]
    assert all(v >= info["validation_loss"] for v in hist["validation"][best + 1 :])
    # The returned model is the best one, not the last.
    u, y = val
    e = (r.model.simulate(u, y)[2:] - y[2:]) / r.model.y_std
    assert np.mean(e**2) == pytest.approx(info["validation_loss"], rel=1e-9)
    # Without a validation run nothing stops early.
    r = neural_narx(train, epochs=10, lr=0.05, patience=1, **kw)
    assert not r.info["stopped_early"] and r.info["epochs_run"] == 10


def test_round_trip_and_numpy_equals_torch(saturating_data, saturating_fit):
    _, _, (u, y) = saturating_data
    m = saturating_fit.model
    arrays, desc = m.to_arrays(), m.describe()
    assert all(isinstance(a, np.ndarray) for a in arrays.values())
    rebuilt = NeuralNarxModel.from_arrays({k: v.copy() for k, v in arrays.items()}, desc)
    np.testing.assert_array_equal(rebuilt.simulate(u, y), m.simulate(u, y))
    np.testing.assert_array_equal(rebuilt.predict(u, y, 3), m.predict(u, y, 3))
    np.testing.assert_array_equal(
        saturating_fit.params,
        np.concatenate(
            [
                np.concatenate([arrays[f"W{i}"].ravel(), arrays[f"b{i}"]])
                for i in range(desc["n_layers"])
            ]
        ),
    )

    # The numpy one-step prediction equals the torch network with the same weights.
    net = torch.nn.Sequential(
        torch.nn.Linear(4, 16, dtype=torch.float64),
        torch.nn.Tanh(),
        torch.nn.Linear(16, 1, dtype=torch.float64),
    )
    with torch.no_grad():
        for layer, i in ((net[0], 0), (net[2], 1)):
            layer.weight.copy_(torch.from_numpy(arrays[f"W{i}"]))
            layer.bias.copy_(torch.from_numpy(arrays[f"b{i}"]))
    un = (u[:, 0] - arrays["u_mean"][0]) / arrays["u_std"][0]
    yn = (y - arrays["y_mean"]) / arrays["y_std"]
    k = np.arange(2, y.size)
    phi = np.column_stack([yn[k - 1], yn[k - 2], un[k - 1], un[k - 2]])
    with torch.no_grad():
        ref = net(torch.from_numpy(phi)).numpy()[:, 0] * arrays["y_std"] + arrays["y_mean"]
    np.testing.assert_allclose(m.predict(u, y, 1)[2:], ref, rtol=1e-12, atol=1e-12)

    # The compiled free-run equals the vectorised k-step chain where both are simulations.
    h = 40
    np.testing.assert_allclose(
        m.predict(u, y, h)[: 2 + h], m.simulate(u, y)[: 2 + h], rtol=1e-12, atol=1e-12
    )

    with pytest.raises(ValueError, match="layer sizes"):
        NeuralNarxModel.from_arrays(arrays, dict(desc, layer_sizes=[4, 8, 1]))


def test_training_leaves_torch_global_state_alone(saturating_data):
    train, _, _ = saturating_data
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    threads = torch.get_num_threads()
    neural_narx(train, epochs=2, **{k: v for k, v in SMALL.items() if k != "epochs"})
    assert torch.equal(torch.rand(3), expected)
    assert torch.get_num_threads() == threads and not torch.are_deterministic_algorithms_enabled()


def test_importing_does_not_import_torch():
    code = (
        "import sys, numpy as np\n"
        "import hstid.estimators.neural as nn\n"
        "assert 'torch' not in sys.modules, 'torch imported at import time'\n"
        "m = nn.NeuralNarxModel([np.ones((4, 3)), np.ones((1, 4))], [np.zeros(4), np.zeros(1)],\n"
        "    u_mean=np.zeros(1), u_std=np.ones(1), y_mean=0.0, y_std=1.0, ny=1, nu=2, nk=1)\n"
        "m.simulate(np.zeros((20, 1)), np.zeros(2)); m.predict(np.zeros((20, 1)), np.zeros(20), 2)\n"
        "assert 'torch' not in sys.modules, 'torch imported at inference'\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"hidden": (0,)}, "hidden"),
        ({"activation": "softsign"}, "activation"),
        ({"loss": "mse"}, "loss"),
        ({"epochs": 0}, "epochs"),
        ({"lr": 0.0}, "lr"),
        ({"nu": [1, 1]}, "nu has 2 entries"),
        ({"ny": 0, "nu": 0}, "no regressor"),
        ({"validation": (np.zeros((50, 2)), np.zeros(50))}, "validation has 2 inputs"),
    ],
)
def test_bad_arguments_raise(saturating_data, kw, match):
    train, _, _ = saturating_data
    with pytest.raises(ValueError, match=match):
        neural_narx(train, **(SMALL | kw))


@pytest.mark.parametrize("activation", ["tanh", "relu", "sigmoid"])
def test_compiled_simulation_matches_numpy_forward(saturating_data, activation):
    """The numba free-run and the numpy k-step chain agree for every activation, also
    from the zero initial state and with two hidden layers, simulation loss, no validation."""
    train, _, (u, y) = saturating_data
    r = neural_narx(
        train,
        ny=2,
        nu=[3],
        nk=[0],
        hidden=(6, 5),
        activation=activation,
        loss="simulation",
        epochs=3,
        sim_epochs=2,
        window=20,
        batch_size=128,
    )
    m = r.model
    assert m.max_lag == 2 and r.info["simulation_epochs"] == 2 and r.info["validation_loss"] is None
    h = 30
    np.testing.assert_allclose(
        m.predict(u, y, h)[: 2 + h], m.simulate(u, y)[: 2 + h], rtol=1e-12, atol=1e-12
    )
    zero = m.simulate(u)
    np.testing.assert_array_equal(zero[:2], 0.0)
    np.testing.assert_allclose(
        m.predict(u, np.zeros_like(y), h)[: 2 + h], zero[: 2 + h], rtol=1e-12, atol=1e-12
    )
