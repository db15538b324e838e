"""The HST model: balances, bounds, step response, integration error, stiff valves, §6.2 drift."""

import numpy as np
import pytest

from hstid.config import default_config
from hstid.configure import hst_params_from_config, motor_map_from_config, pump_map_from_config
from hstid.physics import derivatives, flows, hose_only_pressure, simulate_hst, simulate_hst_batch
from hstid.units import cm3_per_rev_to_m3_per_rad
from hstid.virtual import default_settings, simulate_run, true_params

CM3 = float(cm3_per_rev_to_m3_per_rad(1.0))
DT = 1e-3


@pytest.fixture(scope="module")
def plant():
    return true_params(default_config(), default_settings(), "low")


@pytest.fixture(scope="module")
def run09():
    """A 36 s run 9 (steps down, stumps) of the virtual forwarder, seed 3."""
    settings = default_settings()
    spec = next(r for r in settings.campaign.runs if r.name == "run_09")
    return simulate_run(default_config(), settings, spec, 8, seed=3, duration_scale=0.3)


def _inputs(run):
    tr = {k: v for k, (v, _) in run.truth.items()}
    u = np.column_stack([tr["D_p_cmd"], tr["D_m"], tr["p_return"]])
    d = np.column_stack([tr["Td"], tr["TL"]])
    x0 = [tr["omega_p"][0], tr["omega_m"][0], tr["p"][0], tr["D_p"][0]]
    return tr, u, d, x0


def _constant(n, dp, dm, p_ret, td, tl):
    u = np.column_stack([np.full(n, dp), np.full(n, dm), np.full(n, p_ret)])
    d = np.column_stack([np.full(n, td), np.full(n, tl)])
    return u, d


def test_steady_state_flow_and_torque_balance(plant):
    """At steady state Qp = Qm + Ql (eq 3.15) and both shafts' torques balance (3.13, 3.14)."""
    effects = ["leakage:coeff=2e-11"]
    u, d = _constant(30000, 86 * CM3, 100 * CM3, 27e5, 230.0, 110.0)
    traj = simulate_hst(plant, u, d, (145.0, 95.0, 100e5), dt=DT, effects=effects)
    x = traj.x[-1:]
    f = {k: v[0] for k, v in flows(plant, x, u[-1:], effects=effects).items()}
    assert f["Q_l"] > 0.02 * f["Q_p"]  # leakage really is in the balance
    assert f["Q_p"] == pytest.approx(f["Q_m"] + f["Q_l"], rel=1e-6)
    assert 230.0 == pytest.approx(f["T_fp"] + f["T_p"], rel=1e-6)
    assert f["T_m"] == pytest.approx(f["T_fm"] + 110.0, rel=1e-6)
    # The continuous right-hand side agrees that this is an equilibrium.
    rhs = derivatives(plant, x, u[-1:], d[-1:], effects=effects)[0]
    assert abs(rhs[2]) < 1e-3 * 1e5  # < 1 mbar/s
    assert abs(rhs[0]) < 1e-6 and abs(rhs[1]) < 1e-6
    # Plausible magnitudes: the brief's sanity check (86 cm³ at ~1400 rpm -> ~100 L/min).
    assert 80 < f["Q_p"] * 6e4 < 130
    assert 50e5 < x[0, 2] < 150e5


def test_step_in_pump_command_raises_pressure_and_motor_speed(plant):
    n = 20000
    u, d = _constant(n, 70 * CM3, 100 * CM3, 27e5, 250.0, 110.0)
    u[n // 2 :, 0] = 90 * CM3
    traj = simulate_hst(plant, u, d, (145.0, 80.0, 90e5), dt=DT)
    before, after = traj.x[n // 2 - 1], traj.x[n // 2 + 300]
    assert after[2] > before[2] + 5e5  # pressure up by more than 5 bar within 0.3 s
    assert after[1] > before[1] * 1.02  # motor speed up
    # With Td held constant (no governor) the loaded pump then slows down: the closed-loop
    # forwarder's governor is what keeps the speed (tested in test_virtual_campaign.py).
    assert traj.x[-1, 0] < before[0]
    assert np.all(np.isfinite(traj.x))


def test_integration_error_against_ten_times_finer_step(plant, run09):
    """2 substeps (0.5 ms) vs 20 (0.05 ms) on a realistic run with stumps and pedal steps.

    Tolerance: the scheme is first order; 0.5 bar in pressure (logged resolution is 0.01 bar
    but sensor noise is 0.25 bar) and 0.2 % in speed are far below what identification sees.
    """
    tr, u, d, x0 = _inputs(run09)
    coarse = simulate_hst(plant, u, d, x0, dt=DT, substeps=2).x
    fine = simulate_hst(plant, u, d, x0, dt=DT, substeps=20).x
    assert np.max(np.abs(coarse[:, 2] - fine[:, 2])) < 0.5e5
    assert np.max(np.abs(coarse[:, 1] - fine[:, 1]) / np.maximum(fine[:, 1], 1.0)) < 2e-3
    assert np.max(np.abs(coarse[:, 0] - fine[:, 0]) / fine[:, 0]) < 2e-3


def test_replaying_true_torques_reproduces_the_closed_loop_plant(plant, run09):
    """The grey-box path (given Td, TL) and the simulator share physics: replay matches truth."""
    tr, u, d, x0 = _inputs(run09)
    traj = simulate_hst(plant, u, d, x0, dt=DT, substeps=2)
    assert np.max(np.abs(traj.p - tr["p"])) < 1.0e5
    assert np.max(np.abs(traj.omega_m - tr["omega_m"])) < 0.5


def test_relief_valve_is_stiff_but_does_not_ring(plant):
    """Motor at zero displacement: all pump flow crosses the 415 bar relief valve."""
    # 60 cm³/rev at 415 bar loads the pump with ~400 N·m: Td = 500 N·m keeps it turning.
    u, d = _constant(8000, 60 * CM3, 0.0, 27e5, 500.0, 0.0)
    traj = simulate_hst(plant, u, d, (150.0, 0.0, 100e5), dt=DT, substeps=1)
    p = traj.p
    assert np.all(np.isfinite(traj.x))
    tail = p[-3000:]
    dp = np.diff(tail)
    assert (
        np.count_nonzero(np.diff(np.sign(dp[np.abs(dp) > 1e-6])) != 0) == 0
    )  # no sign oscillation
    q = flows(plant, traj.x[-1:], u[-1:])
    assert q["Q_v"][0] == pytest.approx(q["Q_p"][0], rel=1e-3)  # steady relief flow
    assert plant.p_relief < p[-1] < plant.p_relief + q["Q_p"][0] / plant.k_relief * 1.01


def test_check_valve_holds_pressure_near_return_pressure(plant):
    """Pump at zero, motor coasting: the charge check valve feeds the high side, no cavitation."""
    u, d = _constant(5000, 0.0, 100 * CM3, 27e5, 100.0, 0.0)
    traj = simulate_hst(plant, u, d, (145.0, 100.0, 80e5), dt=DT, substeps=1)
    assert np.all(np.isfinite(traj.x))
    q_m_max = 100 * CM3 * 100.0 / 0.8  # Dm ωm / ηvm with the lowest ηvm
    assert traj.p.min() > 27e5 - q_m_max / plant.k_check  # the valve's own pressure drop (< 2 bar)
    assert traj.p.min() > 25e5
    dp = np.diff(traj.p[-3000:])  # the motor coasts down: p creeps back up, monotonically
    assert np.count_nonzero(np.diff(np.sign(dp[np.abs(dp) > 1e-6])) != 0) == 0  # no chatter


def test_pressure_stays_between_charge_and_relief_limits(plant, run09):
    tr, u, d, x0 = _inputs(run09)
    d_hard = d * np.array([1.0, 2.5])  # a far harder ground drives the plant into its relief valve
    traj = simulate_hst(plant, u, d_hard, x0, dt=DT)
    q_max = plant.D_p_max * np.max(traj.omega_p)
    assert np.all(traj.p >= u[:, 2] - q_max / plant.k_check)
    assert np.all(traj.p <= plant.p_relief + q_max / plant.k_relief)
    assert traj.p.max() > 300e5


def test_hose_equation_alone_drifts_while_complete_model_stays_bounded(run09):
    """Thesis §6.2 with nominal parameters (machine config) on data from the true plant."""
    cfg = default_config()
    nominal = hst_params_from_config(cfg)
    tr, _, d, x0 = _inputs(run09)
    u = np.column_stack(
        [
            pump_map_from_config(cfg)(tr["i_p"]),
            motor_map_from_config(cfg)(tr["i_m"]),
            tr["p_return"],
        ]
    )
    p_hose = hose_only_pressure(nominal, u, tr["omega_p"], tr["omega_m"], tr["p"][0], dt=DT)
    err = np.abs(p_hose - tr["p"])
    n = err.size
    assert err[-1] > 1000e5  # beyond any physical pressure: unbounded drift
    assert np.mean(err[3 * n // 4 :]) > 2.0 * np.mean(err[n // 4 : n // 2])  # and still growing
    complete = simulate_hst(nominal, u, d, x0, dt=DT)
    assert np.all(np.isfinite(complete.x))
    assert complete.p.min() > tr["p_return"].min() - 1e5
    assert complete.p.max() < nominal.p_relief + 20e5


def test_batch_equals_single_runs(plant, run09):
    tr, u, d, x0 = _inputs(run09)
    u, d = u[:5000], d[:5000]
    theta = plant.to_vector()
    thetas = np.vstack([theta, theta * np.r_[1.1, np.ones(theta.size - 1)]])
    batch = simulate_hst_batch(plant, thetas, u, d, x0, dt=DT, effects=["leakage"])
    for i in range(2):
        single = simulate_hst(plant.from_vector(thetas[i]), u, d, x0, dt=DT, effects=["leakage"])
        np.testing.assert_array_equal(batch[i], single.x)
    assert not np.array_equal(batch[0], batch[1])


def test_bad_shapes_are_refused(plant):
    u, d = _constant(10, 1e-5, 1e-5, 27e5, 0.0, 0.0)
    with pytest.raises(ValueError, match="u must be"):
        simulate_hst(plant, u[:, :2], d, (1, 1, 1), dt=DT)
    with pytest.raises(ValueError, match="d must be"):
        simulate_hst(plant, u, d[:5], (1, 1, 1), dt=DT)
    with pytest.raises(ValueError, match="x0"):
        simulate_hst(plant, u, d, (1, 1), dt=DT)
