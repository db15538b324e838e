"""Output-error models: y(t) = Σ_j B_j(q)/F_j(q) u_j(t − nk_j) + e(t), by minimising the simulation error.

Method (Ljung 1999, §10.2; MATLAB ``oe``):

1. *Start* — an ARX fit with ``na = max nf_j``, then Steiglitz–McBride iterations (Ljung 1999,
   eq. 10.67 ff.): filter ``y`` and ``u`` by ``1/F̂`` and refit the ARX, which converges to
   the output-error estimate for white measurement noise. The iterations use one common
   denominator; each ``F_j`` starts from its first ``nf_j + 1`` coefficients.
2. *Refine* — damped Gauss–Newton / Levenberg–Marquardt on the simulation error
   ``ε(t) = y(t) − Σ_j w_j(t)``, ``w_j = B_j/F_j u_j``, with gradients
   ``∂w_j/∂b_ji = (1/F_j) u_j(t − nk_j − i + 1)`` and ``∂w_j/∂f_ji = −(1/F_j) w_j(t − i)``
   (Ljung 1999, eq. 10.53) — one ``lfilter`` per signal, then a lagged matrix
   (:func:`hstid.estimators.simulation_error.fit_simulation_error`, shared with ARMAX).
3. *Stability* — after every step roots of each ``F_j`` outside the unit circle are reflected
   inside (the simulation error of an unstable F is unbounded).

Initial state: zero at the first sample of each experiment (inputs before it taken as zero),
the criterion summed from ``max(nk_j + nb_j − 1, nf_j)`` on. Use detrended data (or data that
start near rest) so that the start-up transient is small. That is the estimation criterion
only: the fitted model, simulated or scored with measured outputs (``compare``'s default
``initial="measured"``), *estimates* its initial state by least squares over an initial
window (:meth:`hstid.estimators.PolynomialModel.simulate`) — it is never seeded with past
outputs over a common denominator ``ΠF_j``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np
from scipy.signal import lfilter

from ._base import EstimationResult, Experiment, as_experiments, information_criteria
from ._regressors import check_sample_count, given_start, per_input, reflect_into_unit_circle
from .arx import arx
from .polynomial import PolynomialModel
from .simulation_error import fit_simulation_error

__all__ = ["oe"]


def oe(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    nb: int | Sequence[int],
    nf: int | Sequence[int],
    nk: int | Sequence[int],
    *,
    max_iter: int = 50,
    tol: float = 1e-9,
    init: np.ndarray | None = None,
    sm_iter: int = 5,
) -> EstimationResult:
    """Output-error estimate (MATLAB ``oe``) over one or several experiments.

    Parameters
    ----------
    data : (u, y) or sequence of (u, y)
        Experiments, ``u`` (n, n_inputs), ``y`` (n,).
    nb : int or sequence of int (n_inputs,), >= 1
        Number of B coefficients per input.
    nf : int or sequence of int (n_inputs,), >= 0
        Order of F per input.
    nk : int or sequence of int (n_inputs,), >= 0
        Input delay per input [samples].
    max_iter : int
        Maximum Gauss–Newton iterations.
    tol : float
        Relative cost decrease below which the iterations stop [1].
    init : ndarray (Σnb + Σnf,), optional
        Start values ``[b_1, ..., f_1, ...]`` (b [unit of y / unit of u]; f [1]) instead of
        ARX + Steiglitz–McBride.
    sm_iter : int
        Number of Steiglitz–McBride iterations of the start.

    Returns
    -------
    EstimationResult
        ``model`` a :class:`PolynomialModel` (family "oe"); ``params`` ``b.., f..``;
        ``noise_variance`` the simulation-error variance ``RSS/(N − d)``.
    """
    t0 = time.perf_counter()
    exps = as_experiments(data)
    n_inputs = exps[0].u.shape[1]
    nb = per_input(nb, n_inputs, "nb", minimum=1)
    nf = per_input(nf, n_inputs, "nf")
    nk = per_input(nk, n_inputs, "nk")
    d = sum(nb) + sum(nf)
    m = max(max(k + b - 1 for k, b in zip(nk, nb)), max(nf))
    n = check_sample_count(exps, m, d)
    if init is not None:
        theta0 = given_start(init, d)
        start = "init"
    else:
        theta0 = _steiglitz_mcbride(exps, nb, nf, nk, sm_iter)
        start = "arx + steiglitz-mcbride"
    fit = fit_simulation_error(
        exps, nb, nk, nf, theta0, m, shared=False, max_iter=max_iter, tol=tol
    )
    b, pos = [], 0
    for nbj in nb:
        b.append(fit.theta[pos : pos + nbj])
        pos += nbj
    f = []
    for nfj in nf:
        f.append(np.r_[1.0, fit.theta[pos : pos + nfj]])
        pos += nfj
    model = PolynomialModel([1.0], b, nk, f=f, family="oe")
    return EstimationResult(
        model=model,
        family="oe",
        orders={"nb": list(nb), "nf": list(nf), "nk": list(nk)},
        params=fit.theta,
        param_names=model.param_names,
        covariance=fit.covariance,
        noise_variance=fit.sigma2,
        n_samples=n,
        criteria=information_criteria(fit.cost, n, d),
        info={
            "method": "output-error (Gauss-Newton/LM on the simulation error)",
            "focus": "simulation",
            "start": start,
            "iterations": fit.iterations,
            "converged": fit.converged,
            "initial_state": "zero at the first sample of each experiment",
            "time_s": time.perf_counter() - t0,
        },
    )


def _steiglitz_mcbride(exps, nb, nf, nk, n_iter):
    """ARX start, then Steiglitz–McBride with a common denominator of order max(nf)."""
    nf_max = max(nf)
    res = arx(exps, nf_max, nb, nk)
    na = nf_max
    den = reflect_into_unit_circle(np.r_[1.0, res.params[:na]])
    b_theta = res.params[na:]
    for _ in range(n_iter if nf_max else 0):
        filt = [
            (
                np.column_stack([lfilter([1.0], den, e.u[:, j]) for j in range(e.u.shape[1])]),
                lfilter([1.0], den, e.y),
            )
            for e in exps
        ]
        res = arx(filt, na, nb, nk)
        new_den = reflect_into_unit_circle(np.r_[1.0, res.params[:na]])
        b_theta = res.params[na:]
        if np.allclose(new_den, den, rtol=0, atol=1e-10):
            den = new_den
            break
        den = new_den
    f_theta = [den[1 : nfj + 1] for nfj in nf]
    return np.r_[b_theta, *f_theta]
