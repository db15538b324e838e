"""The ground-torque observer at the physics level (hstid.complete.observer): calibration on data
simulated from the stochastic model itself, the linearisation against the model's equations, the
observability report, the multi-rate readings, the config section."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.complete.observer import (
    STATES,
    ObserverInputs,
    ObserverModel,
    observability,
    observer_transition,
    reading_rows,
    run_observer,
    simulate_observer_model,
)
from hstid.complete.runs import observer_readings
from hstid.config import DEFAULT_OBSERVER, config_from_dict, default_config
from hstid.complete.model import observer_noise_from_config
from hstid.configure import hst_params_from_config
from hstid.data import Run
from hstid.errors import InputError
from hstid.physics.params import HstParams
from hstid.complete.runs import torque_means
from hstid.stages.observe import check_measure, score_run

DT = 0.01
N = 3000  # 30 s at 100 Hz
CM3_PER_REV = 1e-6 / (2 * np.pi)


def _params() -> HstParams:
    """A plausible plant: the nominal config with physical motor-side inertia and friction."""
    return hst_params_from_config(default_config()).replace(J_mw=0.5, mu_m=0.4, mu_p=0.5)


def _inputs(rng: np.random.Generator) -> ObserverInputs:
    """Pump and motor displacement with slow steps, a constant return pressure."""
    t = np.arange(N) * DT
    d_p = (
        80.0
        + 20.0 * np.sign(np.sin(2 * np.pi * t / 12.0))
        + 3.0 * rng.standard_normal(N).cumsum() / np.sqrt(N)
    ) * CM3_PER_REV
    d_m = np.where(t < 15.0, 120.0, 105.0) * CM3_PER_REV
    return ObserverInputs(d_p, d_m, np.full(N, 27e5))


def _equilibrium(
    params: HstParams, inputs: ObserverInputs, dp: float = 120e5
) -> tuple[np.ndarray, float, float]:
    """State near steady flow at sample 0 and the torque means that hold it there (eqs 3.13–3.15)."""
    wp = 150.0
    d_p, d_m = inputs.D_p_cmd[0], inputs.D_m[0]
    wm = d_p * wp * 0.87 * 0.9 / d_m
    tl = params.eta_tm * d_m * dp - params.mu_m * wm
    td = params.mu_p * wp + params.K_p + d_p * dp / params.eta_tp
    return np.array([wp, wm, inputs.p_return[0] + dp, tl, td]), tl, td


def _model(params: HstParams, tl: float, td: float) -> ObserverModel:
    return ObserverModel(
        params, observer_noise_from_config(default_config()), tl, td, DT, DEFAULT_OBSERVER.substeps
    )


def _simulated(seed: int):
    rng = np.random.default_rng(seed)
    params = _params()
    inputs = _inputs(rng)
    x0, tl, td = _equilibrium(params, inputs)
    model = _model(params, tl, td)
    x, readings = simulate_observer_model(model, inputs, x0, rng)
    return model, inputs, x, readings, x0


def _coverage(x_true, x_hat, std) -> np.ndarray:
    return np.mean(np.abs(x_true - x_hat) <= 2.0 * std, axis=0)


@pytest.mark.parametrize("seed", [3, 4])
def test_two_sigma_bands_cover_the_true_states_of_the_stochastic_model(seed):
    model, inputs, x, readings, x0 = _simulated(seed)
    assert np.all(np.isfinite(x))
    res = run_observer(model, inputs, readings, x0=x0)
    assert res.filtered.valid == N
    cover_f = _coverage(x, res.filtered.x_filt, res.std_filt)
    cover_s = _coverage(x, res.x_smooth, res.std_smooth)
    for name, c_f, c_s in zip(STATES, cover_f, cover_s):
        # 95 % nominal; 3000 strongly correlated samples: allow 0.88-0.995
        assert 0.88 <= c_f <= 0.995, (name, c_f)
        assert 0.88 <= c_s <= 0.999, (name, c_s)
    # the smoother is never less certain than the filter
    assert np.all(res.std_smooth <= res.std_filt * (1 + 1e-9) + 1e-12)


def test_virtual_pressure_sensor_band_covers_the_true_pressure_of_the_stochastic_model():
    model, inputs, x, readings, x0 = _simulated(5)
    res = run_observer(model, inputs, readings, measure=("n_p", "n_m"))
    assert res.measure == ("n_p", "n_m")
    assert np.all(np.isnan(res.filtered.innovations[:, 0]))  # the filter never saw p
    cover = _coverage(x[:, 2], res.filtered.x_filt[:, 2], res.std_filt[:, 2])
    assert cover >= 0.9
    # ... and it is wide: the level rests on the torques' prior spread, not on the speeds
    assert np.median(res.std_filt[:, 2]) > 20e5


def test_transition_linearisation_follows_the_model_equations():
    """Φ = ∂F/∂x over one sample against eqs 3.13–3.15: ∂ωp/∂Td ≈ dt/Jpd, ∂ωm/∂TL ≈ −dt/Jmw,
    ∂p/∂ωp ≈ dt β/V ηvp Dp (short-time, first order in dt), torque rows = the Gauss–Markov decay."""
    model, inputs, x, readings, x0 = _simulated(6)
    res = run_observer(model, inputs, readings, x0=x0, smooth=False)
    phi = res.filtered.jacobians[100]
    p = model.params
    a_l, a_d = model.decay()
    assert phi[0, 4] == pytest.approx(DT / p.J_pd, rel=0.15)
    assert phi[1, 3] == pytest.approx(-DT / p.J_mw, rel=0.15)
    assert phi[3, 3] == pytest.approx(a_l, rel=1e-6)
    assert phi[4, 4] == pytest.approx(a_d, rel=1e-6)
    assert np.all(phi[3, [0, 1, 2, 4]] == 0.0) and np.all(phi[4, :4] == 0.0)
    # pressure rises with pump speed and falls with motor speed (eq 3.15), the pump torque
    # falls with pressure (eq 3.13) and the motor torque rises with it (eq 3.14)
    assert phi[2, 0] > 0 > phi[2, 1]
    assert phi[0, 2] < 0 < phi[1, 2]
    # and the derivative the filter used is that of the transition itself (forward differences)
    xk = res.filtered.x_filt[100]
    args = model.transition_args(inputs)
    h = 1e-3
    col = (
        observer_transition(xk + np.array([0, 0, 0, h, 0]), 100, args)
        - observer_transition(xk - np.array([0, 0, 0, h, 0]), 100, args)
    ) / (2 * h)
    np.testing.assert_allclose(phi[:, 3], col, rtol=1e-4, atol=1e-9)


def test_observability_report_all_sensors_against_speeds_alone():
    model, inputs, x, readings, x0 = _simulated(7)
    full = run_observer(model, inputs, readings, x0=x0, smooth=False)
    rep = observability(full.filtered, readings, model, measure=("p", "n_p", "n_m"))
    states = rep.summary()["states"]
    for s in STATES:
        assert states[s]["verdict"] == "observable", (s, states[s])
    assert rep.summary()["rank_median"] == 5
    assert "observable: omega_p, omega_m, p, T_L, T_d" in rep.text()

    speeds = run_observer(model, inputs, readings, measure=("n_p", "n_m"), smooth=False)
    rep2 = observability(speeds.filtered, readings, model, measure=("n_p", "n_m"))
    s2 = rep2.summary()["states"]
    assert s2["omega_p"]["verdict"] == s2["omega_m"]["verdict"] == "observable"
    assert s2["p"]["verdict"] in ("not observable", "weakly observable")
    assert s2["T_L"]["verdict"] in ("not observable", "weakly observable")
    assert "pressure level is not pinned" in rep2.text()
    # the pressure's Cramér–Rao spread from the speeds is more than ten times the one with p, and
    # above the 5 bar of "observable" in most windows (only the displacement steps pin it a little)
    assert np.median(rep2.crb_std[:, 2]) > 10 * np.median(rep.crb_std[:, 2])
    assert np.median(rep2.crb_std[:, 2]) > 5e5


def test_readings_only_where_a_new_speed_reading_arrived():
    # a 10 Hz staircase at 1 kHz, phase 3, one repeated value (a constant speed is still a reading)
    values = np.array([100.0, 101.0, 101.0, 103.0, 104.0, 106.0])
    held = np.concatenate([np.full(3, 99.0), np.repeat(values, 100)])[:600]
    rows = reading_rows(held, 100)
    np.testing.assert_array_equal(rows, np.arange(3, 600, 100))
    t_raw = np.arange(600) * 1e-3
    ingested = Run("r", t_raw, {"omega_p": held, "omega_m": held * 2}, {})
    t = t_raw[::10]
    torque = Run("r", t, {"dp": np.full(60, 100e5), "p_return": np.full(60, 27e5)}, {})
    rd = observer_readings(torque, ingested, {"omega_p": 10.0, "omega_m": 10.0})
    assert rd.mask[:, 0].all()
    # the reading at raw row 103 lands on the 100 Hz sample nearest 0.103 s: sample 10
    np.testing.assert_array_equal(np.flatnonzero(rd.mask[:, 1]), [0, 10, 20, 30, 40, 50])
    np.testing.assert_allclose(rd.y[rd.mask[:, 1], 1], values)
    np.testing.assert_allclose(rd.y[rd.mask[:, 2], 2], 2 * values)
    np.testing.assert_allclose(rd.y[:, 0], 127e5)
    assert np.isnan(rd.y[1, 1])


def test_score_uses_the_one_step_prediction_when_p_is_measured():
    model, inputs, x, readings, x0 = _simulated(8)
    res = run_observer(model, inputs, readings, x0=x0)
    s = score_run(res, readings.y[:, 0], x[:, 3], "truth")
    assert s["p_mode"] == "one-step prediction" and s["T_L_reference"] == "truth"
    filtered_fit = 100 * (
        1
        - np.linalg.norm(readings.y[:, 0] - res.filtered.x_filt[:, 2])
        / np.linalg.norm(readings.y[:, 0] - readings.y[:, 0].mean())
    )
    assert s["p"] < filtered_fit  # the prediction is the harder, honest score
    assert 0.0 <= s["p_coverage_2sigma"] <= 1.0
    assert s["T_L"] > 50.0
    res2 = run_observer(model, inputs, readings, measure=("n_p", "n_m"))
    assert score_run(res2, readings.y[:, 0], x[:, 3], "probable")["p_mode"] == "filtered"


def test_torque_means_are_eqs_6_3_and_6_5_with_the_models_parameters():
    params = _params()
    wp, wm, dp = np.full(10, 150.0), np.full(10, 100.0), np.full(10, 100e5)
    d_p, d_m = np.full(10, 80 * CM3_PER_REV), np.full(10, 120 * CM3_PER_REV)
    run = Run(
        "r",
        np.arange(10) * DT,
        {"dp": dp, "omega_p": wp, "omega_m": wm, "D_p": d_p, "D_m": d_m},
        {},
    )
    tl, td = torque_means(params, [run])
    assert tl == pytest.approx(params.eta_tm * d_m[0] * dp[0] - params.mu_m * 100.0 - params.K_m)
    assert td == pytest.approx(params.mu_p * 150.0 + params.K_p + d_p[0] * dp[0] / params.eta_tp)
    tl2, td2 = torque_means(params, [run], pump_gain=0.5)
    assert tl2 == pytest.approx(tl) and td2 < td


def test_observer_config_section_is_the_default_and_converted_to_si():
    cfg = default_config()
    assert cfg.observer == DEFAULT_OBSERVER
    noise = observer_noise_from_config(cfg)
    assert noise.pressure_std == pytest.approx(cfg.observer.pressure_noise_bar * 1e5)
    r = noise.reading_variance()
    q = cfg.observer.speed_quantum_rpm * 2 * np.pi / 60
    j = cfg.observer.speed_jitter_rpm * 2 * np.pi / 60
    assert r[1] == r[2] == pytest.approx(q**2 / 12 + j**2)
    no_table = cfg.to_dict()
    no_table.pop("observer")

    assert config_from_dict(no_table).observer_settings == DEFAULT_OBSERVER


def test_measure_option_is_checked():
    assert check_measure(["n_m", "n_p"]) == ("n_p", "n_m")
    with pytest.raises(InputError, match="unknown sensor 'q'"):
        check_measure(["p", "n_p", "q"])
    with pytest.raises(InputError, match="both speeds"):
        check_measure(["p", "n_p"])


def test_a_state_leaving_the_envelope_stops_the_filter():
    model, inputs, x, readings, x0 = _simulated(9)
    bad = dataclasses.replace(readings, y=np.where(np.arange(N)[:, None] == 500, 1e12, readings.y))
    res = run_observer(model, inputs, bad, x0=x0)
    assert res.filtered.valid < N
    assert np.isinf(res.filtered.neg_log_likelihood)


def test_cli_refuses_a_measure_without_both_speeds_before_any_work(tmp_path):
    r = CliRunner().invoke(
        app,
        [
            "observe",
            str(tmp_path / "missing.csv"),
            "--measure",
            "p,n_p",
            "--workdir",
            str(tmp_path / "w"),
        ],
    )
    assert r.exit_code == 2
    assert "--measure" in r.output and "both speeds" in r.output
    assert not (tmp_path / "w").exists()
