"""Residual analysis, MATLAB ``resid`` style (Ljung 1999, §16.6).

Two tests on the one-step prediction errors ``ε`` of a model on (preferably validation) data:

* *whiteness* — the normalised autocorrelation ``r_ε(τ) = R_ε(τ)/R_ε(0)``, τ = 1..M,
  with ``R_ε(τ) = (1/N) Σ_t ε(t+τ) ε(t)`` (Ljung eq. 16.61);
* *independence from the inputs* — ``r_εu(τ) = R_εu(τ)/sqrt(R_ε(0) R_u(0))``,
  ``R_εu(τ) = (1/N) Σ_t ε(t+τ) u(t)``, τ = −M..M (eq. 16.64). Correlation at τ > 0 means
  past inputs left in ε (missing dynamics); at τ < 0 it suggests output feedback.

Under the null hypothesis (ε white and independent of u) each normalised value is
approximately N(0, 1/N), so the 99 % band is ``±2.58/√N``. Signals are mean-removed first.

Pass/fail per test: with M lags each outside the band with probability 0.01 under the null,
a few excursions are expected by chance, so "no lag outside" would fail a correct model
often (1 − 0.99²⁵ ≈ 22 % for M = 25). A test *passes* when both

* the number of lags outside the band is at most ``k_allowed``, the 99 % quantile of
  Binomial(M, 0.01) (2 for M = 25), and
* the portmanteau statistic ``Q = N Σ r²`` is below its χ² 99 % quantile (M degrees of
  freedom for the autocorrelation, Ljung eq. 16.62; 2M + 1 for a cross-correlation), which
  catches one large excursion that the count alone would tolerate.

A correct model then fails each test about 2 % of the time.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import stats

__all__ = ["resid", "ResidualAnalysis", "CONFIDENCE_Z99"]

#: Two-sided 99 % normal quantile used for the band.
CONFIDENCE_Z99 = 2.58
_ALPHA = 0.01


@dataclass(frozen=True)
class ResidualAnalysis:
    """Result of :func:`resid`.

    Attributes
    ----------
    residuals : ndarray (N,)
        The residuals tested (after dropping the model's first ``max_lag`` samples).
    lags : ndarray (M + 1,)
        0..M for the autocorrelation.
    autocorr : ndarray (M + 1,)
        ``r_ε(τ)``, ``r_ε(0) = 1``.
    cross_lags : ndarray (2M + 1,)
        −M..M for the cross-correlations.
    crosscorr : ndarray (n_inputs, 2M + 1)
        ``r_εu_j(τ)`` per input (empty if no input was given).
    bound : float
        Half-width of the 99 % band, ``2.58/√N``.
    auto_outside : ndarray of int
        Lags τ >= 1 where ``|r_ε(τ)| > bound``.
    cross_outside : list of ndarray of int
        Per input, lags where ``|r_εu_j(τ)| > bound``.
    k_allowed_auto, k_allowed_cross : int
        Excursions tolerated by the pass rule (see the module docstring).
    whiteness_pass : bool
        Autocorrelation test passed.
    independence_pass : list of bool
        Cross-correlation test passed, per input.
    q_auto, p_auto : float
        Portmanteau statistic of the autocorrelation and its χ²(M) p-value.
    q_cross, p_cross : list of float
        Same per input, χ²(2M + 1).
    n_samples : int
        N.
    max_lag : int
        M.
    """

    residuals: np.ndarray
    lags: np.ndarray
    autocorr: np.ndarray
    cross_lags: np.ndarray
    crosscorr: np.ndarray
    bound: float
    auto_outside: np.ndarray
    cross_outside: list
    k_allowed_auto: int
    k_allowed_cross: int
    whiteness_pass: bool
    independence_pass: list
    q_auto: float
    p_auto: float
    q_cross: list
    p_cross: list
    n_samples: int
    max_lag: int

    @property
    def passed(self) -> bool:
        """Both tests passed (every input)."""
        return bool(self.whiteness_pass and all(self.independence_pass))

    def to_dict(self) -> dict[str, Any]:
        """Verdicts, bounds, excursions and statistics (JSON-able, correlations as lists)."""
        return {
            "n_samples": self.n_samples,
            "max_lag": self.max_lag,
            "confidence": 0.99,
            "bound": self.bound,
            "whiteness": {
                "pass": bool(self.whiteness_pass),
                "lags_outside": self.auto_outside.tolist(),
                "k_allowed": self.k_allowed_auto,
                "q": self.q_auto,
                "p_value": self.p_auto,
                "autocorr": self.autocorr.tolist(),
            },
            "independence": [
                {
                    "input": j,
                    "pass": bool(self.independence_pass[j]),
                    "lags_outside": self.cross_outside[j].tolist(),
                    "k_allowed": self.k_allowed_cross,
                    "q": self.q_cross[j],
                    "p_value": self.p_cross[j],
                    "crosscorr": self.crosscorr[j].tolist(),
                }
                for j in range(self.crosscorr.shape[0])
            ],
            "pass": self.passed,
        }

    def to_pandas(self):
        """Long table: one row per (test, input, lag) with value, bound and outside flag."""
        import pandas as pd

        rows = [
            {
                "test": "autocorr",
                "input": None,
                "lag": int(k),
                "value": float(v),
                "bound": self.bound,
                "outside": bool(k > 0 and abs(v) > self.bound),
            }
            for k, v in zip(self.lags, self.autocorr)
        ]
        for j in range(self.crosscorr.shape[0]):
            rows += [
                {
                    "test": "crosscorr",
                    "input": j,
                    "lag": int(k),
                    "value": float(v),
                    "bound": self.bound,
                    "outside": bool(abs(v) > self.bound),
                }
                for k, v in zip(self.cross_lags, self.crosscorr[j])
            ]
        return pd.DataFrame(rows)


def resid(
    model_or_residuals,
    u: np.ndarray | None = None,
    y: np.ndarray | None = None,
    *,
    max_lag: int = 25,
) -> ResidualAnalysis:
    """Whiteness and input-independence tests of one-step prediction errors (MATLAB ``resid``).

    Parameters
    ----------
    model_or_residuals : Model or ndarray (N,)
        A fitted model — its residuals are ``y − model.predict(u, y, horizon=1)`` after its
        first ``max_lag`` samples — or the residuals themselves.
    u : ndarray (n, n_inputs) or (n,), optional
        Inputs [SI] (required with a model; without them the cross-correlation test is skipped).
        With a residual array, ``u`` must have the same length as the residuals.
    y : ndarray (n,), optional
        Measured output [SI] (required with a model).
    max_lag : int
        M, the largest lag tested [samples].

    Returns
    -------
    ResidualAnalysis
    """
    if isinstance(max_lag, bool) or int(max_lag) != max_lag or max_lag < 1:
        raise ValueError(f"max_lag must be an integer >= 1, got {max_lag!r}")
    max_lag = int(max_lag)
    if u is not None:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[:, None]
    if isinstance(model_or_residuals, np.ndarray) or isinstance(model_or_residuals, (list, tuple)):
        eps = np.asarray(model_or_residuals, dtype=np.float64).reshape(-1)
        if u is not None and u.shape[0] != eps.shape[0]:
            raise ValueError(f"residuals have {eps.shape[0]} samples but u has {u.shape[0]}")
    else:
        if u is None or y is None:
            raise ValueError("with a model, give u and y")
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        m = int(model_or_residuals.max_lag)
        eps = (y - np.asarray(model_or_residuals.predict(u, y, horizon=1)).reshape(-1))[m:]
        u = u[m:]
    n = eps.shape[0]
    if n <= 2 * max_lag + 1:
        raise ValueError(f"{n} residuals are too few for max_lag={max_lag}")

    e = eps - eps.mean()
    r0 = float(e @ e) / n
    if r0 == 0.0:
        raise ValueError("residuals are identically constant: nothing to test")
    lags = np.arange(max_lag + 1)
    auto = np.array([e[k:] @ e[: n - k] for k in lags]) / n / r0
    bound = CONFIDENCE_Z99 / np.sqrt(n)
    k_auto = _k_allowed(max_lag)
    k_cross = _k_allowed(2 * max_lag + 1)
    auto_out = lags[1:][np.abs(auto[1:]) > bound]
    q_auto = float(n * np.sum(auto[1:] ** 2))
    p_auto = float(stats.chi2.sf(q_auto, max_lag))

    cross_lags = np.arange(-max_lag, max_lag + 1)
    n_inputs = 0 if u is None else u.shape[1]
    cross = np.zeros((n_inputs, cross_lags.shape[0]))
    cross_out, ind_pass, q_cross, p_cross = [], [], [], []
    for j in range(n_inputs):
        x = u[:, j] - u[:, j].mean()
        rx = float(x @ x) / n
        if rx == 0.0:
            raise ValueError(f"input {j} is constant: cross-correlation undefined")
        for i, k in enumerate(cross_lags):
            # R_εu(τ) = (1/N) Σ ε(t+τ) u(t)
            cross[j, i] = (e[k:] @ x[: n - k]) if k >= 0 else (e[: n + k] @ x[-k:])
        cross[j] /= n * np.sqrt(r0 * rx)
        out = cross_lags[np.abs(cross[j]) > bound]
        cross_out.append(out)
        q = float(n * np.sum(cross[j] ** 2))
        p = float(stats.chi2.sf(q, cross_lags.shape[0]))
        ind_pass.append(bool(out.shape[0] <= k_cross and p >= _ALPHA))
        q_cross.append(q)
        p_cross.append(p)

    return ResidualAnalysis(
        residuals=eps,
        lags=lags,
        autocorr=auto,
        cross_lags=cross_lags,
        crosscorr=cross,
        bound=float(bound),
        auto_outside=auto_out,
        cross_outside=cross_out,
        k_allowed_auto=k_auto,
        k_allowed_cross=k_cross,
        whiteness_pass=bool(auto_out.shape[0] <= k_auto and p_auto >= _ALPHA),
        independence_pass=ind_pass,
        q_auto=q_auto,
        p_auto=p_auto,
        q_cross=q_cross,
        p_cross=p_cross,
        n_samples=n,
        max_lag=max_lag,
    )


def _k_allowed(n_lags: int) -> int:
    """99 % quantile of Binomial(n_lags, 0.01): excursions a white residual makes by chance."""
    return int(stats.binom.ppf(0.99, n_lags, 0.01))
