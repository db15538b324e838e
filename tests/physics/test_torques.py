"""Probable torques (eqs 6.3, 6.5): equations, inertia option, the stage and its artifact."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import synthetic_run, write_csv
from hstid.configure import torque_params_from_config
from hstid.cli import app
from hstid.config import default_config
from hstid.data import TORQUE_UNITS
from hstid.physics.back_calculation import back_calculate_torques
from hstid.physics.torques import TorqueParams, probable_torques, smoothed_derivative
from hstid.stages import prepare_runs, read_run
from hstid.units import cm3_per_rev_to_m3_per_rad

PARAMS = TorqueParams(
    mu_p=10.0, K_p=20.0, eta_tp=0.92, mu_m=5.0, K_m=30.0, eta_tm=0.97, J_pd=0.1723, J_mw=5.02
)


def test_equations_6_3_and_6_5_by_hand():
    omega_p, omega_m = np.array([150.0]), np.array([-100.0])
    dp, D_p, D_m = np.array([1e7]), np.array([2e-5]), np.array([1.5e-5])
    out = probable_torques(omega_p, omega_m, dp, D_p, D_m, PARAMS)
    assert out.T_d[0] == pytest.approx(10 * 150 + 20 + 2e-5 * 1e7 / 0.92)
    assert out.T_L[0] == pytest.approx(1.5e-5 * 1e7 * 0.97 - 5 * -100 - 30 * -1)


def test_back_calculation_maps_currents_and_subtracts_the_return_pressure():
    signals = {
        "p": np.array([2.0e7, 1.5e7]),
        "p_return": np.array([2.0e6, 2.5e6]),
        "i_p": np.array([0.5, 0.6]),
        "i_m": np.array([0.4, 0.3]),
        "omega_p": np.array([150.0, 160.0]),
        "omega_m": np.array([-100.0, 90.0]),
    }
    out = back_calculate_torques(signals, lambda i: 4e-5 * i, lambda i: 3e-5 * i, PARAMS)
    dp = signals["p"] - signals["p_return"]
    want = probable_torques(
        signals["omega_p"],
        signals["omega_m"],
        dp,
        4e-5 * signals["i_p"],
        3e-5 * signals["i_m"],
        PARAMS,
    )
    np.testing.assert_array_equal(out["dp"], dp)
    np.testing.assert_array_equal(out["D_p"], 4e-5 * signals["i_p"])
    np.testing.assert_array_equal(out["T_d"], want.T_d)
    np.testing.assert_array_equal(out["T_L"], want.T_L)
    assert set(out) == set(TORQUE_UNITS)


def test_thesis_defaults_are_the_config_values():
    p = torque_params_from_config(default_config())
    assert (p.mu_p, p.K_p, p.eta_tp, p.mu_m, p.K_m, p.eta_tm) == (10.0, 0.0, 0.92, 5.0, 0.0, 0.97)
    assert p.J_pd == pytest.approx(0.1723) and p.J_mw == pytest.approx(5.02)


def test_inertia_terms_use_a_smoothed_derivative():
    fs = 100.0
    t = np.arange(0, 20, 1 / fs)
    omega_p = 150 + 5 * np.sin(t)
    omega_m = 100 + 3 * np.sin(0.5 * t)
    zero = np.zeros_like(t)
    base = probable_torques(omega_p, omega_m, zero, zero, zero, PARAMS)
    full = probable_torques(omega_p, omega_m, zero, zero, zero, PARAMS, inertia=True, fs=fs)
    # A quadratic fit over 0.5 s: the derivative is within 1 % of its amplitude inside and
    # 3 % at the ends (where the window cannot be centred).
    inner = slice(50, -50)
    for got, want in [
        (full.T_d - base.T_d, PARAMS.J_pd * 5 * np.cos(t)),
        (full.T_L - base.T_L, -PARAMS.J_mw * 1.5 * np.cos(0.5 * t)),
    ]:
        amplitude = np.abs(want).max()
        assert np.abs(got - want)[inner].max() < 0.01 * amplitude
        assert np.abs(got - want).max() < 0.03 * amplitude
    with pytest.raises(ValueError, match="sample rate"):
        probable_torques(omega_p, omega_m, zero, zero, zero, PARAMS, inertia=True)
    # "pump": the Td term only; TL keeps the thesis's inertia-free form.
    pump = probable_torques(omega_p, omega_m, zero, zero, zero, PARAMS, inertia="pump", fs=fs)
    np.testing.assert_array_equal(pump.T_d, full.T_d)
    np.testing.assert_array_equal(pump.T_L, base.T_L)
    assert not pump.alpha_m.any() and pump.alpha_p.any()
    with pytest.raises(ValueError, match="inertia must be"):
        probable_torques(omega_p, omega_m, zero, zero, zero, PARAMS, inertia="wheels", fs=fs)


def test_derivative_has_no_edge_spike_and_handles_short_signals():
    fs = 100.0
    x = 3.0 * np.arange(500) / fs  # ramp: slope 3 /s
    np.testing.assert_allclose(smoothed_derivative(x, fs, 0.5), 3.0, rtol=1e-9)
    np.testing.assert_allclose(smoothed_derivative(x[:6], fs, 0.5), 3.0, rtol=1e-9)


def test_stage_writes_si_torques_with_units(tmp_path):
    path = write_csv(synthetic_run(6000), tmp_path / "run_05.csv")
    (chain,) = prepare_runs([path], tmp_path / "w", through="torque")
    art = read_run(chain[2].path)
    cfg = default_config()
    filtered = read_run(chain[1].path)
    i_p = filtered.signals["i_p"]
    D_p = np.clip(
        cm3_per_rev_to_m3_per_rad(-82 + i_p * 147 / 0.550), 0, cm3_per_rev_to_m3_per_rad(147)
    )
    dp = filtered.signals["p"] - filtered.signals["p_return"]
    np.testing.assert_allclose(art.signals["D_p"], D_p)
    # eq 6.3 with its inertia term ([torque] inertia = "pump"): Jpd dωp/dt by an independent
    # Savitzky-Golay derivative over the configured window (0.1 s = 11 samples at 100 Hz).
    from scipy.signal import savgol_filter

    assert cfg.torque.inertia == "pump" and cfg.torque.derivative_window == 0.1
    alpha_p = savgol_filter(filtered.signals["omega_p"], 11, 2, deriv=1, delta=0.01, mode="interp")
    J_pd = cfg.inertia.pump + cfg.inertia.engine
    np.testing.assert_allclose(
        art.signals["T_d"], 10 * filtered.signals["omega_p"] + D_p * dp / 0.92 + J_pd * alpha_p
    )
    assert art.units("T_L") == "N*m"
    assert art.meta["params"]["mu_p"] == cfg.friction.pump_viscous
    result = CliRunner().invoke(app, ["torque", "run_05", "-w", str(tmp_path / "w")])
    assert result.exit_code == 0 and "up to date, skipped" in result.stdout


def test_torque_of_an_unfiltered_run_is_a_clear_error(tmp_path):
    result = CliRunner().invoke(app, ["torque", "run_01", "-w", str(tmp_path)])
    assert result.exit_code == 2
    assert "no filter artifact for run 'run_01'" in result.stderr


def test_torque_command_prints_the_friction_the_probable_torques_carry(tmp_path):
    path = write_csv(synthetic_run(6000), tmp_path / "run_05.csv")
    w = tmp_path / "w"
    assert CliRunner().invoke(app, ["ingest", str(path), "-w", str(w)]).exit_code == 0
    assert CliRunner().invoke(app, ["filter", "run_05", "-w", str(w)]).exit_code == 0
    result = CliRunner().invoke(app, ["torque", "run_05", "-w", str(w)])
    assert result.exit_code == 0, result.output
    s = read_run(w / "run_05" / "filter.h5").signals
    params = torque_params_from_config(default_config())
    # eq 6.3: Td includes mu_p omega_p + Kp; eq 6.5: TL is net of mu_m omega_m + Km sign(omega_m).
    pump = params.mu_p * np.mean(s["omega_p"]) + params.K_p
    motor = params.mu_m * np.mean(s["omega_m"]) + params.K_m * np.mean(np.sign(s["omega_m"]))
    assert f"(pump friction {pump:.0f})" in result.stdout
    assert f"(net of motor friction {motor:.0f})" in result.stdout
    assert "TL is not the ground torque" in result.stderr
