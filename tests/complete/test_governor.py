"""The governor Td model (``[greybox] td_model = "governor"``): its recursion in the loop, its
fit, its stage wiring. Fast: synthetic series and one bundled run with few evaluations."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from hstid.complete.governor import GovernorData, GovernorTdModel, fit_governor
from hstid.complete.inputs import GreyBoxInputs
from hstid.complete.loops import GovernorLoopModel, TdLoopModel
from hstid.complete.model import validate_runs
from hstid.complete.simulation import simulate_greybox
from hstid.config import ConfigError, load_config
from hstid.configure import current_map_from_config, hst_params_from_config, pump_map_from_config
from hstid.physics.closed_loop import GOV_SHIFT, N_GOV_PARAMS, governor_reference, governor_series
from hstid.stages.common import read_run
from hstid.stages.greybox import build_complete_model, read_complete_model
from hstid.stages.pipeline import prepare_runs

DATA = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"
DT = 0.01


def _gp(kp=10.0, ki=40.0, tau=0.04, droop=5.9e-5, t_min=-40.0, t_max=680.0, shift=0.0):
    gp = np.zeros(N_GOV_PARAMS)
    gp[:] = [kp, ki, tau, droop, t_min, t_max, shift]
    return gp


def _loop(gp, knots_w=(145.0, 149.0, 152.0)):
    return GovernorLoopModel(
        gp, np.array([0.55, 0.65, 0.75]), np.array(knots_w), (0.3, 2e4, 2.3e-5)
    )


def _constant_inputs(n, D_p=1.2e-5, D_m=2.0e-5, p_ret=25e5, T_L=300.0, i_p=0.65):
    c = np.ones(n)
    return GreyBoxInputs(
        np.arange(n) * DT,
        D_p * c,
        D_m * c,
        p_ret * c,
        T_L * c,
        T_d=200.0 * c,
        i_p=i_p * c,
        name="const",
    )


def test_the_governor_in_the_loop_settles_at_the_steady_state_of_the_equations():
    params = hst_params_from_config(load_config()).replace(mu_p=0.45, K_p=12.0)
    loop = _loop(_gp())
    inputs = _constant_inputs(4000)
    traj = simulate_greybox(params, inputs, td_model=loop, x0=(140.0, 120.0, 150e5))
    wp, wm, p = traj.omega_p[-1], traj.omega_m[-1], traj.p[-1]
    td = traj.T_d[-1]
    # Settled: the last second does not move.
    assert np.ptp(traj.omega_p[-100:]) < 1e-3 and np.ptp(traj.T_d[-100:]) < 1e-2
    # The governor's integral has removed the speed error: ωp = ref(i_p)·(1 − droop·T).
    assert wp == pytest.approx(149.0 * (1.0 - 5.9e-5 * td), abs=1e-3)
    # Pump shaft at rest (eq 3.13): Td = μp ωp + Kp + Dp Δp / ηtp.
    dp = p - inputs.p_return[-1]
    assert td == pytest.approx(0.45 * wp + 12.0 + inputs.D_p_cmd[-1] * dp / params.eta_tp, rel=1e-4)
    # Motor shaft at rest (eq 3.14): Dm Δp ηtm = μm ωm + TL.
    assert inputs.D_m[-1] * dp * params.eta_tm == pytest.approx(params.mu_m * wm + 300.0, rel=1e-4)


def test_the_shift_runs_the_governor_as_if_the_model_had_the_governors_friction():
    """A governor fitted with μp = 0.45 run in a model with μp = 10 (shift 9.55, its probable Td
    9.55·ωp higher) settles where the plain governor in a model with μp = 0.45 settles (eq 3.13
    only sees Td − μp ωp). The transients differ a little: the shift is held over a sample,
    the friction is implicit in every substep."""
    base = hst_params_from_config(load_config())
    n = 600
    c = np.ones(n)

    def inputs(td0):
        return GreyBoxInputs(
            np.arange(n) * DT, 1.2e-5 * c, 2e-5 * c, 25e5 * c, 300.0 * c, T_d=td0 * c, i_p=0.65 * c
        )

    x0 = (150.0, 120.0, 150e5)
    a = simulate_greybox(base.replace(mu_p=0.45), inputs(300.0), td_model=_loop(_gp()), x0=x0)
    b = simulate_greybox(
        base.replace(mu_p=10.0),
        inputs(300.0 + 9.55 * x0[0]),
        td_model=_loop(_gp(shift=9.55)),
        x0=x0,
    )
    for s in ("omega_p", "omega_m", "p"):
        x, y = getattr(a, s), getattr(b, s)
        assert y[-1] == pytest.approx(x[-1], rel=1e-5)
        assert np.max(np.abs(x - y)) < 0.15 * np.ptp(x)
    # Without the shift the same governor in the μp = 10 model settles elsewhere.
    c10 = simulate_greybox(
        base.replace(mu_p=10.0), inputs(300.0 + 9.55 * x0[0]), td_model=_loop(_gp()), x0=x0
    )
    assert abs(c10.omega_p[-1] - a.omega_p[-1]) > 1.0


def test_a_pure_p_governor_matches_the_same_law_as_a_polynomial_loop_model():
    """kp only (no integral, lag, droop, limits): Td = I0 + kp·(ref − ωp), which a polynomial
    loop model can also state; both loop kinds read the simulated ωp at the start of the
    interval, so the trajectories agree (the loop timing of the new kind is the old one's)."""
    params = hst_params_from_config(load_config())
    n = 800
    rng = np.random.default_rng(1)
    inputs = GreyBoxInputs(
        np.arange(n) * DT,
        1.2e-5 + 1e-6 * np.sin(np.arange(n) / 50),
        2e-5 * np.ones(n),
        25e5 * np.ones(n),
        300.0 + 20 * rng.standard_normal(n),
        T_d=1700.0 * np.ones(n),
        i_p=0.65 * np.ones(n),
    )
    kp, ref, x0 = 5.0, 149.0, (150.0, 120.0, 150e5)
    gov = _loop(
        _gp(kp=kp, ki=0.0, tau=0.0, droop=0.0, t_min=-1e5, t_max=1e5), knots_w=(ref, ref, ref)
    )
    a = simulate_greybox(params, inputs, td_model=gov, x0=x0)
    i0 = 1700.0 - kp * (ref - x0[0])  # governor_init: the command starts at the probable Td
    poly = TdLoopModel(
        "arx",
        np.array([i0 + kp * ref, -kp]),
        np.array([[-1], [1]]),
        np.array([[0], [0]]),
        0,
        ("omega_p",),
        np.zeros(1),
        np.ones(1),
        0.0,
        1.0,
    )
    b = simulate_greybox(params, inputs, td_model=poly, x0=x0)
    np.testing.assert_allclose(a.T_d, b.T_d, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(a.omega_p, b.omega_p, rtol=1e-12, atol=1e-9)


def _synthetic(gp, knots_i, knots_w, seed, n=6000, shift=0.0):
    """Torque of a known governor driven by a wandering speed and current steps (+ noise)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    wp = 150.0 + np.cumsum(rng.standard_normal(n)) * 0.05 + 3.0 * np.sin(2 * np.pi * t / 7.0)
    i_p = np.repeat(rng.choice([0.57, 0.64, 0.70], size=n // 1500 + 1), 1500)[:n]
    out = np.empty(n)
    governor_series(wp, i_p, 300.0, gp, knots_i, knots_w, DT, out)
    return GovernorData(wp, i_p, out + shift * wp + 2.0 * rng.standard_normal(n), DT, f"syn{seed}")


@pytest.mark.parametrize("friction", ["fixed", "fit"])
def test_fitted_on_data_of_a_known_governor_it_recovers_its_gains(friction):
    knots_i, knots_w = np.array([0.575, 0.64, 0.70]), np.array([146.0, 148.5, 150.5])
    true = _gp(kp=10.0, ki=40.0, tau=0.04, droop=5.9e-5, t_min=-1e5, t_max=1e5)
    mu_prob, mu_true = 10.0, 0.45
    shift = mu_prob - mu_true if friction == "fit" else 0.0
    data = [_synthetic(true, knots_i, knots_w, s, shift=shift) for s in (1, 2)]
    m = fit_governor(
        data,
        current_map=(0.3, 2e4, 2.3e-5),
        mu_p_probable=mu_prob,
        knots=3,
        friction=friction,
        start={"kp": 3.0, "ki": 10.0},
    )
    e = m.info["estimates"]
    assert e["kp"] == pytest.approx(10.0, rel=0.05)
    assert e["ki"] == pytest.approx(40.0, rel=0.05)
    assert e["tau"] == pytest.approx(0.04, rel=0.2)
    assert e["droop"] == pytest.approx(5.9e-5, rel=0.05)
    if friction == "fit":
        assert m.mu_p == pytest.approx(mu_true, abs=0.3)
        assert m.loop.params[GOV_SHIFT] == pytest.approx(mu_prob - m.mu_p)
    else:
        assert m.mu_p == mu_prob and m.loop.params[GOV_SHIFT] == 0.0
    # The reference at the knots (they sit at the training currents' quantiles).

    for i in m.loop.knots_i:
        assert governor_reference(i, m.loop.knots_i, m.loop.knots_w) == pytest.approx(
            governor_reference(i, knots_i, knots_w), abs=0.3
        )
    assert min(m.info["fit_percent"].values()) > 95.0
    # The arrays rebuild the same model.
    again = GovernorTdModel.from_arrays(m.to_arrays(), m.describe())
    np.testing.assert_array_equal(
        again.probable_td(data[0].omega_p, data[0].i_p, DT, 300.0),
        m.probable_td(data[0].omega_p, data[0].i_p, DT, 300.0),
    )


def test_the_current_is_read_back_from_the_displacement_through_the_config_map():
    for pump_map in ("code", "text"):
        cfg = load_config().replace(pump={"map": pump_map})
        i0, slope, _ = current_map_from_config(cfg)
        i = np.array([0.4, 0.55, 0.7])
        assert i0 + slope * pump_map_from_config(cfg)(i) == pytest.approx(i, abs=1e-12)


def test_config_governor_table():
    cfg = load_config()
    assert cfg.greybox.td_model == "narx" and cfg.greybox.governor is None  # the default stays NARX
    gov = cfg.replace(greybox={"td_model": "governor"})
    assert gov.greybox.governor_settings.friction == "fixed"
    table = {
        "knots": 2,
        "friction": "fit",
        "lag": False,
        "droop": True,
        "torque_min": -40.0,
        "torque_max": 700.0,
    }
    assert cfg.replace(greybox={"governor": table}).hash() != cfg.hash()
    with pytest.raises(ConfigError, match="torque_max"):
        cfg.replace(greybox={"governor": {**table, "torque_max": 0.5}})
    with pytest.raises(ConfigError, match="knots"):
        cfg.replace(greybox={"governor": {k: v for k, v in table.items() if k != "knots"}})
    with pytest.raises(ConfigError, match="friction"):
        cfg.replace(greybox={"governor": {**table, "friction": "free"}})


def test_the_stage_fits_runs_stores_and_rebuilds_the_governor(tmp_path):
    (chain,) = prepare_runs(
        [DATA / "run_09.csv.gz"], tmp_path / "w", load_config(), through="torque"
    )
    runs = {"run_09": chain[2].data if chain[2].data is not None else read_run(chain[2].path)}
    cfg = load_config().replace(greybox={"td_model": "governor", "max_evaluations": 3})
    out = tmp_path / "greybox.h5"
    fresh = build_complete_model(runs, cfg, train=["run_09"], out_path=out, parents=[chain[2].path])
    assert fresh.td_family == "governor" and isinstance(fresh.td_model, GovernorTdModel)
    assert fresh.result.info["td_family"] == "governor"
    rebuilt = read_complete_model(out)
    a, b = fresh.simulate(runs["run_09"]), rebuilt.simulate(runs["run_09"])
    for s in ("p", "omega_p", "omega_m"):
        assert np.array_equal(getattr(a, s), getattr(b, s))
    (v,) = validate_runs(rebuilt, runs)
    assert v.stable and v.td_fit_percent > 70.0 and v.fit_percent["n_p"] > 70.0
