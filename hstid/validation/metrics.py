"""Fit scores, MATLAB ``compare`` style.

``fit_percent`` is MATLAB's normalised root-mean-square fit (``goodnessOfFit(..., 'NRMSE')``
turned into percent, the number ``compare`` prints):

    fit = 100 · (1 − ‖y − ŷ‖ / ‖y − mean(y)‖)

100 is a perfect fit, 0 the constant mean predictor, and it is unbounded below.

:func:`compare` always states the prediction mode (free-run simulation or k-step) and the
initial-state policy, and scores only the samples after the model's ``max_lag`` — those before
are copied from the measurement (policy "measured") or are start-up transient (policy "zero"),
so including them would flatter or penalise the model for something it did not predict.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

__all__ = ["fit_percent", "rmse", "compare", "CompareResult"]


def fit_percent(y: np.ndarray, y_hat: np.ndarray) -> float:
    """MATLAB ``compare`` fit [%]: ``100·(1 − ‖y − ŷ‖₂ / ‖y − ȳ‖₂)``.

    Parameters
    ----------
    y : ndarray (n,)
        Measured output.
    y_hat : ndarray (n,)
        Model output (simulated or predicted), same unit as ``y``.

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
    """Root-mean-square error ``sqrt(mean((y − ŷ)²))`` [unit of y]."""
    y, y_hat = _pair(y, y_hat)
    return float(np.sqrt(np.mean((y - y_hat) ** 2)))


@dataclass(frozen=True)
class CompareResult:
    """What :func:`compare` measured.

    Attributes
    ----------
    y_hat : ndarray (n,)
        Model output over the whole record (the first ``start`` samples are not scored).
    fit_percent : float
        MATLAB fit [%] over samples ``start ..``.
    rmse : float
        RMS error over samples ``start ..`` [unit of y].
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
    """

    y_hat: np.ndarray
    fit_percent: float
    rmse: float
    mode: str
    horizon: int | None
    initial: str
    start: int
    n_scored: int

    def to_dict(self) -> dict[str, Any]:
        """The scores and how they were obtained (no arrays), JSON-able."""
        return {
            "fit_percent": self.fit_percent,
            "rmse": self.rmse,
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
        Inputs.
    y : ndarray (n,)
        Measured output.
    mode : "simulation" or int >= 1
        Free-run simulation, or k-step-ahead prediction with horizon ``mode``.
    initial : {"measured", "zero"}
        Initial-state policy: the first ``max_lag`` outputs from the measurement, or a zero
        initial state (simulation only; k-step prediction always uses measured outputs).

    Returns
    -------
    CompareResult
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
        y_hat = model.simulate(u, y[:m] if initial == "measured" else None)
        horizon, label = None, "simulation"
    else:
        if isinstance(mode, bool) or not isinstance(mode, (int, np.integer)) or mode < 1:
            raise ValueError(f"mode must be 'simulation' or an integer horizon >= 1, got {mode!r}")
        if initial != "measured":
            raise ValueError("k-step prediction uses measured past outputs: initial must be 'measured'")
        horizon, label = int(mode), f"{int(mode)}-step prediction"
        y_hat = model.predict(u, y, horizon=horizon)
    y_hat = np.asarray(y_hat, dtype=np.float64).reshape(-1)
    return CompareResult(
        y_hat=y_hat,
        fit_percent=fit_percent(y[m:], y_hat[m:]),
        rmse=rmse(y[m:], y_hat[m:]),
        mode=label,
        horizon=horizon,
        initial=initial,
        start=m,
        n_scored=y.shape[0] - m,
    )


def _pair(y, y_hat):
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    y_hat = np.asarray(y_hat, dtype=np.float64).reshape(-1)
    if y.shape != y_hat.shape:
        raise ValueError(f"y has {y.shape[0]} samples but y_hat has {y_hat.shape[0]}")
    if y.shape[0] == 0:
        raise ValueError("no samples to score")
    return y, y_hat
