"""Grey-box parameter estimation: recovery on simulated data, identifiability warnings, API."""

import numpy as np
import pytest
from greybox_data import measured, virtual_run

from hstid.complete.estimation import GreyBoxSpec, estimate_greybox
from hstid.estimators import PolynomialModel

FREE = ("V_over_beta", "mu_p", "mu_m", "J_mw", "J_pd", "eta_vp_scale")
#: Relative tolerance on top of the reported uncertainty: the data are the model's own output
#: plus white noise, so the estimates should land within a few standard errors and 2 %.
REL_TOL = 0.02
# V/β starts only 5 % off: on 30 s the criterion has a local minimum near 0.67·V/β (see the report).


@pytest.fixture(scope="module")
def case():
    inputs, truth, x0 = virtual_run(30.0)
    data = measured(inputs, truth, x0, seed=0)
    p0 = truth.replace(
        mu_p=truth.mu_p * 1.3,
        mu_m=truth.mu_m * 0.8,
        J_mw=truth.J_mw * 1.2,
        J_pd=truth.J_pd * 0.85,
        beta=truth.beta * 1.05,
        eta_vp=truth.eta_vp / 0.97,
    )
    values = {
        "V_over_beta": truth.V / truth.beta,
        "mu_p": truth.mu_p,
        "mu_m": truth.mu_m,
        "J_mw": truth.J_mw,
        "J_pd": truth.J_pd,
        "eta_vp_scale": 0.97,
    }
    return data, truth, p0, values


def test_recovery_open_loop(case):
    data, truth, p0, values = case
    calls = []
    res = estimate_greybox([data], p0, GreyBoxSpec(FREE), on_iteration=calls.append)
    assert res.success
    for name in FREE:
        est, se, true = res.estimates[name], res.std_errors[name], values[name]
        assert abs(est - true) < 4 * se + 1e-12, (name, est, se, true)
        assert est == pytest.approx(true, rel=REL_TOL), name
    assert res.params.V == pytest.approx(res.estimates["V_over_beta"] * p0.beta)
    np.testing.assert_allclose(res.params.eta_vp, p0.eta_vp * res.estimates["eta_vp_scale"])
    assert calls and calls[0]["iteration"] == 0 and res.cost_history[-1] < res.cost_history[0]
    assert res.fit["p"]["fit_percent"] > 90
    assert not [w for w in res.warnings if "non-identifiable" in w]
    table = res.to_pandas()
    assert list(table.index) == list(FREE)
    d = res.to_dict()
    assert set(d["estimates"]) == set(FREE) and d["success"] is True


def test_recovery_two_runs_with_multiple_shooting(case):
    """Two runs at once; a multiple-shooting first stage then the free-run refinement."""
    data, truth, p0, values = case
    other_inputs, _, x0 = virtual_run(15.0, seed=5)
    other = measured(other_inputs, truth, x0, seed=1)
    free = ("mu_p", "mu_m", "J_mw")
    res = estimate_greybox(
        [data, other],
        p0.replace(V=truth.V, beta=truth.beta, J_pd=truth.J_pd, eta_vp=truth.eta_vp),
        GreyBoxSpec(free),
        multiple_shooting=2.0,
    )
    assert [s["stage"] for s in res.info["stages"]] == ["multiple_shooting", "free_run"]
    for name in free:
        assert abs(res.estimates[name] - values[name]) < 4 * res.std_errors[name], name


def test_v_and_beta_warning(case):
    data, truth, p0, _ = case
    res = estimate_greybox(
        [data.segment(0, 1000)], truth, GreyBoxSpec(("V", "beta", "mu_p")), max_nfev=5
    )
    text = " ".join(res.warnings)
    assert "V and beta" in text and "V_over_beta" in text
    assert any("correlated" in w and "V" in w and "beta" in w for w in res.warnings)


def test_closed_loop_recovery(case):
    """With a Td model (gain on the simulated Δp) in the loop, mu_m and V/β are recovered."""
    data, truth, _, values = case
    model = PolynomialModel([1.0, -0.5], [[1.2e-5]], [0], input_names=["dp"])
    cl = measured(
        data, truth, (data.omega_p[0], data.omega_m[0], data.p[0]), seed=2, td_model=model
    )
    p0 = truth.replace(mu_m=truth.mu_m * 1.2, beta=truth.beta * 0.9)
    res = estimate_greybox([cl], p0, GreyBoxSpec(("mu_m", "V_over_beta")), td_model=model)
    assert res.info["td"] == "model"
    for name in ("mu_m", "V_over_beta"):
        assert abs(res.estimates[name] - values[name]) < 4 * res.std_errors[name], name


def test_spec_errors(case):
    data, truth, _, _ = case
    with pytest.raises(ValueError, match="unknown grey-box parameter"):
        GreyBoxSpec(("mu_q",))
    with pytest.raises(ValueError, match="entries"):
        GreyBoxSpec(("mu_p", "mu_m"), lower=(0.0,))
    with pytest.raises(ValueError, match="not switched on"):
        estimate_greybox([data], truth, GreyBoxSpec(("swashplate_lag.tau",)))
    with pytest.raises(ValueError, match="outside its bounds"):
        estimate_greybox([data], truth, GreyBoxSpec(("mu_p",), lower=(1.0,), upper=(2.0,)))
