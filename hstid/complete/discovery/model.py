"""The model and the data a discovery works on: a model state (effects, estimates), the runs
split into training and held-out, their free-run simulation with the nominal loop models, and
the criterion V that every step scores with.

``V = Σ_runs Σ_signals Σ_k (e/σ_s)²``: the free-run simulation error e of each chosen signal,
over σ_s, the signal's scale on the training runs; the first sample (the measured initial
state) is left out.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ...data import Run
from ..inputs import GreyBoxInputs
from ..simulation import GreyBoxSetup, prepare_greybox
from ...physics.effects import EFFECTS, effect_vector
from ..model import CompleteModel
from ...validation.metrics import fit_percent, is_bounded
from .acceptance import effective_samples
from .candidates import CANDIDATES
from .localise import SIGNAL_KEYS

__all__ = ["ModelState", "FixedResult", "RunSplit", "Simulator", "Criterion"]


@dataclass(frozen=True)
class ModelState:
    """A model in the loop.

    Attributes
    ----------
    effects : dict
        Effects switched on: name -> parameter -> value (user units).
    estimates : dict
        Estimate of each free parameter (``name.param`` for an effect's).
    result : GreyBoxResult or FixedResult
        The grey-box result: ``params`` (HstParams), ``pump``, ``estimates``, ``std_errors``.
    """

    effects: dict[str, dict[str, float]]
    estimates: dict[str, float]
    result: Any

    def effect_objects(self) -> list:
        """The effects as :data:`~hstid.physics.effects.EFFECTS` objects."""
        return [EFFECTS[n](**v) for n, v in self.effects.items()]

    def specs(self) -> list[str]:
        """The effects as spec strings."""
        return [e.spec() for e in self.effect_objects()]

    def effect_params(self, name: str) -> dict[str, dict[str, float]]:
        """Free parameter of effect ``name`` -> ``{"value", "std_error", "unit"}``.

        Parameters
        ----------
        name : str
            Effect name.
        """
        out = {}
        for p in CANDIDATES[name].free:
            key = f"{name}.{p}"
            out[p] = {
                "value": float(self.result.estimates[key]),
                "std_error": float(self.result.std_errors[key]),
                "unit": next(x.unit for x in EFFECTS[name].params if x.name == p),
            }
        return out


@dataclass(frozen=True)
class FixedResult:
    """What the loop reads of a grey-box result, for a model whose other parameters stayed
    fixed (the effect-only fit)."""

    params: Any
    pump: dict[str, float]
    estimates: dict[str, float]
    std_errors: dict[str, float]


@dataclass(frozen=True)
class RunSplit:
    """The runs of a discovery.

    Attributes
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (SI).
    inputs : dict run name -> GreyBoxInputs
        The complete model's inputs of each run.
    train, held : list of str
        Training and held-out run names.
    p_bar : ndarray
        The measured pressures of the training runs [bar] (where the screen's probes go).
    """

    runs: Mapping[str, Run]
    inputs: dict[str, GreyBoxInputs]
    train: list[str]
    held: list[str]
    p_bar: np.ndarray


@dataclass(frozen=True)
class Simulator:
    """Free-run simulation of every run with the nominal model's Td and TL models.

    Attributes
    ----------
    nominal : CompleteModel
        The nominal complete model (its loop models and the parameters the setups are built on).
    inputs : dict run name -> GreyBoxInputs
    substeps : int
        Integration substeps per sample.
    """

    nominal: CompleteModel
    inputs: dict[str, GreyBoxInputs]
    substeps: int

    def setup(self, name: str) -> GreyBoxSetup:
        """The kernel's setup of run ``name``.

        Parameters
        ----------
        name : str
            Run name.
        """
        r = self.nominal.result
        return prepare_greybox(
            r.params,
            self.inputs[name],
            td_model=self.nominal.td_model,
            td_inputs=self.nominal.td_inputs,
            tl_model=self.nominal.tl_model,
            tl_inputs=self.nominal.tl_inputs,
            substeps=self.substeps,
        )

    @staticmethod
    def pump(result) -> np.ndarray:
        """The pump-map correction (1, 2) of a grey-box ``result``: gain [1], offset [m³/rad].

        Parameters
        ----------
        result : GreyBoxResult or FixedResult
        """
        return np.array(
            [
                [
                    result.pump.get("pump_gain", 1.0),
                    result.pump.get("pump_offset", 0.0) * result.params.D_p_max,
                ]
            ]
        )

    def simulate(self, state: ModelState) -> dict[str, np.ndarray]:
        """Free-run states (n, 3: ωp, ωm [rad/s], p [Pa]) of every run with ``state``'s model.

        Parameters
        ----------
        state : ModelState
        """
        r = state.result
        eff = effect_vector(state.effect_objects())
        out = {}
        for n in self.inputs:
            with np.errstate(all="ignore"):
                x, _ = self.setup(n).run(r.params.to_vector()[None, :], eff[None, :], self.pump(r))
            out[n] = x[0, :, :3]
        return out


@dataclass(frozen=True)
class Criterion:
    """The normalised simulation-error sum of squares V and its effective sample size.

    Attributes
    ----------
    measured : dict run name -> ndarray (n, 3)
        Measured ωp, ωm [rad/s], p [Pa].
    inv : ndarray (3,)
        1/σ of ωp, ωm [s/rad] and p [1/Pa] on the training runs.
    cols : list of int
        State columns of the acceptance signals.
    fit_cols : list of int
        State columns of the fit signals.
    max_tau : int
        Largest lag [samples] summed in the integrated autocorrelation time.
    """

    measured: dict[str, np.ndarray]
    inv: np.ndarray
    cols: list[int]
    fit_cols: list[int]
    max_tau: int

    def normalised_error(self, x: np.ndarray, name: str) -> np.ndarray:
        """(simulated ``x`` − measured)/σ of run ``name`` from sample 1; a diverged sample
        counts as an error of 1e3.

        Parameters
        ----------
        x : ndarray (n, 3)
            Simulated states (ωp, ωm [rad/s], p [Pa]).
        name : str
            Run name.
        """
        e = (x[1:] - self.measured[name][1:]) * self.inv[None, :]
        return np.nan_to_num(e, nan=1e3, posinf=1e3, neginf=-1e3)

    def v(self, sims, names: Sequence[str], cols: Sequence[int] | None = None) -> float:
        """V of the runs ``names`` of the simulations ``sims`` over the state columns ``cols``
        (default: the acceptance signals).

        Parameters
        ----------
        sims : mapping of str -> ndarray (n, 3)
            Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
        names : sequence of str
            Runs summed over.
        cols : sequence of int, optional
            State columns summed over.
        """
        cols = self.cols if cols is None else list(cols)
        return float(sum(np.sum(self.normalised_error(sims[n], n)[:, cols] ** 2) for n in names))

    def n_eff(self, sims, names: Sequence[str], cols: Sequence[int] | None = None) -> float:
        """Effective samples of the errors of the runs ``names`` over ``cols`` (default: the
        acceptance signals).

        Parameters
        ----------
        sims : mapping of str -> ndarray (n, 3)
            Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
        names : sequence of str
            Runs summed over.
        cols : sequence of int, optional
            State columns summed over.
        """
        series = [
            self.normalised_error(sims[n], n)[:, j]
            for n in names
            for j in (self.cols if cols is None else cols)
        ]
        return effective_samples(series, self.max_tau)

    def errors(self, sims) -> dict[str, dict[str, np.ndarray]]:
        """Per run and signal key the simulation error, simulated − measured (SI).

        Parameters
        ----------
        sims : mapping of str -> ndarray (n, 3)
            Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
        """
        return {
            n: {k: sims[n][:, c] - self.measured[n][:, c] for k, (c, _, _) in SIGNAL_KEYS.items()}
            for n in self.measured
        }

    def fits(self, sims) -> dict[str, dict[str, float]]:
        """Per run and signal key the free-run fit % (NaN for a diverged or unbounded one).

        Parameters
        ----------
        sims : mapping of str -> ndarray (n, 3)
            Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
        """
        out = {}
        for n in self.measured:
            rec = {}
            for k, (c, _, _) in SIGNAL_KEYS.items():
                y, yh = self.measured[n][:, c], sims[n][:, c]
                rec[k] = (
                    float(fit_percent(y, yh))
                    if np.all(np.isfinite(yh)) and is_bounded(yh, y)
                    else float("nan")
                )
            out[n] = rec
        return out
