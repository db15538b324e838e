"""Maximum-likelihood estimation through the observer (hstid.complete.ml) on data simulated from
the stochastic model itself: the estimate recovers the parameters within its standard errors
over seeds, the standard errors shrink with more data, and what the data cannot separate is
reported as not identifiable."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from hstid.complete.ml import (
    MLRun,
    MLSpec,
    _innovations,
    _robust_score_covariance,
    estimate_ml,
    neg_log_likelihood,
)
from hstid.complete.observer import (
    ObserverInputs,
    ObserverModel,
    ObserverNoise,
    simulate_observer_model,
)
from hstid.config import DEFAULT_OBSERVER, default_config
from hstid.complete.model import observer_noise_from_config
from hstid.configure import hst_params_from_config
from hstid.physics.effects import effect_vector
from hstid.physics.params import HstParams

DT = 0.01
CM3_PER_REV = 1e-6 / (2 * np.pi)
PHYSICAL = ("V_over_beta", "J_mw", "mu_m", "mu_p", "pump_gain")
SUBSTEPS = DEFAULT_OBSERVER.substeps


def _true_params() -> HstParams:
    """A plausible plant: the nominal config with physical inertia and frictions."""
    return hst_params_from_config(default_config()).replace(J_mw=0.5, mu_m=0.4, mu_p=0.5)


def _inputs(rng: np.random.Generator, n: int) -> ObserverInputs:
    """Pump displacement in slow square steps with a wandering part, motor displacement in
    steps of another period, a constant return pressure: speed changes that excite μm, J_mw."""
    t = np.arange(n) * DT
    d_p = (
        80.0
        + 10.0 * np.sign(np.sin(2 * np.pi * t / 12.0))
        + 3.0 * rng.standard_normal(n).cumsum() / np.sqrt(n)
    ) * CM3_PER_REV
    d_m = (120.0 - 15.0 * (np.sin(2 * np.pi * t / 17.0) > 0)) * CM3_PER_REV
    return ObserverInputs(d_p, d_m, np.full(n, 27e5))


def _noise() -> ObserverNoise:
    """The config's noises with torque spreads of 80 N·m: the pressure then stays
    between the charge check valve and the relief valve, whose switching the filter's
    likelihood does not follow smoothly."""
    return dataclasses.replace(
        observer_noise_from_config(default_config()), tl_std=80.0, td_std=80.0
    )


def _simulated(seed: int, n: int):
    """One run of the stochastic model from a state near steady flow, the truth of every unknown."""
    rng = np.random.default_rng(seed)
    params = _true_params()
    noise = _noise()
    inputs = _inputs(rng, n)
    wp, dp = 150.0, 180e5
    wm = inputs.D_p_cmd[0] * wp * 0.87 * 0.9 / inputs.D_m[0]
    tl = params.eta_tm * inputs.D_m[0] * dp - params.mu_m * wm
    td = params.mu_p * wp + params.K_p + inputs.D_p_cmd[0] * dp / params.eta_tp
    model = ObserverModel(params, noise, tl, td, DT, SUBSTEPS)
    x, readings = simulate_observer_model(
        model, inputs, [wp, wm, inputs.p_return[0] + dp, tl, td], rng
    )
    assert np.all(np.isfinite(x))
    truth = {
        "V_over_beta": params.V / params.beta,
        "J_mw": 0.5,
        "mu_m": 0.4,
        "mu_p": 0.5,
        "pump_gain": 1.0,
        "T_L_mean[a]": tl,
        "T_d_mean[a]": td,
    }
    return MLRun(inputs, readings, "a"), model, truth


def _start() -> HstParams:
    """Start values off the truth: V/β, J_mw, μp wrong by 30–40 %, μm by 50 %."""
    p = _true_params()
    return p.replace(V=1.3 * p.V, J_mw=0.65, mu_m=0.6, mu_p=0.7)


def _estimate(run: MLRun, spec: MLSpec = MLSpec(physical=PHYSICAL)):
    return estimate_ml([run], _start(), _noise(), spec, dt=DT, substeps=SUBSTEPS)


@pytest.fixture(scope="module")
def estimates():
    out = []
    for seed in (11, 12, 13):
        run, model, truth = _simulated(seed, 2000)
        out.append((run, model, truth, _estimate(run)))
    return out


def test_joint_innovations_give_the_filters_likelihood():
    run, model, _ = _simulated(5, 600)
    assert _innovations(model, run).nll == pytest.approx(
        neg_log_likelihood(model, run)[0], rel=1e-10
    )


def test_estimate_recovers_the_truth_within_its_standard_errors_over_seeds(estimates):
    z = []
    for _, _, truth, res in estimates:
        assert res.success, res.message
        z += [(res.estimates[n] - truth[n]) / res.std_errors[n] for n in res.names]
    z = np.abs(np.array(z))
    assert np.all(np.isfinite(z))
    # Of 21 estimates (7 unknowns, 3 seeds) at most a few outside 2σ, none outside 4σ.
    assert np.mean(z < 2.0) >= 0.8, z
    assert np.all(z < 4.0), z


def test_estimate_is_at_least_as_likely_as_the_truth(estimates):
    for run, model, _, res in estimates:
        assert res.neg_log_likelihood <= neg_log_likelihood(model, run)[0] + 0.5
        assert res.neg_log_likelihood < res.neg_log_likelihood_start - 100.0


def test_physical_parameters_move_from_a_wrong_start_toward_the_truth(estimates):
    for _, _, truth, res in estimates:
        for n in PHYSICAL:
            assert abs(res.estimates[n] - truth[n]) < max(
                abs(res.initial[n] - truth[n]), 3.0 * res.std_errors[n]
            ), n
        for n in ("V_over_beta", "J_mw"):
            assert res.estimates[n] == pytest.approx(truth[n], rel=0.05), n


def test_robust_standard_errors_stay_near_the_fisher_ones_where_the_model_is_the_plant(
    estimates,
):
    # The extended Kalman filter's innovations are only nearly Gaussian with the covariance it
    # computes, so even here the sandwich is somewhat wider than F⁻¹ (1.1-2.2 times on these seeds).
    for _, _, _, res in estimates:
        for n in PHYSICAL:
            ratio = res.std_errors[n] / res.std_errors_model[n]
            assert 0.5 < ratio < 3.0, (n, ratio)


def test_robust_score_covariance_counts_correlated_scores_as_fewer():
    rng = np.random.default_rng(3)
    n, phi = 40_000, 0.8
    white = rng.standard_normal((n, 2))
    ar = np.empty_like(white)
    ar[0] = white[0]
    for k in range(1, n):
        ar[k] = phi * ar[k - 1] + np.sqrt(1.0 - phi**2) * white[k]
    # White scores of unit variance: one per sample, whatever the window.
    np.testing.assert_allclose(np.diag(_robust_score_covariance([white], 50)) / n, 1.0, rtol=0.15)
    # AR(1) scores of unit variance: long-run variance (1 + φ)/(1 − φ) = 9 per sample, which
    # the Bartlett window of 200 lags reaches within its bias and noise.
    long_run = np.diag(_robust_score_covariance([ar], 200)) / n
    np.testing.assert_allclose(long_run, 9.0, rtol=0.15)
    assert np.all(np.diag(ar.T @ ar) / n < 1.2)


def test_standard_errors_shrink_with_more_data():
    run, _, _ = _simulated(21, 4500)
    short = MLRun(
        ObserverInputs(
            run.inputs.D_p_cmd[:1500], run.inputs.D_m[:1500], run.inputs.p_return[:1500]
        ),
        type(run.readings)(run.readings.y[:1500], run.readings.mask[:1500]),
        "a",
    )
    # μm stays fixed: on the short run its estimate sits at its floor, where the standard
    # errors of μm and of the TL mean it trades with no longer follow the amount of data.
    spec = MLSpec(physical=("V_over_beta", "J_mw"))
    se_short, se_long = _estimate(short, spec).std_errors, _estimate(run, spec).std_errors
    for n in ("V_over_beta", "J_mw", "T_L_mean[a]"):
        # Three times the data: about √3 times smaller; at least 1.3 times.
        assert se_long[n] < se_short[n] / 1.3, (n, se_short[n], se_long[n])


def test_parameters_the_model_does_not_separate_are_reported_not_identifiable():
    run, _, _ = _simulated(7, 800)
    # V and β enter only as V/β (eq 3.15): both free is one direction the readings cannot inform.
    res = _estimate(run, MLSpec(physical=("V", "beta"), run_means=()))
    for n in ("V", "beta"):
        assert res.identifiable[n] is not None, res.identifiable
        assert any(n in w for w in res.warnings)


def test_unknown_names_are_refused():
    with pytest.raises(ValueError, match="run mean"):
        MLSpec(run_means=("T_x_mean",))
    with pytest.raises(ValueError, match="noise intensity"):
        MLSpec(noise=("wind",))
    with pytest.raises(ValueError, match="unknown grey-box parameter"):
        MLSpec(physical=("mass",))


def test_joint_estimate_from_the_thesis_values_reaches_the_truth():
    """Start an order of magnitude off (the thesis's J_mw 5.02, μm 5, μp 10 against a plant's
    0.5, 0.4, 0.5) with the torque noises free from the config's values: V/β and J_mw land
    within 5 % and the estimate is about as likely as the truth."""
    far = hst_params_from_config(default_config())
    spec = MLSpec(
        physical=PHYSICAL, noise=("tl_std", "td_std", "motor_torque_std", "pump_torque_std")
    )
    for seed in (24, 25, 26):
        run, model, truth = _simulated(seed, 2000)
        res = estimate_ml(
            [run], far, observer_noise_from_config(default_config()), spec, dt=DT, substeps=SUBSTEPS
        )
        for n in ("V_over_beta", "J_mw"):
            assert abs(res.estimates[n] / truth[n] - 1.0) < 0.05, (seed, n, res.estimates[n])
        assert res.neg_log_likelihood < neg_log_likelihood(model, run)[0] + 25.0, seed


def test_the_estimate_acts_with_the_effects_it_is_given():
    """The data have no leakage (eq 3.8); an estimate told of one holds it, its models act with
    it, and its likelihood is not that of the model without it."""
    run, _, _ = _simulated(21, 600)
    effects = effect_vector(["leakage:coeff=2e-11"])
    with_leak, without = (
        estimate_ml(
            [run],
            _start(),
            _noise(),
            MLSpec(physical=("V_over_beta",)),
            dt=DT,
            substeps=SUBSTEPS,
            max_iterations=3,
            effects=e,
        )
        for e in (effects, None)
    )
    assert np.array_equal(with_leak.effects, effects)
    assert np.array_equal(with_leak.model("a", DT, SUBSTEPS).effects_si(), effects)
    assert without.effects is None
    assert with_leak.neg_log_likelihood != without.neg_log_likelihood
