"""What every estimator shares: the data they take, the model protocol, one result type.

Data convention (written down once)
-----------------------------------
An estimator takes one or several *experiments* (runs) of a multi-input single-output
system. Each experiment is a pair ``(u, y)`` with ``u`` an ndarray of shape
(n_samples, n_inputs) and ``y`` of shape (n_samples,), time on axis 0, uniformly sampled
with the same interval in every experiment. Regressors never straddle two experiments:
each experiment contributes only the rows whose lags lie inside it.

Orders follow MATLAB's System Identification Toolbox: ``na`` (output lags), ``nb`` (number
of coefficients per input), ``nk`` (input delay in samples per input), ``nc`` (noise MA
order), ``nf`` (OE denominator order).

Prediction modes are always explicit (MATLAB ``compare``): free-run *simulation* (the model
sees only the inputs; the first ``max_lag`` outputs are taken from the measurement — the
"initial-state policy" ``"measured"`` — or set to zero, ``"zero"``), or *k-step prediction*
(measured outputs up to ``k`` samples back).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple, Protocol, runtime_checkable

import numpy as np

__all__ = [
    "Experiment",
    "as_experiments",
    "Model",
    "EstimationResult",
    "InitialState",
    "information_criteria",
]

InitialState = Literal["measured", "zero"]


class Experiment(NamedTuple):
    """One run: inputs ``u`` (n, n_inputs) and output ``y`` (n,)."""

    u: np.ndarray
    y: np.ndarray


def as_experiments(data: Experiment | tuple | Sequence[Experiment | tuple]) -> list[Experiment]:
    """Normalise one ``(u, y)`` pair or a sequence of pairs to a list of 2-D/1-D float
    experiments.

    Parameters
    ----------
    data : Experiment, (u, y) or sequence of them
        Experiments, ``u`` (n, n_inputs) and ``y`` (n,) in SI.
    """
    if isinstance(data, tuple) and len(data) == 2 and isinstance(data[0], np.ndarray):
        data = [data]
    out = []
    for u, y in data:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[:, None]
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if u.shape[0] != y.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples but y has {y.shape[0]}")
        out.append(Experiment(u, y))
    if not out:
        raise ValueError("no experiment given")
    if len({e.u.shape[1] for e in out}) != 1:
        raise ValueError("all experiments must have the same number of inputs")
    return out


@runtime_checkable
class Model(Protocol):
    """A fitted input-output model. Every family (ARX, ARMAX, OE, NARX, neural NARX) implements it."""

    #: "arx", "armax", "oe", "narx" or "nn"
    family: str

    @property
    def max_lag(self) -> int:
        """Number of initial samples a simulation or prediction needs before it starts."""

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Free-run simulation from inputs ``u`` (n, n_inputs).

        ``y_init`` gives the measured outputs (the "measured" policy): models whose state is
        fixed by past outputs (ARX, ARMAX, NARX, the network) take its first ``max_lag``
        samples as they are; models with hidden states (OE, F ≠ 1) estimate their initial
        state by least squares over an initial window of it, so pass the whole measured
        record. ``None`` starts from zero (the "zero" policy).

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y_init : ndarray (n,), optional
            Measured outputs [SI].
        """

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction of ``y`` (n,), using measured outputs up to
        ``horizon`` samples back; the first ``max_lag`` samples are the measurement.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y : ndarray (n,)
            Measured outputs [SI].
        horizon : int
            Prediction horizon [samples].
        """

    def to_arrays(self) -> dict[str, np.ndarray]:
        """Every number of the model as named arrays (for an artifact; never a pickle)."""

    def describe(self) -> dict[str, Any]:
        """JSON-able structure (orders, term names, layer sizes) to rebuild it with ``to_arrays``."""


@dataclass(frozen=True)
class EstimationResult:
    """What every estimator returns.

    Attributes
    ----------
    model : Model
        The fitted model (simulate / predict / to_arrays).
    family : str
        "arx", "armax", "oe", "narx", "nn".
    orders : dict
        e.g. ``{"na": 2, "nb": [2, 2], "nk": [1, 1], "nc": 2}``; for NARX the degree and lags,
        for the network the layer sizes.
    params : ndarray (n_params,)
        Flat parameter vector.
    param_names : tuple of str
        One name per parameter, e.g. ``"a1"``, ``"b1_2"`` (input 1, coefficient 2), ``"c1"``;
        NARX term names read like ``"dp(k-1)*Dp(k-1)"``.
    covariance : ndarray (n_params, n_params) or None
        Parameter covariance (None where not defined, e.g. the network).
    noise_variance : float
        Variance of the one-step prediction error (or of the simulation error for OE and
        simulation-focused fits) on the estimation data.
    n_samples : int
        Number of samples that entered the criterion.
    criteria : dict
        ``{"aic": ..., "bic": ..., "fpe": ..., "loss": ...}`` on the estimation data.
    info : dict
        Method details: iterations, convergence, focus ("prediction" or "simulation"), time.
    """

    model: Model
    family: str
    orders: dict[str, Any]
    params: np.ndarray
    param_names: tuple[str, ...]
    covariance: np.ndarray | None
    noise_variance: float
    n_samples: int
    criteria: dict[str, float] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def std_errors(self) -> np.ndarray | None:
        """Standard errors of ``params`` (sqrt of the covariance diagonal)."""
        if self.covariance is None:
            return None
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    def to_pandas(self):
        """Parameters with standard errors as a DataFrame indexed by name."""
        import pandas as pd  # pandas takes ~0.5 s to import; only this method needs it

        se = self.std_errors
        return pd.DataFrame(
            {
                "value": self.params,
                "std_error": se if se is not None else np.full(len(self.params), np.nan),
            },
            index=pd.Index(self.param_names, name="parameter"),
        )


def information_criteria(loss: float, n_samples: int, n_params: int) -> dict[str, float]:
    """AIC, BIC and FPE from the mean squared residual ``loss`` (MATLAB ``aic``/``fpe`` forms).

    AIC = N·ln(loss) + 2·d, BIC = N·ln(loss) + d·ln(N), FPE = loss·(1 + d/N)/(1 − d/N).

    Parameters
    ----------
    loss : float
        Mean squared residual [unit of the output squared].
    n_samples : int
        Number N of residuals.
    n_params : int
        Number d of estimated parameters.
    """
    n, d = float(n_samples), float(n_params)
    loss = max(float(loss), np.finfo(float).tiny)
    fpe = loss * (1 + d / n) / (1 - d / n) if d < n else np.inf
    return {
        "loss": loss,
        "aic": n * np.log(loss) + 2 * d,
        "bic": n * np.log(loss) + d * np.log(n),
        "fpe": fpe,
    }
