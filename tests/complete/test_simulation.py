"""The closed-loop grey-box kernel: open-loop equivalence, the Td model in the loop, steady state."""

import dataclasses

import numpy as np
import pytest
from greybox_data import measured, virtual_run

from hstid.complete.inputs import GreyBoxInputs
from hstid.complete.loops import td_loop_model
from hstid.complete.simulation import simulate_greybox, simulate_greybox_batch
from hstid.estimators import NarxModel, PolynomialModel
from hstid.estimators.scaling import Normalisation, ScaledModel
from hstid.physics import simulate_hst
from hstid.physics.effects import override_factor


@pytest.fixture(scope="module")
def run():
    inputs, truth, x0 = virtual_run(20.0)
    return measured(inputs, truth, x0), truth, x0


def test_open_loop_equals_simulate_hst(run):
    """With the Td series given, the closed-loop kernel is exactly the open-loop simulate_hst."""
    data, truth, x0 = run
    u = np.column_stack([data.D_p_cmd, data.D_m, data.p_return])
    d = np.column_stack([data.T_d, data.T_L])
    for effects in ([], ["swashplate_lag:tau=0.05", "delay:time=0.03", "leakage"]):
        ref = simulate_hst(truth, u, d, x0, dt=data.dt, effects=effects, substeps=3)
        got = simulate_greybox(truth, data, td=data.T_d, x0=x0, effects=effects, substeps=3)
        np.testing.assert_array_equal(got.x, ref.x)
        np.testing.assert_array_equal(got.T_d, data.T_d)


def test_batch_equals_single(run):
    data, truth, x0 = run
    rng = np.random.default_rng(1)
    theta = truth.to_vector()
    thetas = np.tile(theta, (3, 1))
    thetas[:, 2] *= 1 + 0.1 * rng.standard_normal(3)  # mu_p
    x, td = simulate_greybox_batch(truth, data, thetas, pumps=[1.02, 0.01])
    for i in range(3):
        one = simulate_greybox(truth.from_vector(thetas[i]), data, pump_gain=1.02, pump_offset=0.01)
        np.testing.assert_allclose(x[i], one.x, rtol=0, atol=0)


def _gain_model(g: float, c: float = 0.0, scaled: bool = True):
    """Td = c + g·Δp, as an ARX model with nk = 0 (optionally through a normalisation)."""
    if not scaled:
        return PolynomialModel([1.0], [[g]], [0], input_names=["dp"])
    norm = Normalisation(np.array([1e7]), np.array([4e6]), 250.0, 80.0)
    # yn = g·(Δp − 1e7)/4e6·(4e6/80) + (1e7 g + c − 250)/80: a constant needs NARX; use c = 250 − 1e7 g.
    assert c == 0.0
    return ScaledModel(
        PolynomialModel([1.0], [[g * 4e6 / 80.0]], [0], input_names=["dp"]), norm
    ), 250.0 - 1e7 * g


def test_gain_model_steady_state(run):
    """Td = g·Δp (+ the normalisation's offset) in the loop settles where eqs 3.13–3.15 balance."""
    _, truth, _ = run
    params = truth.replace(
        K_p=0.0,
        K_m=0.0,
        eta_vp=np.full_like(truth.eta_vp, 0.9),
        eta_vm=np.full_like(truth.eta_vm, 0.95),
    )
    n, dp_c, dm, p_ret, tl = 6000, 1.5e-5, 2.0e-5, 27e5, 150.0
    g = 2.29e-5
    model, c = _gain_model(g)
    inputs = GreyBoxInputs(
        np.arange(n) * 0.01,
        np.full(n, dp_c),
        np.full(n, dm),
        np.full(n, p_ret),
        np.full(n, tl),
        T_d=np.full(n, 300.0),
    )
    traj = simulate_greybox(params, inputs, td_model=model, x0=(140.0, 100.0, 100e5))
    # Steady state: Δp = (TL + μm ωm)/(Dm ηtm), μp ωp = Td − Dp Δp/ηtp, Dp ωp ηvp = Dm ωm/ηvm.
    A = np.array(
        [
            [0.0, -params.mu_m, dm * params.eta_tm],
            [params.mu_p, 0.0, dp_c / params.eta_tp - g],
            [dp_c * 0.9, -dm / 0.95, 0.0],
        ]
    )
    wp, wm, dpress = np.linalg.solve(A, [tl, c, 0.0])
    assert wp > 100 and wm > 50
    assert traj.omega_p[-1] == pytest.approx(wp, rel=1e-6)
    assert traj.omega_m[-1] == pytest.approx(wm, rel=1e-6)
    assert traj.dp[-1] == pytest.approx(dpress, rel=1e-6)
    assert traj.T_d[-1] == pytest.approx(c + g * dpress, rel=1e-9)


def test_loop_uses_simulated_not_measured_pressure(run):
    """Perturbing the measured p (after the initial sample) leaves the closed-loop output unchanged."""
    data, truth, _ = run
    model, _ = _gain_model(2.3e-5)
    ref = simulate_greybox(truth, data, td_model=model)
    p = data.p.copy()
    p[1:] += 50e5 * np.sin(np.arange(1, data.n))
    other = GreyBoxInputs(
        data.t,
        data.D_p_cmd,
        data.D_m,
        data.p_return,
        data.T_L,
        omega_p=data.omega_p,
        omega_m=data.omega_m,
        p=p,
        T_d=data.T_d,
    )
    got = simulate_greybox(truth, other, td_model=model)
    np.testing.assert_array_equal(got.x, ref.x)
    np.testing.assert_array_equal(got.T_d, ref.T_d)
    assert not np.allclose(got.T_d, data.T_d)  # the model really runs


def _models():
    norm = Normalisation(np.array([1.5e-5, 120.0]), np.array([3e-6, 40.0]), 250.0, 80.0)
    oe = PolynomialModel(
        [1.0],
        [[0.3, 0.1], [0.2]],
        [1, 0],
        f=[[1.0, -0.6], [1.0, -0.3, 0.05]],
        input_names=["D_p", "T_L"],
    )
    armax = PolynomialModel(
        [1.0, -0.8, 0.1], [[0.4], [0.1, 0.05]], [1, 2], c=[1.0, 0.5], input_names=["D_p", "T_L"]
    )
    narx = NarxModel(
        np.array([0.5, 0.3, -0.2, 0.1, 0.05]),
        np.array([[0, -1], [1, -1], [1, 2], [0, 1], [-1, -1]]),
        np.array([[1, -1], [1, -1], [1, 0], [2, 2], [-1, -1]]),
        ny=2,
        nu=[2, 1],
        nk=[1, 0],
        degree=2,
        input_names=["D_p", "T_L"],
        output_name="T_d",
    )
    return {
        "oe": ScaledModel(oe, norm),
        "armax": ScaledModel(armax, norm),
        "narx": ScaledModel(narx, norm),
    }


@pytest.mark.parametrize("family", ["oe", "armax", "narx"])
def test_loop_model_equals_its_own_simulation(run, family):
    """With only given-series inputs, the loop's Td equals the model's own free run (measured start)."""
    data, truth, _ = run
    model = _models()[family]
    got = simulate_greybox(truth, data, td_model=model)
    u = np.column_stack([data.D_p_cmd, data.T_L])
    ref = model.simulate(u, data.T_d[: model.max_lag])
    np.testing.assert_allclose(got.T_d, ref, rtol=1e-10, atol=1e-8)


def test_unsupported_family_and_names(run):
    data, truth, _ = run

    class FakeNet:
        family = "nn"
        max_lag = 2

        def to_arrays(self):
            return {"w0": np.zeros(3)}

        def describe(self):
            return {"input_names": ["D_p", "dp"]}

    with pytest.raises(ValueError, match="'nn'"):
        simulate_greybox(truth, data, td_model=FakeNet())
    with pytest.raises(ValueError, match="unknown Td-model input"):
        td_loop_model(PolynomialModel([1.0], [[1.0]], [1]), ["pressure"])
    with pytest.raises(ValueError, match="td_inputs"):
        td_loop_model(PolynomialModel([1.0], [[1.0]], [1]))


def test_tl_model_that_returns_the_given_tl_changes_nothing(run):
    """TL(k) = T_L(k) as a loop model reproduces the given-TL simulation exactly."""
    data, truth, _ = run
    identity = PolynomialModel([1.0], [[1.0]], [0], input_names=["T_L"])
    ref = simulate_greybox(truth, data, td=data.T_d)
    got = simulate_greybox(truth, data, td=data.T_d, tl_model=identity)
    np.testing.assert_allclose(got.x, ref.x, rtol=1e-12, atol=1e-6)


def test_tl_model_on_the_simulated_pressure_settles_where_the_equations_balance(run):
    """TL = g·Δp in the loop (Td given): the steady state of eqs 3.13–3.15 with that load."""
    _, truth, _ = run
    params = truth.replace(
        K_p=0.0,
        K_m=0.0,
        eta_vp=np.full_like(truth.eta_vp, 0.9),
        eta_vm=np.full_like(truth.eta_vm, 0.95),
    )
    n, dp_c, dm, p_ret, td = 8000, 1.5e-5, 2.0e-5, 27e5, 300.0
    g = 1.0e-5
    tl_model = PolynomialModel([1.0], [[g]], [0], input_names=["dp"])
    inputs = GreyBoxInputs(
        np.arange(n) * 0.01, np.full(n, dp_c), np.full(n, dm), np.full(n, p_ret), np.full(n, 150.0)
    )
    traj = simulate_greybox(
        params, inputs, td=np.full(n, td), tl_model=tl_model, x0=(140.0, 100.0, 100e5)
    )
    A = np.array(
        [
            [params.mu_p, 0.0, dp_c / params.eta_tp],
            [0.0, -params.mu_m, dm * params.eta_tm - g],
            [dp_c * 0.9, -dm / 0.95, 0.0],
        ]
    )
    wp, wm, dpress = np.linalg.solve(A, [td, 0.0, 0.0])
    assert wp > 10 and wm > 5 and dpress > 1e5
    assert traj.omega_p[-1] == pytest.approx(wp, rel=1e-5)
    assert traj.omega_m[-1] == pytest.approx(wm, rel=1e-5)
    assert traj.dp[-1] == pytest.approx(dpress, rel=1e-5)


def test_tl_model_and_consistent_tl_exclude_each_other(run):
    data, truth, _ = run
    consistent = dataclasses.replace(data, alpha_m=np.zeros(data.n), consistent_T_L=True)
    with pytest.raises(ValueError, match="exclude each other"):
        simulate_greybox(
            truth, consistent, tl_model=PolynomialModel([1.0], [[1.0]], [0], input_names=["T_L"])
        )


def test_d_p_input_is_the_displacement_in_use(run):
    """A loop model's D_p input is the simulated displacement in use (in command units): cut by an
    override, lagged by the swashplate, read through the pump-map correction; "command" keeps the series."""
    data, truth, _ = run
    g = 1.5e7  # Td = g·D_p [N·m per m³/rad]: of the order of Dp·Δp at 150 bar
    model = PolynomialModel([1.0], [[g]], [0], input_names=["D_p"])
    p_set = round(float(np.quantile(data.p, 0.6)) / 1e5) * 1e5
    override = [f"pressure_override:p_set_bar={p_set / 1e5:g},band_bar=40"]

    traj = simulate_greybox(truth, data, td_model=model, effects=override)
    factor = np.array([override_factor(p, p_set, 40e5)[0] for p in traj.p])
    cmd = np.clip(data.D_p_cmd, 0.0, truth.D_p_max)
    assert np.mean(factor < 0.99) > 0.05  # the override does act
    np.testing.assert_allclose(traj.T_d, g * cmd * factor, rtol=1e-9, atol=1e-9)

    fixed = simulate_greybox(
        truth, data, td_model=td_loop_model(model, displacement="command"), effects=override
    )
    np.testing.assert_allclose(fixed.T_d, g * data.D_p_cmd, rtol=1e-12)

    lagged = simulate_greybox(truth, data, td_model=model, effects=["swashplate_lag:tau=0.2"])
    np.testing.assert_allclose(lagged.T_d, g * lagged.x[:, 3], rtol=1e-9, atol=1e-9)
    assert np.max(np.abs(lagged.x[:, 3] - cmd)) > 0.05 * truth.D_p_max  # the lag does lag

    gain, offset = 1.1, 0.02
    corrected = simulate_greybox(truth, data, td_model=model, pump_gain=gain, pump_offset=offset)
    used = np.clip(gain * data.D_p_cmd + offset * truth.D_p_max, 0.0, truth.D_p_max)
    np.testing.assert_allclose(
        corrected.T_d, g * (used - offset * truth.D_p_max) / gain, rtol=1e-9, atol=1e-9
    )

    with pytest.raises(ValueError, match="displacement must be one of"):
        td_loop_model(model, displacement="measured")
