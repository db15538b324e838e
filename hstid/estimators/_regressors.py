"""Lagged regressor matrices over several experiments, and the least-squares kernel on them.

A regressor *term* is a pair ``(signal, lag)``: the column holds ``signal(t - lag)``. The
signals of one experiment are stacked as an array ``S`` of shape (n_signals, n) — signal 0 is
conventionally the output, signals 1.. the inputs, further ones anything an estimator needs
(the residuals of a pseudo-linear regression, filtered copies, ...). Each experiment
contributes the rows ``t = start, ..., n - 1`` only, so no row ever mixes samples of two
experiments (see :mod:`hstid.estimators._base`); an experiment with ``n <= start``
contributes nothing.

The matrix is built column by column into one preallocated Fortran-ordered float64 array
(each column is one contiguous copy of a contiguous slice), which is the layout LAPACK wants.

:func:`qr_r` returns the triangular factor of a tall matrix by a two-level *tall-skinny QR*
(TSQR): ``numpy.linalg.qr(mode="r")`` on a batch of cache-sized row blocks, then once more on
the stacked block factors. ``R`` is the same (up to row signs) as a direct QR, but the blocks
stay in cache, so it is faster than ``numpy.linalg.lstsq`` on tall matrices. Least squares
is then ``R θ = z`` from the QR of ``[Φ | y]`` (Ljung 1999, §10.1, eqs. 10.9–10.11): no Q is
formed, and the residual sum of squares is ``ρ²``, the last diagonal element squared.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

__all__ = [
    "Term",
    "stack_signals",
    "n_rows",
    "lag_matrix",
    "qr_r",
    "LstsqSolution",
    "lstsq_qr",
    "r_factor",
    "solve_upper",
    "inv_rtr",
    "per_input",
    "GaussNewtonResult",
    "gauss_newton",
    "GaussNewtonFit",
    "gauss_newton_fit",
    "reflect_into_unit_circle",
    "scalar_order",
]

#: ``(signal index, lag in samples)``
Term = tuple[int, int]

# Rows per TSQR block: 512 rows x ~10 columns stays well inside L2 cache.
_BLOCK_ROWS = 512


def stack_signals(y: np.ndarray, u: np.ndarray, *extra: np.ndarray) -> np.ndarray:
    """Stack output (n,), inputs (n, n_inputs) and extra (n,) signals as (n_signals, n).

    Signal 0 is ``y``, signals ``1..n_inputs`` the inputs, then ``extra`` in order.

    Parameters
    ----------
    y : ndarray (n,)
        Output [SI].
    u : ndarray (n, n_inputs)
        Inputs [SI].
    *extra : ndarray (n,)
        Further signals [SI] (e.g. a noise estimate).
    """
    n = y.shape[0]
    out = np.empty((1 + u.shape[1] + len(extra), n))
    out[0] = y
    out[1 : 1 + u.shape[1]] = u.T
    for i, e in enumerate(extra):
        out[1 + u.shape[1] + i] = e
    return out


def n_rows(lengths: Sequence[int], start: int) -> int:
    """Total number of regressor rows that experiments of ``lengths`` give from ``start`` on.

    Parameters
    ----------
    lengths : sequence of int
        Samples of each experiment.
    start : int
        First usable sample.
    """
    return int(sum(max(0, n - start) for n in lengths))


def lag_matrix(
    signals: Sequence[Sequence[np.ndarray]], terms: Sequence[Term], start: int
) -> np.ndarray:
    """Regressor matrix, one column per term, rows ``t = start .. n-1`` of each experiment.

    Parameters
    ----------
    signals : sequence (per experiment) of ndarray (n_signals, n_e) or of lists of (n_e,) arrays
        The signals of each experiment, indexed ``signals[e][signal]`` (see
        :func:`stack_signals`; a list of 1-D views avoids a copy); lengths may differ.
    terms : sequence of (int, int)
        ``(signal, lag)`` per column; ``0 <= lag <= start``.
    start : int
        First row (sample index) used in every experiment, normally the largest lag.

    Returns
    -------
    ndarray (n_rows, n_terms), Fortran order
        Rows of experiment 0 first, then experiment 1, ... .
    """
    if any(lag < 0 or lag > start for _, lag in terms):
        raise ValueError(f"every lag must lie in [0, start={start}]")
    total = n_rows([len(s[0]) for s in signals], start)
    out = np.empty((total, len(terms)), order="F")
    row = 0
    for s in signals:
        n = len(s[0])
        if n <= start:
            continue
        m = n - start
        for col, (sig, lag) in enumerate(terms):
            out[row : row + m, col] = s[sig][start - lag : n - lag]
        row += m
    return out


def qr_r(a: np.ndarray) -> np.ndarray:
    """Upper-triangular ``R`` (k, k) of a tall matrix ``a`` (n, k) by two-level TSQR.

    ``RᵀR = aᵀa``; the rows of ``R`` may differ in sign from ``numpy.linalg.qr(a)``.

    Parameters
    ----------
    a : ndarray (n, k)
        Tall matrix [SI], one unit per column.
    """
    n, k = a.shape
    nb = n // _BLOCK_ROWS
    if nb < 4:
        return np.linalg.qr(a, mode="r")[:k]
    blocks = np.linalg.qr(a[: nb * _BLOCK_ROWS].reshape(nb, _BLOCK_ROWS, k), mode="r")
    stacked = np.concatenate([blocks.reshape(nb * k, k), a[nb * _BLOCK_ROWS :]])
    if stacked.shape[0] > 8 * _BLOCK_ROWS:
        return qr_r(stacked)
    return np.linalg.qr(stacked, mode="r")[:k]


class LstsqSolution(NamedTuple):
    """Least-squares solution of ``Φ θ ≈ y`` from the QR of ``[Φ | y]``."""

    theta: np.ndarray  # (d,)
    r: np.ndarray  # (d, d) triangular factor of Φ
    rss: float  # residual sum of squares
    rank: int


def r_factor(aug: np.ndarray, method: str = "qr") -> np.ndarray:
    """Triangular factor of ``aug`` (n, k): by TSQR (``"qr"``), or by Cholesky of ``augᵀaug``
    (``"gram"``), falling back to TSQR when the Gram matrix is not numerically positive definite.

    ``"gram"`` squares the condition number, so it is used only where an approximate factor
    is enough (Gauss–Newton search directions, start values); it is one large matrix product,
    which stays fast when the BLAS thread pool competes with other processes for the cores,
    where many small blocked QRs do not.

    Parameters
    ----------
    aug : ndarray (n, k)
        Augmented matrix [SI], one unit per column.
    method : {"qr", "gram"}
        How the factor is computed.
    """
    if method == "qr":
        return qr_r(aug)
    if method != "gram":
        raise ValueError(f"method must be 'qr' or 'gram', got {method!r}")
    gram = aug.T @ aug
    try:
        r = np.linalg.cholesky(gram).T
    except np.linalg.LinAlgError:
        return qr_r(aug)
    diag = np.abs(np.diag(r))
    # Cholesky on the Gram matrix loses the digits below eps·cond²: keep it only when well-conditioned.
    if not np.all(np.isfinite(r)) or diag[:-1].min() < 1e-5 * diag[:-1].max():
        return qr_r(aug)
    return r


def lstsq_qr(aug: np.ndarray, method: str = "qr") -> LstsqSolution:
    """Solve the least-squares problem whose augmented matrix is ``aug = [Φ | y]`` (n, d+1).

    Full-rank problems use a triangular solve on ``R``; a rank-deficient ``R`` (diagonal
    below ``n·eps·max|R_ii|``) falls back to the minimum-norm solution of ``R θ = z``.

    Parameters
    ----------
    aug : ndarray (n, d + 1)
        Regressors and output [SI], one unit per column.
    method : {"qr", "gram"}
        How the triangular factor is computed (:func:`r_factor`).
    """
    n, d1 = aug.shape
    d = d1 - 1
    if n < d:
        raise ValueError(
            f"{n} regressor rows for {d} parameters: need at least as many rows as parameters"
        )
    r_aug = r_factor(aug, method)
    r, z = r_aug[:d, :d], r_aug[:d, d]
    rss = float(r_aug[d, d] ** 2) if r_aug.shape[0] > d else 0.0
    diag = np.abs(np.diag(r))
    tol = max(n, d) * np.finfo(float).eps * (diag.max() if d else 0.0)
    if d and diag.min() > tol:
        theta = solve_upper(r, z)
        return LstsqSolution(theta, r, rss, d)
    theta, _, rank, _ = np.linalg.lstsq(r, z, rcond=None)
    rss += float(np.sum((z - r @ theta) ** 2))
    return LstsqSolution(theta, r, rss, int(rank))


def solve_upper(r: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Back substitution ``r⁻¹ b`` for an upper-triangular (d, d) ``r``; ``b`` (d,) or (d, k).

    Written in numpy on purpose: scipy's LAPACK wrappers run on a second OpenBLAS thread
    pool, whose wake-up after numpy's QR costs more than a small solve itself.

    Parameters
    ----------
    r : ndarray (d, d)
        Upper-triangular matrix [SI].
    b : ndarray (d,) or (d, k)
        Right-hand side [SI].
    """
    x = np.array(b, dtype=np.float64, copy=True)
    for i in range(r.shape[0] - 1, -1, -1):
        if i + 1 < r.shape[0]:
            x[i] -= r[i, i + 1 :] @ x[i + 1 :]
        x[i] /= r[i, i]
    return x


def inv_rtr(r: np.ndarray) -> np.ndarray:
    """``(RᵀR)⁻¹`` for an upper-triangular (d, d) ``R``; pseudo-inverse if singular.

    Parameters
    ----------
    r : ndarray (d, d)
        Upper-triangular factor [SI].
    """
    d = r.shape[0]
    diag = np.abs(np.diag(r))
    if d and diag.min() > d * np.finfo(float).eps * diag.max():
        rinv = solve_upper(r, np.eye(d))
        return rinv @ rinv.T
    return np.linalg.pinv(r.T @ r)


def per_input(
    value: int | Sequence[int], n_inputs: int, name: str, *, minimum: int = 0
) -> tuple[int, ...]:
    """An order given as one int (same for every input) or one int per input, validated.

    Parameters
    ----------
    value : int or sequence of int
        The order.
    n_inputs : int
        Number of inputs.
    name : str
        The order's name in error messages.
    minimum : int
        Least allowed order.
    """
    if np.ndim(value) == 0:
        out = (int(value),) * n_inputs
    else:
        out = tuple(int(v) for v in value)
    if len(out) != n_inputs:
        raise ValueError(f"{name} has {len(out)} entries for {n_inputs} inputs")
    if any(v != int(v) or v < minimum for v in np.ravel(value)) or any(v < minimum for v in out):
        raise ValueError(f"{name} must be integers >= {minimum}, got {value!r}")
    return out


def scalar_order(value: int, name: str, *, minimum: int = 0) -> int:
    """A single non-negative integer order, validated.

    Parameters
    ----------
    value : int
        The order.
    name : str
        The order's name in error messages.
    minimum : int
        Least allowed order.
    """
    if np.ndim(value) != 0 or int(value) != value or int(value) < minimum:
        raise ValueError(f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


class GaussNewtonResult(NamedTuple):
    """Outcome of :func:`gauss_newton`."""

    theta: np.ndarray
    cost: float  # mean squared residual at theta
    iterations: int
    converged: bool
    message: str


def gauss_newton(
    residuals: Callable[[np.ndarray], tuple[Any, float]],
    jacobian: Callable[[np.ndarray, Any], np.ndarray],
    theta0: np.ndarray,
    *,
    project: Callable[[np.ndarray], np.ndarray] | None = None,
    max_iter: int = 30,
    tol: float = 1e-7,
    method: str = "gram",
) -> GaussNewtonResult:
    """Damped Gauss–Newton / Levenberg–Marquardt on a sum of squared residuals.

    The search direction is Ljung (1999) eq. 10.40–10.41: with ``ψ = −∂ε/∂θ`` the GN step
    solves ``min ‖ε − ψ Δ‖``, taken from the QR of ``[ψ | ε]`` (``jacobian`` returns that
    augmented matrix). A step that does not lower the cost is replaced by Levenberg–
    Marquardt steps ``(RᵀR + λ diag RᵀR)⁻¹ Rᵀz`` with growing ``λ`` (Ljung eq. 10.46).

    Parameters
    ----------
    residuals : callable θ -> (state, cost)
        ``cost`` is the mean squared residual; ``state`` is passed on to ``jacobian``.
    jacobian : callable (θ, state) -> ndarray (n, d+1)
        ``[ψ | ε]`` at θ.
    theta0 : ndarray (d,)
        Start [SI], in the units of the parameters.
    project : callable θ -> θ, optional
        Applied to every candidate (e.g. reflect unstable roots into the unit circle).
    max_iter : int
        Maximum number of accepted steps.
    tol : float
        Stop when the relative cost decrease of an accepted step is below ``tol`` [1].
    method : {"gram", "qr"}
        How the triangular factor of ``[ψ | ε]`` is computed (see :func:`r_factor`).
    """
    project = project or (lambda th: th)
    theta = project(np.asarray(theta0, dtype=np.float64).copy())
    state, cost = residuals(theta)
    if not np.isfinite(cost):
        raise ValueError(
            "the criterion is not finite at the start values (unstable start, or non-finite data)"
        )
    lam = 0.0
    for it in range(1, max_iter + 1):
        r_aug = r_factor(jacobian(theta, state), method)
        d = theta.shape[0]
        r, z = r_aug[:d, :d], r_aug[:d, d]
        hess, grad = r.T @ r, r.T @ z
        accepted = False
        for _ in range(12):
            try:
                if lam == 0.0:
                    step = solve_upper(r, z)
                else:
                    step = np.linalg.solve(hess + lam * np.diag(np.diag(hess) + 1e-12), grad)
            except (np.linalg.LinAlgError, FloatingPointError, ZeroDivisionError):
                step = np.full(d, np.nan)
            cand = project(theta + step) if np.all(np.isfinite(step)) else theta
            if np.all(np.isfinite(step)):
                new_state, new_cost = residuals(cand)
                if np.isfinite(new_cost) and new_cost < cost:
                    accepted = True
                    break
            lam = 1e-4 if lam == 0.0 else lam * 10.0
        if not accepted:
            return GaussNewtonResult(
                theta, cost, it, True, "no cost decrease along the damped direction"
            )
        rel = (cost - new_cost) / max(cost, np.finfo(float).tiny)
        theta, state, cost = cand, new_state, new_cost
        lam = 0.0 if lam <= 1e-4 else lam / 10.0
        if rel < tol:
            return GaussNewtonResult(theta, cost, it, True, "relative cost decrease below tol")
    return GaussNewtonResult(theta, cost, max_iter, False, "max_iter reached")


class GaussNewtonFit(NamedTuple):
    """Outcome of :func:`gauss_newton_fit`."""

    theta: np.ndarray  # (d,) parameters at the optimum
    cost: float  # mean squared residual at theta
    sigma2: float  # RSS / (N − d)
    covariance: np.ndarray  # (d, d) sigma2 (ψᵀψ)⁻¹
    iterations: int
    converged: bool
    message: str


def gauss_newton_fit(
    problem: Any, theta0: np.ndarray, *, max_iter: int, tol: float
) -> GaussNewtonFit:
    """:func:`gauss_newton` on ``problem`` from ``theta0``, then the statistics at the optimum:
    ``σ² = RSS/(N − d)`` and the covariance ``σ² (ψᵀψ)⁻¹`` (Ljung 1999, eq. 9.18 with eq. 9.29).

    ``problem`` has ``residuals``, ``jacobian`` and ``project`` as :func:`gauss_newton` takes
    them and ``n_rows``, the number N of residuals.

    Parameters
    ----------
    problem : object
        The problem (above).
    theta0 : ndarray (d,)
        Start [SI], in the units of the parameters.
    max_iter : int
        Maximum number of accepted steps.
    tol : float
        Relative cost decrease that stops the iterations [1].
    """
    gn = gauss_newton(
        problem.residuals,
        problem.jacobian,
        theta0,
        project=problem.project,
        max_iter=max_iter,
        tol=tol,
    )
    state, cost = problem.residuals(gn.theta)
    d = gn.theta.shape[0]
    r = r_factor(problem.jacobian(gn.theta, state), "gram")[:d, :d]
    n = problem.n_rows
    sigma2 = cost * n / (n - d)
    return GaussNewtonFit(
        gn.theta, cost, sigma2, sigma2 * inv_rtr(r), gn.iterations, gn.converged, gn.message
    )


def reflect_into_unit_circle(p: np.ndarray, *, margin: float = 1e-6) -> np.ndarray:
    """Monic polynomial in ``q⁻¹`` with roots outside the unit circle reflected inside (``z → 1/z̄``).

    Roots on the circle are pulled in to radius ``1 − margin``. As MATLAB's ``fstab``: the
    spectrum ``|p(e^{iω})|²`` keeps its shape (up to a constant gain).

    Parameters
    ----------
    p : ndarray (k + 1,)
        Coefficients ``1, p_1, …, p_k`` [1].
    margin : float
        Distance inside the unit circle of a root on it [1].
    """
    p = np.asarray(p, dtype=np.float64)
    if p.shape[0] <= 1:
        return p.copy()
    roots = np.roots(p)
    mag = np.abs(roots)
    if np.all(mag < 1.0 - margin):
        return p.copy()
    out = np.where(mag > 1.0, 1.0 / np.conj(roots), roots)
    mag = np.abs(out)
    out = np.where(mag >= 1.0 - margin, out * (1.0 - margin) / np.maximum(mag, 1e-300), out)
    return np.real(np.poly(out))


def check_sample_count(exps, max_lag: int, n_params: int) -> int:
    """Rows usable after ``max_lag`` in every experiment; refuse too few for ``n_params``.

    Parameters
    ----------
    exps : sequence of Experiment
    max_lag : int
        First usable sample of each experiment.
    n_params : int
        Parameters to estimate.
    """
    n = sum(max(0, e.y.shape[0] - max_lag) for e in exps)
    if n <= n_params:
        raise ValueError(
            f"{n} usable samples for {n_params} parameters (orders too high or experiments too short)"
        )
    return n


def given_start(init, n_params: int) -> np.ndarray:
    """A user-given start vector, checked against the structure's parameter count.

    Parameters
    ----------
    init : array_like (n_params,)
        Start values [SI], in the units of the parameters.
    n_params : int
        Parameters of the structure.
    """
    theta0 = np.asarray(init, dtype=np.float64).reshape(-1)
    if theta0.shape[0] != n_params:
        raise ValueError(
            f"init has {theta0.shape[0]} values, the structure has {n_params} parameters"
        )
    return theta0
