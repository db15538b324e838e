"""k-step prediction of the complete model from the observer's state, and its scores.

Scored like MATLAB's ``predict(sys, data, k)`` / ``compare(sys, data, k)``: the prediction of
sample ``t`` uses the readings up to ``t − k`` and the known inputs up to ``t``. For the
stochastic complete model (:mod:`hstid.complete.observer`, thesis §3.7) that is the observer's
filtered state ``x̂_{t−k|t−k}`` (it has seen the readings of sample ``t − k``) run forward ``k``
samples through the transition :func:`~hstid.complete.observer.observer_transition`: the HST
(eqs 3.13–3.15) driven by the known inputs Dp_cmd, Dm, p_return, with TL and Td following their
predicted mean, the Gauss–Markov mean reversion ``T̄ + aᵏ (T − T̄)``, and no noise. With
``k = 1`` this is the filter's own one-step prediction ``x̂_{t|t−1}``; the forward runs from
every instant are one compiled loop (:func:`forward_predictions`).

Two baselines are scored on the same samples:

- **persistence**, ``p̂(t) = p(t − k)`` (:func:`persistence`);
- **black box** (:class:`BlackBoxPredictor`): the best linear k-step predictor of p in the
  ARX family of ``hstid fit`` from what is known at ``t − k``, estimated on the training runs
  with the project's least-squares ARX (:func:`hstid.estimators.arx.arx`) on normalised signals
  (:class:`hstid.estimators.scaling.ScaledModel`), one model per horizon (a *direct* k-step
  predictor, which minimises the k-step error itself):
  ``p̂(t) = Σ_{i<L} [b_i p(t−k−i) + c_i ωp(t−k−i) + d_i ωm(t−k−i) + e_i Dp(t−i) + f_i Dm(t−i)]``
  plus the means. Why not the ARX's own k-step predictor (:meth:`PolynomialModel.predict
  <hstid.estimators.polynomial.PolynomialModel.predict>`) with the speeds as inputs: it reads
  the inputs up to ``t``, and the speeds between ``t − k`` and ``t`` are outputs nobody knows at
  ``t − k``. The speeds are the last 10 Hz reading that had arrived (:func:`held_readings`),
  not the filter stage's speeds, whose lines through the readings reach up to one reading
  ahead. The lag window ``L`` is chosen per horizon by BIC on the training runs
  (:data:`BLACKBOX_LAGS`). Persistence is inside this family, so on the training runs the black
  box is never worse than persistence. Neither baseline is given fewer sensors than the
  observer: both read the measured p, also when the observer does not (``--measure n_p,n_m``).

The pressure reading of every predictor (and the reference) is the filter stage's p, a
zero-phase filter at 25 Hz whose look-ahead is below one 100 Hz sample.

Scores (:func:`score_horizon`): fit % (MATLAB ``compare``) and RMSE of p for the three, fit %
and RMSE of ωp and ωm for the model, and the RMSE of each predicted p at the instants where the
measured p exceeds its 99th percentile (the pressure peaks §7.2 is about).

Pure numerics: arrays in, arrays out; no files.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..data import Run
from ..estimators._base import Experiment
from ..estimators.arx import arx
from ..estimators.scaling import Normalisation, ScaledModel
from ..units import PA_PER_BAR, RAD_S_PER_RPM
from ..validation.metrics import fit_percent
from .observer import ObserverInputs, ObserverModel, ObserverReadings, observer_transition

__all__ = [
    "BLACKBOX_LAGS",
    "PEAK_PERCENTILE",
    "BlackBoxPredictor",
    "blackbox_signals",
    "fit_blackbox",
    "forward_predictions",
    "held_readings",
    "horizon_steps",
    "observer_predictions",
    "persistence",
    "run_blackbox_signals",
    "score_horizon",
]

#: Lag windows ``L`` [samples] the black-box predictor chooses from (BIC on the training runs).
BLACKBOX_LAGS = (2, 5, 10, 20)
#: Percentile of the measured p above which a sample is a pressure peak.
PEAK_PERCENTILE = 99.0


def horizon_steps(horizons: Sequence[float], dt: float) -> np.ndarray:
    """Each horizon in samples of ``dt``.

    Parameters
    ----------
    horizons : sequence of float
        Prediction horizons [s].
    dt : float
        Sample interval [s].

    Raises
    ------
    ValueError
        A horizon that is not a positive whole number of samples (to 1e-6 of a sample).
    """
    out = []
    for h in horizons:
        k = round(float(h) / dt)
        if k < 1 or abs(float(h) / dt - k) > 1e-6:
            raise ValueError(f"{h:g} s is not a positive whole number of samples of {dt:g} s")
        out.append(k)
    return np.array(out, dtype=np.int64)


def forward_predictions(transition, args: tuple, x_start, steps: Sequence[int]) -> np.ndarray:
    """The transition run forward from every sample: ``out[i, t] = F^{k_i}(x_start[t − k_i])``.

    Parameters
    ----------
    transition : numba dispatcher
        ``F(x, k, args) -> ndarray (nx,)``, the state at sample ``k + 1`` from the state at ``k``
        (as :func:`hstid.estimators.kalman.kalman_filter` takes it).
    args : tuple
        Passed to ``transition`` unchanged (the known inputs over the whole run).
    x_start : ndarray (n, nx)
        State [SI] at each sample the predictions start from (the filtered state); a row that is
        not finite starts no prediction.
    steps : sequence of int
        Horizons ``k_i`` [samples], each at least 1.

    Returns
    -------
    ndarray (len(steps), n, nx)
        NaN where ``t < k_i``, where the start is not finite, or from a step whose state left
        the finite range (:func:`~hstid.complete.observer.observer_transition` gives NaN
        outside the physical envelope).
    """
    x_start = np.ascontiguousarray(x_start, dtype=float)
    steps = np.asarray(steps, dtype=np.int64)
    if steps.size and steps.min() < 1:
        raise ValueError(f"horizons must be at least one sample, got {steps.tolist()}")
    out = np.full((steps.size, *x_start.shape), np.nan)
    if steps.size:
        order = np.argsort(steps, kind="stable")
        _forward(transition, args, x_start, np.ascontiguousarray(steps[order]), order, out)
    return out


def observer_predictions(
    model: ObserverModel, inputs: ObserverInputs, x_filt: np.ndarray, steps: Sequence[int]
) -> np.ndarray:
    """The observer's model run ``k_i`` samples forward from every filtered state (states
    :data:`~hstid.complete.observer.STATES`, SI): :func:`forward_predictions` of
    :func:`~hstid.complete.observer.observer_transition` with ``model``'s arguments for
    ``inputs``.

    Parameters
    ----------
    model : ObserverModel
    inputs : ObserverInputs
    x_filt : ndarray (n, 5)
        Filtered states (ωp [rad/s], ωm [rad/s], p [Pa], TL [N·m], Td [N·m]).
    steps : sequence of int
        Horizons [samples], each at least 1.
    """
    with np.errstate(all="ignore"):
        return forward_predictions(
            observer_transition, model.transition_args(inputs), x_filt, steps
        )


def persistence(y: np.ndarray, k: int) -> np.ndarray:
    """``ŷ(t) = y(t − k)``, NaN for ``t < k`` (everywhere when the signal is not longer than
    ``k``).

    Parameters
    ----------
    y : ndarray (n,) or (n, m)
        Signal [SI].
    k : int
        Horizon [samples].
    """
    y = np.asarray(y, dtype=float)
    out = np.full(y.shape, np.nan)
    if k < y.shape[0]:
        out[k:] = y[: y.shape[0] - k]
    return out


def held_readings(y: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Each column's last reading at or before every sample (a causal zero-order hold of the
    readings ``y[mask]``); NaN before a column's first reading.

    Parameters
    ----------
    y : ndarray (n,) or (n, m)
        Readings [SI] (ignored where ``mask`` is False).
    mask : ndarray of bool, the shape of ``y``
        True where a new reading arrived.
    """
    y = np.asarray(y, dtype=float)
    mask = np.asarray(mask, dtype=bool)
    flat = y.ndim == 1
    y2, m2 = (y[:, None], mask[:, None]) if flat else (y, mask)
    n = y2.shape[0]
    idx = np.where(m2, np.arange(n)[:, None], -1)
    last = np.maximum.accumulate(idx, axis=0)
    out = np.where(last >= 0, np.take_along_axis(y2, np.maximum(last, 0), axis=0), np.nan)
    return out[:, 0] if flat else out


def blackbox_signals(
    p: np.ndarray, omega: np.ndarray, d_p: np.ndarray, d_m: np.ndarray
) -> np.ndarray:
    """The black box's signals, one column each: p [Pa], the held ωp and ωm readings [rad/s]
    (:func:`held_readings`), Dp and Dm [m³/rad].

    Parameters
    ----------
    p : ndarray (n,)
        Pressure [Pa].
    omega : ndarray (n, 2)
        Held ωp and ωm readings [rad/s] (NaN before the first).
    d_p, d_m : ndarray (n,)
        Pump and motor displacements [m³/rad].
    """
    omega = np.asarray(omega, dtype=float)
    return np.column_stack([p, omega[:, 0], omega[:, 1], d_p, d_m]).astype(float)


def run_blackbox_signals(run: Run, readings: ObserverReadings) -> np.ndarray:
    """The black box's signals of one torque-stage run (:func:`blackbox_signals`): the
    pressure reading, the speed readings held from their arrival (:func:`held_readings`), Dp
    and Dm.

    Parameters
    ----------
    run : Run
        Torque-stage run (SI).
    readings : ObserverReadings
        The observer's readings of the run (:func:`~hstid.complete.runs.observer_readings`).
    """
    held = held_readings(readings.y[:, 1:], readings.mask[:, 1:])
    s = run.signals
    return blackbox_signals(readings.y[:, 0], held, s["D_p"], s["D_m"])


@dataclass(frozen=True)
class BlackBoxPredictor:
    """A direct k-step ARX predictor of p (see the module docstring).

    Attributes
    ----------
    k : int
        Horizon [samples]: p, ωp and ωm enter from lag ``k`` on, Dp and Dm from lag 0.
    lags : int
        Coefficients per signal ``L``.
    model : ScaledModel
        The ARX (``na = 0``) on normalised signals; inputs :func:`blackbox_signals`.
    bic : float
        BIC of the estimate on the training runs (normalised units).
    """

    k: int
    lags: int
    model: ScaledModel
    bic: float

    @property
    def max_lag(self) -> int:
        """First sample the predictor can predict."""
        return self.model.max_lag

    def predict(self, signals: np.ndarray) -> np.ndarray:
        """p̂(t) [Pa] from :func:`blackbox_signals` of one run; NaN before :attr:`max_lag` and
        where a signal it reads is not finite.

        Parameters
        ----------
        signals : ndarray (n, 5)
            :func:`blackbox_signals` of the run [SI].
        """
        signals = np.asarray(signals, dtype=float)
        ok = np.all(np.isfinite(signals), axis=1)
        out = self.model.simulate(np.where(ok[:, None], signals, self.model.norm.u_mean))
        bad = ~ok
        for j, (nb, nk) in enumerate(zip(self.model.inner.orders["nb"], self.model.inner.nk)):
            for lag in range(nk, nk + nb):
                bad[lag:] |= ~ok[: ok.size - lag]
        out[bad] = np.nan
        out[: self.max_lag] = np.nan
        return out

    def describe(self) -> dict:
        """JSON-ready: the structure and the choice."""
        return {
            "family": "arx",
            "predictor": "direct k-step (one least-squares fit per horizon)",
            "signals": ["p", "n_p (held reading)", "n_m (held reading)", "D_p", "D_m"],
            "k": self.k,
            "lags": self.lags,
            "nk": list(self.model.inner.nk),
            "n_params": int(sum(self.model.inner.orders["nb"])),
            "bic": self.bic,
        }


def fit_blackbox(
    train: Sequence[np.ndarray], k: int, lags: Sequence[int] = BLACKBOX_LAGS
) -> BlackBoxPredictor:
    """The direct k-step ARX predictor of p with the lag window of least BIC on ``train``.

    Parameters
    ----------
    train : sequence of ndarray (n_e, 5)
        :func:`blackbox_signals` of each training run; rows with a signal not finite (before
        the first speed reading) are dropped from the run's start.
    k : int
        Horizon [samples], at least 1.
    lags : sequence of int
        Candidate lag windows ``L``.
    """
    exps = []
    for s in train:
        s = np.asarray(s, dtype=float)
        ok = np.all(np.isfinite(s), axis=1)
        first = int(np.argmax(ok)) if ok.any() else s.shape[0]
        s = s[first:]
        if not np.all(np.isfinite(s)):
            raise ValueError("a training run's black-box signals are not finite after its start")
        exps.append(Experiment(s, s[:, 0]))
    norm = Normalisation.of(exps)
    scaled = norm.apply(exps)
    best = None
    for lag in lags:
        nb, nk = [lag] * 5, [k, k, k, 0, 0]
        try:
            res = arx(scaled, 0, nb, nk)
        except ValueError:
            continue  # too few samples for this window
        bic = float(res.criteria["bic"])
        if best is None or bic < best.bic:
            best = BlackBoxPredictor(int(k), int(lag), ScaledModel(res.model, norm), bic)
    if best is None:
        n = sum(e.y.size for e in exps)
        raise ValueError(
            f"the training runs are too short ({n} samples) for a {k}-step black-box predictor"
        )
    return best


def score_horizon(
    p: np.ndarray,
    p_model: np.ndarray,
    p_persistence: np.ndarray,
    p_blackbox: np.ndarray | None,
    omega: np.ndarray,
    omega_model: np.ndarray,
) -> dict:
    """Scores of one horizon on one run, every predictor on the same samples: those where the
    measured p and all three predicted p are finite.

    Parameters
    ----------
    p, p_model, p_persistence, p_blackbox : ndarray (n,)
        Measured and predicted pressure [Pa]; ``p_blackbox`` None where there is no black box
        at this horizon (its scores None, the others' samples those of the other two).
    omega, omega_model : ndarray (n, 2)
        Measured and predicted ωp, ωm [rad/s] (scored where both are finite).

    Returns
    -------
    dict
        ``p``, ``persistence``, ``blackbox`` (fit %), ``p_rmse_bar``, ``persistence_rmse_bar``,
        ``blackbox_rmse_bar``, ``peak_rmse_bar`` (the model's p at the peaks) with
        ``peak_rmse_bar_persistence`` and ``peak_rmse_bar_blackbox``, ``peak_threshold_bar``,
        ``n_peaks``, ``omega_p``, ``omega_m`` (fit %) with ``omega_p_rmse_rpm``,
        ``omega_m_rmse_rpm``, ``n_samples``, ``model_valid_fraction`` (share of the samples
        the baselines predict where the model's p is finite). None where nothing is scored.
    """
    p = np.asarray(p, dtype=float)
    base = np.isfinite(p) & np.isfinite(p_persistence)
    if p_blackbox is not None:
        base &= np.isfinite(p_blackbox)
    ok = base & np.isfinite(p_model)
    out: dict = {
        "n_samples": int(ok.sum()),
        "model_valid_fraction": round(float(ok.sum() / base.sum()), 4) if base.any() else None,
    }
    named = {"p": p_model, "persistence": p_persistence, "blackbox": p_blackbox}
    rmse_key = {"p": "p_rmse_bar", "persistence": "persistence_rmse_bar"}
    peak_key = {"p": "peak_rmse_bar", "persistence": "peak_rmse_bar_persistence"}
    threshold = np.percentile(p[np.isfinite(p)], PEAK_PERCENTILE) if ok.any() else np.nan
    peaks = ok & (p > threshold)
    for name, y_hat in named.items():
        keys = (
            name,
            rmse_key.get(name, f"{name}_rmse_bar"),
            peak_key.get(name, f"peak_rmse_bar_{name}"),
        )
        if y_hat is None:
            out.update(dict.fromkeys(keys))
            continue
        out[keys[0]] = _round(fit_percent(p[ok], y_hat[ok]), 3) if ok.any() else None
        out[keys[1]] = _rmse(p, y_hat, ok, PA_PER_BAR)
        out[keys[2]] = _rmse(p, y_hat, peaks, PA_PER_BAR)
    out["peak_threshold_bar"] = _round(threshold / PA_PER_BAR, 4) if ok.any() else None
    out["n_peaks"] = int(peaks.sum())
    omega, omega_model = np.asarray(omega, dtype=float), np.asarray(omega_model, dtype=float)
    for j, name in enumerate(("omega_p", "omega_m")):
        good = np.isfinite(omega[:, j]) & np.isfinite(omega_model[:, j]) & ok
        y, y_hat = omega[:, j], omega_model[:, j]
        out[name] = _round(fit_percent(y[good], y_hat[good]), 3) if good.any() else None
        out[f"{name}_rmse_rpm"] = _rmse(y, y_hat, good, RAD_S_PER_RPM)
    return out


# --------------------------------------------------------------------------- helpers


# Not cached, as the filter loop of hstid.estimators.kalman: the transition is an argument.
@njit(cache=False)
def _forward(transition, args, x_start, steps, order, out):
    """``out[order[j], t + steps[j]] = F^{steps[j]}(x_start[t])`` for ``steps`` ascending."""
    n = x_start.shape[0]
    n_h = steps.shape[0]
    h_max = steps[n_h - 1]
    for t in range(n):
        x = x_start[t].copy()
        if not np.all(np.isfinite(x)):
            continue
        j = 0
        for s in range(1, h_max + 1):
            if t + s >= n:
                break
            x = transition(x, t + s - 1, args)
            if not np.all(np.isfinite(x)):
                break
            while j < n_h and steps[j] == s:
                out[order[j], t + s] = x
                j += 1


def _rmse(y: np.ndarray, y_hat: np.ndarray, where: np.ndarray, per_unit: float):
    if not where.any():
        return None
    return _round(float(np.sqrt(np.mean((y[where] - y_hat[where]) ** 2))) / per_unit, 4)


def _round(v: float, digits: int):
    return round(float(v), digits) if np.isfinite(v) else None
