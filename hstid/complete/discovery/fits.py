"""The fits of discovery: a candidate's parameters alone with the rest of the model fixed
(:func:`fit_effect_only`), and the grey-box re-estimate with effects switched on
(:class:`Refitter`), which also gives the nominal model on the fit signals
(:func:`nominal_on_fit_signals`) and the paired reference of every round."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares

from ...errors import InputError
from ..estimation import GreyBoxSpec, ParameterScaling, estimate_greybox
from ..inputs import GreyBoxInputs
from ...physics.effects import EFFECTS, effect_vector
from ...physics.params import HstParams
from ..model import CompleteModel
from .candidates import CANDIDATES, at_estimates, effect_defaults
from .model import Criterion, FixedResult, ModelState, RunSplit, Simulator
from .report import DiscoveryOptions

__all__ = ["EffectOnlyFit", "fit_effect_only", "Refitter", "nominal_on_fit_signals"]


@dataclass(frozen=True)
class EffectOnlyFit:
    """A candidate's effect-only fit.

    Attributes
    ----------
    values : dict
        The fitted values of its free parameters (user units).
    gain : float
        Relative fall of the training V over the fit signals [1].
    model : ModelState
        The current model with the effect added at ``values``.
    """

    values: dict[str, float]
    gain: float
    model: ModelState


def fit_effect_only(
    name: str,
    probe: Mapping[str, float],
    state: ModelState,
    sims: dict[str, np.ndarray],
    *,
    split: RunSplit,
    sim: Simulator,
    crit: Criterion,
) -> EffectOnlyFit | None:
    """The free parameters of effect ``name`` alone, by least squares on the training fit
    signals, the rest of the model fixed at ``state`` (simulated: ``sims``), from the screen's
    ``probe``; None when the fit fails.

    This ranks the candidates and gives each refit its start: a threshold or a time constant
    started at a probe far from the truth otherwise walks into the nominal parameters' valley.
    Standard errors from the Jacobian assume white residuals (optimistic, as in the refit).

    Parameters
    ----------
    name : str
        Effect name.
    probe : mapping of str -> float
        Start value of each of the effect's parameters [user units of each parameter].
    state : ModelState
        The current model.
    sims : mapping of str -> ndarray (n, 3)
        Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
    split : RunSplit
        Training and held-out runs.
    sim : Simulator
    crit : Criterion
    """
    cls = EFFECTS[name]
    free = CANDIDATES[name].free
    spec = {p.name: p for p in cls.params}
    fixed = {**effect_defaults(name), **probe}
    x0 = np.array([fixed[k] for k in free], dtype=float)
    lo, hi = np.array([spec[k].lo for k in free]), np.array([spec[k].hi for k in free])
    tr = ParameterScaling(x0, lo, hi)  # the grey-box estimator's scaling: log on a positive box
    base = state.effect_objects()
    r = state.result
    theta, pump = r.params.to_vector()[None, :], sim.pump(r)
    setups = [sim.setup(n) for n in split.train]
    fc = crit.fit_cols

    def values(z):
        return {**fixed, **dict(zip(free, np.clip(tr.x(z), lo, hi).tolist()))}

    def residuals(z):
        eff = effect_vector([*base, cls(**values(z))])[None, :]
        parts = []
        for n, setup in zip(split.train, setups):
            with np.errstate(all="ignore"):
                x, _ = setup.run(theta, eff, pump)
            parts.append(crit.normalised_error(x[0, :, :3], n)[:, fc].ravel())
        return np.concatenate(parts)

    v0 = crit.v(sims, split.train, fc)
    try:
        sol = least_squares(
            residuals,
            tr.z0,
            bounds=(tr.z_lo, tr.z_hi),
            method="trf",
            diff_step=1e-3,
            max_nfev=40,
            x_scale=1.0,
        )
    except (ValueError, InputError):
        return None
    gain = float((v0 - 2.0 * sol.cost) / v0) if v0 > 0 else 0.0
    se = _std_errors(sol, tr.dxdz(sol.x), len(free))
    keys = [f"{name}.{k}" for k in free]
    result = FixedResult(
        r.params,
        dict(r.pump),
        {**state.estimates, **dict(zip(keys, tr.x(sol.x).tolist()))},
        {**dict(r.std_errors), **dict(zip(keys, se.tolist()))},
    )
    model = ModelState({**state.effects, name: values(sol.x)}, dict(result.estimates), result)
    fitted = {k: float(v) for k, v in values(sol.x).items() if k in free}
    return EffectOnlyFit(fitted, gain, model)


@dataclass(frozen=True)
class Refitter:
    """The grey-box estimate on the training runs, criterion over the fit signals, with
    effects switched on.

    Attributes
    ----------
    params0 : HstParams
        The configured parameters (start and fixed values).
    free : tuple of str
        The configured free parameters (``[greybox] free``).
    lower, upper : list or None
        Their configured bounds.
    nominal : CompleteModel
        The nominal model (its Td and TL models).
    inputs : list of GreyBoxInputs
        The training runs.
    fixed : frozenset of str
        The effects of ``[greybox.effects]``: their parameters are not freed here.
    weights : dict
        Scale of each signal (``p`` [Pa], ``omega_p``, ``omega_m`` [rad/s]); infinite for a
        signal left out of the fit.
    max_nfev : int
        Optimiser evaluations per estimate.
    substeps : int
        Integration substeps per sample.
    """

    params0: HstParams
    free: tuple[str, ...]
    lower: Sequence[float | None] | None
    upper: Sequence[float | None] | None
    nominal: CompleteModel
    inputs: list[GreyBoxInputs]
    fixed: frozenset[str]
    weights: dict[str, float]
    max_nfev: int
    substeps: int

    def estimate(
        self, effects: Mapping[str, Mapping[str, float]], state: ModelState
    ) -> tuple[ModelState | None, float]:
        """The model with ``effects`` switched on, the configured free parameters and those of
        every effect not configured free, from ``state``'s estimates; None when the estimate
        fails. With the wall time [s].

        Parameters
        ----------
        effects : mapping of str -> mapping of str -> float
            Effect name -> parameter -> start value [user units of each parameter].
        state : ModelState
            The model whose estimates start the fit.
        """
        t0 = time.perf_counter()
        effects = {n: dict(v) for n, v in effects.items()}
        eff_free = [f"{n}.{p}" for n in effects if n not in self.fixed for p in CANDIDATES[n].free]
        lower = list(self.lower) + [None] * len(eff_free) if self.lower else None
        upper = list(self.upper) + [None] * len(eff_free) if self.upper else None
        spec = GreyBoxSpec(tuple(list(self.free) + eff_free), lower=lower, upper=upper)
        given = {
            **state.estimates,
            **{k: effects[k.partition(".")[0]][k.partition(".")[2]] for k in eff_free},
        }
        lo, hi = spec.bounds(self.params0)
        start = {
            k: float(np.clip(given[k], lo[j], hi[j])) for j, k in enumerate(spec.free) if k in given
        }
        objs = [EFFECTS[n](**v) for n, v in effects.items()]
        try:
            with np.errstate(all="ignore"):
                res = estimate_greybox(
                    self.inputs,
                    self.params0,
                    spec,
                    td_model=self.nominal.td_model,
                    td_inputs=self.nominal.td_inputs,
                    tl_model=self.nominal.tl_model,
                    tl_inputs=self.nominal.tl_inputs,
                    effects=objs,
                    max_nfev=self.max_nfev,
                    substeps=self.substeps,
                    start=start,
                    weights=self.weights,
                )
        except (ValueError, FloatingPointError, InputError):
            return None, time.perf_counter() - t0
        model = ModelState(at_estimates(effects, res.estimates), dict(res.estimates), res)
        return model, time.perf_counter() - t0

    def refit(
        self, name: str, values: Mapping[str, float], state: ModelState
    ) -> tuple[ModelState | None, float]:
        """:meth:`estimate` with effect ``name`` added to ``state``'s, from ``values``.

        Parameters
        ----------
        name : str
            Effect name.
        values : mapping of str -> float
            Start value of each of its parameters [user units of each parameter].
        state : ModelState
            The current model.
        """
        return self.estimate({**state.effects, name: dict(values)}, state)


def nominal_on_fit_signals(
    state: ModelState,
    *,
    refitter: Refitter,
    sim: Simulator,
    crit: Criterion,
    split: RunSplit,
    options: DiscoveryOptions,
) -> tuple[ModelState, str]:
    """``state`` re-estimated on the fit signals (same effects) when that lowers their training
    V and does not raise the held-out V of the acceptance signals; and a note saying which.

    The grey-box stage estimates on p, ωp and ωm; through the Td model ωp can pull the other
    parameters into a compromise. Discovery judges every candidate on the fit signals, so its
    nominal model is the one estimated on them, unless that one predicts the held-out runs
    worse: where a flow loss is hidden, estimating on ωm as well can buy the motor speed with
    the pressure, and that model is the wrong place to start the search from. The held-out runs
    choose here as they choose in every acceptance test.

    Parameters
    ----------
    state : ModelState
        The grey-box stage's model.
    refitter : Refitter
    split : RunSplit
        Training and held-out runs.
    sim : Simulator
    crit : Criterion
    options : DiscoveryOptions
    """
    new, _ = refitter.estimate(state.effects, state)
    if new is None:
        return (
            state,
            "the nominal model re-estimated on the fit signals failed; "
            "the stage's estimate is used",
        )
    fc = crit.fit_cols
    s_old, s_new = sim.simulate(state), sim.simulate(new)
    t_old, t_new = crit.v(s_old, split.train, fc), crit.v(s_new, split.train, fc)
    h_old, h_new = crit.v(s_old, split.held), crit.v(s_new, split.held)
    used = t_new < t_old and h_new <= h_old
    outcome = (
        "used as the nominal model"
        if used
        else "not used: the stage's estimate stays the nominal model"
    )
    note = (
        f"nominal model re-estimated on {'+'.join(options.fit_signals)}: "
        f"training V {t_old:.4g} -> {t_new:.4g}, "
        f"held-out V({'+'.join(options.signals)}) {h_old:.4g} -> {h_new:.4g}; {outcome}"
    )
    return (new if used else state), note


def _std_errors(sol, dxdz: np.ndarray, n_free: int) -> np.ndarray:
    """Standard errors of the ``n_free`` parameters of the least-squares solution ``sol``, its
    Jacobian taken to the parameters through ``dxdz`` (white-residual assumption)."""
    J = sol.jac * dxdz[None, :]
    sigma2 = 2.0 * sol.cost / max(sol.fun.size - n_free, 1)
    try:
        return np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J)) * sigma2, 0.0, None))
    except np.linalg.LinAlgError:
        return np.full(n_free, np.nan)
