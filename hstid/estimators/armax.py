"""ARMAX by the prediction-error method: A(q) y(t) = Σ_j B_j(q) u_j(t − nk_j) + C(q) e(t).

Method (Ljung 1999, §10.2–10.3, the same as MATLAB ``armax``):

1. *Start* — Hannan–Rissanen: a high-order ARX fit gives innovation estimates ``ê``; then
   the pseudo-linear regression of ``y(t)`` on ``[−y(t−i), u_j(t−nk_j−i+1), ê(t−i)]`` gives
   A, B, C (Ljung 1999, eq. 10.58 with the noise regressors replaced by ``ê``).
2. *Refine* — damped Gauss–Newton / Levenberg–Marquardt on the one-step prediction error
   ``ε = (A y − Σ B_j u_j) / C`` (Ljung 1999, eq. 10.40). Its gradient is the regressor
   filtered by ``1/C`` (Ljung eq. 10.55): ``ψ(t) = (1/C) [−y(t−i), u_j(t−nk_j−i+1), ε(t−i)]``,
   one ``lfilter`` call over the whole regressor matrix per iteration. The criterion is the
   conditional one (``ε(t) = 0`` before ``max_lag``), so the gradient is exact.
3. *Stability* — after every step, roots of C outside the unit circle are reflected inside
   (MATLAB does the same, ``fstab``): the predictor ``1/C`` must be stable.
4. *Covariance* — ``σ² (ψᵀψ)⁻¹`` at the optimum (Ljung 1999, eq. 9.18 with eq. 9.29).

``focus="simulation"`` reproduces MATLAB's ``armax(data, orders, 'Focus', 'Simulation')`` as
described in the SITB manual: the noise model is estimated as above, then the dynamics are
re-estimated for the simulation criterion with the noise polynomial kept. Exactly:
after steps 1–3, C is frozen, and A and B are refined by Gauss–Newton on the simulation error
``y − Σ B_j/A u_j`` (see :func:`hstid.estimators.simulation_error.fit_simulation_error`; zero initial state at
the first sample of each experiment, scored from ``max_lag`` on), with A kept stable the same
way. The returned ``noise_variance`` and ``criteria`` are then those of the simulation error, the
covariance of ``a, b`` is the nominal ``σ²_sim (ψ_simᵀψ_sim)⁻¹`` (it assumes a white simulation
error, so it is optimistic when the noise is coloured), that of ``c`` comes from the
prediction fit, and the cross terms between ``(a, b)`` and ``c`` are set to zero.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Literal

import numpy as np
from scipy.signal import lfilter

from ._base import EstimationResult, Experiment, as_experiments, information_criteria
from ._regressors import (
    check_sample_count,
    gauss_newton_fit,
    given_start,
    lag_matrix,
    lstsq_qr,
    reflect_into_unit_circle,
    scalar_order,
)
from .arx import _check_orders, arx_terms
from .polynomial import PolynomialModel
from .simulation_error import fit_simulation_error

__all__ = ["armax"]


def armax(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    na: int,
    nb: int | Sequence[int],
    nc: int,
    nk: int | Sequence[int],
    *,
    focus: Literal["prediction", "simulation"] = "prediction",
    max_iter: int = 30,
    tol: float = 1e-8,
    init: np.ndarray | None = None,
    n_high: int | None = None,
) -> EstimationResult:
    """Prediction-error ARMAX estimate (MATLAB ``armax``) over one or several experiments.

    Parameters
    ----------
    data : (u, y) or sequence of (u, y)
        Experiments, ``u`` (n, n_inputs), ``y`` (n,).
    na : int >= 0
        Number of output lags (A order).
    nb : int or sequence of int (n_inputs,)
        Number of B coefficients per input.
    nc : int >= 0
        Noise MA order (C order).
    nk : int or sequence of int (n_inputs,)
        Input delay per input [samples].
    focus : {"prediction", "simulation"}
        Criterion for A and B (see the module docstring).
    max_iter : int
        Maximum Gauss–Newton iterations (per stage).
    tol : float
        Stop when an iteration lowers the criterion by less than this relative amount [1].
    init : ndarray (na + Σnb + nc,), optional
        Start values ``[a, b_1, ..., c]`` (a, c [1]; b [unit of y / unit of u]) instead of
        Hannan–Rissanen (C is reflected into the unit circle first).
    n_high : int, optional
        Order of the long ARX of the Hannan–Rissanen start; default ``max(8, 3·(na + nc))``.

    Returns
    -------
    EstimationResult
        ``model`` a :class:`PolynomialModel` (family "armax"), ``params`` ``a.., b.., c..``.
    """
    t0 = time.perf_counter()
    if focus not in ("prediction", "simulation"):
        raise ValueError(f"focus must be 'prediction' or 'simulation', got {focus!r}")
    exps = as_experiments(data)
    na, nb, nk = _check_orders(exps, na, nb, nk)
    nc = scalar_order(nc, "nc")
    d = na + sum(nb) + nc
    m = max(arx_terms(na, nb, nk)[0], nc)
    n = check_sample_count(exps, m, d)

    if init is not None:
        theta0, start = given_start(init, d), "init"
    else:
        theta0, start = _hannan_rissanen(exps, na, nb, nc, nk, m, n_high), "hannan-rissanen"
    info = {"method": "prediction-error (Gauss-Newton/LM)", "focus": focus, "start": start}
    theta, cov, cost, sigma2 = _refine_prediction_error(
        exps, (na, nb, nc, nk), m, theta0, max_iter, tol, info
    )
    if focus == "simulation":
        theta, cov, cost, sigma2 = _refine_simulation_error(
            exps, (na, nb, nc, nk), m, theta, cov, max_iter, tol, info
        )
    model = _armax_model(theta, na, nb, nc, nk)
    info["time_s"] = time.perf_counter() - t0
    return EstimationResult(
        model=model,
        family="armax",
        orders={"na": na, "nb": list(nb), "nc": nc, "nk": list(nk)},
        params=theta,
        param_names=model.param_names,
        covariance=cov,
        noise_variance=float(sigma2),
        n_samples=n,
        criteria=information_criteria(cost, n, d),
        info=info,
    )


def _refine_prediction_error(exps, orders, m, theta0, max_iter, tol, info):
    """Gauss–Newton on the one-step prediction error from ``theta0`` (step 2 of the module
    docstring); returns θ, its covariance ``σ² (ψᵀψ)⁻¹``, the mean squared prediction error
    and ``σ²``, and records the iterations in ``info``."""
    na, nb, nc, nk = orders
    fit = gauss_newton_fit(
        _PredictionError(exps, na, nb, nc, nk, m), theta0, max_iter=max_iter, tol=tol
    )
    info.update(
        iterations=fit.iterations,
        converged=fit.converged,
        message=fit.message,
        prediction_loss=fit.cost,
    )
    return fit.theta, fit.covariance, fit.cost, fit.sigma2


def _refine_simulation_error(exps, orders, m, theta, cov, max_iter, tol, info):
    """``focus="simulation"``: C kept, A and B refined on the simulation error; returns θ,
    the block-diagonal covariance (``a, b`` from the simulation fit, ``c`` from the prediction
    fit), the mean squared simulation error and its ``σ²``, and records them in ``info``."""
    na, nb, nc, nk = orders
    d_ab = na + sum(nb)
    d = d_ab + nc
    c = np.r_[1.0, theta[d_ab:]]
    sim = fit_simulation_error(
        exps, nb, nk, [na], theta[:d_ab], m, shared=True, max_iter=max_iter, tol=tol
    )
    cov_full = np.zeros((d, d))
    cov_full[:d_ab, :d_ab] = sim.covariance
    cov_full[d_ab:, d_ab:] = cov[d_ab:, d_ab:]
    info.update(
        method="prediction-error for C, then simulation error for A, B (Gauss-Newton/LM)",
        sim_iterations=sim.iterations,
        sim_converged=sim.converged,
        simulation_loss=sim.cost,
    )
    return np.r_[sim.theta, c[1:]], cov_full, sim.cost, sim.sigma2


class _PredictionError:
    """Residuals and gradient of the conditional one-step prediction error of an ARMAX model."""

    def __init__(self, exps, na, nb, nc, nk, m):
        self.exps, self.na, self.nb, self.nc, self.nk, self.m = exps, na, nb, nc, nk, m
        self.n_inputs = len(nb)
        self.n_rows = sum(max(0, e.y.shape[0] - m) for e in exps)
        _, terms = arx_terms(na, nb, nk)
        eps_sig = 1 + self.n_inputs
        # Columns: +y(t−i) (negated after filtering), u_j lags, ε(t−i); last column ε(t).
        self.terms = [*terms, *((eps_sig, i) for i in range(1, nc + 1)), (eps_sig, 0)]
        # FIR part A y − Σ B u, per experiment, for the current θ is rebuilt in residuals().

    def split(self, theta):
        na, nb = self.na, self.nb
        a = np.r_[1.0, theta[:na]]
        bs, pos = [], na
        for j, nbj in enumerate(nb):
            bs.append(np.r_[np.zeros(self.nk[j]), theta[pos : pos + nbj]])
            pos += nbj
        c = np.r_[1.0, theta[pos:]]
        return a, bs, c

    def project(self, theta):
        if self.nc == 0:
            return theta
        a, bs, c = self.split(theta)
        c = reflect_into_unit_circle(c)
        out = theta.copy()
        out[len(theta) - self.nc :] = c[1:]
        return out

    def residuals(self, theta):
        a, bs, c = self.split(theta)
        m = self.m
        eps_list, sse, count = [], 0.0, 0
        for e in self.exps:
            n = e.y.shape[0]
            eps = np.zeros(n)
            if n > m:
                w = lfilter(a, [1.0], e.y)
                for j, bj in enumerate(bs):
                    if bj.any():
                        w -= lfilter(bj, [1.0], e.u[:, j])
                eps[m:] = lfilter([1.0], c, w[m:]) if self.nc else w[m:]
                sse += float(eps[m:] @ eps[m:])
                count += n - m
            eps_list.append(eps)
        cost = sse / count if np.isfinite(sse) else np.inf
        return eps_list, cost

    def jacobian(self, theta, eps_list):
        _, _, c = self.split(theta)
        signals = [[e.y, *e.u.T, eps] for e, eps in zip(self.exps, eps_list)]
        aug = lag_matrix(signals, self.terms, self.m)
        k = aug.shape[1] - 1
        if self.nc:
            row = 0
            for e in self.exps:
                rows = max(0, e.y.shape[0] - self.m)
                if rows:
                    aug[row : row + rows, :k] = lfilter([1.0], c, aug[row : row + rows, :k], axis=0)
                row += rows
        aug[:, : self.na] *= -1.0
        return aug


def _hannan_rissanen(exps, na, nb, nc, nk, m, n_high):
    """Start values: long ARX for the innovations, then one pseudo-linear regression."""
    n_inputs = len(nb)
    y_terms_start, terms = arx_terms(na, nb, nk)
    if nc == 0:
        theta = lstsq_qr(
            lag_matrix([[e.y, *e.u.T] for e in exps], [*terms, (0, 0)], m), "gram"
        ).theta
        theta[:na] *= -1.0
        return theta
    nh = n_high if n_high is not None else max(8, 3 * (na + nc))
    nb_h = [nbj + nh if nbj else 0 for nbj in nb]
    start_h, terms_h = arx_terms(na + nh, nb_h, nk)
    base = [[e.y, *e.u.T] for e in exps]
    aug_h = lag_matrix(base, [*terms_h, (0, 0)], start_h)
    theta_h = lstsq_qr(aug_h, "gram").theta
    resid_h = aug_h[:, -1] - aug_h[:, :-1] @ theta_h
    signals, row = [], 0
    for e, sig in zip(exps, base):
        n = e.y.shape[0]
        ehat = np.zeros(n)
        if n > start_h:
            ehat[start_h:] = resid_h[row : row + n - start_h]
            row += n - start_h
        signals.append([*sig, ehat])
    start = max(m, start_h)
    aug = lag_matrix(
        signals, [*terms, *((1 + n_inputs, i) for i in range(1, nc + 1)), (0, 0)], start
    )
    theta = lstsq_qr(aug, "gram").theta
    theta[:na] *= -1.0
    c = reflect_into_unit_circle(np.r_[1.0, theta[na + sum(nb) :]])
    theta[na + sum(nb) :] = c[1:]
    return theta


def _armax_model(theta, na, nb, nc, nk) -> PolynomialModel:
    a = np.r_[1.0, theta[:na]]
    b, pos = [], na
    for nbj in nb:
        b.append(theta[pos : pos + nbj])
        pos += nbj
    return PolynomialModel(a, b, nk, c=np.r_[1.0, theta[pos : pos + nc]], family="armax")
