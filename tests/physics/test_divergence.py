"""A diverging simulation stops at the physical envelope and is marked unstable, with no
overflow and no floating-point warning, on every kernel that integrates the HST."""

import warnings

import numpy as np
import pytest
from greybox_data import measured, virtual_run

from hstid.complete.inputs import GreyBoxInputs
from hstid.complete.simulation import prepare_greybox, simulate_greybox, simulate_greybox_batch
from hstid.config import default_config
from hstid.physics import simulate_hst, simulate_hst_batch
from hstid.physics.closed_loop import TORQUE_LIMIT
from hstid.physics.effects import N_EFFECT_PARAMS, effect_vector
from hstid.physics.kernels import OMEGA_LIMIT, P_HIGH, P_LOW
from hstid.units import cm3_per_rev_to_m3_per_rad
from hstid.virtual import default_settings, true_params

CM3 = float(cm3_per_rev_to_m3_per_rad(1.0))


@pytest.fixture(scope="module")
def plant():
    return true_params(default_config(), default_settings(), "low")


def _constant(n, td):
    u = np.column_stack([np.full(n, 80 * CM3), np.full(n, 100 * CM3), np.full(n, 27e5)])
    d = np.column_stack([np.full(n, td), np.full(n, 100.0)])
    return u, d


def _assert_marked(x: np.ndarray, valid: int) -> None:
    """Finite and inside the envelope before ``valid``, NaN from it on."""
    assert 0 < valid < x.shape[0]
    good = x[:valid]
    assert np.all(np.isfinite(good))
    assert np.all(np.abs(good[:, :2]) <= OMEGA_LIMIT)
    assert np.all((good[:, 2] >= P_LOW) & (good[:, 2] <= P_HIGH))
    assert np.all(np.isnan(x[valid:]))


def test_runaway_engine_torque_stops_the_open_loop_run(plant):
    """A torque that accelerates the pump shaft without bound: the run stops where the speed
    passes the envelope, long before any float overflows."""
    u, d = _constant(5000, 1e6)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = simulate_hst(plant, u, d, (150.0, 50.0, 100e5), dt=0.01)
    assert not traj.stable
    _assert_marked(traj.x, traj.valid)


def test_a_normal_run_stays_in_the_envelope(plant):
    u, d = _constant(3000, 230.0)
    traj = simulate_hst(plant, u, d, (150.0, 50.0, 100e5), dt=0.01)
    assert traj.stable and traj.valid == 3000
    assert np.all(np.isfinite(traj.x))


def test_batch_marks_only_the_diverging_set(plant):
    u, d = _constant(2000, 230.0)
    thetas = np.tile(plant.to_vector(), (2, 1))
    thetas[1, 0], thetas[1, 2] = (
        10.0,
        -1e3,
    )  # negative viscous friction feeds energy in: the pump shaft runs away
    x = simulate_hst_batch(plant, thetas, u, d, (150.0, 50.0, 100e5), dt=0.01)
    assert np.all(np.isfinite(x[0]))
    valid = int(np.argmax(np.isnan(x[1, :, 0])))
    _assert_marked(x[1], valid)


def test_closed_loop_stops_on_a_runaway_torque_series():
    inputs, truth, x0 = virtual_run(10.0)
    data = measured(inputs, truth, x0)
    td = np.full(data.n, 10 * TORQUE_LIMIT)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        traj = simulate_greybox(truth, data, td=td, x0=x0)
    assert not traj.stable
    assert traj.valid == 1
    assert np.all(np.isnan(traj.x[1:])) and np.all(np.isnan(traj.T_d[1:]))


def test_closed_loop_batch_reports_valid_samples_per_set():
    inputs, truth, x0 = virtual_run(10.0)
    data = measured(inputs, truth, x0)
    thetas = np.tile(truth.to_vector(), (2, 1))
    thetas[1, 1], thetas[1, 4] = (
        50.0,
        -1e4,
    )  # negative motor friction feeds energy in: the motor shaft runs away
    setup = prepare_greybox(truth, data, td=data.T_d, x0=x0)
    x, _, valid = setup.run_checked(thetas, _effects(), [[1.0, 0.0]])
    assert valid[0] == data.n
    assert 0 < valid[1] < data.n
    _assert_marked(x[1], int(valid[1]))
    same, _ = simulate_greybox_batch(truth, data, thetas, td=data.T_d, x0=x0)
    np.testing.assert_array_equal(same[0], x[0])


def _effects() -> np.ndarray:
    vec = effect_vector([])
    assert vec.shape == (N_EFFECT_PARAMS,)
    return vec[None, :]


def test_closed_loop_stops_when_a_large_torque_drives_the_pump_out_of_the_envelope(plant):
    """A Td below the torque limit that still runs the pump shaft away: stopped at the speed
    envelope."""
    n = 500
    inputs = GreyBoxInputs(
        np.arange(n) * 0.01,
        np.full(n, 80 * CM3),
        np.full(n, 100 * CM3),
        np.full(n, 27e5),
        np.full(n, 100.0),
        T_d=np.full(n, 1e5),
    )
    traj = simulate_greybox(plant, inputs, x0=(150.0, 50.0, 100e5))
    assert not traj.stable
    _assert_marked(traj.x, traj.valid)
