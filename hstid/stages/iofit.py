"""``io-fit``: the same estimators and scores on any measured input-output data.

Not a transmission stage: a valve bench test, a benchmark data set. Estimate on one record,
free-run simulate the other from its inputs, and report the simulation RMS error and fit %.
The neural network stops early on the last 20 % of the estimation record; the test record
is used for scoring only.
The first ``max_lag`` outputs of the test record initialise the simulation (the "measured"
initial-state policy) unless ``initial="zero"``; the scores cover the samples after them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..config import ArmaxOrders, ArxOrders, NarxOrders, NeuralOrders, OeOrders
from ..estimators._base import Experiment
from ..estimators.scaling import Normalisation, ScaledModel
from ..validation.metrics import compare
from ..estimators.families import FAMILIES, estimate_family
from .fit import split_for_early_stopping

__all__ = ["IoOrders", "IoFitReport", "io_fit"]


@dataclass(frozen=True)
class IoOrders:
    """Orders of every family for io-fit (MATLAB names; the network's ny/nu are na/nb)."""

    na: int = 2
    nb: int = 2
    nk: int = 1
    nc: int = 2
    nf: int = 2
    degree: int = 2
    max_terms: int = 10
    hidden: tuple[int, ...] = (16,)
    epochs: int = 300
    seed: int = 0
    focus: str = "prediction"
    narx_focus: str = "simulation"
    narx_selection: str = "frols"

    def of(self, family: str) -> Any:
        """The orders object the family's estimator takes."""
        return {
            "arx": lambda: ArxOrders(self.na, self.nb, self.nk),
            "armax": lambda: ArmaxOrders(self.na, self.nb, self.nc, self.nk, self.focus),
            "oe": lambda: OeOrders(self.nb, self.nf, self.nk),
            "narx": lambda: NarxOrders(
                self.na,
                self.nb,
                self.nk,
                self.degree,
                self.max_terms,
                self.narx_focus,
                self.narx_selection,
            ),
            "nn": lambda: NeuralOrders(
                self.na, self.nb, self.nk, list(self.hidden), self.epochs, self.seed
            ),
        }[family]()


@dataclass
class IoFitReport:
    """Per family: the test record's simulation RMS error and fit %, and the fitted model."""

    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    models: dict[str, ScaledModel] = field(default_factory=dict, repr=False)
    simulations: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {k: dict(v) for k, v in self.scores.items()}

    def to_pandas(self):
        """Scores as a DataFrame, one row per family."""
        import pandas as pd  # pandas takes ~0.5 s to import; only this method needs it

        return pd.DataFrame(self.scores).T


def io_fit(
    estimate: Experiment,
    test: Experiment,
    families: Sequence[str],
    orders: IoOrders = IoOrders(),
    *,
    input_names: Sequence[str] = (),
    output_name: str = "y",
    initial: str = "measured",
) -> IoFitReport:
    """Fit each family on ``estimate`` and score its free-run simulation on ``test``.

    Parameters
    ----------
    estimate, test : Experiment
        ``(u (n, n_inputs), y (n,))`` records, same inputs.
    families : sequence of {"arx", "armax", "oe", "narx", "nn"}
    orders : IoOrders
    input_names, output_name : names used for NARX terms.
    initial : {"measured", "zero"}
        Initial-state policy of the test simulation.
    """
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown model family '{unknown[0]}' (known: {', '.join(FAMILIES)})")
    names = list(input_names) or [f"u{k + 1}" for k in range(estimate.u.shape[1])]
    norm = Normalisation.of([estimate])
    report = IoFitReport()
    for family in families:
        t0 = time.perf_counter()
        data, held_out = (
            split_for_early_stopping(norm.apply([estimate]))
            if family == "nn"
            else (norm.apply([estimate]), None)
        )
        result = estimate_family(
            family, data, orders.of(family), names, output_name, validation=held_out
        )
        model = ScaledModel(result.model, norm)
        c = compare(model, test.u, test.y, mode="simulation", initial=initial)
        report.models[family] = model
        report.simulations[family] = c.y_hat
        stable = bool(c.stable)
        report.scores[family] = {
            "sim_rms": float(c.rmse) if stable else None,
            "fit_percent": float(c.fit_percent) if stable else None,
            "stable": stable,
            "initial": initial,
            "samples_scored": int(c.n_scored),
            "orders": result.orders,
            "seconds": round(time.perf_counter() - t0, 3),
        }
    return report
