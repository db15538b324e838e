"""The simulation-error criterion and its minimisation, for every black-box family that uses it.

The simulation error is ``ε(t) = y(t) − ŷ(t)`` with ``ŷ`` the model's free run from the
inputs alone (Ljung 1999, §10.2, the output-error criterion; Carlsson 2006, §4.3). Its
gradient is the sensitivity ``∂ŷ/∂θ`` of that free run, and every minimiser here reports
the same :class:`SimulationFit`: the parameters, the mean squared error, ``σ² = RSS/(N − d)``
and the nominal covariance ``σ² (ψᵀψ)⁻¹`` (it assumes a white simulation error, so it is
optimistic when the error is coloured).

Two model classes share the criterion:

- *Linear transfer functions* ``y = Σ_j B_j/den_j u_j`` (:func:`fit_simulation_error`): OE, and
  ARMAX with ``focus="simulation"``. Zero initial state at the first sample of each
  experiment, the criterion summed from the largest lag on; sensitivities by ``lfilter``
  (Ljung 1999, eq. 10.53); damped Gauss–Newton with unstable denominator roots reflected into
  the unit circle after every step.
- *Polynomial NARX* ``y(k) = Σ_i θ_i Π s(k − l)`` (:class:`NarxSimulationError`): measured
  initial outputs, the free run and its sensitivities from one compiled recursion
  (:func:`narx_free_run`), trust-region reflective least squares started from the one-step
  estimate or from a stable shrunk copy of it.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numba import njit
from scipy.optimize import OptimizeResult, least_squares
from scipy.signal import lfilter

from ._base import Experiment
from ._regressors import gauss_newton_fit, lag_matrix, reflect_into_unit_circle

__all__ = ["SimulationFit", "fit_simulation_error", "NarxSimulationError", "narx_free_run"]

# Output-coefficient shrink factors tried as starting points of the NARX simulation-error fit.
_SHRINK = (0.95, 0.9, 0.8, 0.6, 0.3, 0.0)


class SimulationFit(NamedTuple):
    """Outcome of a simulation-error minimisation."""

    theta: np.ndarray  # (d,) parameters at the optimum
    cost: float  # mean squared simulation error over the scored samples [output units²]
    sigma2: float  # RSS / (N − d) [output units²]
    covariance: np.ndarray  # (d, d) sigma2 (ψᵀψ)⁻¹
    iterations: int  # accepted Gauss–Newton steps, or residual evaluations (NARX)
    converged: bool


# --------------------------------------------------------------------- linear transfer functions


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
        B orders and delays [samples].
    nden : sequence of int
        ``[na]`` with ``shared=True`` (one denominator A for every input, the ARMAX/ARX
        dynamics; θ = ``[a, b_1, ..., b_nu]``), or ``nf`` per input with ``shared=False``
        (OE; θ = ``[b_1, ..., b_nu, f_1, ..., f_nu]``).
    theta0 : ndarray (d,)
        Start (a, f [1]; b [unit of y / unit of u]).
    m : int
        First scored sample of every experiment (>= every lag) [samples].
    shared : bool
        See ``nden``.
    max_iter : int
        Maximum number of accepted Gauss–Newton steps.
    tol : float
        Relative cost decrease that stops the iterations [1].
    """
    problem = _TransferFunctionError(exps, tuple(nb), tuple(nk), tuple(nden), m, shared)
    fit = gauss_newton_fit(problem, theta0, max_iter=max_iter, tol=tol)
    return SimulationFit(
        fit.theta, fit.cost, float(fit.sigma2), fit.covariance, fit.iterations, fit.converged
    )


class _TransferFunctionError:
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


# --------------------------------------------------------------------- polynomial NARX


class NarxSimulationError:
    """Free-run simulation error of a fixed NARX term set over all experiments, with its Jacobian.

    ``residuals(θ)`` is ŷ − y on the rows k >= max_lag of every experiment (measured
    initial outputs), NaN from where a run diverged; ``jacobian(θ)`` the sensitivities
    ∂ŷ/∂θ of the same rows. Both come from one kernel pass, cached for the last θ.

    Parameters
    ----------
    inputs : sequence of ndarray (n_e, n_terms)
        Per experiment, the product of each term's input factors (1 for none).
    outputs : sequence of ndarray (n_e,)
        Per experiment, the measured output; experiments with ``n_e <= max_lag`` are dropped.
    out_lags : int ndarray (n_terms, degree)
        Lag of each output factor of each term [samples], 0 for none.
    bounds : (float, float)
        Interval outside which a simulated output counts as diverged.
    max_lag : int
        First simulated sample of every experiment [samples].
    cols : sequence of int, optional
        Label of each term (its position in a larger candidate set), kept in ``cols`` through
        :meth:`subset`; default ``0 … n_terms − 1``.
    """

    def __init__(
        self,
        inputs: Sequence[np.ndarray],
        outputs: Sequence[np.ndarray],
        out_lags: np.ndarray,
        bounds: tuple[float, float],
        max_lag: int,
        cols: Sequence[int] | None = None,
    ) -> None:
        self.max_lag = max_lag
        self.bounds = bounds
        self.cols = np.arange(out_lags.shape[0]) if cols is None else np.asarray(cols, np.int64)
        self.out_lags = np.ascontiguousarray(out_lags)
        self.exps = [
            (np.ascontiguousarray(P), y) for P, y in zip(inputs, outputs) if y.shape[0] > max_lag
        ]
        self._key: bytes | None = None  # theta of the cached residuals
        self._jac_key: bytes | None = None  # theta of the cached Jacobian

    def subset(self, keep: Sequence[int]) -> NarxSimulationError:
        """The same data on the terms ``keep``.

        Parameters
        ----------
        keep : sequence of int
            Positions of the kept terms in this term set.
        """
        out = object.__new__(NarxSimulationError)
        keep = np.asarray(keep, dtype=np.int64)
        out.max_lag, out.bounds, out.cols = self.max_lag, self.bounds, self.cols[keep]
        out.out_lags = np.ascontiguousarray(self.out_lags[keep])
        out.exps = [(np.ascontiguousarray(P[:, keep]), y) for P, y in self.exps]
        out._key = out._jac_key = None
        return out

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """Free-run errors ŷ − y (N,) over all experiments from sample ``max_lag`` on [SI].

        Parameters
        ----------
        theta : ndarray (n_terms,)
            Term coefficients [SI] (each in output units per unit of its factors).
        """
        self._run(theta, False)
        return self._res

    def jacobian(self, theta: np.ndarray) -> np.ndarray:
        """Jacobian (N, n_terms) of :meth:`residuals` from the sensitivity recursion.

        Parameters
        ----------
        theta : ndarray (n_terms,)
            Term coefficients [SI] (each in output units per unit of its factors).
        """
        self._run(theta, True)
        return self._jac

    def loss(self, theta: np.ndarray) -> float:
        """Mean squared simulation error; inf when a run diverged.

        Parameters
        ----------
        theta : ndarray (n_terms,)
            Term coefficients [SI] (each in output units per unit of its factors).
        """
        r = self.residuals(theta)
        return float(np.mean(r * r)) if np.all(np.isfinite(r)) else np.inf

    def fit(self, theta0: np.ndarray, max_nfev: int) -> OptimizeResult | None:
        """Minimise the simulation error from ``theta0`` (trust-region reflective).

        If the free run from ``theta0`` diverges, the output terms are shrunk first (see
        :meth:`start_and_fit`); ``None`` if even the model without them diverges.

        Parameters
        ----------
        theta0 : ndarray (n_terms,)
            Start coefficients [SI] (each in output units per unit of its factors).
        max_nfev : int
            Largest number of residual evaluations.
        """
        theta0 = np.asarray(theta0, dtype=np.float64)
        if not np.isfinite(self.loss(theta0)):
            out_lag_sum = self.out_lags.sum(axis=1)
            for rho in _SHRINK:
                if np.isfinite(self.loss(theta0 * rho**out_lag_sum)):
                    theta0 = theta0 * rho**out_lag_sum
                    break
            else:
                return None
        return least_squares(
            self.residuals,
            theta0,
            jac=self.jacobian,
            method="trf",
            x_scale="jac",
            max_nfev=max_nfev,
        )

    def start_and_fit(
        self, theta: np.ndarray, theta_loss: float, max_nfev: int
    ) -> tuple[str, OptimizeResult | None]:
        """Simulation-error fit of the one-step estimate ``theta`` (free-run loss ``theta_loss``).

        It starts from ``theta`` or, when that is worse or diverges, from ``theta`` with its
        output terms shrunk towards zero (each by ``rho^(sum of its output lags)``: the poles
        of the linear part scaled by ``rho``), whichever of them runs free best. Returns the
        start's name (``"one_step"`` or ``"shrunk rho=…"``) and the optimiser's result.

        Parameters
        ----------
        theta : ndarray (n_terms,)
            Term coefficients [SI] (each in output units per unit of its factors).
        theta_loss : float
            Its mean squared free-run error [unit of the output squared].
        max_nfev : int
            Largest number of residual evaluations.
        """
        out_lag_sum = self.out_lags.sum(axis=1)
        starts = [("one_step", theta, theta_loss)]
        for rho in _SHRINK:
            th = theta * rho**out_lag_sum
            starts.append((f"shrunk rho={rho:g}", th, self.loss(th)))
        start, x0, _ = min(starts, key=lambda s: s[2])  # the first of equals: one_step wins ties
        return start, self.fit(x0, max_nfev)

    def summary(self, theta: np.ndarray, iterations: int, converged: bool) -> SimulationFit:
        """The statistics at ``theta``: ``cost`` ``RSS/N`` (NaN or inf when a run diverged),
        ``σ² = RSS/(N − d)`` (NaN when ``N <= d``), covariance ``σ² (JᵀJ)⁺``.

        Parameters
        ----------
        theta : ndarray (n_terms,)
            Term coefficients [SI] (each in output units per unit of its factors).
        iterations : int
            Optimiser iterations, recorded.
        converged : bool
            Whether the optimiser converged, recorded.
        """
        r = self.residuals(theta)
        J = self.jacobian(theta)
        d = theta.size
        rss = float(r @ r)
        n = r.size
        sigma2 = rss / (n - d) if n > d else np.nan
        covariance = sigma2 * np.linalg.pinv(J.T @ J)
        return SimulationFit(theta, rss / n, sigma2, covariance, iterations, converged)

    def _run(self, theta: np.ndarray, with_jacobian: bool) -> None:
        """The free run at ``theta`` (and its sensitivities if asked), unless already cached:
        the residuals alone cost a fraction of the sensitivity recursion, and most trial
        points of an optimiser (and every start value) need only them."""
        theta = np.ascontiguousarray(theta, dtype=np.float64)
        key = theta.tobytes()
        if key == (self._jac_key if with_jacobian else self._key):
            return
        m, L = theta.size, self.max_lag
        res, jac = [], []
        for P, y in self.exps:
            ys = np.zeros(y.shape[0])
            ys[:L] = y[:L]
            S = np.zeros((y.shape[0], m) if with_jacobian else (1, 1))
            _narx_kernel(P, self.out_lags, theta, ys, L, *self.bounds, S, with_jacobian)
            res.append(ys[L:] - y[L:])
            jac.append(S[L:])
        self._res, self._key = (res[0] if len(res) == 1 else np.concatenate(res)), key
        if with_jacobian:
            self._jac, self._jac_key = (jac[0] if len(jac) == 1 else np.vstack(jac)), key


def narx_free_run(
    P: np.ndarray,
    out_lags: np.ndarray,
    theta: np.ndarray,
    y: np.ndarray,
    start: int,
    bounds: tuple[float, float],
) -> None:
    """Free run ``y(k) = Σ_i θ_i P[k, i] Π_j y(k − out_lags[i, j])`` for ``k >= start``, in place.

    Parameters
    ----------
    P : ndarray (n, n_terms)
        Product of each term's input factors per sample [SI].
    out_lags : int ndarray (n_terms, degree)
        Lag of each output factor [samples], 0 for none.
    theta : ndarray (n_terms,)
        Term coefficients [SI] (each in output units per unit of its factors).
    y : ndarray (n,)
        Output buffer [SI]: the initial state in ``y[:start]``, the free run written from ``start``
        on; NaN from the first sample that is not finite or lies outside ``bounds``.
    start : int
        First simulated sample [samples].
    bounds : (float, float)
        Divergence interval of the output [SI].
    """
    _narx_kernel(P, out_lags, theta, y, start, *bounds, _NO_JAC, False)


_NO_JAC = np.zeros((1, 1))


@njit(cache=True)
def _narx_kernel(P, out_lags, theta, y, start, lo, hi, S, jac):  # pragma: no cover - compiled
    """Free run y(k) = Σ_i θ_i P[k, i] Π_j y(k − out_lags[i, j]) for k >= start, in place.

    With ``jac`` also the sensitivities S[k, q] = ∂y(k)/∂θ_q (S zero before ``start``:
    the initial outputs are measured). From the first k whose output is not finite or
    lies outside [lo, hi], y (and S) are NaN. Returns that k, or -1 if the run stayed
    bounded.
    """
    n, m = P.shape
    d = out_lags.shape[1]
    for k in range(start, n):
        acc = 0.0
        for i in range(m):
            base = theta[i] * P[k, i]
            prod = 1.0
            for j in range(d):
                lag = out_lags[i, j]
                if lag > 0:
                    prod *= y[k - lag]
            acc += base * prod
            if jac:
                S[k, i] += P[k, i] * prod
                if base == 0.0:
                    continue  # a term at θ_i = 0 (a candidate) passes no sensitivity on
                for j in range(d):
                    lag = out_lags[i, j]
                    if lag > 0 and k - lag >= start:
                        other = base
                        for j2 in range(d):
                            if j2 != j and out_lags[i, j2] > 0:
                                other *= y[k - out_lags[i, j2]]
                        for q in range(m):
                            S[k, q] += other * S[k - lag, q]
        if not (np.isfinite(acc) and lo <= acc <= hi):
            y[k:] = np.nan
            if jac:
                S[k:, :] = np.nan
            return k
        y[k] = acc
    return -1
