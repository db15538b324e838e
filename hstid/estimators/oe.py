"""Output-error models: y(t) = Σ_j B_j(q)/F_j(q) u_j(t − nk_j) + e(t), by minimising the simulation error.

Method (Ljung 1999, §10.2; MATLAB ``oe``):

1. *Start* — an ARX fit with ``na = max nf_j``, then Steiglitz–McBride iterations (Ljung 1999,
   eq. 10.67 ff.): filter ``y`` and ``u`` by ``1/F̂`` and refit the ARX, which converges to
   the output-error estimate for white measurement noise. The iterations use one common
   denominator; each ``F_j`` starts from its first ``nf_j + 1`` coefficients.
2. *Refine* — damped Gauss–Newton / Levenberg–Marquardt on the simulation error
   ``ε(t) = y(t) − Σ_j w_j(t)``, ``w_j = B_j/F_j u_j``, with gradients
   ``∂w_j/∂b_ji = (1/F_j) u_j(t − nk_j − i + 1)`` and ``∂w_j/∂f_ji = −(1/F_j) w_j(t − i)``
   (Ljung 1999, eq. 10.53) — one ``lfilter`` per signal, then a lagged matrix.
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
from typing import NamedTuple

import numpy as np
from scipy.signal import lfilter

from ._base import EstimationResult, Experiment, as_experiments, information_criteria
from ._regressors import (
    gauss_newton,
    lag_matrix,
    per_input,
    r_factor,
    reflect_into_unit_circle,
    check_sample_count,
    given_start,
)
from .arx import arx

__all__ = ["oe", "fit_simulation_error", "SimulationFit"]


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
        Relative cost decrease below which the iterations stop.
    init : ndarray (Σnb + Σnf,), optional
        Start values ``[b_1, ..., f_1, ...]`` instead of ARX + Steiglitz–McBride.
    sm_iter : int
        Number of Steiglitz–McBride iterations of the start.

    Returns
    -------
    EstimationResult
        ``model`` a :class:`PolynomialModel` (family "oe"); ``params`` ``b.., f..``;
        ``noise_variance`` the simulation-error variance ``RSS/(N − d)``.
    """
    from .polynomial import PolynomialModel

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


class SimulationFit(NamedTuple):
    """Outcome of :func:`fit_simulation_error`."""

    theta: np.ndarray
    cost: float  # mean squared simulation error over the scored samples
    sigma2: float  # RSS / (N − d)
    covariance: np.ndarray  # sigma2 (ψᵀψ)⁻¹
    iterations: int
    converged: bool


def fit_simulation_error(
    exps: list[Experiment],
    nb: Sequence[int],
    nk: Sequence[int],
    nden: Sequence[int],
    theta0: np.ndarray,
    m: int,
    *,
    shared: bool,
    max_iter: int = 50,
    tol: float = 1e-9,
) -> SimulationFit:
    """Minimise the simulation error of ``y = Σ_j B_j/den_j u_j`` by Gauss–Newton.

    Parameters
    ----------
    exps : list of Experiment
        Estimation data.
    nb, nk : sequence of int (n_inputs,)
        B orders and delays.
    nden : sequence of int
        ``[na]`` with ``shared=True`` (one denominator A for every input, the ARMAX/ARX
        dynamics; θ = ``[a, b_1, ..., b_nu]``), or ``nf`` per input with ``shared=False``
        (OE; θ = ``[b_1, ..., b_nu, f_1, ..., f_nu]``).
    theta0 : ndarray (d,)
        Start.
    m : int
        First scored sample of every experiment (>= every lag).
    shared : bool
        See ``nden``.
    max_iter, tol
        As :func:`hstid.estimators._regressors.gauss_newton`.
    """
    problem = _SimulationError(exps, tuple(nb), tuple(nk), tuple(nden), m, shared)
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
    from .armax import _inv_rtr

    return SimulationFit(
        gn.theta, cost, float(sigma2), sigma2 * _inv_rtr(r), gn.iterations, gn.converged
    )


class _SimulationError:
    """Residuals and gradient of the zero-initial-state simulation error."""

    def __init__(self, exps, nb, nk, nden, m, shared):
        self.exps, self.nb, self.nk, self.nden, self.m, self.shared = exps, nb, nk, nden, m, shared
        self.nu = len(nb)
        self.n_rows = sum(max(0, e.y.shape[0] - m) for e in exps)
        if shared and len(nden) != 1:
            raise ValueError("shared=True takes one denominator order")
        if not shared and len(nden) != self.nu:
            raise ValueError(f"nf has {len(nden)} entries for {self.nu} inputs")
        # Signals in the Jacobian: w_g/den_g per group, then u_j/den_{g(j)}, then the error.
        n_groups = 1 if shared else self.nu
        self.groups = [list(range(self.nu))] if shared else [[j] for j in range(self.nu)]
        u_sig = [n_groups + j for j in range(self.nu)]
        err_sig = n_groups + self.nu
        den_terms = [[(g, i) for i in range(1, nden[g] + 1)] for g in range(n_groups)]
        b_terms = [[(u_sig[j], nk[j] + i) for i in range(nb[j])] for j in range(self.nu)]
        if shared:
            self.terms = [*den_terms[0], *(t for bt in b_terms for t in bt)]
            self.den_cols = np.arange(nden[0])
        else:
            self.terms = [*(t for bt in b_terms for t in bt), *(t for dt in den_terms for t in dt)]
            self.den_cols = np.arange(sum(nb), sum(nb) + sum(nden))
        self.terms.append((err_sig, 0))

    def split(self, theta):
        pos = 0
        dens, bs = [], []
        if self.shared:
            dens.append(np.r_[1.0, theta[: self.nden[0]]])
            pos = self.nden[0]
        for j in range(self.nu):
            bs.append(np.r_[np.zeros(self.nk[j]), theta[pos : pos + self.nb[j]]])
            pos += self.nb[j]
        if not self.shared:
            for g in range(self.nu):
                dens.append(np.r_[1.0, theta[pos : pos + self.nden[g]]])
                pos += self.nden[g]
        return dens, bs

    def project(self, theta):
        dens, _ = self.split(theta)
        out = theta.copy()
        if self.shared:
            out[: self.nden[0]] = reflect_into_unit_circle(dens[0])[1:]
            return out
        pos = sum(self.nb)
        for g, den in enumerate(dens):
            out[pos : pos + self.nden[g]] = reflect_into_unit_circle(den)[1:]
            pos += self.nden[g]
        return out

    def residuals(self, theta):
        dens, bs = self.split(theta)
        states, sse = [], 0.0
        for e in self.exps:
            ws = []
            for g, members in enumerate(self.groups):
                x = np.zeros(e.y.shape[0])
                for j in members:
                    if bs[j].any():
                        x += lfilter(bs[j], [1.0], e.u[:, j])
                ws.append(lfilter([1.0], dens[g], x) if len(dens[g]) > 1 else x)
            err = e.y - np.sum(ws, axis=0)
            sse += float(err[self.m :] @ err[self.m :])
            states.append((ws, err))
        cost = sse / self.n_rows if np.isfinite(sse) else np.inf
        return states, cost

    def jacobian(self, theta, states):
        dens, _ = self.split(theta)
        group_of = [0] * self.nu if self.shared else list(range(self.nu))
        signals = []
        for e, (ws, err) in zip(self.exps, states):
            sig = [lfilter([1.0], dens[g], w) if len(dens[g]) > 1 else w for g, w in enumerate(ws)]
            for j in range(self.nu):
                den = dens[group_of[j]]
                sig.append(lfilter([1.0], den, e.u[:, j]) if len(den) > 1 else e.u[:, j])
            sig.append(err)
            signals.append(sig)
        aug = lag_matrix(signals, self.terms, self.m)
        aug[:, self.den_cols] *= -1.0
        return aug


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
