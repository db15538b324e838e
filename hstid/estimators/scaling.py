"""Models on normalised signals: fit on (u − ū)/s_u and (y − ȳ)/s_y, use in SI.

SI signals of a transmission span twenty orders of magnitude (displacements ~1e-5 m³/rad,
pressures ~1e7 Pa); estimating on them directly makes the regressors ill-conditioned.
MATLAB users ``detrend`` before ``armax``; hstid does the same, records the offsets and
scales, and wraps the fitted model so that it takes and returns SI values.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ._base import Experiment, Model

__all__ = ["Normalisation", "ScaledModel"]


@dataclass(frozen=True)
class Normalisation:
    """Offsets and scales of inputs (n_inputs,) and output, from the estimation data."""

    u_mean: np.ndarray
    u_scale: np.ndarray
    y_mean: float
    y_scale: float

    @classmethod
    def of(cls, experiments: list[Experiment]) -> "Normalisation":
        """Means and standard deviations (1 where a signal is constant) of the experiments.

        Parameters
        ----------
        experiments : list of Experiment
            Experiments in SI.
        """
        u = np.vstack([e.u for e in experiments])
        y = np.concatenate([e.y for e in experiments])
        u_scale = u.std(axis=0)
        y_scale = float(y.std())
        return cls(
            u.mean(axis=0),
            np.where(u_scale > 0, u_scale, 1.0),
            float(y.mean()),
            y_scale if y_scale > 0 else 1.0,
        )

    def apply(self, experiments: list[Experiment]) -> list[Experiment]:
        """The experiments in normalised units.

        Parameters
        ----------
        experiments : list of Experiment
            Experiments in SI.
        """
        return [Experiment(self.u_in(e.u), self.y_in(e.y)) for e in experiments]

    def u_in(self, u: np.ndarray) -> np.ndarray:
        """Inputs in normalised units.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        """
        return (np.asarray(u, dtype=float) - self.u_mean) / self.u_scale

    def y_in(self, y: np.ndarray) -> np.ndarray:
        """Output in normalised units.

        Parameters
        ----------
        y : ndarray (n,)
            Output [SI].
        """
        return (np.asarray(y, dtype=float) - self.y_mean) / self.y_scale

    def y_out(self, y: np.ndarray) -> np.ndarray:
        """Output back in SI.

        Parameters
        ----------
        y : ndarray (n,)
            Output in normalised units [1].
        """
        return np.asarray(y) * self.y_scale + self.y_mean

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "u_mean": self.u_mean,
            "u_scale": self.u_scale,
            "y_mean": np.array(self.y_mean),
            "y_scale": np.array(self.y_scale),
        }


@dataclass(frozen=True)
class ScaledModel:
    """A model fitted on normalised data, used on SI data (implements the ``Model`` protocol)."""

    inner: Model
    norm: Normalisation

    @property
    def family(self) -> str:
        return self.inner.family

    @property
    def max_lag(self) -> int:
        return self.inner.max_lag

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """The inner model's free run (:meth:`Model.simulate`) on normalised signals, in SI.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y_init : ndarray (n,), optional
            Measured outputs [SI].
        """
        y0 = None if y_init is None else self.norm.y_in(y_init)
        return self.norm.y_out(self.inner.simulate(self.norm.u_in(u), y0))

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int = 1) -> np.ndarray:
        """The inner model's prediction (:meth:`Model.predict`) on normalised signals, in SI.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y : ndarray (n,)
            Measured output [SI].
        horizon : int
            Prediction horizon [samples].
        """
        return self.norm.y_out(self.inner.predict(self.norm.u_in(u), self.norm.y_in(y), horizon))

    def to_arrays(self) -> dict[str, np.ndarray]:
        arrays = {f"model/{k}": v for k, v in self.inner.to_arrays().items()}
        arrays.update({f"normalisation/{k}": v for k, v in self.norm.to_arrays().items()})
        return arrays

    def describe(self) -> dict[str, Any]:
        return {"normalised": True, **self.inner.describe()}
