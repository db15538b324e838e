"""Model discovery: which physical effect is missing from the complete model.

The workflow, on torque-stage runs split into *training* and *held-out* runs:

1. Estimate the nominal complete model on the training runs
   (:func:`hstid.stages.greybox.estimate_complete_model`), then re-estimate it on the fit
   signals (``_Context.on_fit_signals``); the re-estimate is the nominal model when it lowers
   their training V and does not predict the held-out runs worse.
2. Locate the disagreement (:func:`locate_residuals`): per run and signal the free-run
   simulation error, its RMS by operating region (pressure level, motor speed, pump
   displacement, sign of d(i_p)/dt through dDp/dt, stumps = T_L peaks) and the residual tests
   of :func:`hstid.validation.residuals.resid` (autocorrelation, cross-correlation with
   D_p, D_m, T_L; 99 % bounds). These tests run on *simulation* errors, not one-step
   prediction errors, so "not white" is expected of any imperfect model; they describe,
   they do not decide.
3. Screen every candidate of :data:`CANDIDATES` cheaply (``_Context.screen``): its
   *signature* is the change of the simulated signals when the effect is switched on in the
   current model at a few probe values (one parallel batch simulation per run); the screen
   score is the squared correlation ``ρ²`` of the training residual with that signature,
   counted only when the signature points the right way (the least-squares step along it is
   positive). Screen, fits and refits use the *fit signals* (default p and ωm, not ωp: see
   :data:`FIT_SIGNALS_REASON`). A hand-made regressor correlation is reported beside it for
   reading (:data:`REGRESSORS`: dDp/dt for the lag, (p − p_q)+ for an override, Δp for leakage, ...).
4. Fit each screened candidate alone (``_Context.fit_effect_only``): its free parameters by
   least squares on the training runs, from the best probe, the rest of the model fixed. This
   ranks the candidates (relative fall of the training V) and gives each refit its start: a
   threshold or a time constant started at a probe far from the truth otherwise walks into
   the nominal parameters' valley (an override set at 89 bar, a lag at 0 s).
5. Refit the leaders (``_Context.refit``): the grey-box estimate on the training runs with
   the effect switched on and its parameters free (from the effect-only fit), the nominal free
   parameters and every effect accepted so far free as well. The *paired reference* is the
   current model re-estimated the same way (same criterion, same start, no new effect): a
   refit that only finds a better optimum of the nominal parameters is not credited to the
   effect.
6. Accept (:func:`acceptance_test`) only when, on the *held-out* runs, with
   ``V = Σ_runs Σ_signals Σ_k (e/σ_s)²`` the normalised simulation-error sum of squares
   (σ_s the training scales) and V0 the smaller of the current model's and the paired
   reference's, all of these hold:

   - likelihood-ratio F-test: ``F = ((V0 − V1)/q) / (V1/N_eff)`` exceeds the
     ``1 − alpha`` quantile of F(q, N_eff) (alpha = 1 %), q the effect's free parameters
     and ``N_eff = Σ n / τ_int`` the effective number of samples (τ_int the integrated
     autocorrelation time of each residual series: free-run errors are strongly coloured,
     and using N would make any change "significant");
   - relative improvement ``(V0 − V1)/V0 ≥ min_improvement`` (5 %): the nominal model is
     imperfect, and a flexible effect can always soak up a little of what is really missing;
   - BIC on the estimation (training) data against the paired reference, with the same
     effective sample size: ``N_eff ln(V1/V0) + q ln N_eff < 0``;
   - and the held-out V of no fit signal rises (an effect that buys a better pressure with a
     worse motor speed is compensating for something else).

   Each leader is tested twice, as its effect-only fit (the current model plus the effect) and
   as its refit, both against that V0 (the BIC against the model each is nested in); the
   better of the two that passes stands for the candidate. Among the candidates that pass, the
   one with the lowest held-out V is accepted.

   Effects whose action lies inside a back-calculated torque equation
   (:data:`NOT_IDENTIFIABLE`: Coulomb friction on the motor shaft, absorbed by the probable
   TL of eq 6.5; on the pump shaft, absorbed by the probable Td of eq 6.3) are screened and
   reported as ``identifiable: false`` with the reason (thesis §6.4.2), never refitted or
   accepted.
7. Repeat with the accepted effect in the model until nothing more passes.

The effects of ``[greybox.effects]`` are part of the nominal model: switched on from the
start at their configured values (estimated only where ``[greybox] free`` names one of their
parameters), never candidates.

:func:`discover` runs the loop and returns a :class:`DiscoveryReport`. Every score is a
free-run simulation from the measured state at sample 0 (see
:data:`hstid.stages.greybox.INITIAL_STATE_POLICY`). The discovery never reads the truth.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy import stats

from ..errors import InputError
from ..physics.effects import RATE_NEVER
from ..units import PA_PER_BAR, RAD_S_PER_RPM
from .._json import jsonable

__all__ = [
    "Candidate",
    "CANDIDATES",
    "NOT_IDENTIFIABLE",
    "REGRESSORS",
    "DiscoveryOptions",
    "FIT_SIGNALS_REASON",
    "AcceptanceTest",
    "CandidateRecord",
    "DiscoveryReport",
    "SIGNAL_KEYS",
    "acceptance_test",
    "significant_rise",
    "held_out_bic",
    "effective_samples",
    "integrated_time",
    "signature_score",
    "locate_residuals",
    "describe_signature",
    "configured_effects",
    "discover",
]

#: Report key -> (column of the simulated state, display unit, SI per display unit).
SIGNAL_KEYS = {
    "p": (2, "bar", PA_PER_BAR),
    "n_p": (0, "rpm", RAD_S_PER_RPM),
    "n_m": (1, "rpm", RAD_S_PER_RPM),
}

_NOT_ID_REASON = (
    "not identifiable from these signals: {where}, so the back-calculated {torque} (eq {eq}) already contains "
    "whatever this friction does; an extra friction in the model only contradicts the torque it is driven by "
    "(thesis §6.4.2 notes this for Tfm)"
)

#: Effect name -> why it cannot be identified here.
NOT_IDENTIFIABLE = {
    "coulomb_friction": _NOT_ID_REASON.format(
        where="Coulomb friction on the motor shaft acts inside the motor torque balance (eq 3.12) and on the pump shaft inside the pump torque balance (eq 3.5)",
        torque="load torque TL and engine torque Td",
        eq="6.5 and 6.3",
    ),
}


@dataclass(frozen=True)
class Candidate:
    """One candidate effect as discovery uses it.

    Attributes
    ----------
    name : str
        Effect name in :data:`hstid.physics.effects.EFFECTS`.
    free : tuple of str
        Its parameters estimated in a refit (user units, as in the effect's spec); the
        others stay at the effect's defaults.
    probes : callable
        ``probes(p_bar) -> list of dict``: probe values of the free parameters for the
        screen, given the training pressures [bar] (thresholds are placed by data).
    regressor : str
        Description of the hand-made regressor in :data:`REGRESSORS`.
    identifiable : bool
    reason : str
    """

    name: str
    free: tuple[str, ...]
    probes: Callable[[np.ndarray], list[dict[str, float]]]
    regressor: str
    identifiable: bool = True
    reason: str = ""


def _q(p_bar, qs):
    return [float(np.clip(np.percentile(p_bar, q), 60.0, 590.0)) for q in qs]


#: The vocabulary, in :data:`~hstid.physics.effects.EFFECTS` order.
CANDIDATES: dict[str, Candidate] = {
    c.name: c
    for c in (
        Candidate(
            "swashplate_lag",
            ("tau",),
            lambda p: [{"tau": v, "rate": RATE_NEVER} for v in (0.03, 0.1, 0.3)],
            "dDp/dt",
        ),
        Candidate(
            "pressure_override",
            ("p_set_bar", "band_bar"),
            lambda p: [{"p_set_bar": v, "band_bar": 30.0} for v in _q(p, (80, 93, 99))],
            "(p - p99)+",
        ),
        Candidate(
            "relief_valve",
            ("p_crack_bar", "gain"),
            lambda p: [{"p_crack_bar": v, "gain": 1.5e-9} for v in _q(p, (85, 95, 99.5))],
            "(p - p99)+",
        ),
        Candidate(
            "coulomb_friction",
            ("motor",),
            lambda p: [{"motor": v} for v in (20.0, 40.0, 80.0)],
            "sign(omega_m)",
            identifiable=False,
            reason=NOT_IDENTIFIABLE["coulomb_friction"],
        ),
        Candidate(
            "leakage", ("coeff",), lambda p: [{"coeff": v} for v in (3e-12, 1e-11, 3e-11)], "dp"
        ),
        Candidate(
            "air_in_oil",
            ("fraction",),
            lambda p: [{"fraction": v} for v in (0.01, 0.05, 0.15)],
            "1/p * dp/dt",
        ),
        Candidate(
            "delay",
            ("time",),
            lambda p: [{"time": v} for v in (*np.arange(0.01, 0.205, 0.01), 0.25, 0.3)],
            "dDp/dt",
        ),
        Candidate(
            "displacement_sag",
            ("per_bar",),
            lambda p: [{"per_bar": v} for v in (2e-4, 5e-4, 1e-3)],
            "Dp*dp",
        ),
    )
}


def _regressor(name: str, s: Mapping[str, np.ndarray], dt: float) -> np.ndarray:
    """Hand-made regressor of effect ``name`` from measured signals ``s`` (SI)."""
    p = s["dp"] + s["p_return"]
    if name in ("swashplate_lag", "delay"):
        return np.gradient(s["D_p"], dt)
    if name in ("pressure_override", "relief_valve"):
        return np.maximum(p - np.percentile(p, 99 if name == "relief_valve" else 90), 0.0)
    if name == "coulomb_friction":
        return np.sign(s["omega_m"])
    if name == "leakage":
        return s["dp"]
    if name == "air_in_oil":
        return np.gradient(p, dt) / np.maximum(p, 1e5)
    if name == "displacement_sag":
        return s["D_p"] * s["dp"]
    raise KeyError(name)


#: Effect name -> description of its hand-made regressor (correlated with the p residual).
REGRESSORS = {c.name: c.regressor for c in CANDIDATES.values()}


@dataclass(frozen=True)
class DiscoveryOptions:
    """Thresholds of the loop.

    Attributes
    ----------
    alpha : float
        Level of the held-out F-test [1].
    min_improvement : float
        Least relative held-out improvement of V to accept [1].
    n_leaders : int
        Candidates refitted per round (best screen scores).
    max_effects : int
        Most effects accepted.
    max_nfev : int or None
        Optimiser evaluations per refit (default: config ``[greybox] max_evaluations``).
    max_tau : int
        Largest lag [samples] summed in the integrated autocorrelation time.
    candidates : tuple of str or None
        Restrict the vocabulary (default all of :data:`CANDIDATES`).
    signals : tuple of str
        Signals (``p``, ``n_p``, ``n_m``) in the acceptance criterion V (default the pressure:
        the speeds of held-out runs in the other gear carry the nominal model's own gear
        mismatch, which a flexible effect can soak up).
    fit_signals : tuple of str
        Signals of the screen, the effect-only fits, the refits and the paired reference
        (default p and ωm, see :data:`FIT_SIGNALS_REASON`).
    """

    alpha: float = 0.01
    min_improvement: float = 0.05
    n_leaders: int = 4
    max_effects: int = 3
    max_nfev: int | None = None
    max_tau: int = 1000
    candidates: tuple[str, ...] | None = None
    signals: tuple[str, ...] = ("p",)
    fit_signals: tuple[str, ...] = ("p", "n_m")


#: Why the screen and the refits leave the pump speed out by default.
FIT_SIGNALS_REASON = (
    "the pump speed of the complete model is set by the black-box Td model, fitted on the probable Td of eq 6.3, "
    "which is computed with the commanded displacement Dp(ip); an effect that changes the displacement in use "
    "(override, sag, lag, delay) makes the model's pump torque Dp_used*dp/eta_tp depart from what that Td model "
    "was fitted to balance, so the simulated omega_p moves by the torque difference over the pump friction even "
    "when the effect is the right one; omega_p then measures the Td model's basis, not the effect"
)


@dataclass(frozen=True)
class AcceptanceTest:
    """Outcome of :func:`acceptance_test` (held-out V0 without, V1 with the effect)."""

    v0: float
    v1: float
    improvement: float
    n_eff: float
    q: int
    f_stat: float
    p_value: float
    delta_bic: float
    accepted: bool
    reasons: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "v0": self.v0,
            "v1": self.v1,
            "improvement": self.improvement,
            "n_eff": self.n_eff,
            "q": self.q,
            "f_stat": self.f_stat,
            "p_value": self.p_value,
            "delta_bic": self.delta_bic,
            "accepted": self.accepted,
            "reasons": list(self.reasons),
        }


@dataclass
class CandidateRecord:
    """One candidate in one round: screen, refit, test."""

    name: str
    round: int
    score: float
    regressor_corr: float
    identifiable: bool
    reason: str = ""
    probe: dict[str, float] = field(default_factory=dict)
    params: dict[str, dict[str, float]] = field(default_factory=dict)
    test: AcceptanceTest | None = None
    accepted: bool = False
    refit_time: float = 0.0
    v_all: tuple[float, float] | None = None
    held_out_bic: float = float("nan")
    effect_only: dict[str, float] = field(default_factory=dict)
    effect_only_gain: float = 0.0
    effect_only_state: Any = field(default=None, repr=False)
    stage: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "round": self.round,
            "score": _f(self.score),
            "regressor": REGRESSORS.get(self.name, ""),
            "regressor_corr": _f(self.regressor_corr),
            "identifiable": self.identifiable,
            "reason": self.reason,
            "probe": self.probe,
            "params": self.params,
            "accepted": self.accepted,
            "test": None if self.test is None else jsonable(self.test.to_dict()),
            "refit_time": self.refit_time,
            "v_fit_signals": None if self.v_all is None else list(self.v_all),
            "held_out_bic": _f(self.held_out_bic),
            "effect_only": self.effect_only,
            "effect_only_gain": _f(self.effect_only_gain),
            "stage": self.stage,
        }


@dataclass
class DiscoveryReport:
    """What :func:`discover` returns.

    Attributes
    ----------
    accepted : list of str
        Effect names in the order accepted.
    effects : list of str
        Spec strings of the final model's effects (estimated values).
    candidates : list of CandidateRecord
        Per candidate its deciding record (the round it was accepted in, else its last).
    rounds : list of list of CandidateRecord
        Every round's records.
    fit_before, fit_after : dict
        Per run, per signal (``p``, ``n_p``, ``n_m``) free-run fit % of the nominal and the
        final model.
    train, held_out : list of str
    localisation : dict
        :func:`locate_residuals` of the nominal model.
    localisation_after : dict
    signature : str or None
        Description of the residual's signature when nothing was accepted.
    notes : list of str
    time : float
        Wall time [s].
    effect_values : dict
        The final model's effects: name -> parameter -> value (user units, as
        ``[greybox.effects]`` takes them), the configured ones included.
    configured : list of str
        The effects that came from ``[greybox.effects]`` (in the nominal model, not searched for).
    """

    accepted: list[str]
    effects: list[str]
    candidates: list[CandidateRecord]
    rounds: list[list[CandidateRecord]]
    fit_before: dict[str, dict[str, float]]
    fit_after: dict[str, dict[str, float]]
    train: list[str]
    held_out: list[str]
    localisation: dict[str, Any]
    localisation_after: dict[str, Any]
    signature: str | None
    notes: list[str]
    time: float
    nominal: dict[str, Any] = field(default_factory=dict)
    final: dict[str, Any] = field(default_factory=dict)
    effect_values: dict[str, dict[str, float]] = field(default_factory=dict)
    configured: list[str] = field(default_factory=list)
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    def median_fit(self, which: str = "after") -> dict[str, float | None]:
        """Median held-out fit % per signal (``which``: "before" or "after")."""
        fits = self.fit_after if which == "after" else self.fit_before
        out = {}
        for k in SIGNAL_KEYS:
            v = [
                fits[r][k]
                for r in self.held_out
                if fits[r].get(k) is not None and np.isfinite(fits[r][k])
            ]
            out[k] = float(np.median(v)) if v else None
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``accepted``, ``candidates``, ``fit_before``/``fit_after`` (median held-out fit %), ..."""
        ranked = sorted(self.candidates, key=_rank_key)
        return jsonable(
            {
                "accepted": list(self.accepted),
                "effects": list(self.effects),
                "effect_values": {n: dict(v) for n, v in self.effect_values.items()},
                "configured": list(self.configured),
                "candidates": [c.to_dict() for c in ranked],
                "fit_before": self.median_fit("before"),
                "fit_after": self.median_fit("after"),
                "fit_before_per_run": self.fit_before,
                "fit_after_per_run": self.fit_after,
                "train": self.train,
                "held_out": self.held_out,
                "rounds": [[c.to_dict() for c in r] for r in self.rounds],
                "localisation": self.localisation,
                "localisation_after": self.localisation_after,
                "signature": self.signature,
                "notes": self.notes,
                "nominal": self.nominal,
                "final": self.final,
                "criterion": ACCEPTANCE_CRITERION,
                "time": self.time,
            }
        )

    def to_pandas(self):
        """The ranked candidate table (one row per candidate, its deciding round)."""
        import pandas as pd

        rows = []
        for c in sorted(self.candidates, key=_rank_key):
            t = c.test
            rows.append(
                {
                    "candidate": c.name,
                    "round": c.round,
                    "screen_rho2": c.score,
                    "regressor_corr": c.regressor_corr,
                    "identifiable": c.identifiable,
                    "improvement": None if t is None else t.improvement,
                    "p_value": None if t is None else t.p_value,
                    "delta_bic": None if t is None else t.delta_bic,
                    "accepted": c.accepted,
                    "params": ", ".join(
                        f"{k}={v['value']:.4g}±{v['std_error']:.2g}" for k, v in c.params.items()
                    ),
                }
            )
        return pd.DataFrame(rows).set_index("candidate")


#: The acceptance criterion in words (stored in every report).
ACCEPTANCE_CRITERION = (
    "accept an effect when on the held-out runs the normalised free-run simulation-error sum of squares V "
    "(by default of p, over its training standard deviation) falls from V0 to V1 with (a) an F-test "
    "F = ((V0-V1)/q)/(V1/N_eff) significant at alpha (1 %) against F(q, N_eff), N_eff = sum n/tau_int; (b) a "
    "relative improvement (V0-V1)/V0 >= min_improvement (5 %); (c) BIC on the training data "
    "N_eff ln(V1/V0) + q ln(N_eff) < 0; (d) the held-out V of no fit signal (p, omega_m) rises significantly over the model "
    "the trial extends (the same F-test the other way, each signal with its own N_eff); V0 is the smaller of the "
    "current model's and of the current model re-estimated like the candidate (the paired reference); among the "
    "candidates that pass, the lowest held-out BIC over the fit signals (sum of N_eff,c ln V_c + q ln N_eff) is accepted; "
    "effects inside a "
    "back-calculated torque are never accepted"
)


# --------------------------------------------------------------------------- statistics


def integrated_time(e: np.ndarray, max_lag: int = 1000) -> float:
    """Integrated autocorrelation time ``τ = 1 + 2 Σ_{k≥1} ρ_k`` [samples], summed up to the
    first non-positive ρ_k (initial positive sequence) or ``max_lag``; at least 1."""
    e = np.asarray(e, dtype=float)
    e = e - e.mean()
    n = e.size
    if n < 4 or not np.any(e):
        return 1.0
    m = int(min(max_lag, n - 2))
    f = np.fft.rfft(e, 2 * n)
    acf = np.fft.irfft(f * np.conj(f))[: m + 1]
    rho = acf / acf[0]
    neg = np.nonzero(rho[1:] <= 0.0)[0]
    k = neg[0] if neg.size else m
    return float(max(1.0, 1.0 + 2.0 * rho[1 : k + 1].sum()))


def effective_samples(series: Sequence[np.ndarray], max_lag: int = 1000) -> float:
    """``N_eff = Σ n_i / τ_i`` over residual series (see :func:`integrated_time`)."""
    return float(sum(len(e) / integrated_time(e, max_lag) for e in series))


def acceptance_test(
    v0: float,
    v1: float,
    n_eff: float,
    q: int,
    *,
    v0_train: float,
    v1_train: float,
    n_eff_train: float,
    alpha: float = 0.01,
    min_improvement: float = 0.05,
    identifiable: bool = True,
) -> AcceptanceTest:
    """Decide on one candidate (the criterion of the module docstring).

    Parameters
    ----------
    v0, v1 : float
        Held-out normalised SSE without and with the effect [1].
    n_eff : float
        Effective number of held-out samples.
    q : int
        Parameters the effect adds.
    v0_train, v1_train, n_eff_train : float
        The same on the training (estimation) data, for the BIC.
    alpha, min_improvement : float
        Test level and least relative improvement.
    identifiable : bool
        False: never accepted.

    Returns
    -------
    AcceptanceTest
    """
    reasons = []
    if not (np.isfinite(v0) and np.isfinite(v1) and v0 > 0 and v1 > 0):
        return AcceptanceTest(
            v0,
            v1,
            float("nan"),
            n_eff,
            q,
            float("nan"),
            1.0,
            float("nan"),
            False,
            ("held-out simulation not finite",),
        )
    improvement = (v0 - v1) / v0
    dof = max(n_eff, 1.0)
    f_stat = ((v0 - v1) / q) / (v1 / dof)
    p_value = float(stats.f.sf(f_stat, q, dof)) if f_stat > 0 else 1.0
    if v0_train > 0 and v1_train > 0 and n_eff_train > 1:
        delta_bic = float(n_eff_train * math.log(v1_train / v0_train) + q * math.log(n_eff_train))
    else:
        delta_bic = float("nan")
    if not identifiable:
        reasons.append("not identifiable from these signals")
    if not p_value < alpha:
        reasons.append(f"held-out F-test p = {p_value:.3g} >= {alpha:g}")
    if not improvement >= min_improvement:
        reasons.append(
            f"held-out improvement {100 * improvement:.1f} % < {100 * min_improvement:.0f} %"
        )
    if not delta_bic < 0:
        reasons.append(f"training BIC does not fall (dBIC = {delta_bic:+.1f})")
    return AcceptanceTest(
        float(v0),
        float(v1),
        float(improvement),
        float(n_eff),
        int(q),
        float(f_stat),
        p_value,
        delta_bic,
        not reasons,
        tuple(reasons),
    )


def significant_rise(w0: float, w1: float, n_eff: float, q: int, alpha: float = 0.01) -> bool:
    """Whether a signal's held-out V rising from ``w0`` to ``w1`` is significant: the acceptance
    F-test the other way, ``F = ((W1 − W0)/q)/(W0/N_eff)`` against ``F(q, N_eff)`` at ``alpha``.

    A rise within the noise of a slowly decorrelating error (the motor speed's, whose N_eff is a
    few tens on four short runs) is no evidence against an effect; a non-finite ``w1`` is.
    """
    if not np.isfinite(w1):
        return True
    if not (np.isfinite(w0) and w0 > 0) or w1 <= w0:
        return False
    f_stat = ((w1 - w0) / q) / (w0 / max(n_eff, 1.0))
    return bool(stats.f.sf(f_stat, q, max(n_eff, 1.0)) < alpha)


def held_out_bic(v: Mapping[int, float], n_eff: Mapping[int, float], q: int) -> float:
    """BIC of a model on the held-out fit signals, each with its own error variance:
    ``Σ_c N_eff,c ln V_c + q ln Σ_c N_eff,c`` (lower is better; only differences mean anything).

    It ranks candidates that pass the acceptance test. Per-signal variances make the ranking
    scale-free: the motor speed's V is ten times the pressure's, summed it would decide alone.
    """
    vals = [n_eff[c] * math.log(v[c]) if v[c] > 0 and np.isfinite(v[c]) else math.inf for c in v]
    return float(sum(vals) + q * math.log(max(sum(n_eff[c] for c in v), 1.0)))


def signature_score(residual: np.ndarray, signature: np.ndarray) -> float:
    """Squared correlation of ``residual`` (simulated − measured) with ``signature`` (the change
    the effect makes to the simulation), 0 when the least-squares step along the signature
    would be negative (the effect would have to act backwards)."""
    r = np.asarray(residual, dtype=float).ravel()
    s = np.asarray(signature, dtype=float).ravel()
    ss, rr = float(s @ s), float(r @ r)
    if not (ss > 0 and rr > 0 and np.isfinite(ss) and np.isfinite(rr)):
        return 0.0
    rs = float(r @ s)
    if -rs <= 0:  # sim + λ s ≈ measured needs λ = -r·s/s·s > 0
        return 0.0
    return rs * rs / (rr * ss)


# --------------------------------------------------------------------------- localisation


def _regions(s: Mapping[str, np.ndarray], dt: float) -> dict[str, dict[str, np.ndarray]]:
    p = s["dp"] + s["p_return"]
    out = {}
    for key, x in (
        ("pressure", p),
        ("motor_speed", np.abs(s["omega_m"])),
        ("displacement", s["D_p"]),
    ):
        lo, hi = np.percentile(x, [33.3, 66.7])
        out[key] = {"low": x <= lo, "mid": (x > lo) & (x <= hi), "high": x > hi}
    ddp = np.gradient(s["D_p"], dt)
    thr = 0.05 * (np.abs(ddp).max() or 1.0)
    out["dip_dt"] = {"rising": ddp > thr, "steady": np.abs(ddp) <= thr, "falling": ddp < -thr}
    tl = s["T_L"]
    med = np.median(tl)
    mad = np.median(np.abs(tl - med)) or (tl.std() or 1.0)
    stump = tl > med + 4.0 * 1.4826 * mad
    out["stumps"] = {"stump": stump, "no_stump": ~stump}
    return out


def locate_residuals(
    runs: Mapping[str, Any], errors: Mapping[str, Mapping[str, np.ndarray]], *, max_lag: int = 25
) -> dict[str, Any]:
    """Where the model disagrees: per run and signal, RMS by operating region and residual tests.

    Parameters
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (SI).
    errors : mapping run name -> {"p": ndarray (n,) [Pa], "n_p", "n_m": [rad/s]}
        Free-run simulation errors (simulated − measured).
    max_lag : int
        Lags of the residual tests [samples].

    Returns
    -------
    dict
        ``{run: {signal: {"rms", "unit", "regions": {region: {bin: rms}}, "whiteness_pass",
        "autocorr_outside", "cross": {input: {"max_abs", "lag", "pass"}}}}}`` (display units).
    """
    from ..validation.residuals import resid

    out: dict[str, Any] = {}
    for name, run in runs.items():
        s = run.signals
        dt = float(np.median(np.diff(run.t)))
        regions = _regions(s, dt)
        u = np.column_stack([s["D_p"], s["D_m"], s["T_L"]])
        per = {}
        for key, (_, unit, factor) in SIGNAL_KEYS.items():
            e = np.asarray(errors[name][key], dtype=float) / factor
            if not np.all(np.isfinite(e)):
                per[key] = {"rms": None, "unit": unit, "stable": False}
                continue
            reg = {
                r: {
                    b: (float(np.sqrt(np.mean(e[m] ** 2))) if m.sum() > 10 else None)
                    for b, m in bins.items()
                }
                for r, bins in regions.items()
            }
            rec = {
                "rms": float(np.sqrt(np.mean(e**2))),
                "unit": unit,
                "stable": True,
                "regions": reg,
            }
            try:
                ra = resid(e[::5], u[::5], max_lag=max_lag)  # 20 Hz: lags up to 1.25 s
                cross = {}
                for j, inp in enumerate(("D_p", "D_m", "T_L")):
                    cc = ra.crosscorr[j]
                    i = int(np.argmax(np.abs(cc)))
                    cross[inp] = {
                        "max_abs": float(abs(cc[i])),
                        "lag_s": float(ra.cross_lags[i]) * 5 * dt,
                        "pass": bool(ra.independence_pass[j]),
                    }
                rec.update(
                    whiteness_pass=bool(ra.whiteness_pass),
                    autocorr_lag1=float(ra.autocorr[1]),
                    autocorr_outside=int(ra.auto_outside.size),
                    bound=float(ra.bound),
                    cross=cross,
                )
            except ValueError:
                pass
            per[key] = rec
        out[name] = per
    return out


def describe_signature(loc: Mapping[str, Any], runs: Sequence[str] | None = None) -> str:
    """Words for a residual's signature: the worst signal (relative to its scale), the region
    where it is largest, and the residual-test findings."""
    runs = list(runs or loc)
    lines = []
    for key, (_, unit, _) in SIGNAL_KEYS.items():
        recs = [(r, loc[r][key]) for r in runs if r in loc and loc[r][key].get("stable")]
        if not recs:
            lines.append(f"{key}: unstable simulation on {', '.join(runs)}")
            continue
        rms = float(np.median([x["rms"] for _, x in recs]))
        best = None
        for region in ("pressure", "motor_speed", "displacement", "dip_dt", "stumps"):
            bins: dict[str, list[float]] = {}
            for _, x in recs:
                for b, v in x["regions"][region].items():
                    if v is not None:
                        bins.setdefault(b, []).append(v)
            for b, vs in bins.items():
                ratio = float(np.median(vs)) / rms if rms > 0 else 0.0
                if best is None or ratio > best[0]:
                    best = (ratio, region, b)
        text = f"{key}: median RMS {rms:.3g} {unit}"
        if best is not None:
            text += f", largest in {best[1]}={best[2]} ({best[0]:.2f}x the overall RMS)"
        white = [x.get("whiteness_pass") for _, x in recs if "whiteness_pass" in x]
        if white:
            lag1 = np.median([x["autocorr_lag1"] for _, x in recs if "autocorr_lag1" in x])
            text += f"; autocorrelation {'inside' if all(white) else 'outside'} the 99 % band (lag-1 r = {lag1:.2f})"
            worst = max(
                (
                    (inp, c["max_abs"], c["lag_s"])
                    for _, x in recs
                    for inp, c in x.get("cross", {}).items()
                ),
                key=lambda z: z[1],
            )
            text += f"; strongest input cross-correlation with {worst[0]} (|r| = {worst[1]:.2f} at {worst[2]:+.2f} s)"
        lines.append(text)
    return "; ".join(lines)


# --------------------------------------------------------------------------- the loop


def discover(
    runs: Mapping[str, Any],
    config,
    *,
    train: Sequence[str] | None = None,
    options: DiscoveryOptions | None = None,
    on_progress: Callable[[str], None] | None = None,
) -> DiscoveryReport:
    """Find, add and re-estimate the effects the complete model is missing.

    Parameters
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (SI, 100 Hz), training and held-out.
    config : hstid.config.Config
        ``[greybox]`` gives the nominal free parameters, the Td family, the evaluations.
    train : sequence of str, optional
        Training runs (default ``[greybox] train``); every other run is held out.
    options : DiscoveryOptions, optional
    on_progress : callable, optional
        Called with a short message at every step.

    Returns
    -------
    DiscoveryReport

    Raises
    ------
    InputError
        Unknown training run, no held-out run, unknown candidate.
    """
    from ..stages.greybox import estimate_complete_model

    t0 = time.perf_counter()
    opt = options or DiscoveryOptions()
    say = on_progress or (lambda _m: None)
    train = list(train or config.greybox.train)
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"training run '{missing[0]}' is not among the runs given ({', '.join(sorted(runs))})"
        )
    held = [r for r in runs if r not in train]
    if not held:
        raise InputError(
            "discovery needs at least one held-out run: give more files than --train names"
        )
    names = list(opt.candidates or CANDIDATES)
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        raise InputError(
            f"unknown candidate effect '{unknown[0]}' (known: {', '.join(CANDIDATES)})"
        )

    say("nominal complete model")
    nominal = estimate_complete_model(runs, config, train=train)
    configured = configured_effects(config, nominal.result.estimates)
    ctx = _Context(runs, config, nominal, train, held, opt, fixed=set(configured))
    current = _State(
        effects=configured, estimates=dict(nominal.result.estimates), result=nominal.result
    )
    say("nominal model on the fit signals")
    current, nominal_note = ctx.on_fit_signals(current)
    nominal_state = current
    sims0 = ctx.simulate_all(current)
    loc0 = locate_residuals(runs, ctx.errors(sims0))
    accepted: list[str] = []
    rounds: list[list[CandidateRecord]] = []
    notes: list[str] = [nominal_note]
    deciding: dict[str, CandidateRecord] = {}
    sims = sims0
    for rnd in range(opt.max_effects + 1):
        pool = [n for n in names if n not in current.effects]
        if not pool or len(accepted) >= opt.max_effects:
            break
        say(f"round {rnd + 1}: screening {len(pool)} candidates")
        records = [ctx.screen(n, current, sims, rnd) for n in pool]
        say(f"round {rnd + 1}: effect-only fits")
        for rec in records:
            if rec.identifiable and rec.score > 0:
                ctx.fit_effect_only(rec, current, sims)
        ranked = sorted(
            (r for r in records if r.identifiable and r.score > 0),
            key=lambda r: (-r.effect_only_gain, -r.score),
        )
        leaders = [r for r in ranked if r.effect_only_gain > 0][: opt.n_leaders]
        # The paired reference: the current model re-estimated the way every candidate is refitted
        # (same criterion, same start), so that a gain is the effect's and not a new optimum of the rest.
        say(f"round {rnd + 1}: paired reference")
        ref, _ = ctx.estimate(current.effects, current) if leaders else (None, 0.0)
        sims_ref = ctx.simulate_all(ref) if ref is not None else sims
        v0_h = min(ctx.criterion(sims, held), ctx.criterion(sims_ref, held))
        v0_t = ctx.criterion(sims_ref, train)
        # Per fit signal, each trial against the model it extends (as the BIC): the effect alone
        # against the current model, the refit against the paired reference.
        w_cur = {c: ctx.criterion(sims, held, [c]) for c in ctx.fit_cols}
        w_pair = {c: ctx.criterion(sims_ref, held, [c]) for c in ctx.fit_cols}
        n_eff_h, n_eff_t = ctx.n_eff(sims, held), ctx.n_eff(sims_ref, train)
        n_eff_w = {c: ctx.n_eff(sims, held, [c]) for c in ctx.fit_cols}
        best = None
        v_cur_t = ctx.criterion(sims, train)
        for rec in leaders:
            say(f"round {rnd + 1}: refitting {rec.name}")
            q = len(CANDIDATES[rec.name].free)
            state, dt_fit = ctx.refit(rec, current)
            rec.refit_time = dt_fit
            # Two tests: the effect alone added to the current model, and the refit with the other
            # parameters free; both against the better of the current model and the paired
            # reference on the held-out runs (a model this stiff moves its held-out V by 10 % for a
            # leakage of 3e-14 m³/(s·Pa), so beating only the current model proves nothing), the
            # training BIC against the model each one is nested in. The one that passes with the
            # lower held-out BIC over the fit signals decides (and decides between candidates: two
            # effects that cut the same high pressures fit p alike, the motor speed tells them apart).
            trials = []
            if rec.effect_only_state is not None:
                trials.append(("effect_only", rec.effect_only_state, v0_h, v_cur_t, w_cur))
            if state is not None:
                trials.append(("refit", state, v0_h, v0_t, w_pair))
            chosen = None
            for stage, st1, a_h, a_t, w_ref in trials:
                s1 = ctx.simulate_all(st1)
                test = acceptance_test(
                    a_h,
                    ctx.criterion(s1, held),
                    n_eff_h,
                    q,
                    v0_train=a_t,
                    v1_train=ctx.criterion(s1, train),
                    n_eff_train=n_eff_t,
                    alpha=opt.alpha,
                    min_improvement=opt.min_improvement,
                )
                w1_h = {c: ctx.criterion(s1, held, [c]) for c in ctx.fit_cols}
                worse = [
                    k
                    for k in opt.fit_signals
                    if significant_rise(
                        w_ref[c := SIGNAL_KEYS[k][0]], w1_h[c], n_eff_w[c], q, opt.alpha
                    )
                ]
                if test.accepted and worse:
                    test = replace(
                        test,
                        accepted=False,
                        reasons=(f"held-out V of {', '.join(worse)} rises significantly",),
                    )
                bic = held_out_bic(w1_h, n_eff_w, q)
                key = (not test.accepted, bic if np.isfinite(bic) else np.inf)
                if chosen is None or key < chosen[0]:
                    chosen = (key, stage, st1, s1, test, (sum(w_ref.values()), sum(w1_h.values())))
            if chosen is None:
                rec.test = AcceptanceTest(
                    v0_h,
                    float("nan"),
                    float("nan"),
                    n_eff_h,
                    q,
                    float("nan"),
                    1.0,
                    float("nan"),
                    False,
                    ("refit failed",),
                )
                continue
            (_, rec.held_out_bic), rec.stage, st1, s1, rec.test, rec.v_all = chosen
            rec.params = st1.effect_params(rec.name)
            if rec.test.accepted and (best is None or rec.held_out_bic < best[0].held_out_bic):
                best = (rec, st1, s1)
        for rec in records:
            if not rec.identifiable:
                rec.test = None
        rounds.append(records)
        for rec in records:
            if rec.name not in deciding or not deciding[rec.name].accepted:
                deciding[rec.name] = rec
        if best is None:
            break
        rec, current, sims = best
        rec.accepted = True
        deciding[rec.name] = rec
        accepted.append(rec.name)
        say(f"accepted {rec.name}: held-out V {rec.test.v0:.4g} -> {rec.test.v1:.4g}")
    loc1 = locate_residuals(runs, ctx.errors(sims))
    signature = None
    for n in names:
        if not CANDIDATES[n].identifiable:
            notes.append(f"{n}: {CANDIDATES[n].reason}")
    if configured:
        notes.append(
            f"in the nominal model from [greybox.effects], not searched for: {', '.join(configured)}"
        )
    if not accepted:
        signature = "no candidate explains the residual; its signature: " + describe_signature(
            loc0, held
        )
        notes.append(signature)
    return DiscoveryReport(
        accepted=accepted,
        effects=current.specs(),
        effect_values={n: dict(v) for n, v in current.effects.items()},
        configured=list(configured),
        candidates=[deciding[n] for n in names if n in deciding],
        rounds=rounds,
        fit_before=ctx.fits(sims0),
        fit_after=ctx.fits(sims),
        train=train,
        held_out=held,
        localisation=loc0,
        localisation_after=loc1,
        signature=signature,
        notes=notes,
        time=time.perf_counter() - t0,
        nominal={
            "estimates": dict(nominal_state.estimates),
            "std_errors": dict(nominal_state.result.std_errors),
            "stage_estimates": dict(nominal.result.estimates),
        },
        final={
            "estimates": dict(current.estimates),
            "std_errors": dict(current.result.std_errors),
            "effects": current.specs(),
        },
        traces=ctx.traces(sims0, sims),
    )


# --------------------------------------------------------------------------- helpers


@dataclass
class _State:
    """A model in the loop: effects on (name -> user-unit values), free estimates, result."""

    effects: dict[str, dict[str, float]]
    estimates: dict[str, float]
    result: Any

    def effect_objects(self):
        from ..physics.effects import EFFECTS

        return [EFFECTS[n](**v) for n, v in self.effects.items()]

    def specs(self) -> list[str]:
        return [e.spec() for e in self.effect_objects()]

    def effect_params(self, name: str) -> dict[str, dict[str, float]]:
        out = {}
        for p in CANDIDATES[name].free:
            key = f"{name}.{p}"
            out[p] = {
                "value": float(self.result.estimates[key]),
                "std_error": float(self.result.std_errors[key]),
                "unit": next(x.unit for x in _effect_cls(name).params if x.name == p),
            }
        return out


def _effect_cls(name):
    from ..physics.effects import EFFECTS

    return EFFECTS[name]


class _Context:
    """The data and the nominal model, shared by every step of the loop."""

    def __init__(
        self,
        runs,
        config,
        nominal,
        train,
        held,
        opt: DiscoveryOptions,
        fixed: set[str] = frozenset(),
    ) -> None:
        self.runs, self.config, self.nominal, self.train, self.held, self.opt = (
            runs,
            config,
            nominal,
            train,
            held,
            opt,
        )
        self.fixed = set(
            fixed
        )  # effects of [greybox.effects]: on, their parameters not freed by the loop
        self.inputs = {n: nominal.inputs(r) for n, r in runs.items()}
        self.scales = dict(nominal.result.scales)  # p, omega_p, omega_m on the training runs
        self.meas = {n: self.inputs[n].measured_states() for n in runs}  # (n, 3): ωp, ωm, p
        self.p_bar = np.concatenate([self.meas[n][:, 2] for n in train]) / PA_PER_BAR
        self.inv = np.array(
            [1.0 / self.scales["omega_p"], 1.0 / self.scales["omega_m"], 1.0 / self.scales["p"]]
        )
        self.cols = [SIGNAL_KEYS[k][0] for k in opt.signals]
        self.fit_cols = [SIGNAL_KEYS[k][0] for k in opt.fit_signals]
        # Scales for the refits: the nominal estimate's, infinite (dropped) for a signal left out.
        keys = {"p": "p", "n_p": "omega_p", "n_m": "omega_m"}
        self.weights = {
            keys[k]: (self.scales[keys[k]] if k in opt.fit_signals else math.inf)
            for k in SIGNAL_KEYS
        }

    # simulation ------------------------------------------------------------
    def _setup(self, name: str):
        from ..physics.closed_loop import prepare_greybox

        r = self.nominal.result
        return prepare_greybox(
            r.params,
            self.inputs[name],
            td_model=self.nominal.td_model,
            td_inputs=self.nominal.td_inputs,
            tl_model=self.nominal.tl_model,
            tl_inputs=self.nominal.tl_inputs,
            substeps=self.config.greybox.substeps,
        )

    def _pump(self, result) -> np.ndarray:
        return np.array(
            [
                [
                    result.pump.get("pump_gain", 1.0),
                    result.pump.get("pump_offset", 0.0) * result.params.D_p_max,
                ]
            ]
        )

    def simulate_all(self, state: _State) -> dict[str, np.ndarray]:
        """Free-run states (n, 3: ωp, ωm, p) of every run with ``state``'s model."""
        from ..physics.effects import effect_vector

        r = state.result
        eff = effect_vector(state.effect_objects())
        out = {}
        for n in self.runs:
            with np.errstate(all="ignore"):
                x, _ = self._setup(n).run(
                    r.params.to_vector()[None, :], eff[None, :], self._pump(r)
                )
            out[n] = x[0, :, :3]
        return out

    def normalised_error(self, x: np.ndarray, name: str) -> np.ndarray:
        e = (x[1:] - self.meas[name][1:]) * self.inv[None, :]
        return np.nan_to_num(e, nan=1e3, posinf=1e3, neginf=-1e3)

    def criterion(self, sims, names, cols: Sequence[int] | None = None) -> float:
        """V of ``names`` over the state columns ``cols`` (default: the acceptance signals)."""
        cols = self.cols if cols is None else list(cols)
        return float(sum(np.sum(self.normalised_error(sims[n], n)[:, cols] ** 2) for n in names))

    def n_eff(self, sims, names, cols: Sequence[int] | None = None) -> float:
        """Effective samples of the errors of ``names`` over ``cols`` (default: the acceptance signals)."""
        series = [
            self.normalised_error(sims[n], n)[:, j]
            for n in names
            for j in (self.cols if cols is None else cols)
        ]
        return effective_samples(series, self.opt.max_tau)

    def errors(self, sims) -> dict[str, dict[str, np.ndarray]]:
        return {
            n: {k: sims[n][:, c] - self.meas[n][:, c] for k, (c, _, _) in _STATE_COLS.items()}
            for n in self.runs
        }

    def fits(self, sims) -> dict[str, dict[str, float]]:
        from ..validation.metrics import fit_percent, is_bounded

        out = {}
        for n in self.runs:
            rec = {}
            for k, (c, _, _) in _STATE_COLS.items():
                y, yh = self.meas[n][:, c], sims[n][:, c]
                rec[k] = (
                    float(fit_percent(y, yh))
                    if np.all(np.isfinite(yh)) and is_bounded(yh, y)
                    else float("nan")
                )
            out[n] = rec
        return out

    def traces(self, before, after) -> dict[str, dict[str, np.ndarray]]:
        out = {}
        for n in self.runs:
            out[n] = {"t": self.inputs[n].t}
            for k, (c, _, _) in _STATE_COLS.items():
                out[n][f"{k}/measured"] = self.meas[n][:, c]
                out[n][f"{k}/before"] = before[n][:, c]
                out[n][f"{k}/after"] = after[n][:, c]
        return out

    # screen ----------------------------------------------------------------
    def screen(self, name: str, state: _State, sims, rnd: int) -> CandidateRecord:
        """Signature correlation at each probe value (batch simulation on the training runs)."""
        from ..physics.effects import EFFECTS, effect_vector

        cand = CANDIDATES[name]
        probes = cand.probes(self.p_bar)
        base = state.effect_objects()
        effs = np.array([effect_vector([*base, EFFECTS[name](**pv)]) for pv in probes])
        r = state.result
        thetas = np.tile(r.params.to_vector(), (len(probes), 1))
        pumps = np.tile(self._pump(r), (len(probes), 1))
        fc = self.fit_cols
        resid = np.concatenate(
            [self.normalised_error(sims[n], n)[:, fc].ravel() for n in self.train]
        )
        scores, costs = [], []
        sig_parts = [[] for _ in probes]
        stable = np.ones(len(probes), dtype=bool)
        for n in self.train:
            x, _, valid = self._setup(n).run_checked(
                np.ascontiguousarray(thetas),
                np.ascontiguousarray(effs),
                np.ascontiguousarray(pumps),
            )
            stable &= valid == x.shape[1]
            for i in range(len(probes)):
                sig_parts[i].append(
                    ((x[i, 1:, :3] - sims[n][1:]) * self.inv[None, :])[:, fc].ravel()
                )
        for i in range(len(probes)):
            sig = np.concatenate(sig_parts[i])
            # A probe whose simulation (or the model's own) left the physical envelope carries no evidence.
            if not (stable[i] and np.all(np.isfinite(sig))):
                scores.append(0.0)
                costs.append(float("inf"))
                continue
            scores.append(signature_score(resid, sig))
            costs.append(float(np.sum((resid + sig) ** 2)))
        best = int(np.argmin(costs))
        # the hand-made regressor against the pressure residual
        rc = []
        for n in self.train:
            reg = _regressor(name, self.runs[n].signals, self.inputs[n].dt)[1:]
            e = self.normalised_error(sims[n], n)[:, 2]
            if reg.std() > 0 and e.std() > 0:
                rc.append(float(np.corrcoef(reg, e)[0, 1]))
        return CandidateRecord(
            name=name,
            round=rnd + 1,
            score=float(max(scores)),
            regressor_corr=float(np.mean(rc)) if rc else float("nan"),
            identifiable=cand.identifiable,
            reason=cand.reason,
            probe={k: float(v) for k, v in probes[best].items()},
        )

    # effect-only fit --------------------------------------------------------
    def fit_effect_only(self, rec: CandidateRecord, state: _State, sims) -> None:
        """The effect's free parameters alone, by least squares on the training fit signals, the
        rest of the model fixed at ``state``; from the best probe. Sets ``rec.effect_only`` (the
        values) and ``rec.effect_only_gain`` (relative fall of the training V over the fit signals)."""
        from scipy.optimize import least_squares

        from ..estimators.greybox import _Transform
        from ..physics.effects import effect_vector

        cls = _effect_cls(rec.name)
        free = CANDIDATES[rec.name].free
        spec = {p.name: p for p in cls.params}
        fixed = {**_defaults(rec.name), **rec.probe}
        x0 = np.array([fixed[k] for k in free], dtype=float)
        lo, hi = np.array([spec[k].lo for k in free]), np.array([spec[k].hi for k in free])
        tr = _Transform(x0, lo, hi)  # the grey-box estimator's scaling: log on a positive box
        base = state.effect_objects()
        r = state.result
        theta, pump = r.params.to_vector()[None, :], self._pump(r)
        setups = [self._setup(n) for n in self.train]
        fc = self.fit_cols

        def values(z):
            return {**fixed, **dict(zip(free, np.clip(tr.x(z), lo, hi).tolist()))}

        def residuals(z):
            eff = effect_vector([*base, cls(**values(z))])[None, :]
            parts = []
            for n, setup in zip(self.train, setups):
                with np.errstate(all="ignore"):
                    x, _ = setup.run(theta, eff, pump)
                parts.append(self.normalised_error(x[0, :, :3], n)[:, fc].ravel())
            return np.concatenate(parts)

        v0 = self.criterion(sims, self.train, fc)
        try:
            sol = least_squares(
                residuals,
                tr.z0,
                bounds=(tr.z_lo, tr.z_hi),
                method="trf",
                diff_step=1e-3,
                max_nfev=40,
                x_scale=1.0,
            )
        except (ValueError, InputError):
            return
        rec.effect_only = {k: float(v) for k, v in values(sol.x).items() if k in free}
        rec.effect_only_gain = float((v0 - 2.0 * sol.cost) / v0) if v0 > 0 else 0.0
        # Standard errors from the Jacobian (white-residual assumption, optimistic as in the refit).
        J = sol.jac * tr.dxdz(sol.x)[None, :]
        sigma2 = 2.0 * sol.cost / max(sol.fun.size - len(free), 1)
        try:
            se = np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J)) * sigma2, 0.0, None))
        except np.linalg.LinAlgError:
            se = np.full(len(free), np.nan)
        keys = [f"{rec.name}.{k}" for k in free]
        result = _FixedResult(
            r.params,
            dict(r.pump),
            {**state.estimates, **dict(zip(keys, tr.x(sol.x).tolist()))},
            {**dict(r.std_errors), **dict(zip(keys, se.tolist()))},
        )
        rec.effect_only_state = _State(
            {**state.effects, rec.name: values(sol.x)}, dict(result.estimates), result
        )

    def on_fit_signals(self, state: _State) -> tuple[_State, str]:
        """``state`` re-estimated on the fit signals (same effects) when that lowers their training
        V and does not raise the held-out V of the acceptance signals; and a note saying which.

        The grey-box stage estimates on p, ωp and ωm; through the Td model ωp can pull the other
        parameters into a compromise (nothing hidden, bench seed 2: held-out p fit 71 and 31 %,
        estimated on p and ωm 96 and 94 %). Discovery judges every candidate on the fit signals,
        so its nominal model is the one estimated on them, unless that one predicts the held-out
        runs worse: where a flow loss is hidden, estimating on ωm as well can buy the motor speed
        with the pressure (the leakage, seed 1: held-out p 93 → 38 %), and that model is the
        wrong place to start the search from. The held-out runs choose here as they choose in
        every acceptance test.
        """
        new, _ = self.estimate(state.effects, state)
        if new is None:
            return (
                state,
                "the nominal model re-estimated on the fit signals failed; the stage's estimate is used",
            )
        fc = self.fit_cols
        s_old, s_new = self.simulate_all(state), self.simulate_all(new)
        t_old, t_new = self.criterion(s_old, self.train, fc), self.criterion(s_new, self.train, fc)
        h_old, h_new = self.criterion(s_old, self.held), self.criterion(s_new, self.held)
        used = t_new < t_old and h_new <= h_old
        sig = "+".join(self.opt.signals)
        note = (
            f"nominal model re-estimated on {'+'.join(self.opt.fit_signals)}: training V {t_old:.4g} -> {t_new:.4g}, "
            f"held-out V({sig}) {h_old:.4g} -> {h_new:.4g}; "
            + (
                "used as the nominal model"
                if used
                else "not used: the stage's estimate stays the nominal model"
            )
        )
        return (new if used else state), note

    # refit -----------------------------------------------------------------
    def estimate(
        self,
        effects: Mapping[str, Mapping[str, float]],
        state: _State,
        start: Mapping[str, float] | None = None,
    ) -> tuple[_State | None, float]:
        """Grey-box estimate on the training runs (criterion over the fit signals) with ``effects``
        switched on and the free parameters of those not configured free, with the configured
        free parameters, from ``state``'s estimates (``start`` overrides)."""
        from ..estimators.greybox import GreyBoxSpec, estimate_greybox
        from ..physics.params import HstParams

        t0 = time.perf_counter()
        cfg = self.config.greybox
        effects = {n: dict(v) for n, v in effects.items()}
        eff_free = [f"{n}.{p}" for n in effects if n not in self.fixed for p in CANDIDATES[n].free]
        lower = list(cfg.lower) + [None] * len(eff_free) if cfg.lower else None
        upper = list(cfg.upper) + [None] * len(eff_free) if cfg.upper else None
        spec = GreyBoxSpec(tuple(list(cfg.free) + eff_free), lower=lower, upper=upper)
        given = {
            **state.estimates,
            **{k: effects[k.partition(".")[0]][k.partition(".")[2]] for k in eff_free},
            **(start or {}),
        }
        lo, hi = spec.bounds(HstParams.from_config(self.config))
        start = {
            k: float(np.clip(given[k], lo[j], hi[j])) for j, k in enumerate(spec.free) if k in given
        }
        objs = [_effect_cls(n)(**v) for n, v in effects.items()]
        try:
            with np.errstate(all="ignore"):
                res = estimate_greybox(
                    [self.inputs[n] for n in self.train],
                    HstParams.from_config(self.config),
                    spec,
                    td_model=self.nominal.td_model,
                    td_inputs=self.nominal.td_inputs,
                    tl_model=self.nominal.tl_model,
                    tl_inputs=self.nominal.tl_inputs,
                    effects=objs,
                    max_nfev=self.opt.max_nfev or cfg.max_evaluations,
                    substeps=cfg.substeps,
                    start=start,
                    weights=self.weights,
                )
        except (ValueError, FloatingPointError, InputError):
            return None, time.perf_counter() - t0
        return _State(
            _at_estimates(effects, res.estimates), dict(res.estimates), res
        ), time.perf_counter() - t0

    def refit(self, rec: CandidateRecord, state: _State) -> tuple[_State | None, float]:
        """:meth:`estimate` with ``rec``'s effect added, from its effect-only fit (else its best probe)."""
        values = {**_defaults(rec.name), **rec.probe, **rec.effect_only}
        return self.estimate({**state.effects, rec.name: values}, state)


@dataclass(frozen=True)
class _FixedResult:
    """What the loop reads of a grey-box result, for a model whose other parameters stayed fixed."""

    params: Any
    pump: dict[str, float]
    estimates: dict[str, float]
    std_errors: dict[str, float]


_STATE_COLS = {
    "p": (2, "bar", PA_PER_BAR),
    "n_p": (0, "rpm", RAD_S_PER_RPM),
    "n_m": (1, "rpm", RAD_S_PER_RPM),
}


def configured_effects(config, estimates: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """The effects of ``[greybox.effects]``: name -> every parameter's value (user units), the
    effect's default where the table gives none, the estimate where ``[greybox] free`` names it."""
    table = config.greybox.effects or {}
    from_config = {n: {**_defaults(n), **table[n]} for n in CANDIDATES if n in table}
    return _at_estimates(from_config, estimates)


def _at_estimates(
    effects: Mapping[str, Mapping[str, float]], estimates: Mapping[str, float]
) -> dict[str, dict[str, float]]:
    """``effects`` with each parameter estimated (``name.param`` in ``estimates``) set to its
    estimate, clipped to the parameter's bounds."""
    return {
        n: {
            p: (
                float(np.clip(estimates[f"{n}.{p}"], *_bounds(n, p)))
                if f"{n}.{p}" in estimates
                else v
            )
            for p, v in vals.items()
        }
        for n, vals in effects.items()
    }


def _defaults(name: str) -> dict[str, float]:
    return {p.name: p.default for p in _effect_cls(name).params}


def _bounds(name: str, param: str) -> tuple[float, float]:
    p = next(x for x in _effect_cls(name).params if x.name == param)
    return p.lo, p.hi


def _rank_key(c: CandidateRecord):
    imp = c.test.improvement if c.test is not None and np.isfinite(c.test.improvement) else -np.inf
    return (not c.accepted, -imp, -c.score)


def _f(x):
    return None if x is None or not np.isfinite(x) else float(x)
