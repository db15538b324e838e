"""The statistics of discovery: effective sample sizes of coloured errors, the screen's
signature score, the held-out acceptance test, the rise test and the held-out BIC."""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

__all__ = [
    "ACCEPTANCE_CRITERION",
    "AcceptanceTest",
    "acceptance_test",
    "significant_rise",
    "held_out_bic",
    "effective_samples",
    "integrated_time",
    "signature_score",
]

#: The acceptance criterion in words (stored in every report).
ACCEPTANCE_CRITERION = (
    "accept an effect when on the held-out runs the normalised free-run simulation-error sum of "
    "squares V (by default of p, over its training standard deviation) falls from V0 to V1 with "
    "(a) an F-test F = ((V0-V1)/q)/(V1/N_eff) significant at alpha (1 %) against F(q, N_eff), "
    "N_eff = sum n/tau_int; (b) a relative improvement (V0-V1)/V0 >= min_improvement (5 %); "
    "(c) BIC on the training data N_eff ln(V1/V0) + q ln(N_eff) < 0; (d) the held-out V of no "
    "fit signal (p, omega_m) rises significantly over the model the trial extends (the same "
    "F-test the other way, each signal with its own N_eff); V0 is the smaller of the current "
    "model's and of the current model re-estimated like the candidate (the paired reference); "
    "among the candidates that pass, the lowest held-out BIC over the fit signals "
    "(sum of N_eff,c ln V_c + q ln N_eff) is accepted; effects inside a back-calculated torque "
    "are never accepted"
)


@dataclass(frozen=True)
class AcceptanceTest:
    """Outcome of :func:`acceptance_test`.

    Attributes
    ----------
    v0, v1 : float
        Held-out normalised SSE without and with the effect [1].
    improvement : float
        ``(v0 − v1)/v0`` [1].
    n_eff : float
        Effective number of held-out samples.
    q : int
        Parameters the effect adds.
    f_stat, p_value : float
        The held-out F-test.
    delta_bic : float
        Training BIC with minus without the effect.
    accepted : bool
    reasons : tuple of str
        Why not accepted (empty when accepted).
    """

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

    @classmethod
    def refused(cls, v0: float, v1: float, n_eff: float, q: int, reason: str) -> AcceptanceTest:
        """A test that could not be made (``reason``): no statistic, p-value 1, not accepted.

        Parameters
        ----------
        v0, v1 : float
            Held-out normalised SSE without and with the effect [1].
        n_eff : float
            Effective number of held-out samples [samples].
        q : int
            Parameters the effect adds.
        reason : str
            Why no test was made.
        """
        nan = float("nan")
        return cls(v0, v1, nan, n_eff, q, nan, 1.0, nan, False, (reason,))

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


def integrated_time(e: np.ndarray, max_lag: int = 1000) -> float:
    """Integrated autocorrelation time ``τ = 1 + 2 Σ_{k≥1} ρ_k`` [samples] of the series ``e``,
    summed up to the first non-positive ρ_k (initial positive sequence) or ``max_lag``
    [samples]; at least 1.

    Parameters
    ----------
    e : ndarray (n,)
        Residual series [SI].
    max_lag : int
        Largest lag summed [samples].
    """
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
    """``N_eff = Σ n_i / τ_i`` over residual ``series`` (see :func:`integrated_time`;
    ``max_lag`` [samples]).

    Parameters
    ----------
    series : sequence of ndarray (n_i,)
        Residual series [SI].
    max_lag : int
        Largest lag summed [samples].
    """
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
    """Decide on one candidate: held-out F-test, least improvement, training BIC
    (:data:`ACCEPTANCE_CRITERION`).

    Parameters
    ----------
    v0, v1 : float
        Held-out normalised SSE without and with the effect [1].
    n_eff : float
        Effective number of held-out samples [samples].
    q : int
        Parameters the effect adds.
    v0_train, v1_train, n_eff_train : float
        The same on the training (estimation) data, for the BIC [1], [1], [samples].
    alpha, min_improvement : float
        Test level and least relative improvement [1].
    identifiable : bool
        False: never accepted.

    Returns
    -------
    AcceptanceTest
    """
    if not (np.isfinite(v0) and np.isfinite(v1) and v0 > 0 and v1 > 0):
        return AcceptanceTest.refused(v0, v1, n_eff, q, "held-out simulation not finite")
    improvement = (v0 - v1) / v0
    dof = max(n_eff, 1.0)
    f_stat = ((v0 - v1) / q) / (v1 / dof)
    p_value = float(stats.f.sf(f_stat, q, dof)) if f_stat > 0 else 1.0
    if v0_train > 0 and v1_train > 0 and n_eff_train > 1:
        delta_bic = float(n_eff_train * math.log(v1_train / v0_train) + q * math.log(n_eff_train))
    else:
        delta_bic = float("nan")
    reasons = []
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
    """Whether a signal's held-out V rising from ``w0`` to ``w1`` [1] is significant: the
    acceptance F-test the other way, ``F = ((W1 − W0)/q)/(W0/N_eff)`` against ``F(q, N_eff)``
    at level ``alpha``, ``q`` the parameters added, ``n_eff`` the signal's effective samples.

    A rise within the noise of a slowly decorrelating error (a speed error with few effective
    samples) is no evidence against an effect; a non-finite ``w1`` is.

    Parameters
    ----------
    w0, w1 : float
        The signal's held-out normalised SSE without and with the effect [1].
    n_eff : float
        The signal's effective samples [samples].
    q : int
        Parameters the effect adds.
    alpha : float
        Test level [1].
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

    ``v`` and ``n_eff`` map a state column to its V [1] and effective samples; ``q`` is the
    parameters added. It ranks candidates that pass the acceptance test. Per-signal variances
    make the ranking scale-free: a signal with a larger V would otherwise decide alone.

    Parameters
    ----------
    v : mapping of int -> float
        Each state column's normalised SSE [1].
    n_eff : mapping of int -> float
        Each state column's effective samples [samples].
    q : int
        Parameters added.
    """
    vals = [n_eff[c] * math.log(v[c]) if v[c] > 0 and np.isfinite(v[c]) else math.inf for c in v]
    return float(sum(vals) + q * math.log(max(sum(n_eff[c] for c in v), 1.0)))


def signature_score(residual: np.ndarray, signature: np.ndarray) -> float:
    """Squared correlation of ``residual`` (simulated − measured) with ``signature`` (the change
    the effect makes to the simulation), 0 when the least-squares step along the signature
    would be negative (the effect would have to act backwards).

    Parameters
    ----------
    residual : ndarray (n,) or (n, m)
        Simulated − measured [SI].
    signature : ndarray, the shape of ``residual``
        Change of the simulation by the effect [SI].
    """
    r = np.asarray(residual, dtype=float).ravel()
    s = np.asarray(signature, dtype=float).ravel()
    ss, rr = float(s @ s), float(r @ r)
    if not (ss > 0 and rr > 0 and np.isfinite(ss) and np.isfinite(rr)):
        return 0.0
    rs = float(r @ s)
    if -rs <= 0:  # sim + λ s ≈ measured needs λ = -r·s/s·s > 0
        return 0.0
    return rs * rs / (rr * ss)
