"""Fast tests of the discovery core: statistics, signatures, acceptance logic, report shape."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from hstid.complete.discovery import (
    CANDIDATES,
    FIT_SIGNALS_REASON,
    DiscoveryOptions,
    NOT_IDENTIFIABLE,
    AcceptanceTest,
    CandidateRecord,
    DiscoveryReport,
    acceptance_test,
    describe_signature,
    effective_samples,
    held_out_bic,
    integrated_time,
    signature_score,
    significant_rise,
)
from hstid.complete.discovery.fits import nominal_on_fit_signals
from hstid.complete.discovery.model import ModelState
from hstid.complete.estimation import ParameterScaling  # the scaling of the effect-only fit
from hstid.physics.effects import EFFECTS


def _ar1(n, phi, seed=0):
    rng = np.random.default_rng(seed)
    e = rng.standard_normal(n)
    x = np.empty(n)
    x[0] = e[0]
    for k in range(1, n):
        x[k] = phi * x[k - 1] + e[k]
    return x


def test_vocabulary_covers_every_effect():
    assert set(CANDIDATES) == set(EFFECTS)
    for c in CANDIDATES.values():
        names = {p.name for p in EFFECTS[c.name].params}
        assert set(c.free) <= names
        for probe in c.probes(np.linspace(100.0, 300.0, 100)):
            EFFECTS[c.name](**probe)  # inside the effect's bounds


def test_coulomb_friction_is_not_identifiable_with_reason():
    assert not CANDIDATES["coulomb_friction"].identifiable
    assert "6.4.2" in NOT_IDENTIFIABLE["coulomb_friction"]
    assert all(c.identifiable for n, c in CANDIDATES.items() if n != "coulomb_friction")


def test_integrated_time_white_and_ar1():
    assert integrated_time(np.random.default_rng(1).standard_normal(20000)) < 1.2
    # AR(1): tau = (1 + phi) / (1 - phi) = 19 for phi = 0.9 (sum to the first negative lag: a bit less)
    tau = integrated_time(_ar1(200000, 0.9))
    assert 15 < tau < 21


def test_effective_samples_adds_runs():
    a, b = _ar1(50000, 0.5, 1), _ar1(50000, 0.5, 2)
    n1 = effective_samples([a])
    assert effective_samples([a, b]) == pytest.approx(n1 + effective_samples([b]))
    assert 50000 / 3.5 < n1 < 50000 / 2.5  # tau = 3 for phi = 0.5


def test_signature_score_sign_and_scale():
    rng = np.random.default_rng(3)
    s = rng.standard_normal(1000)
    r = -2.0 * s + 0.1 * rng.standard_normal(1000)  # sim - meas = -2 s: adding the effect closes it
    assert signature_score(r, s) > 0.99
    assert signature_score(r, 10 * s) == pytest.approx(signature_score(r, s))
    assert signature_score(-r, s) == 0.0  # effect would have to act backwards
    assert signature_score(r, np.zeros(1000)) == 0.0
    assert signature_score(rng.standard_normal(1000), s) < 0.02


def _test(v0, v1, n_eff=200, q=1, **kw):
    return acceptance_test(
        v0,
        v1,
        n_eff,
        q,
        v0_train=kw.pop("v0t", v0),
        v1_train=kw.pop("v1t", v1),
        n_eff_train=n_eff,
        **kw,
    )


def test_acceptance_large_improvement_passes():
    t = _test(100.0, 60.0)
    assert isinstance(t, AcceptanceTest)
    assert (
        t.accepted and t.improvement == pytest.approx(0.4) and t.p_value < 1e-6 and t.delta_bic < 0
    )


def test_acceptance_small_improvement_fails_even_if_significant():
    t = _test(100.0, 97.0, n_eff=1e6)  # F-test significant with a huge N_eff, but 3 % < 5 %
    assert t.p_value < 0.01 and not t.accepted
    assert any("improvement" in r for r in t.reasons)


def test_acceptance_needs_significance_with_few_effective_samples():
    t = _test(100.0, 90.0, n_eff=20, q=2)
    assert not t.accepted and t.p_value > 0.01


def test_acceptance_worse_fit_fails_and_bic_rule():
    assert not _test(100.0, 120.0).accepted
    t = _test(100.0, 60.0, v0t=100.0, v1t=99.9)  # training barely improves: BIC rises
    assert not t.accepted and t.delta_bic > 0


def test_acceptance_never_for_not_identifiable():
    t = _test(100.0, 10.0, identifiable=False)
    assert not t.accepted and "not identifiable" in t.reasons[0]


def test_acceptance_nonfinite():
    assert not _test(100.0, float("nan")).accepted


def test_significant_rise_weighs_the_rise_against_the_effective_samples():
    # 5 % more V: noise with N_eff = 30 (F = 1.5), evidence with N_eff = 300 (F = 15)
    assert not significant_rise(1.0, 1.05, 30.0, 1)
    assert significant_rise(1.0, 1.05, 300.0, 1)
    # at the edge: F exactly at the 1 % critical value of F(1, 50)
    crit = stats.f.isf(0.01, 1, 50.0)
    assert significant_rise(1.0, 1.0 + 1.001 * crit / 50.0, 50.0, 1)
    assert not significant_rise(1.0, 1.0 + 0.999 * crit / 50.0, 50.0, 1)
    assert not significant_rise(1.0, 0.5, 50.0, 1)  # a fall is never a rise
    assert significant_rise(1.0, float("inf"), 50.0, 1)  # a diverged signal always counts


def _report(accepted):
    rec = CandidateRecord(
        "leakage",
        1,
        0.5,
        0.3,
        True,
        params={"coeff": {"value": 1e-11, "std_error": 1e-12, "unit": "m3/(s*Pa)"}},
        test=_test(100.0, 50.0),
        accepted=accepted,
    )
    cf = CandidateRecord(
        "coulomb_friction", 1, 0.1, float("nan"), False, reason=NOT_IDENTIFIABLE["coulomb_friction"]
    )
    fits = {
        "run_09": {"p": 70.0, "n_p": 60.0, "n_m": 50.0},
        "run_05": {"p": 60.0, "n_p": 50.0, "n_m": 40.0},
        "run_11": {"p": 50.0, "n_p": 30.0, "n_m": 20.0},
    }
    return DiscoveryReport(
        ["leakage"] if accepted else [],
        [],
        [cf, rec],
        [[cf, rec]],
        fits,
        fits,
        ["run_09"],
        ["run_05", "run_11"],
        {},
        {},
        None,
        [],
        1.0,
    )


def test_report_json_keys_and_ranking():
    d = _report(True).to_dict()
    assert d["accepted"] == ["leakage"]
    assert d["fit_before"] == {
        "p": 55.0,
        "n_p": 40.0,
        "n_m": 30.0,
    }  # median over held-out runs only
    assert [c["name"] for c in d["candidates"]] == ["leakage", "coulomb_friction"]
    for c in d["candidates"]:
        assert {"name", "score", "params", "accepted", "identifiable"} <= set(c)
    assert d["candidates"][1]["identifiable"] is False and "6.4.2" in d["candidates"][1]["reason"]
    table = _report(False).to_pandas()
    assert list(table.index) == ["leakage", "coulomb_friction"] and not table["accepted"].any()


def test_describe_signature_names_region_and_input():
    rec = {
        "rms": 10.0,
        "unit": "bar",
        "stable": True,
        "whiteness_pass": False,
        "autocorr_lag1": 0.9,
        "regions": {
            "pressure": {"low": 5.0, "mid": 8.0, "high": 25.0},
            "motor_speed": {"low": 9.0},
            "displacement": {},
            "dip_dt": {},
            "stumps": {"stump": None},
        },
        "cross": {"D_p": {"max_abs": 0.2, "lag_s": 0.1}, "T_L": {"max_abs": 0.6, "lag_s": 0.0}},
    }
    loc = {"run_05": {"p": rec, "n_p": rec, "n_m": {"stable": False}}}
    text = describe_signature(loc)
    assert "pressure=high" in text and "T_L" in text and "outside" in text and "unstable" in text


def test_fit_signals_leave_the_pump_speed_out_and_say_why():
    opt = DiscoveryOptions()
    assert opt.signals == ("p",) and opt.fit_signals == ("p", "n_m")
    assert "Td" in FIT_SIGNALS_REASON and "6.3" in FIT_SIGNALS_REASON


def test_effect_only_transform_round_trips_inside_the_box():
    x0 = np.array([260.0, 1.5e-9, 0.0, 0.08])  # a positive box (log), a zero start, a linear box
    lo = np.array([50.0, 1e-12, 0.0, 0.0])
    hi = np.array([600.0, 1e-6, 1e-9, 1.0])
    tr = ParameterScaling(x0, lo, hi)
    np.testing.assert_allclose(tr.x(tr.z0), x0, rtol=1e-8, atol=1e-15)
    np.testing.assert_allclose(tr.x(tr.z_lo), lo, rtol=1e-12)
    np.testing.assert_allclose(tr.x(tr.z_hi), hi, rtol=1e-12)
    z = tr.z0 + 1e-6
    np.testing.assert_allclose((tr.x(z) - tr.x(tr.z0)) / 1e-6, tr.dxdz(tr.z0), rtol=1e-4)


def test_held_out_bic_ranks_by_relative_fit_per_signal():
    n = {2: 50.0, 1: 20.0}
    # A 10 % better pressure outweighs a 10 % worse motor speed when the pressure has more effective samples,
    # however much larger the motor speed's V is in absolute terms.
    a = held_out_bic({2: 0.09, 1: 2.2}, n, 1)
    b = held_out_bic({2: 0.10, 1: 2.0}, n, 1)
    assert a < b
    assert a - b == pytest.approx(50 * math.log(0.9) + 20 * math.log(1.1))
    # A parameter more costs ln(N_eff); a diverged signal is never preferred.
    assert held_out_bic({2: 0.1, 1: 2.0}, n, 2) - b == pytest.approx(math.log(70.0))
    assert held_out_bic({2: 0.1, 1: float("inf")}, n, 1) == math.inf


def _nominal_on_fit_signals(old, new, v):
    """:func:`nominal_on_fit_signals` with the re-estimate ``new`` and the criterion ``v``
    (keyed by the model's estimate and the run name) standing in for the fits."""
    return nominal_on_fit_signals(
        old,
        refitter=SimpleNamespace(estimate=lambda effects, state: (new, 0.0)),
        sim=SimpleNamespace(simulate=lambda state: state),
        crit=SimpleNamespace(
            fit_cols=[2, 1], v=lambda sims, names, cols=None: v[(sims.estimates["x"], names[0])]
        ),
        split=SimpleNamespace(train=["train"], held=["held"]),
        options=DiscoveryOptions(),
    )


@pytest.mark.parametrize(
    "train_new, held_new, used",
    [(0.5, 1.0, True), (0.5, 0.9, True), (0.5, 1.1, False), (1.5, 0.5, False)],
)
def test_nominal_on_fit_signals_only_when_it_fits_training_better_and_held_out_no_worse(
    train_new, held_new, used
):
    old, new = ModelState({}, {"x": 1.0}, None), ModelState({}, {"x": 2.0}, None)
    v = {
        (1.0, "train"): 1.0,
        (1.0, "held"): 1.0,
        (2.0, "train"): train_new,
        (2.0, "held"): held_new,
    }
    chosen, note = _nominal_on_fit_signals(old, new, v)
    assert (chosen is new) is used
    assert note.endswith("used as the nominal model") is used and "p+n_m" in note


def test_nominal_on_fit_signals_keeps_the_stage_estimate_when_the_re_estimate_fails():
    old = ModelState({}, {"x": 1.0}, None)
    chosen, note = _nominal_on_fit_signals(old, None, {})
    assert chosen is old and "failed" in note
