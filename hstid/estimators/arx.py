"""ARX by linear least squares: A(q) y(t) = Σ_j B_j(q) u_j(t − nk_j) + e(t).

The predictor ``ŷ(t) = φ(t)ᵀθ`` is linear in θ (Ljung 1999, eqs. 4.7–4.11; Carlsson 2006,
eqs. 4.6–4.10), so the prediction-error estimate is the least-squares solution (Ljung 1999,
eq. 7.34), computed here from the QR factorisation of ``[Φ | y]`` (eqs. 10.9–10.11) without
ever forming Q: ``R θ = z`` by a triangular solve, residual sum of squares ``ρ²``.
Covariance: ``P = σ² (ΦᵀΦ)⁻¹ = σ² R⁻¹ R⁻ᵀ`` with ``σ² = RSS / (N − d)`` (Ljung 1999, eq. 7.66),
which is MATLAB's ``getcov`` for ``arx``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

from ._base import EstimationResult, Experiment, as_experiments, information_criteria
from ._regressors import lag_matrix, lstsq_qr, per_input, scalar_order, solve_upper
from .polynomial import PolynomialModel

__all__ = ["arx", "arx_terms"]


def arx(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    na: int,
    nb: int | Sequence[int],
    nk: int | Sequence[int],
) -> EstimationResult:
    """Least-squares ARX estimate over one or several experiments (MATLAB ``arx``).

    Parameters
    ----------
    data : (u, y) or sequence of (u, y)
        Experiments, ``u`` (n, n_inputs), ``y`` (n,); rows never straddle two experiments.
    na : int >= 0
        Number of output lags.
    nb : int or sequence of int (n_inputs,), >= 0
        Number of coefficients per input (0 leaves an input out).
    nk : int or sequence of int (n_inputs,), >= 0
        Input delay per input [samples].

    Returns
    -------
    EstimationResult
        ``model`` a :class:`PolynomialModel` (family "arx"); ``params`` ``a1.., b1_1..``;
        ``noise_variance`` ``RSS/(N − d)``; ``criteria["loss"]`` ``RSS/N``.
    """
    t0 = time.perf_counter()
    exps = as_experiments(data)
    na, nb, nk = _check_orders(exps, na, nb, nk)
    start, terms = arx_terms(na, nb, nk)
    signals = [[e.y, *e.u.T] for e in exps]
    aug = lag_matrix(signals, [*terms, (0, 0)], start)
    n, d = aug.shape[0], len(terms)
    if n <= d:
        raise ValueError(
            f"{n} usable samples for {d} parameters (orders too high or experiments too short)"
        )
    sol = lstsq_qr(aug)
    # Columns hold +y(t−i); the ARX convention has −y(t−i), so a = −θ_a.
    sign = np.r_[-np.ones(na), np.ones(d - na)]
    theta = sign * sol.theta
    sigma2 = sol.rss / (n - d)
    rinv = solve_upper(sol.r, np.eye(d)) if sol.rank == d else np.linalg.pinv(sol.r)
    cov = sigma2 * (rinv @ rinv.T) * np.outer(sign, sign)
    model = _model_from_theta(theta, na, nb, nk)
    return EstimationResult(
        model=model,
        family="arx",
        orders={"na": na, "nb": list(nb), "nk": list(nk)},
        params=theta,
        param_names=model.param_names,
        covariance=cov,
        noise_variance=float(sigma2),
        n_samples=n,
        criteria=information_criteria(sol.rss / n, n, d),
        info={
            "method": "least squares (TSQR)",
            "rank": sol.rank,
            "time_s": time.perf_counter() - t0,
        },
    )


def arx_terms(na: int, nb: Sequence[int], nk: Sequence[int]) -> tuple[int, list[tuple[int, int]]]:
    """First usable sample and the ``(signal, lag)`` regressor terms of an ARX structure.

    Signal 0 is ``y`` (lags 1..na, entered as ``+y``), signal ``1 + j`` input ``j`` (lags
    ``nk_j .. nk_j + nb_j − 1``).

    Parameters
    ----------
    na : int
        Number of output lags.
    nb : sequence of int
        Number of B coefficients per input.
    nk : sequence of int
        Input delay per input [samples].
    """
    terms = [(0, i) for i in range(1, na + 1)]
    for j, (nbj, nkj) in enumerate(zip(nb, nk)):
        terms += [(1 + j, nkj + i) for i in range(nbj)]
    start = max([na] + [nkj + nbj - 1 for nbj, nkj in zip(nb, nk) if nbj])
    return max(start, 0), terms


def _check_orders(
    exps: list[Experiment], na, nb, nk
) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    n_inputs = exps[0].u.shape[1]
    na = scalar_order(na, "na")
    nb = per_input(nb, n_inputs, "nb")
    nk = per_input(nk, n_inputs, "nk")
    if na == 0 and not any(nb):
        raise ValueError("na and nb are all zero: the model has no parameters")
    return na, nb, nk


def _model_from_theta(
    theta: np.ndarray, na: int, nb: Sequence[int], nk: Sequence[int]
) -> PolynomialModel:
    a = np.r_[1.0, theta[:na]]
    b, pos = [], na
    for nbj in nb:
        b.append(theta[pos : pos + nbj])
        pos += nbj
    return PolynomialModel(a, b, nk, family="arx")
