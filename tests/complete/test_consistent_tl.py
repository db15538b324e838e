"""The consistent load torque of the complete model (``[greybox] tl_source = "consistent"``).

TL recomputed inside the model with the model's own parameters (eq 6.5 with its inertia
term) must equal the torque module's back-calculation with those parameters, and it must
make the measured motor trajectory a solution of the motor equation for *any* motor-side
parameters — which the thesis's fixed probable TL does not.
"""

import dataclasses

import numpy as np
import pytest
from greybox_data import virtual_run

from hstid.complete.inputs import GreyBoxInputs
from hstid.complete.simulation import simulate_greybox
from hstid.physics.torques import TorqueParams, probable_torques, smoothed_derivative
from hstid.validation.metrics import fit_percent


@pytest.fixture(scope="module")
def noise_free():
    """The true model's own free run (open-loop true Td), as a noise-free measurement."""
    inputs, truth, x0 = virtual_run(20.0)
    sim = simulate_greybox(truth, inputs, x0=x0)
    alpha = smoothed_derivative(sim.omega_m, 1.0 / inputs.dt, 0.05, 2)
    measured = dataclasses.replace(inputs, omega_p=sim.omega_p, omega_m=sim.omega_m, p=sim.p)
    return measured, truth, alpha


def _consistent(inputs: GreyBoxInputs, alpha) -> GreyBoxInputs:
    return dataclasses.replace(inputs, alpha_m=alpha, consistent_T_L=True)


def test_terms_equal_the_torque_module(noise_free):
    inputs, truth, alpha = noise_free
    params = truth.replace(mu_m=1.7, K_m=20.0, eta_tm=0.9, J_mw=0.8)
    tl, terms = _consistent(inputs, alpha).torque_terms()
    in_kernel = tl + terms @ np.array([params.eta_tm, -params.mu_m, -params.K_m, -params.J_mw])
    tp = TorqueParams(
        mu_p=params.mu_p,
        K_p=params.K_p,
        eta_tp=params.eta_tp,
        mu_m=params.mu_m,
        K_m=params.K_m,
        eta_tm=params.eta_tm,
        J_pd=params.J_pd,
        J_mw=params.J_mw,
    )
    reference = probable_torques(
        inputs.omega_p, inputs.omega_m, inputs.p - inputs.p_return, inputs.D_p_cmd, inputs.D_m, tp
    ).T_L
    np.testing.assert_allclose(in_kernel, reference - params.J_mw * alpha, rtol=1e-12, atol=1e-9)
    tl_given, terms_given = inputs.torque_terms()
    np.testing.assert_array_equal(tl_given, inputs.T_L)
    assert not terms_given.any()


@pytest.mark.parametrize("wrong", [{"mu_m": 3.0}, {"J_mw": 2.0}, {"eta_tm": 0.85}])
def test_consistent_tl_keeps_the_measured_motor_speed_for_wrong_motor_parameters(noise_free, wrong):
    """With the true Td and the measured states, a wrong motor-side parameter changes almost
    nothing when TL is recomputed with it; with the true TL held fixed it ruins ωm."""
    inputs, truth, alpha = noise_free
    off = truth.replace(**wrong)
    consistent = simulate_greybox(off, _consistent(inputs, alpha))
    fixed = simulate_greybox(off, inputs)
    assert fit_percent(inputs.omega_m, consistent.omega_m) > 97.0
    assert fit_percent(inputs.p, consistent.p) > 95.0
    assert (
        fit_percent(inputs.omega_m, fixed.omega_m)
        < fit_percent(inputs.omega_m, consistent.omega_m) - 5.0
    )


def test_consistent_tl_needs_the_acceleration(noise_free):
    inputs, _, _ = noise_free
    with pytest.raises(ValueError, match="alpha_m"):
        dataclasses.replace(inputs, consistent_T_L=True)


def test_segment_keeps_the_policy(noise_free):
    inputs, _, alpha = noise_free
    seg = _consistent(inputs, alpha).segment(100, 300)
    assert seg.consistent_T_L and seg.alpha_m.shape == (200,)
    np.testing.assert_array_equal(seg.alpha_m, alpha[100:300])
