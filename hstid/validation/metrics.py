"""Fit scores, MATLAB ``compare`` style.

``fit_percent`` is MATLAB's normalised root-mean-square fit (``goodnessOfFit(..., 'NRMSE')``
turned into percent, the number ``compare`` prints):

    fit = 100 · (1 − ‖y − ŷ‖ / ‖y − mean(y)‖)

100 is a perfect fit, 0 the constant mean predictor, and it is unbounded below.

:func:`compare` always states the prediction mode (free-run simulation or k-step) and the
initial-state policy, and scores only the samples after the model's ``max_lag`` — those before
are copied from the measurement (policy "measured") or are start-up transient (policy "zero"),
so including them would flatter or penalise the model for something it did not predict.
With ``initial="measured"`` the whole measured record is handed to the model: models with
input denominators (``F ≠ 1``: OE, BJ) estimate their initial state from an initial window
of it (MATLAB ``InitialCondition='estimate'``, see
:meth:`hstid.estimators.PolynomialModel.simulate`); the others read its first ``max_lag``
samples.

An unstable model's free run overflows. :func:`compare` says so instead of returning
``-inf``/``nan`` scores with overflow warnings: :attr:`CompareResult.stable` is False when
the model output is not finite or grows without bound (``|ŷ| > 1e6·(range(y) + 1)``
anywhere), the scores are ``nan``, and :meth:`CompareResult.to_dict` writes them as
``None`` so the JSON stays valid.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["fit_percent", "rmse", "compare", "CompareResult", "is_bounded"]

#: Model outputs beyond ``DIVERGENCE_FACTOR · (range(y) + 1)`` count as growing without bound.
DIVERGENCE_FACTOR = 1e6


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """MATLAB ``compare`` fit [%]: ``100·(1 − ‖y − ŷ‖₂ / ‖y − ȳ‖₂)``.

    Parameters
    ----------
    y : ndarray (n,)
        Measured output [SI].
    y_hat : ndarray (n,)
        Model output (simulated or predicted) [unit of y].

    Returns
    -------
    float
        Fit in percent; ``-inf`` if ``y`` is constant and ``ŷ ≠ y``, 100 if both are equal.
    """
    y, y_hat = _pair(y, y_hat)
    num = np.linalg.norm(y - y_hat)
    den = np.linalg.norm(y - y.mean())
    if den == 0.0:
        return 100.0 if num == 0.0 else -np.inf
    return float(100.0 * (1.0 - num / den))


def rmse(y: np.ndarray, y_hat: np.ndarray) -> float:
    """Root-mean-square error ``sqrt(mean((y − ŷ)²))`` [unit of y].

    Parameters
    ----------
    y : ndarray (n,)
        Measured output [SI].
    y_hat : ndarray (n,)
        Model output [unit of y].
    """
    y, y_hat = _pair(y, y_hat)
    return float(np.sqrt(np.mean((y - y_hat) ** 2)))


@dataclass(frozen=True)
class CompareResult:
    """What :func:`compare` measured.

    Attributes
    ----------
    y_hat : ndarray (n,)
        Model output over the whole record (the first ``start`` samples are not scored);
        may hold ``inf``/``nan`` when ``stable`` is False.
    fit_percent : float
        MATLAB fit [%] over samples ``start ..``; ``nan`` when ``stable`` is False.
    rmse : float
        RMS error over samples ``start ..`` [unit of y]; ``nan`` when ``stable`` is False.
    mode : str
        ``"simulation"`` or ``"<k>-step prediction"``.
    horizon : int or None
        k for prediction, None for simulation.
    initial : str
        Initial-state policy, ``"measured"`` or ``"zero"``.
    start : int
        First scored sample (the model's ``max_lag``).
    n_scored : int
        Number of scored samples.
    stable : bool
        False when the model output is not finite or grows without bound (an unstable
        model's free run; see :func:`is_bounded`). An output that stayed bounded over this
        record says nothing about poles: see ``PolynomialModel.is_stable`` for those.
    """

    y_hat: np.ndarray
    fit_percent: float
    rmse: float
    mode: str
    horizon: int | None
    initial: str
    start: int
    n_scored: int
    stable: bool = True

    def to_dict(self) -> dict[str, Any]:
        """The scores and how they were obtained (no arrays), JSON-able: ``fit_percent``
        and ``rmse`` are None when the output diverged (``stable`` False) or are not finite."""
        return {
            "fit_percent": _finite_or_none(self.fit_percent),
            "rmse": _finite_or_none(self.rmse),
            "stable": bool(self.stable),
            "mode": self.mode,
            "horizon": self.horizon,
            "initial": self.initial,
            "scored_from_sample": self.start,
            "n_scored": self.n_scored,
            "note": f"samples before {self.start} (the model's max_lag) are not scored",
        }


def compare(
    model,
    u: np.ndarray,
    y: np.ndarray,
    *,
    mode: Literal["simulation"] | int = "simulation",
    initial: Literal["measured", "zero"] = "measured",
) -> CompareResult:
    """Score a model on data, as MATLAB ``compare`` (fit %, with the mode stated).

    Parameters
    ----------
    model : hstid.estimators._base.Model
        Fitted model (``simulate``, ``predict``, ``max_lag``).
    u : ndarray (n, n_inputs) or (n,)
        Inputs [SI].
    y : ndarray (n,)
        Measured output [SI].
    mode : "simulation" or int >= 1
        Free-run simulation, or k-step-ahead prediction with horizon ``mode``.
    initial : {"measured", "zero"}
        Initial-state policy: from the measurement, or a zero initial state (simulation
        only; k-step prediction always uses measured outputs). "measured" hands ``y`` to
        ``model.simulate``: the first ``max_lag`` outputs seed ARX/ARMAX exactly; models with
        ``F ≠ 1`` estimate their initial state by least squares over an initial window.

    Returns
    -------
    CompareResult
        ``stable`` False, ``fit_percent`` and ``rmse`` ``nan`` if the model output is not
        finite or grows without bound (no overflow warning escapes).
    """
    u = np.asarray(u, dtype=np.float64)
    if u.ndim == 1:
        u = u[:, None]
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if u.shape[0] != y.shape[0]:
        raise ValueError(f"u has {u.shape[0]} samples but y has {y.shape[0]}")
    if initial not in ("measured", "zero"):
        raise ValueError(f"initial must be 'measured' or 'zero', got {initial!r}")
    m = int(model.max_lag)
    if y.shape[0] <= m:
        raise ValueError(f"{y.shape[0]} samples, the model needs more than max_lag={m}")
    if mode == "simulation":
        horizon, label = None, "simulation"
    else:
        if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or mode < 1:
            raise ValueError(f"mode must be 'simulation' or an integer horizon >= 1, got {mode!r}")
        if initial != "measured":
            raise ValueError(
                "k-step prediction uses measured past outputs: initial must be 'measured'"
            )
        horizon, label = int(mode), f"{int(mode)}-step prediction"
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        if horizon is None:
            y_hat = model.simulate(u, y if initial == "measured" else None)
        else:
            y_hat = model.predict(u, y, horizon=horizon)
        y_hat = np.asarray(y_hat, dtype=np.float64).reshape(-1)
        if y_hat.shape != y.shape:
            raise ValueError(f"the model returned {y_hat.shape[0]} samples for {y.shape[0]}")
        stable = is_bounded(y_hat, y)
    return CompareResult(
        y_hat=y_hat,
        fit_percent=fit_percent(y[m:], y_hat[m:]) if stable else float("nan"),
        rmse=rmse(y[m:], y_hat[m:]) if stable else float("nan"),
        mode=label,
        horizon=horizon,
        initial=initial,
        start=m,
        n_scored=y.shape[0] - m,
        stable=stable,
    )


def is_bounded(y_hat: np.ndarray, y: np.ndarray) -> bool:
    """True if the model output ``y_hat`` is finite and ``|ŷ| <= DIVERGENCE_FACTOR·(range(y) + 1)``
    everywhere — the test :func:`compare` uses for a diverging (unstable) simulation.

    Parameters
    ----------
    y_hat : ndarray (n,)
        Model output [SI].
    y : ndarray (n,)
        Measured output [unit of y_hat] (its range ``max − min`` sets the scale).
    """
    y_hat = np.asarray(y_hat, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    if not np.all(np.isfinite(y_hat)):
        return False
    if y_hat.size == 0:
        return True
    span = float(np.ptp(y)) if y.size and np.all(np.isfinite(y)) else 0.0
    return bool(np.max(np.abs(y_hat)) <= DIVERGENCE_FACTOR * (span + 1.0))


def _finite_or_none(x: float) -> float | None:
    x = float(x)
    return x if np.isfinite(x) else None


def _pair(y, y_hat):
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    y_hat = np.asarray(y_hat, dtype=np.float64).reshape(-1)
    if y.shape != y_hat.shape:
        raise ValueError(f"y has {y.shape[0]} samples but y_hat has {y_hat.shape[0]}")
    if y.shape[0] == 0:
        raise ValueError("no samples to score")
    return y, y_hat
