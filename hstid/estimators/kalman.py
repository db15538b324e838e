"""Extended Kalman filter and Rauch–Tung–Striebel smoother on a discrete transition map, compiled.

The state estimator behind the ground-torque observer: a model's own integrator over one sample
is the transition ``x_{k+1} = F(x_k, k, args)``, its Jacobian ``Φ_k = ∂F/∂x`` is taken by finite
differences at the filtered state (central, or forward at half the cost), and the covariance
follows ``P_{k+1|k} = Φ_k P_{k|k} Φ_kᵀ + Q`` (the discrete form of ``dP/dt = A P + P Aᵀ + G Gᵀ``
over one sample, with ``Q`` the process noise accumulated over that sample). Measurements are
linear in the state, ``y_k = H x_k + e_k`` with
independent sensor noises (``R`` diagonal), and multi-rate: ``mask[k, j]`` says whether sensor
``j`` delivered a new reading at sample ``k`` (a 10 Hz speed channel at 100 Hz samples delivers one
reading in ten; between readings there is no information, not a repeated one).

The update processes the sensors of a sample one after another (exact for a diagonal ``R``), in
Joseph form so that ``P`` stays symmetric and positive semi-definite. The negative log-likelihood
of the measurements, ``½ Σ_k Σ_j [ln(2π s_kj) + ε_kj² / s_kj]`` over the sequential innovations
``ε`` and their variances ``s``, is what a prediction-error (maximum-likelihood) estimate of a
model's parameters minimises (Kristensen, Madsen and Jørgensen 2004).

A transition whose result is not finite stops the filter: the rest of the result is NaN, the
likelihood infinite, and :attr:`KalmanResult.valid` says where it stopped.

``transition`` is a numba-compiled function ``F(x, k, args) -> ndarray (nx,)``; ``args`` any tuple
of arrays and numbers it reads. :func:`linear_transition` is the linear case
``x_{k+1} = A x_k + B u_k`` with ``args = (A, B, u)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

__all__ = ["KalmanResult", "kalman_filter", "rts_smoother", "linear_transition"]

_LOG_2PI = float(np.log(2.0 * np.pi))


@dataclass(frozen=True)
class KalmanResult:
    """What :func:`kalman_filter` returns (``n`` samples, ``nx`` states, ``ny`` sensors).

    Attributes
    ----------
    x_pred, P_pred : ndarray (n, nx), (n, nx, nx)
        One-step predictions ``x̂_{k|k-1}`` and their covariances (``x0``, ``P0`` at k = 0).
    x_filt, P_filt : ndarray (n, nx), (n, nx, nx)
        Filtered estimates ``x̂_{k|k}`` and covariances.
    innovations : ndarray (n, ny)
        ``y_k − H x̂_{k|k-1}`` where sensor j delivered a reading, NaN elsewhere.
    innovation_var : ndarray (n, ny)
        The variance of each innovation, ``(H P_{k|k-1} Hᵀ + R)_jj`` (NaN where no reading).
    jacobians : ndarray (n, nx, nx)
        ``Φ_k = ∂F/∂x`` at ``x̂_{k|k}`` (the last one unused), for the smoother.
    neg_log_likelihood : float
        ``−ln p(y_0 … y_{n-1})`` of the readings under the model (inf if the filter stopped).
    n_readings : int
        Number of readings the likelihood sums over.
    valid : int
        Number of samples filtered (``n`` unless a transition left the finite range).
    """

    x_pred: np.ndarray
    P_pred: np.ndarray
    x_filt: np.ndarray
    P_filt: np.ndarray
    innovations: np.ndarray
    innovation_var: np.ndarray
    jacobians: np.ndarray
    neg_log_likelihood: float
    n_readings: int
    valid: int

    @property
    def std_filt(self) -> np.ndarray:
        """Standard deviation of each filtered state (n, nx), in the state's unit."""
        return np.sqrt(np.maximum(np.diagonal(self.P_filt, axis1=1, axis2=2), 0.0))


def kalman_filter(
    transition,
    args: tuple,
    x0,
    P0,
    Q,
    H,
    R,
    y,
    mask=None,
    *,
    fd_step=None,
    jacobian: str = "central",
) -> KalmanResult:
    """Run the extended Kalman filter over ``y``.

    Parameters
    ----------
    transition : numba dispatcher
        ``F(x, k, args) -> ndarray (nx,)``: the state at sample k + 1 from the state at k.
    args : tuple
        Passed to ``transition`` unchanged.
    x0 : array_like (nx,)
        Prior mean of the state at sample 0 [SI], in the states' units.
    P0 : array_like (nx, nx)
        Prior covariance at sample 0 [SI] (products of the states' units).
    Q : array_like (nx, nx)
        Process-noise covariance accumulated over one sample [SI].
    H : array_like (ny, nx)
        Measurement matrix: ``y_k = H x_k + e_k`` [SI] (sensor unit per state unit).
    R : array_like (ny,)
        Variance of each sensor's noise [SI], in the square of its unit.
    y : array_like (n, ny)
        Readings [SI] (any value where ``mask`` is False).
    mask : array_like (n, ny) of bool, optional
        True where sensor j delivered a reading at sample k (default: everywhere y is finite).
    fd_step : array_like (nx,), optional
        Finite-difference step per state for ``Φ_k`` [SI] (default ``1e-6 · max(|x0_i|, 1)``).
    jacobian : {"central", "forward"}
        Differences for ``Φ_k``: central (``2 nx`` transitions per sample besides the mean's
        one, error O(step²)) or forward (``nx``, error O(step): half the cost).

    Returns
    -------
    KalmanResult
    """
    x0 = np.ascontiguousarray(x0, dtype=float)
    nx = x0.shape[0]
    y = np.ascontiguousarray(np.atleast_2d(np.asarray(y, dtype=float).T).T)
    H = np.ascontiguousarray(np.atleast_2d(H), dtype=float)
    R = np.ascontiguousarray(np.atleast_1d(R), dtype=float)
    mask = np.isfinite(y) if mask is None else np.ascontiguousarray(mask, dtype=np.bool_)
    _check_shapes(nx, y, H, R, mask, P0, Q)
    if jacobian not in ("central", "forward"):
        raise ValueError(f"jacobian must be 'central' or 'forward', got {jacobian!r}")
    step = (
        1e-6 * np.maximum(np.abs(x0), 1.0)
        if fd_step is None
        else np.ascontiguousarray(fd_step, dtype=float)
    )
    n, ny = y.shape
    out = (
        np.empty((n, nx)),
        np.empty((n, nx, nx)),
        np.empty((n, nx)),
        np.empty((n, nx, nx)),
        np.full((n, ny), np.nan),
        np.full((n, ny), np.nan),
        np.zeros((n, nx, nx)),
    )
    y_clean = np.where(mask, y, 0.0)
    nll, count, valid = _ekf(
        transition,
        args,
        x0,
        np.ascontiguousarray(P0, dtype=float),
        np.ascontiguousarray(Q, dtype=float),
        H,
        R,
        y_clean,
        mask,
        step,
        jacobian == "forward",
        *out,
    )
    return KalmanResult(*out[:6], out[6], float(nll), int(count), int(valid))


def rts_smoother(result: KalmanResult) -> tuple[np.ndarray, np.ndarray]:
    """Rauch–Tung–Striebel smoothing of a filter run: the estimate of every state given all of
    the readings.

    Parameters
    ----------
    result : KalmanResult
        A filter run.

    Returns
    -------
    x_smooth : ndarray (n, nx)
    P_smooth : ndarray (n, nx, nx)
        NaN past :attr:`KalmanResult.valid`.
    """
    x_s = np.full_like(result.x_filt, np.nan)
    P_s = np.full_like(result.P_filt, np.nan)
    if result.valid > 0:
        _rts(
            result.x_pred,
            result.P_pred,
            result.x_filt,
            result.P_filt,
            result.jacobians,
            result.valid,
            x_s,
            P_s,
        )
    return x_s, P_s


@njit(cache=True)
def linear_transition(x, k, args):
    """``A x + B u_k``: a linear transition for :func:`kalman_filter`.

    Parameters
    ----------
    x : ndarray (nx,)
        State at sample ``k`` [SI].
    k : int
        Sample.
    args : tuple
        ``(A (nx, nx), B (nx, nu), u (n, nu))``.
    """
    A, B, u = args
    return A @ x + B @ u[k]


# --------------------------------------------------------------------------- kernels


# Not cached: numba keys a compiled kernel by the types of its arguments, and a transition
# passed as an argument is typed by the function itself, so a cache entry would outlive the
# function it names (a transition defined in a script or a test) and break the cache file.
# The helpers it calls are cached; the loop is compiled once per process and transition.
@njit(cache=False)
def _ekf(
    transition,
    args,
    x0,
    P0,
    Q,
    H,
    R,
    y,
    mask,
    step,
    forward,
    x_pred,
    P_pred,
    x_filt,
    P_filt,
    innov,
    innov_var,
    jac,
):
    n, ny = y.shape
    nx = x0.shape[0]
    x = x0.copy()
    P = P0.copy()
    nll = 0.0
    count = 0
    ph = np.empty(nx)
    gain = np.empty(nx)
    a = np.empty((nx, nx))
    ah = np.empty(nx)
    phi = np.empty((nx, nx))
    tmp = np.empty((nx, nx))
    xp = np.empty(nx)
    for k in range(n):
        x_pred[k] = x
        P_pred[k] = P
        for j in range(ny):
            if mask[k, j]:
                _prior_innovation(P, x, H[j], R[j], y[k, j], ph, k, j, innov, innov_var)
        for j in range(ny):
            if not mask[k, j]:
                continue
            e, var = _joseph_update(P, x, H[j], R[j], y[k, j], ph, gain, a, ah)
            nll += 0.5 * (_LOG_2PI + np.log(var) + e * e / var)
            count += 1
        x_filt[k] = x
        P_filt[k] = P
        if k == n - 1:
            return nll, count, n
        x_next = transition(x, k, args)
        for i in range(nx):
            xp[:] = x
            xp[i] += step[i]
            if forward:
                xf = transition(xp, k, args)
                for r in range(nx):
                    phi[r, i] = (xf[r] - x_next[r]) / step[i]
            else:
                xm = x.copy()
                xm[i] -= step[i]
                phi[:, i] = (transition(xp, k, args) - transition(xm, k, args)) / (2.0 * step[i])
        jac[k] = phi
        if not (np.all(np.isfinite(x_next)) and np.all(np.isfinite(phi))):
            _stop(k + 1, x_pred, P_pred, x_filt, P_filt)
            return np.inf, count, k + 1
        x = x_next
        # P <- phi P phi^T + Q, symmetrised, without temporaries.
        for r in range(nx):
            for c in range(nx):
                acc = 0.0
                for m in range(nx):
                    acc += phi[r, m] * P[m, c]
                tmp[r, c] = acc
        for r in range(nx):
            for c in range(r, nx):
                acc = Q[r, c]
                for m in range(nx):
                    acc += tmp[r, m] * phi[c, m]
                P[r, c] = acc
        for r in range(nx):
            for c in range(r):
                P[r, c] = P[c, r]
    return nll, count, n


@njit(cache=True)
def _prior_innovation(P, x, h, r, yk, ph, k, j, innov, innov_var):
    """``innov[k, j] = yk − h x`` and ``innov_var[k, j] = h P h + r`` (``ph`` a work array)."""
    innov[k, j], innov_var[k, j] = _innovation(P, x, h, r, yk, ph)


@njit(cache=True)
def _innovation(P, x, h, r, yk, ph):
    """The innovation ``yk − h x`` of one scalar reading and its variance ``h P h + r``;
    ``ph`` is filled with ``P h``."""
    nx = x.shape[0]
    for i in range(nx):
        acc = 0.0
        for m in range(nx):
            acc += P[i, m] * h[m]
        ph[i] = acc
    e = yk
    s = r
    for i in range(nx):
        e -= h[i] * x[i]
        s += h[i] * ph[i]
    return e, s


@njit(cache=True)
def _joseph_update(P, x, h, r, yk, ph, gain, a, ah):
    """One scalar reading ``yk = h x + e``, ``var e = r``: ``x`` and ``P`` updated in place,
    ``P`` in Joseph form ``(I − g hᵀ) P (I − g hᵀ)ᵀ + r g gᵀ`` (``ph``, ``gain``, ``a``, ``ah``
    are work arrays). Returns the innovation and its variance (before the update)."""
    nx = x.shape[0]
    e, s = _innovation(P, x, h, r, yk, ph)
    for i in range(nx):
        gain[i] = ph[i] / s
        x[i] += gain[i] * e
    # a = (I − g hᵀ) P = P − g (P h)ᵀ   (P symmetric)
    for i in range(nx):
        for c in range(nx):
            a[i, c] = P[i, c] - gain[i] * ph[c]
    # P = a (I − g hᵀ)ᵀ + r g gᵀ = a − (a h) gᵀ + r g gᵀ
    for i in range(nx):
        acc = 0.0
        for m in range(nx):
            acc += a[i, m] * h[m]
        ah[i] = acc
    for i in range(nx):
        for c in range(nx):
            P[i, c] = a[i, c] - ah[i] * gain[c] + r * gain[i] * gain[c]
    return e, s


@njit(cache=True)
def _stop(k, x_pred, P_pred, x_filt, P_filt):
    for i in range(k, x_pred.shape[0]):
        x_pred[i] = np.nan
        P_pred[i] = np.nan
        x_filt[i] = np.nan
        P_filt[i] = np.nan


@njit(cache=True)
def _rts(x_pred, P_pred, x_filt, P_filt, jac, valid, x_s, P_s):
    last = valid - 1
    x_s[last] = x_filt[last]
    P_s[last] = P_filt[last]
    for k in range(last - 1, -1, -1):
        c = P_filt[k] @ jac[k].T @ np.linalg.inv(P_pred[k + 1])
        x_s[k] = x_filt[k] + c @ (x_s[k + 1] - x_pred[k + 1])
        P_s[k] = P_filt[k] + c @ (P_s[k + 1] - P_pred[k + 1]) @ c.T


def _check_shapes(
    nx: int, y: np.ndarray, H: np.ndarray, R: np.ndarray, mask: np.ndarray, P0, Q
) -> None:
    ny = y.shape[1]
    if H.shape != (ny, nx):
        raise ValueError(f"H must be ({ny}, {nx}), got {H.shape}")
    if R.shape != (ny,) or not np.all(R > 0):
        raise ValueError(f"R must hold {ny} positive sensor variances, got {R}")
    if mask.shape != y.shape:
        raise ValueError(f"mask must be {y.shape}, got {mask.shape}")
    for name, m in (("P0", P0), ("Q", Q)):
        if np.shape(m) != (nx, nx):
            raise ValueError(f"{name} must be ({nx}, {nx}), got {np.shape(m)}")
