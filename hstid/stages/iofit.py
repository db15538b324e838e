"""``io-fit``: the same estimators and scores on any measured input-output data.

Not a transmission stage: a valve bench test, a benchmark data set. Estimate on one record,
free-run simulate the other from its inputs, and report the simulation RMS error and fit %.
Every structure key the user leaves open (orders, delay, NARX degree, output nonlinearity and
term count, the network's lags and width) is chosen on the estimation record alone by
held-out free-run simulation error (:mod:`hstid.estimators.structure`); ARMAX, OE and the
network take the ARX search's delay. The neural network stops early on the last 20 % of the
data it is fitted on; the test record is used for scoring only.
The first ``max_lag`` outputs of the test record initialise the simulation (the "measured"
initial-state policy) unless ``initial="zero"``; the scores cover the samples after them.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import Any

import numpy as np

from ..config import ArmaxOrders, ArxOrders, NarxOrders, NeuralOrders, OeOrders
from ..estimators._base import EstimationResult, Experiment
from ..estimators.families import FAMILIES, estimate_family
from ..estimators.scaling import Normalisation, ScaledModel
from ..estimators.structure import (
    GRIDS,
    STRUCTURE_KEYS,
    StructureChoice,
    candidate_grid,
    select_structure,
)
from ..validation.metrics import compare
from .fit import split_for_early_stopping

__all__ = ["IoOrders", "IoFitReport", "io_fit"]


@dataclass(frozen=True)
class IoOrders:
    """Orders of every family for io-fit (MATLAB names; the network's ny/nu are na/nb).

    A structure key left ``None`` is chosen on the estimation data (module docstring);
    ``output_degree`` is the NARX's highest number of output factors in a term.
    """

    na: int | None = None
    nb: int | None = None
    nk: int | None = None
    nc: int | None = None
    nf: int | None = None
    degree: int | None = None
    output_degree: int | None = None
    max_terms: int | None = None
    hidden: tuple[int, ...] | None = None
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

    def fixed(self, family: str) -> dict[str, Any]:
        """The structure keys of ``family`` the user gave."""
        return {k: getattr(self, k) for k in STRUCTURE_KEYS[family] if getattr(self, k) is not None}


@dataclass
class IoFitReport:
    """Per family: the test record's simulation RMS error and fit %, and the fitted model."""

    scores: dict[str, dict[str, Any]] = field(default_factory=dict)
    models: dict[str, ScaledModel] = field(default_factory=dict, repr=False)
    simulations: dict[str, np.ndarray] = field(default_factory=dict, repr=False)
    selections: dict[str, StructureChoice] = field(default_factory=dict, repr=False)
    delay_search: StructureChoice | None = field(default=None, repr=False)
    delay_from_arx: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        """Scores per family, with ``selection`` (rule, chosen structure, every candidate's
        held-out score) where the structure was chosen."""
        out = {k: dict(v) for k, v in self.scores.items()}
        for k, choice in self.selections.items():
            out[k]["selection"] = choice.to_dict()
        for k in self.delay_from_arx:
            out[k].setdefault("selection", {})["nk_from"] = "arx search"
        return out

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
    on_family: Callable[[str], None] | None = None,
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
    on_family : callable, optional
        Called with each family's name once it is estimated and scored (a progress bar).
    """
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise ValueError(f"unknown model family '{unknown[0]}' (known: {', '.join(FAMILIES)})")
    names = list(input_names) or [f"u{k + 1}" for k in range(estimate.u.shape[1])]
    norm = Normalisation.of([estimate])
    data = norm.apply([estimate])
    report = IoFitReport()
    for family in families:
        t0 = time.perf_counter()
        fixed = orders.fixed(family)
        delay_from_arx = "nk" not in GRIDS[family] and "nk" not in fixed
        if delay_from_arx:
            fixed["nk"] = _delay(data, orders, names, output_name, report, norm.y_scale)
        result, choice = _structured(family, data, fixed, orders, names, output_name, norm.y_scale)
        if choice is not None:
            report.selections[family] = choice
        if delay_from_arx:
            report.delay_from_arx.append(family)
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
        if on_family:
            on_family(family)
    return report


def _delay(data, orders, names, output_name, report, y_scale) -> int:
    """The input delay the ARX search chose (searched once, unless the ARX family was)."""
    if report.delay_search is None:
        choice = report.selections.get("arx")
        if choice is None:
            fixed = {k: v for k, v in orders.fixed("arx").items() if k != "nk"}
            estimate = partial(_estimate, "arx", orders, names, output_name)
            grid = candidate_grid("arx", fixed)
            choice = select_structure("arx", data, grid, estimate, y_scale=y_scale)
        report.delay_search = choice
    return int(report.delay_search.chosen["nk"])


def _structured(
    family, data, fixed, orders, names, output_name, y_scale
) -> tuple[EstimationResult, StructureChoice | None]:
    """The family estimated with its ``fixed`` keys and the rest chosen (None: nothing to choose)."""
    grid = candidate_grid(family, fixed)
    estimate = partial(_estimate, family, orders, names, output_name)
    if len(grid) == 1:
        return estimate(data, grid[0]), None
    choice = select_structure(family, data, grid, estimate, y_scale=y_scale)
    return choice.result, choice


def _estimate(family, orders, names, output_name, data, structure) -> EstimationResult:
    """One structure of ``family`` estimated on ``data`` (the network stops early on its tail)."""
    o = replace(orders, **structure)
    fit_data, held_out = split_for_early_stopping(data) if family == "nn" else (data, None)
    return estimate_family(
        family,
        fit_data,
        o.of(family),
        names,
        output_name,
        validation=held_out,
        output_degree=o.output_degree or 1,
    )
