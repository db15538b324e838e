"""The flow-balance estimator and the alarm rule of :mod:`hstid.fleet.track` on synthetic data."""

from __future__ import annotations

import numpy as np
import pytest

from hstid.config import load_config
from hstid.fleet.track import (
    AlarmRule,
    FlowTables,
    estimate_flow_balance,
    track_alarm,
    weighted_trend,
)
from hstid.physics.maps import bilinear
from hstid.stages.track import flow_tables

FS = 100.0
ETA_VM = 0.95


def _tables() -> FlowTables:
    """The config's pump table and a flat motor table (so that the motor speed can be solved)."""
    t = flow_tables(load_config())
    flat = np.full_like(t.eta_vm, ETA_VM)
    return FlowTables(t.vp_disp, t.vp_speed, t.eta_vp, t.vm_disp, t.vm_speed, flat)


def _run(
    rng,
    scale: float,
    leakage: float,
    noise: float = 0.01,
    seconds: float = 60.0,
    strokes=(0.6, 0.8),
):
    """Steady-ish signals whose flows balance with ``scale`` and ``leakage``, motor speed read
    with white noise of ``noise`` relative; the pump's stroke jumps from ``strokes[0]`` to
    ``strokes[1]`` (fractions of the full stroke) half-way."""
    tables = _tables()
    t = np.arange(0.0, seconds, 1.0 / FS)
    phase = rng.uniform(0, 2 * np.pi, 3)
    dp = (
        1.0e7
        + 4.0e6 * np.sin(2 * np.pi * 0.05 * t + phase[0])
        + 1.5e6 * np.sin(2 * np.pi * 0.13 * t + phase[1])
    )
    omega_p = 150.0 + 8.0 * np.sin(2 * np.pi * 0.03 * t + phase[2])
    d_p = np.where(t < seconds / 2, *strokes) * tables.vp_disp[-1]
    d_m = np.full_like(t, 1.5e-5)
    q_pump = d_p * omega_p * bilinear(tables.vp_disp, tables.vp_speed, tables.eta_vp, d_p, omega_p)
    q_motor = scale * q_pump - leakage * dp
    omega_m = q_motor * ETA_VM / d_m * (1.0 + noise * rng.standard_normal(t.size))
    return (d_p, d_m, omega_p, omega_m, dp), tables


# Seeded; the share of runs outside 2 sigma (5 %) is the calibration test's.
@pytest.mark.parametrize("seed", [0, 1, 3])
def test_the_estimator_recovers_scale_and_leakage_within_two_sigma(seed):
    rng = np.random.default_rng(seed)
    signals, tables = _run(rng, 0.96, 6.0e-12)
    est = estimate_flow_balance(*signals, FS, tables)
    assert est.ok and est.n_steady > 1000
    for name, true in (("eta_vp_scale", 0.96), ("leakage_coeff", 6.0e-12)):
        assert abs(est.values[name] - true) < 2 * est.std_errors[name], (name, est)
    assert est.std_errors["leakage_coeff"] < 1.0e-12


def test_the_standard_errors_are_calibrated_over_many_seeds():
    z = []
    for seed in range(40):
        signals, tables = _run(np.random.default_rng(100 + seed), 1.0, 2.0e-12, seconds=30.0)
        est = estimate_flow_balance(*signals, FS, tables)
        for name, true in (("eta_vp_scale", 1.0), ("leakage_coeff", 2.0e-12)):
            z.append((est.values[name] - true) / est.std_errors[name])
    z = np.array(z)
    assert 0.75 < np.std(z) < 1.25
    assert np.mean(np.abs(z) < 2) >= 0.88  # 95 % expected


def test_a_run_without_steady_samples_gives_no_estimate():
    signals, tables = _run(np.random.default_rng(0), 1.0, 0.0)
    d_p, d_m, omega_p, omega_m, dp = signals
    est = estimate_flow_balance(d_p, d_m, omega_p * 0.1, omega_m, dp, FS, tables)
    assert not est.ok and est.n_steady == 0


WEEKS = np.arange(8.0)


def _series(rng, slope: float, scatter: float = 0.006, sigma: float = 0.003):
    """Weekly values around 1 with a trend, a run-to-run scatter larger than each run's σ."""
    values = 1.0 + slope * WEEKS + scatter * rng.standard_normal(WEEKS.size)
    return values, np.full(WEEKS.size, sigma) * rng.uniform(0.5, 2.0, WEEKS.size)


@pytest.mark.parametrize("parameter", ["eta_vp_scale", "leakage_coeff"])
def test_pure_scatter_raises_few_alarms(parameter):
    # 8 weekly runs of an unworn machine, the scatter twice the runs' own sigma on average:
    # false alarms expected at the rate of a one-sided 3 sigma test on 6 degrees of
    # freedom: 1.2 %); 1.6 % for eta_vp_scale and 0.8 % for leakage_coeff on these 1000 seeds.
    unit = 1.0 if parameter == "eta_vp_scale" else 1.0e-9
    alarms = 0
    for s in range(1000):
        values, sigmas = _series(np.random.default_rng(s), 0.0)
        alarms += track_alarm(parameter, WEEKS, values * unit, sigmas * unit)[1] is not None
    assert alarms <= 25


def test_a_linear_drift_raises_an_alarm_and_says_since_when():
    hits, first = 0, []
    for s in range(100):
        trend, k = track_alarm("eta_vp_scale", WEEKS, *_series(np.random.default_rng(s), -0.005))
        hits += k is not None
        if k is not None:
            first.append(k)
            assert trend.slope < 0
    assert hits >= 95
    assert 3 <= min(first) and np.median(first) <= 6


def test_a_rise_of_the_pump_efficiency_is_not_wear():
    alarms = sum(
        track_alarm("eta_vp_scale", WEEKS, *_series(np.random.default_rng(s), 0.005))[1] is not None
        for s in range(100)
    )
    assert alarms == 0


def test_a_drift_below_the_practical_threshold_does_not_alarm():
    y = 1.0 - 0.001 * WEEKS  # 0.7 % over the span, resolved to many sigma
    trend, k = track_alarm("eta_vp_scale", WEEKS, y, np.full(8, 1e-5))
    assert abs(trend.slope + 0.001) < 1e-9 and trend.slope_se < 1e-5 and k is None


def test_the_trend_scatter_is_zero_when_the_sigmas_explain_the_residuals():
    rng = np.random.default_rng(3)
    y = 2.0 + 0.1 * WEEKS + 0.01 * rng.standard_normal(8)
    assert weighted_trend(WEEKS, y, np.full(8, 1.0)).scatter == 0.0
    tight = weighted_trend(WEEKS, y, np.full(8, 1e-6))
    assert 0.003 < tight.scatter < 0.03 and abs(tight.slope - 0.1) < 5 * tight.slope_se


def test_the_rule_says_what_it_does():
    text = AlarmRule().describe()
    assert "3 standard errors" in text and "eta_vp_scale falls" in text


def _stepped_run(rng, tau: float, seconds: float = 40.0):
    """A run whose pump command ramps between stroke levels every 8 s; the actual displacement
    follows it through a first-order lag ``tau`` [s], the pressure through the hose's
    compliance (eq 3.15) with scale 1 and no leakage; motor speed read with 0.5 % noise."""
    tables = _tables()
    t = np.arange(0.0, seconds, 1.0 / FS)
    levels = np.array([0.5, 0.8, 0.4, 0.7, 0.55]) * tables.vp_disp[-1]
    knots_t, knots_d = [0.0], [levels[0]]
    for k in range(1, len(levels)):
        knots_t += [8.0 * k, 8.0 * k + 0.6]
        knots_d += [levels[k - 1], levels[k]]
    d_cmd = np.interp(t, knots_t, knots_d)
    d_act = d_cmd.copy()
    a = 1.0 - np.exp(-1.0 / (FS * tau)) if tau > 0 else 1.0
    for k in range(1, t.size):
        d_act[k] = d_act[k - 1] + a * (d_cmd[k] - d_act[k - 1])
    dp = 1.2e7 + 3.0e6 * np.sin(2 * np.pi * 0.07 * t + rng.uniform(0, 2 * np.pi))
    omega_p = np.full_like(t, 150.0)
    d_m = np.full_like(t, 1.5e-5)
    eta = bilinear(tables.vp_disp, tables.vp_speed, tables.eta_vp, d_act, omega_p)
    q_motor = d_act * omega_p * eta - COMPLIANCE * np.gradient(dp) * FS
    omega_m = q_motor * ETA_VM / d_m * (1.0 + 0.005 * rng.standard_normal(t.size))
    return (d_cmd, d_m, omega_p, omega_m, dp), tables


#: V/β of the synthetic hose [m³/Pa] (600 cm³ at 4.6e8 Pa).
COMPLIANCE = 6.0e-4 / 4.6e8


@pytest.mark.parametrize("tau", [0.05, 0.1, 0.2])
def test_the_swashplate_lag_is_recovered_where_the_command_moves(tau):
    signals, tables = _stepped_run(np.random.default_rng(5), tau)
    est = estimate_flow_balance(*signals, FS, tables, compliance=COMPLIANCE)
    assert est.has("swashplate_lag") and est.n_transient >= 50
    assert est.values["swashplate_lag"] == pytest.approx(tau, rel=0.05), est


def test_a_run_at_a_constant_command_gives_no_lag():
    signals, tables = _run(np.random.default_rng(2), 0.96, 6.0e-12, strokes=(0.7, 0.7))
    est = estimate_flow_balance(*signals, FS, tables, compliance=COMPLIANCE)
    assert est.ok and not est.has("swashplate_lag") and est.n_transient < 50


def test_without_the_hose_compliance_the_lag_is_not_estimated():
    signals, tables = _stepped_run(np.random.default_rng(5), 0.1)
    est = estimate_flow_balance(*signals, FS, tables)
    assert est.ok and not est.has("swashplate_lag")
