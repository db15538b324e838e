"""Forward orthogonal least squares (FROLS): the NARX term selection by error-reduction ratio.

The candidate matrix ``Q`` (one column per candidate term, rows ``k >= max_lag`` of every
experiment) is orthogonalised in place by modified Gram–Schmidt, one chosen term at a time:
at each step the candidate whose orthogonalised column ``q`` explains the largest share of
``yᵀy``, its error-reduction ratio ``ERR = (qᵀy)² / (qᵀq · yᵀy)``, enters, and its direction
is removed from every remaining candidate (Billings 2013, *Nonlinear System Identification*,
Algorithm 3.1, §3.2–3.4).

Two implementations of the same steps: the compiled one (default) builds the candidate
matrix once, in column-major order straight from the lagged signals, and fuses each step's
projection with the new ``qᵀq`` and ``qᵀy`` of every remaining column (two passes over each
column per step, no temporary copies); the numpy one is the readable reference
the compiled one is checked against (they agree to rounding: the sums are taken in another
order).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

from ._base import Experiment, information_criteria

__all__ = ["DEPENDENCE_TOL", "candidate_matrix", "frols"]

#: Relative squared norm below which an orthogonalised candidate counts as linearly
#: dependent on the terms already chosen (e.g. u² of a ±1 binary signal is the constant).
DEPENDENCE_TOL = 1e-10


def candidate_matrix(
    exps: Sequence[Experiment],
    regs: Sequence[tuple[int, int]],
    terms: Sequence[tuple[int, ...]],
    max_lag: int,
    *,
    compiled: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Candidate matrix (N, n_terms), column-major, and target (N,) over all experiments.

    Rows are ``k = max_lag … n_e − 1`` of each experiment in turn (none straddles two);
    column ``i`` is the product of the lagged regressors of ``terms[i]`` (1 for the constant).

    Parameters
    ----------
    exps : sequence of Experiment
        Experiments shorter than ``max_lag + 1`` samples give no row.
    regs : sequence of (int, int)
        ``(signal, lag)`` of every regressor: signal 0 the output, ``j + 1`` input ``j``.
    terms : sequence of tuple of int
        Each candidate as sorted regressor indices; ``()`` is the constant.
    max_lag : int
        First row of each experiment [samples].
    compiled : bool
        The compiled builder, or the numpy reference.
    """
    long = [e for e in exps if e.y.shape[0] > max_lag]
    if not long:
        raise ValueError(f"every experiment is shorter than max_lag + 1 = {max_lag + 1} samples")
    y = np.concatenate([e.y[max_lag:] for e in long])
    if not compiled:
        return _candidate_matrix_numpy(long, regs, terms, max_lag), y
    degree = max([len(t) for t in terms] + [1])
    factors = -np.ones((len(terms), degree), dtype=np.int64)
    for i, t in enumerate(terms):
        factors[i, : len(t)] = t
    reg_sig = np.array([s for s, _ in regs], dtype=np.int64)
    reg_lag = np.array([lag for _, lag in regs], dtype=np.int64)
    X = np.empty((y.shape[0], len(terms)), order="F")
    row = 0
    for e in long:
        signals = np.ascontiguousarray(np.column_stack([e.y, e.u]).T)
        _fill_candidates(signals, reg_sig, reg_lag, factors, max_lag, X, row)
        row += e.y.shape[0] - max_lag
    return X, y


def frols(
    Q: np.ndarray,
    y: np.ndarray,
    n_max: int,
    err_tol: float | None,
    criterion: str | None,
    *,
    compiled: bool = True,
) -> tuple[list[int], list[float], str, list[float]]:
    """Select terms by FROLS; ``Q`` (the candidate matrix) is orthogonalised in place.

    Parameters
    ----------
    Q : ndarray (N, n_candidates)
        Candidate matrix [SI] (each column in its term's units; column-major for the compiled
        steps), overwritten.
    y : ndarray (N,)
        Target [SI], in the output's units.
    n_max : int
        Largest number of terms.
    err_tol : float, optional
        Stop once the error-to-signal ratio ``1 − Σ ERR`` is at most this [1].
    criterion : {"aic", "bic"} or None
        Stop when the next term would not lower it (from the orthogonal residual).
    compiled : bool
        The compiled steps, or the numpy reference.

    Returns
    -------
    chosen : list of int
        Column indices, in selection order.
    errs : list of float
        Their ERR [1].
    stopped_by : str
        ``"n_terms"``, ``"err_tol"``, ``"aic"``, ``"bic"`` or ``"candidates_exhausted"``.
    ic_path : list of float
        The criterion after 0, 1, … terms (empty without a criterion).
    """
    n = y.shape[0]
    y = np.ascontiguousarray(y, dtype=np.float64)
    sigma = float(y @ y)
    if compiled:
        Q = Q if Q.flags.f_contiguous else np.asfortranarray(Q)
        qq, qy = np.empty(Q.shape[1]), np.empty(Q.shape[1])
        _column_stats(Q, y, qq, qy)
    else:
        qq, qy = np.einsum("ij,ij->j", Q, Q), Q.T @ y
    norms0 = qq.copy()
    remaining = norms0 > 0
    chosen: list[int] = []
    errs: list[float] = []

    def ic(esr: float, d: int) -> float:
        return information_criteria(max(esr, 0.0) * sigma / n, n, d)[criterion]

    ic_path = [ic(1.0, 0)] if criterion else []
    stopped_by = "n_terms"
    while len(chosen) < n_max:
        valid = remaining & (qq > DEPENDENCE_TOL * norms0)
        if not valid.any():
            stopped_by = "candidates_exhausted"
            break
        err = np.where(valid, qy**2 / np.where(valid, qq, 1.0) / sigma, -1.0)
        best = int(np.argmax(err))
        if criterion:
            new_ic = ic(1.0 - sum(errs) - err[best], len(chosen) + 1)
            if new_ic >= ic_path[-1]:
                stopped_by = criterion
                break
            ic_path.append(new_ic)
        chosen.append(best)
        errs.append(float(err[best]))
        remaining[best] = False
        if compiled:
            _remove_direction(Q, y, best, remaining, qq, qy)
        else:
            qq, qy = _remove_direction_numpy(Q, y, best, remaining)
        if err_tol is not None and 1.0 - sum(errs) <= err_tol:
            stopped_by = "err_tol"
            break
    return chosen, errs, stopped_by, ic_path


# ---------------------------------------------------------------- numpy reference


def _candidate_matrix_numpy(exps, regs, terms, max_lag) -> np.ndarray:
    """The candidate matrix, one experiment's lagged regressors at a time."""
    Xs = []
    for e in exps:
        n = e.y.shape[0]
        R = np.column_stack(
            [(e.y if v == 0 else e.u[:, v - 1])[max_lag - lag : n - lag] for v, lag in regs]
        )
        X = np.empty((R.shape[0], len(terms)))
        for i, t in enumerate(terms):
            X[:, i] = np.prod(R[:, list(t)], axis=1) if t else 1.0
        Xs.append(X)
    return np.vstack(Xs)


def _remove_direction_numpy(Q, y, best, remaining) -> tuple[np.ndarray, np.ndarray]:
    """Modified Gram–Schmidt: the chosen column's direction out of every remaining column;
    the new ``qᵀq`` and ``qᵀy`` of every column."""
    w = Q[:, best].copy()
    rest = np.flatnonzero(remaining)
    if rest.size:
        Q[:, rest] -= np.outer(w, (w @ Q[:, rest]) / (w @ w))
    return np.einsum("ij,ij->j", Q, Q), Q.T @ y


# ---------------------------------------------------------------- compiled steps


@njit(cache=True, nogil=True)
def _fill_candidates(signals, reg_sig, reg_lag, factors, max_lag, X, row):  # pragma: no cover
    """Columns of ``X`` from row ``row`` on: each term's product of lagged signals, for
    samples ``max_lag … n − 1`` of one experiment (``signals`` (n_signals, n))."""
    n = signals.shape[1]
    m = n - max_lag
    for i in range(factors.shape[0]):
        for k in range(m):
            X[row + k, i] = 1.0
        for j in range(factors.shape[1]):
            r = factors[i, j]
            if r < 0:
                break
            s, lag = reg_sig[r], reg_lag[r]
            if j == 0:
                for k in range(m):
                    X[row + k, i] = signals[s, max_lag - lag + k]
            else:
                for k in range(m):
                    X[row + k, i] *= signals[s, max_lag - lag + k]


@njit(cache=True, nogil=True)
def _column_stats(Q, y, qq, qy):  # pragma: no cover - compiled
    """``qq[j] = Q_jᵀQ_j`` and ``qy[j] = Q_jᵀy`` for every column."""
    n = Q.shape[0]
    for j in range(Q.shape[1]):
        a = 0.0
        b = 0.0
        for i in range(n):
            v = Q[i, j]
            a += v * v
            b += v * y[i]
        qq[j] = a
        qy[j] = b


@njit(cache=True, nogil=True)
def _remove_direction(Q, y, best, remaining, qq, qy):  # pragma: no cover - compiled
    """Modified Gram–Schmidt step: ``Q_j −= w (wᵀQ_j)/(wᵀw)`` for every remaining column
    ``j`` (``w`` the chosen column), with its new ``qq[j]`` and ``qy[j]`` in the same pass."""
    n = Q.shape[0]
    ww = 0.0
    for i in range(n):
        ww += Q[i, best] * Q[i, best]
    for j in range(Q.shape[1]):
        if not remaining[j]:
            continue
        dot = 0.0
        for i in range(n):
            dot += Q[i, best] * Q[i, j]
        c = dot / ww
        a = 0.0
        b = 0.0
        for i in range(n):
            v = Q[i, j] - Q[i, best] * c
            Q[i, j] = v
            a += v * v
            b += v * y[i]
        qq[j] = a
        qy[j] = b
