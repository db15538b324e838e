"""Grey-box estimation of the HST's physical parameters by simulation error (thesis §6.5).

Criterion: the free-run simulation error of the complete model
(:func:`hstid.complete.simulation.simulate_greybox`) on the high-side pressure ``p`` and the
two shaft speeds ``ωp``, ``ωm``, each divided by a scale (default: its standard deviation
over all the estimation data), summed over samples 1…n−1 of every run (sample 0 is the
measured initial state) and over several runs at once::

    V(θ) = ½ Σ_runs Σ_k Σ_s ((ŷ_s(k; θ) − y_s(k)) / σ_s)²

minimised by :func:`scipy.optimize.least_squares` (``trf``, bounds) over the *free*
parameters of a :class:`GreyBoxSpec`, all others fixed at ``params0``. The optimiser works
on ``z = log(x / x0)`` for parameters with a positive box (relative steps) and on
``z = x / x_typ`` for the others (``x_typ = |x0|``, or a tenth of the box width for a zero
start), so every unknown is O(1). The Jacobian is a forward finite difference (step ``diff_step`` in
``z``) evaluated with the parallel batch kernel: all perturbed parameter sets of one
iteration are simulated in one ``prange`` call per run.

Parameters that can be free
---------------------------
- every :meth:`HstParams.names` entry (``J_pd``, ``mu_p``, …, ``eta_vp[1,2]``), SI;
- derived parameters (this module's definitions, :data:`DERIVED`):

  ``V_over_beta`` [m³/Pa]
      hose capacitance V/β (eq 3.15): sets ``V = V_over_beta · β`` with β fixed. V and β
      enter the model only through V/β (without ``air_in_oil``), so freeing both V and
      ``beta`` is non-identifiable and produces a warning.
  ``eta_vp_scale``, ``eta_vm_scale`` [1]
      a factor on the whole pump / motor volumetric-efficiency table (Tables 6.1, 6.2): the
      smooth one-parameter form of the tables (shape kept, level estimated).
  ``pump_gain`` [1], ``pump_offset`` [fraction of ``D_p_max``]
      correction of the current→displacement map: the model uses
      ``pump_gain · D_p_cmd + pump_offset · D_p_max`` (clipped to ``[0, D_p_max]``). The Td
      model keeps seeing the uncorrected ``D_p`` it was fitted on.

- parameters of an effect switched on in ``effects``, by
  :data:`~hstid.physics.effects.EFFECT_PARAM_NAMES` (``swashplate_lag.tau``), in the effect's
  *user* unit (the spec's: ``pressure_override.p_set_bar`` in bar).

Initial state and multiple shooting: each run starts from its measured
state at sample 0; the Td model (closed loop) starts from the probable Td. With
``multiple_shooting = L`` [s] the states are *re-initialised from the measurement* every
``L`` seconds (no extra unknowns; the Td model keeps its own history). That removes the
slow drift a long free run accumulates and makes the criterion better conditioned far from
the optimum; the reported ``fit`` is always the plain free run at the estimate.

Uncertainty: ``cov = σ² (JᵀJ)⁻¹`` at the optimum with ``σ² = Σr²/(N − d)``. It assumes white
residuals; simulation errors of real data are coloured, which makes these standard errors
optimistic (treat them as a lower bound there).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import OptimizeResult, least_squares

from .._json import jsonable
from ..physics.effects import EFFECTS, N_EFFECT_PARAMS, effect_vector, parse_effects
from ..physics.kernels import I_BETA, I_DPMAX, I_V, N_SCALARS
from ..physics.params import SCALAR_NAMES, SCALAR_UNITS, HstParams
from .inputs import GreyBoxInputs
from .loops import td_loop_model
from .simulation import GreyBoxSetup, prepare_greybox

__all__ = [
    "DERIVED",
    "TARGETS",
    "GreyBoxSpec",
    "GreyBoxResult",
    "GreyBoxProblem",
    "ParameterScaling",
    "estimate_greybox",
    "greybox_residuals",
]

#: Signals in the criterion, with their column in the simulated state.
TARGETS = {"p": 2, "omega_p": 0, "omega_m": 1}

#: Derived parameters: unit, default box, description.
DERIVED = {
    "V_over_beta": ("m^3/Pa", (1e-15, 1e-9), "hose capacitance V/β; sets V = value·β"),
    "eta_vp_scale": ("1", (0.5, 1.5), "factor on the whole pump volumetric-efficiency table"),
    "eta_vm_scale": ("1", (0.5, 1.5), "factor on the whole motor volumetric-efficiency table"),
    "pump_gain": (
        "1",
        (0.5, 1.5),
        "gain of the displacement map: D_p = gain·D_p_cmd + offset·D_p_max",
    ),
    "pump_offset": ("1", (-0.2, 0.2), "offset of the displacement map as a fraction of D_p_max"),
}

_EFFECT_PARAMS = {
    f"{c.name}.{p.name}": (c, k, p) for c in EFFECTS.values() for k, p in enumerate(c.params)
}

# Thresholds of the identifiability warnings.
_CORR_WARN = 0.99
_SV_WARN = 1e-3


@dataclass(frozen=True)
class GreyBoxSpec:
    """Which parameters are free, and their box; every other parameter is fixed.

    Parameters
    ----------
    free : tuple of str
        Names of the free parameters (see the module docstring).
    lower, upper : sequence of float or None, optional
        Bounds per free parameter (same order; an entry of None, or None for all, means the
        default box: :data:`~hstid.physics.params.SCALAR_BOUNDS`, :data:`DERIVED`, the
        effect's range, (0.3, 1.0) for a table entry).
    """

    free: tuple[str, ...]
    lower: Sequence[float | None] | None = None
    upper: Sequence[float | None] | None = None

    def __post_init__(self) -> None:
        free = tuple(str(n) for n in self.free)
        if not free:
            raise ValueError("GreyBoxSpec needs at least one free parameter")
        if len(set(free)) != len(free):
            raise ValueError(f"a free parameter is named twice: {free}")
        object.__setattr__(self, "free", free)
        for key in ("lower", "upper"):
            v = getattr(self, key)
            if v is not None:
                v = tuple(None if x is None else float(x) for x in v)
                if len(v) != len(free):
                    raise ValueError(f"{key} has {len(v)} entries for {len(free)} free parameters")
                object.__setattr__(self, key, v)
        for name in free:
            if not (
                name in SCALAR_NAMES
                or name in DERIVED
                or name in _EFFECT_PARAMS
                or _is_table_name(name)
            ):
                raise ValueError(
                    f"unknown grey-box parameter {name!r}; known: {', '.join(SCALAR_NAMES)}, "
                    f"eta_vp[i,j], eta_vm[i,j], {', '.join(DERIVED)}, or an effect parameter like 'swashplate_lag.tau'"
                )

    def bounds(self, params: HstParams) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of each free parameter (its unit as in :meth:`units`).

        Parameters
        ----------
        params : HstParams
            Nominal parameters.
        """
        names = params.names()
        lo_all, hi_all = params.bounds()
        lo, hi = [], []
        for j, name in enumerate(self.free):
            if name in DERIVED:
                a, b = DERIVED[name][1]
            elif name in _EFFECT_PARAMS:
                _, _, p = _EFFECT_PARAMS[name]
                a, b = p.lo, p.hi
            else:
                if name not in names:
                    raise ValueError(
                        f"{name!r} is not a parameter of these HstParams "
                        f"(table shape {params.eta_vp.shape}, {params.eta_vm.shape})"
                    )
                i = names.index(name)
                a, b = lo_all[i], hi_all[i]
            if self.lower is not None and self.lower[j] is not None:
                a = self.lower[j]
            if self.upper is not None and self.upper[j] is not None:
                b = self.upper[j]
            if not (np.isfinite(a) and np.isfinite(b) and a < b):
                raise ValueError(
                    f"bounds of {name!r} must be finite with lower < upper, got [{a:g}, {b:g}]"
                )
            lo.append(a)
            hi.append(b)
        return np.array(lo), np.array(hi)

    def units(self) -> tuple[str, ...]:
        """Unit of each free parameter."""
        out = []
        for name in self.free:
            if name in DERIVED:
                out.append(DERIVED[name][0])
            elif name in _EFFECT_PARAMS:
                out.append(_EFFECT_PARAMS[name][2].unit)
            elif name in SCALAR_UNITS:
                out.append(SCALAR_UNITS[name])
            else:
                out.append("1")
        return tuple(out)

    def values(self, params: HstParams, effects=()) -> np.ndarray:
        """Values of the free parameters in ``params`` (derived: V/β, scale 1, gain 1, offset 0).

        Parameters
        ----------
        params : HstParams
            Nominal parameters.
        effects : iterable of Effect or spec str, or ndarray (N_EFFECT_PARAMS,)
            Effects switched on (their parameters may be free).
        """
        theta = params.to_vector()
        names = params.names()
        eff = _effect_vec(effects)
        out = []
        for name in self.free:
            if name == "V_over_beta":
                out.append(params.V / params.beta)
            elif name in ("eta_vp_scale", "eta_vm_scale", "pump_gain"):
                out.append(1.0)
            elif name == "pump_offset":
                out.append(0.0)
            elif name in _EFFECT_PARAMS:
                c, k, p = _EFFECT_PARAMS[name]
                out.append(eff[c.slot + k] / p.to_si)
            else:
                out.append(theta[names.index(name)])
        return np.array(out, dtype=float)

    def apply(
        self, params: HstParams, values, effects=()
    ) -> tuple[HstParams, np.ndarray, dict[str, float]]:
        """``params`` with the free parameters set to ``values``.

        Parameters
        ----------
        params : HstParams
            Nominal parameters.
        values : array_like (d,)
            Free parameters' values [units of :meth:`units`], in :attr:`free` order.
        effects : iterable of Effect or spec str, or ndarray (N_EFFECT_PARAMS,)
            Effects switched on (their parameters may be free).

        Returns
        -------
        params : HstParams
        effect_vector : ndarray (N_EFFECT_PARAMS,)
        pump : dict
            ``{"pump_gain": …, "pump_offset": …}`` (fraction of D_p_max).
        """
        mapper = _Mapper(self, params, effects)
        thetas, effs, pumps = mapper(np.atleast_2d(np.asarray(values, dtype=float)))
        return (
            params.from_vector(thetas[0]),
            effs[0],
            {
                "pump_gain": float(pumps[0, 0]),
                "pump_offset": float(pumps[0, 1] / thetas[0, I_DPMAX]),
            },
        )

    def structural_warnings(self) -> list[str]:
        """Warnings about combinations that are non-identifiable by the model's structure."""
        free = set(self.free)
        out = []
        if {"V", "beta"} <= free:
            out.append(
                "non-identifiable: V and beta enter the model only as V/beta (eq 3.15), so they cannot be "
                "estimated separately; estimate V_over_beta instead"
            )
        if "V_over_beta" in free and free & {"V", "beta"}:
            out.append(
                "non-identifiable: V_over_beta is free together with "
                f"{sorted(free & {'V', 'beta'})}; they act as one parameter V/beta"
            )
        for scale, prefix in (("eta_vp_scale", "eta_vp["), ("eta_vm_scale", "eta_vm[")):
            entries = sorted(n for n in free if n.startswith(prefix))
            if scale in free and entries:
                out.append(
                    f"non-identifiable: {scale} multiplies table entries that are free too ({', '.join(entries)})"
                )
        return out


@dataclass(frozen=True)
class GreyBoxResult:
    """What :func:`estimate_greybox` returns.

    Attributes
    ----------
    params : HstParams
        ``params0`` with the estimates applied (derived parameters mapped: V, tables).
    estimates : dict of str -> float
        Estimate of each free parameter (units: :attr:`units`).
    std_errors : dict of str -> float
        Standard errors (sqrt of the covariance diagonal).
    names : tuple of str
        Free parameters, in the order of the matrices.
    units : tuple of str
    initial : dict of str -> float
        Start values.
    bounds : dict of str -> (float, float)
    covariance : ndarray (d, d)
        ``σ² (JᵀJ)⁻¹`` at the optimum (parameter units).
    correlation : ndarray (d, d)
    pump : dict
        ``pump_gain`` [1] and ``pump_offset`` [fraction of D_p_max] in use (1, 0 unless free).
    effect_vector : ndarray
        The effect vector in use at the estimate (SI).
    cost_history : list of float
        Criterion ½Σr² at the start of every iteration, then at the end.
    n_evaluations : int
        Parameter sets simulated (each over all runs), finite differences included.
    n_iterations : int
    time : float
        Wall time [s].
    success : bool
    message : str
    warnings : list of str
        Non-identifiable directions, parameters at bounds.
    noise_variance : float
        σ² = Σr²/(N − d) of the normalised residuals [1].
    n_residuals : int
    scales : dict of str -> float
        σ_s of each signal in the criterion [Pa, rad/s, rad/s].
    fit : dict
        Per signal: ``fit_percent`` and ``rmse`` of the free-run simulation at the estimate
        (mode "simulation", initial state "measured"), over all runs.
    info : dict
        Method, options, singular values of the column-scaled Jacobian.
    """

    params: HstParams
    estimates: dict[str, float]
    std_errors: dict[str, float]
    names: tuple[str, ...]
    units: tuple[str, ...]
    initial: dict[str, float]
    bounds: dict[str, tuple[float, float]]
    covariance: np.ndarray
    correlation: np.ndarray
    pump: dict[str, float]
    effect_vector: np.ndarray
    cost_history: list[float]
    n_evaluations: int
    n_iterations: int
    time: float
    success: bool
    message: str
    warnings: list[str] = field(default_factory=list)
    noise_variance: float = float("nan")
    n_residuals: int = 0
    scales: dict[str, float] = field(default_factory=dict)
    fit: dict[str, dict[str, float]] = field(default_factory=dict)
    info: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready record (floats and lists only)."""
        return {
            "estimates": {
                n: {
                    "value": self.estimates[n],
                    "std_error": self.std_errors[n],
                    "unit": u,
                    "initial": self.initial[n],
                    "bounds": list(self.bounds[n]),
                }
                for n, u in zip(self.names, self.units)
            },
            "names": list(self.names),
            "covariance": np.asarray(self.covariance).tolist(),
            "correlation": np.asarray(self.correlation).tolist(),
            "pump": dict(self.pump),
            "params": self.params.to_dict(),
            "cost_history": [float(c) for c in self.cost_history],
            "n_evaluations": int(self.n_evaluations),
            "n_iterations": int(self.n_iterations),
            "time": float(self.time),
            "success": bool(self.success),
            "message": str(self.message),
            "warnings": list(self.warnings),
            "noise_variance": float(self.noise_variance),
            "n_residuals": int(self.n_residuals),
            "scales": dict(self.scales),
            "fit": {k: dict(v) for k, v in self.fit.items()},
            "info": jsonable(self.info),
        }

    def to_pandas(self):
        """Parameter table: value, std_error, relative std error, unit, initial, bounds."""
        import pandas as pd  # here: pandas loads in ~0.5 s, for this method only

        rows = []
        for n, u in zip(self.names, self.units):
            v, s = self.estimates[n], self.std_errors[n]
            rows.append(
                {
                    "parameter": n,
                    "value": v,
                    "std_error": s,
                    "rel_std_error": abs(s / v) if v else np.nan,
                    "unit": u,
                    "initial": self.initial[n],
                    "lower": self.bounds[n][0],
                    "upper": self.bounds[n][1],
                }
            )
        return pd.DataFrame(rows).set_index("parameter")


def estimate_greybox(
    runs: Sequence[GreyBoxInputs],
    params0: HstParams,
    spec: GreyBoxSpec,
    *,
    td_model: Any = None,
    td: Sequence[np.ndarray] | None = None,
    td_inputs: Sequence[str] | None = None,
    tl_model: Any = None,
    tl_inputs: Sequence[str] | None = None,
    effects=(),
    weights: str | Mapping[str, float] = "std",
    method: str = "trf",
    multiple_shooting: float | None = None,
    refine: bool = True,
    max_nfev: int | None = 100,
    on_iteration: Callable[[dict[str, Any]], None] | None = None,
    substeps: int = 4,
    start: Mapping[str, float] | None = None,
    diff_step: float = 1e-6,
    ftol: float = 1e-8,
    xtol: float = 1e-8,
    gtol: float = 1e-8,
) -> GreyBoxResult:
    """Estimate the free grey-box parameters by minimising the simulation error.

    Parameters
    ----------
    runs : sequence of GreyBoxInputs
        Estimation runs, each with measured ``p``, ``omega_p``, ``omega_m`` (same ``dt``).
    params0 : HstParams
        Nominal parameters: start values of the free ones, fixed values of the rest.
    spec : GreyBoxSpec
        Free parameters and bounds.
    td_model : ScaledModel, PolynomialModel or NarxModel, optional
        Td model run in the loop on the simulated Δp (closed loop, Figure 6.18).
    td : sequence of ndarray (n_r,), optional
        One engine-torque series per run [N·m] (open loop). With neither, each run's
        ``T_d`` (the probable Td) is the series.
    td_inputs : sequence of str, optional
        Names of the Td model's inputs (see :func:`~hstid.complete.loops.td_loop_model`).
    tl_model, tl_inputs : optional
        A black-box TL model run in the loop instead of the given TL, and its input names.
    effects : iterable of Effect or spec str
        Hidden effects switched on in the model.
    weights : "std" or mapping
        ``"std"``: each signal's error divided by its standard deviation over all runs;
        a mapping ``{"p": Pa, "omega_p": rad/s, "omega_m": rad/s}`` gives the scales
        (``inf`` drops a signal).
    method : {"trf", "dogbox"}
        :func:`scipy.optimize.least_squares` method (bounded).
    multiple_shooting : float, optional
        Segment length [s]: re-initialise the states from the measurement at every segment
        start (see the module docstring). ``None``: one free run per run.
    refine : bool
        After a multiple-shooting stage, refine the estimate on the free-run criterion
        (recommended: re-initialising from *noisy* measured states biases the estimate
        slightly; the free run does not). The covariance, warnings and cost are those of
        the last stage.
    max_nfev : int, optional
        Limit on criterion evaluations per stage (scipy's ``max_nfev``).
    on_iteration : callable, optional
        Called at every iteration with ``{"iteration", "stage", "cost", "estimates",
        "n_evaluations", "time"}`` (``stage``: "multiple_shooting" or "free_run").
    substeps : int
        Integration substeps per sample.
    start : mapping, optional
        Start values overriding those taken from ``params0`` (e.g. ``{"eta_vp_scale": 0.9}``).
    diff_step : float
        Forward-difference step in the scaled unknowns ``z`` [1] (module docstring).
    ftol, xtol, gtol : float
        scipy's relative termination tolerances [1].

    Returns
    -------
    GreyBoxResult

    Raises
    ------
    ValueError
        Runs without measured states, inconsistent ``dt``, bad names or bounds, a start
        outside the bounds.
    """
    t_start = time.perf_counter()
    runs = list(runs)
    reinit = _check_options(runs, td, method, multiple_shooting)
    _check_effect_params(spec, effects)
    lo, hi, x0 = _start(spec, params0, effects, start)
    scaling = ParameterScaling(x0, lo, hi)
    problem = GreyBoxProblem(
        runs,
        params0,
        spec,
        scaling,
        td_loop=None if td_model is None else td_loop_model(td_model, td_inputs),
        tl_loop=None if tl_model is None else td_loop_model(tl_model, tl_inputs),
        td=td,
        effects=effects,
        scales=_scales(runs, weights),
        substeps=substeps,
        diff_step=diff_step,
        on_iteration=on_iteration,
        t_start=t_start,
    )
    options = {"method": method, "max_nfev": max_nfev, "ftol": ftol, "xtol": xtol, "gtol": gtol}
    sol, stages = _solve_stages(problem, reinit, refine, options)
    J = sol.jac if sol.jac is not None else problem.jac(sol.x)
    problem.history.append(float(sol.cost))
    x_hat = scaling.x(sol.x)
    unc = _uncertainty(J, sol.fun, scaling.dxdz(sol.x), len(spec.free))
    warnings = spec.structural_warnings()
    warnings += _identifiability_warnings(spec.free, unc.correlation, *unc.scaled_svd)
    warnings += _bound_warnings(spec.free, x_hat, lo, hi)
    params_hat, eff_hat, pump = spec.apply(params0, x_hat, effects)
    fit = problem.free_run_fit(x_hat)
    names = spec.free
    return GreyBoxResult(
        params=params_hat,
        estimates=dict(zip(names, map(float, x_hat))),
        std_errors=dict(zip(names, map(float, unc.std_errors))),
        names=names,
        units=spec.units(),
        initial=dict(zip(names, map(float, x0))),
        bounds={n: (float(a), float(b)) for n, a, b in zip(names, lo, hi)},
        covariance=unc.covariance,
        correlation=unc.correlation,
        pump=pump,
        effect_vector=eff_hat,
        cost_history=problem.history,
        n_evaluations=int(problem.n_sets),
        n_iterations=int(problem.iteration),
        time=time.perf_counter() - t_start,
        success=bool(sol.success),
        message=str(sol.message),
        warnings=warnings,
        noise_variance=unc.noise_variance,
        n_residuals=int(sol.fun.size),
        scales=problem.scales,
        fit=fit,
        info=_info(problem, sol, stages, unc, weights, method, reinit, refine, substeps),
    )


def greybox_residuals(
    runs: Sequence[GreyBoxInputs],
    params: HstParams,
    *,
    td_model: Any = None,
    td: Sequence[np.ndarray] | None = None,
    td_inputs: Sequence[str] | None = None,
    tl_model: Any = None,
    tl_inputs: Sequence[str] | None = None,
    effects=(),
    substeps: int = 4,
    scales: Mapping[str, float] | None = None,
) -> dict[str, np.ndarray]:
    """Free-run simulation errors ``ŷ − y`` per signal over all runs (concatenated, sample 0
    dropped).

    Parameters
    ----------
    runs : sequence of GreyBoxInputs
        Runs with measured ``p``, ``omega_p``, ``omega_m``.
    params : HstParams
        Model parameters.
    td_model : ScaledModel, PolynomialModel or NarxModel, optional
        Td model run in the loop (as in :func:`estimate_greybox`).
    td : sequence of ndarray (n_r,), optional
        One engine-torque series per run [N·m] (open loop).
    td_inputs : sequence of str, optional
        Names of the Td model's inputs.
    tl_model : model, optional
        A black-box TL model run in the loop instead of the given TL.
    tl_inputs : sequence of str, optional
        Names of the TL model's inputs.
    effects : iterable of Effect or spec str, or ndarray (N_EFFECT_PARAMS,)
        Effects switched on in the model.
    substeps : int
        Integration substeps per sample.
    scales : mapping of str -> float, optional
        Divisor of each signal's error [Pa], [rad/s].

    Returns
    -------
    dict of str -> ndarray
        ``p`` [Pa], ``omega_p``, ``omega_m`` [rad/s] (divided by ``scales`` if given).
    """
    eff = _effect_vec(effects)
    out = {s: [] for s in TARGETS}
    for i, r in enumerate(runs):
        setup = prepare_greybox(
            params,
            r,
            td_model=td_model,
            td=None if td is None else td[i],
            td_inputs=td_inputs,
            tl_model=tl_model,
            tl_inputs=tl_inputs,
            substeps=substeps,
        )
        x, _ = setup.run(params.to_vector()[None, :], eff[None, :], np.array([[1.0, 0.0]]))
        y = r.measured_states()
        for s, c in TARGETS.items():
            e = x[0, 1:, c] - y[1:, c]
            out[s].append(e / (scales[s] if scales else 1.0))
    return {s: np.concatenate(v) for s, v in out.items()}


# --------------------------------------------------------------------------- helpers


class ParameterScaling:
    """The optimiser's unknowns ``z`` of the physical values ``x`` inside a box ``[lo, hi]``.

    ``z = log(x / x_typ)`` for a parameter whose box is positive (relative steps: a capacitance
    or an inertia never jumps by orders of magnitude in one step), ``z = x / x_typ`` otherwise,
    with ``x_typ = |x0|``, or a tenth of the box width for ``x0 = 0``; every unknown is O(1).

    Parameters
    ----------
    x0, lo, hi : ndarray (d,)
        Start values and box of each parameter (its own unit).

    Attributes
    ----------
    z_lo, z_hi : ndarray (d,)
        The box in ``z``.
    z0 : ndarray (d,)
        The start in ``z``, moved strictly inside the box (``trf`` needs a strictly feasible start).
    """

    def __init__(self, x0: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
        self.log = lo > 0.0
        self.x_typ = np.where(x0 != 0.0, np.abs(x0), 0.1 * (hi - lo))
        with np.errstate(divide="ignore", invalid="ignore"):
            self.z_lo = np.where(self.log, np.log(lo / self.x_typ), lo / self.x_typ)
            self.z_hi = np.where(self.log, np.log(hi / self.x_typ), hi / self.x_typ)
        margin = 1e-10 * (self.z_hi - self.z_lo)
        self.z0 = np.clip(self.z(x0), self.z_lo + margin, self.z_hi - margin)

    def z(self, x: np.ndarray) -> np.ndarray:
        """Scaled unknowns of the values ``x`` (..., d).

        Parameters
        ----------
        x : ndarray (..., d)
            Parameter values [units of :meth:`GreyBoxSpec.units`].
        """
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(self.log, np.log(np.maximum(x, 1e-300) / self.x_typ), x / self.x_typ)

    def x(self, z: np.ndarray) -> np.ndarray:
        """Values of the scaled unknowns ``z`` (..., d).

        Parameters
        ----------
        z : ndarray (..., d)
            Scaled unknowns [1].
        """
        return np.where(self.log, self.x_typ * np.exp(np.where(self.log, z, 0.0)), z * self.x_typ)

    def dxdz(self, z: np.ndarray) -> np.ndarray:
        """Derivative ``dx/dz`` at ``z`` (d,), to carry a covariance from ``z`` to ``x``.

        Parameters
        ----------
        z : ndarray (d,)
            Scaled unknowns [1].
        """
        return np.where(self.log, self.x(z), self.x_typ)


class GreyBoxProblem:
    """The simulation-error least-squares problem of :func:`estimate_greybox` in the scaled
    unknowns ``z`` (:class:`ParameterScaling`): residuals and their forward-difference Jacobian
    over all runs, the kernel setups of the current stage, the evaluation and iteration counts.

    Parameters
    ----------
    runs : list of GreyBoxInputs
        Estimation runs with measured states.
    params0 : HstParams
        Nominal parameters (the fixed ones, and the table axes).
    spec : GreyBoxSpec
        Free parameters.
    scaling : ParameterScaling
        The unknowns' scaling and box.
    td_loop, tl_loop : TdLoopModel or GovernorLoopModel, optional
        Compiled Td and TL loop models.
    td : sequence of ndarray, optional
        Engine-torque series per run [N·m] (open loop).
    effects : iterable of Effect or spec str, or ndarray
        Effects switched on.
    scales : dict of str -> float
        σ_s of each signal in the criterion [Pa, rad/s, rad/s].
    substeps : int
        Integration substeps per sample.
    diff_step : float
        Forward-difference step in ``z``.
    on_iteration : callable, optional
        Called at every iteration (see :func:`estimate_greybox`).
    t_start : float
        ``time.perf_counter()`` at the start of the estimate [s].
    """

    def __init__(
        self,
        runs: list[GreyBoxInputs],
        params0: HstParams,
        spec: GreyBoxSpec,
        scaling: ParameterScaling,
        *,
        td_loop: Any,
        tl_loop: Any,
        td: Sequence[np.ndarray] | None,
        effects,
        scales: dict[str, float],
        substeps: int,
        diff_step: float,
        on_iteration: Callable[[dict[str, Any]], None] | None,
        t_start: float,
    ) -> None:
        self.runs, self.params0, self.names, self.scaling = runs, params0, spec.free, scaling
        self.td_loop, self.tl_loop, self.td = td_loop, tl_loop, td
        self.scales, self.substeps, self.diff_step = scales, substeps, diff_step
        self.on_iteration, self.t_start = on_iteration, t_start
        self.mapper = _Mapper(spec, params0, effects)
        self.cols = list(TARGETS.values())  # measured_states() has the state's column order
        self.meas = [np.ascontiguousarray(r.measured_states()[1:, self.cols]) for r in runs]
        self.inv = np.array([1.0 / scales[s] for s in TARGETS])
        self.n_sets, self.iteration, self.stage = 0, 0, ""
        self.history: list[float] = []
        self._cache: tuple[np.ndarray, np.ndarray] | None = None
        self._setups: list[GreyBoxSetup] = []

    def setups(self, reinit_interval: float | None = None) -> list[GreyBoxSetup]:
        """Kernel setups of every run.

        Parameters
        ----------
        reinit_interval : float, optional
            Re-initialise the states from the measurement every this many seconds [s].
        """
        return [
            prepare_greybox(
                self.params0,
                r,
                td_model=self.td_loop,
                td=None if self.td is None else self.td[i],
                tl_model=self.tl_loop,
                substeps=self.substeps,
                reinit_interval=reinit_interval,
            )
            for i, r in enumerate(self.runs)
        ]

    def residuals(self, Z: np.ndarray) -> np.ndarray:
        """Normalised residuals (m, N) of the parameter sets ``Z``.

        Parameters
        ----------
        Z : ndarray (m, d)
            Parameter sets in the scaled unknowns [1].
        """
        thetas, effs, pumps = self.mapper(self.scaling.x(Z))
        self.n_sets += Z.shape[0]
        parts = []
        for setup, y in zip(self._setups, self.meas):
            x, _ = setup.run(thetas, effs, pumps)
            e = (x[:, 1:, :][:, :, self.cols] - y[None, :, :]) * self.inv
            parts.append(e.reshape(Z.shape[0], -1))
        r = np.concatenate(parts, axis=1)
        # A diverged simulation (a loop model gone unstable) is NaN from its first sample outside
        # the physical envelope: each of those residuals, and any beyond 1e6, counts 1e6.
        return np.clip(np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6), -1e6, 1e6)

    def fun(self, z: np.ndarray) -> np.ndarray:
        """Residuals (N,) at ``z`` (kept for the Jacobian at the same point).

        Parameters
        ----------
        z : ndarray (d,)
            Scaled unknowns [1].
        """
        r = self.residuals(z[None, :])[0]
        self._cache = (z.copy(), r)
        return r

    def jac(self, z: np.ndarray) -> np.ndarray:
        """Forward-difference Jacobian (N, d) at ``z``, all perturbed sets in one batch per run;
        it starts an iteration: the cost is recorded and ``on_iteration`` called.

        Parameters
        ----------
        z : ndarray (d,)
            Scaled unknowns [1].
        """
        cached = self._cache
        r0 = cached[1] if cached is not None and np.array_equal(cached[0], z) else self.fun(z)
        cost = 0.5 * float(r0 @ r0)
        self.history.append(cost)
        if self.on_iteration is not None:
            self.on_iteration(
                {
                    "iteration": self.iteration,
                    "stage": self.stage,
                    "cost": cost,
                    "estimates": dict(zip(self.names, self.scaling.x(z).tolist())),
                    "n_evaluations": self.n_sets,
                    "time": time.perf_counter() - self.t_start,
                }
            )
        self.iteration += 1
        h = self.diff_step * np.maximum(1.0, np.abs(z))
        h = np.where(z + h > self.scaling.z_hi, -h, h)
        Z = np.tile(z, (len(z), 1)) + np.diag(h)
        R = self.residuals(Z)
        return ((R - r0[None, :]) / h[:, None]).T

    def solve(
        self, z_init: np.ndarray, reinit_interval: float | None, stage: str, options: dict
    ) -> OptimizeResult:
        """One :func:`scipy.optimize.least_squares` stage from ``z_init``.

        Parameters
        ----------
        z_init : ndarray (d,)
            Start in the scaled unknowns [1].
        reinit_interval : float or None
            Multiple-shooting segment [s]; ``None``: free run.
        stage : str
            ``"multiple_shooting"`` or ``"free_run"`` (reported to ``on_iteration``).
        options : dict
            ``method``, ``max_nfev``, ``ftol``, ``xtol``, ``gtol`` of the solver.
        """
        self._setups = self.setups(reinit_interval)
        self._cache, self.stage = None, stage
        return least_squares(
            self.fun,
            z_init,
            jac=self.jac,
            bounds=(self.scaling.z_lo, self.scaling.z_hi),
            x_scale=1.0,
            **options,
        )

    def free_run_fit(self, x_hat: np.ndarray) -> dict[str, dict[str, float]]:
        """Per signal the fit % and RMSE of the plain free run (no re-initialisation) over all
        runs.

        Parameters
        ----------
        x_hat : ndarray (d,)
            Free parameters' values [units of :meth:`GreyBoxSpec.units`].
        """
        thetas, effs, pumps = self.mapper(x_hat[None, :])
        err = {s: [] for s in TARGETS}
        ys = {s: [] for s in TARGETS}
        for setup, r in zip(self.setups(), self.runs):
            x, _ = setup.run(thetas, effs, pumps)
            y = r.measured_states()
            for s, c in TARGETS.items():
                err[s].append(x[0, 1:, c] - y[1:, c])
                ys[s].append(y[1:, c])
        out = {}
        for s in TARGETS:
            e, y = np.concatenate(err[s]), np.concatenate(ys[s])
            den = np.linalg.norm(y - y.mean())
            out[s] = {
                "fit_percent": float(100.0 * (1.0 - np.linalg.norm(e) / den))
                if den > 0
                else float("nan"),
                "rmse": float(np.sqrt(np.mean(e**2))),
                "mode": "simulation",
                "initial": "measured",
            }
        return out


@dataclass(frozen=True)
class _Uncertainty:
    """The covariance at the optimum and what the warnings read from it."""

    noise_variance: float
    covariance: np.ndarray
    std_errors: np.ndarray
    correlation: np.ndarray
    scaled_svd: tuple  # relative singular values, right singular vectors, column norms of J


class _Mapper:
    """Free values (m, d) → kernel parameter sets: thetas (m, P), effect vectors (m, E), pumps (m, 2)."""

    def __init__(self, spec: GreyBoxSpec, params: HstParams, effects) -> None:
        self.base = params.to_vector()
        self.eff = _effect_vec(effects)
        names = params.names()
        n_vp = params.eta_vp.size
        self.vp = slice(N_SCALARS, N_SCALARS + n_vp)
        self.vm = slice(N_SCALARS + n_vp, len(self.base))
        self.direct, self.effect, self.derived = [], [], {}
        for j, name in enumerate(spec.free):
            if name in DERIVED:
                self.derived[name] = j
            elif name in _EFFECT_PARAMS:
                c, k, p = _EFFECT_PARAMS[name]
                self.effect.append((j, c.slot + k, p.to_si))
            else:
                if name not in names:
                    raise ValueError(f"{name!r} is not a parameter of these HstParams")
                self.direct.append((j, names.index(name)))

    def __call__(self, X: np.ndarray):
        m = X.shape[0]
        thetas = np.tile(self.base, (m, 1))
        for j, i in self.direct:
            thetas[:, i] = X[:, j]
        dv = self.derived
        if "V_over_beta" in dv:
            thetas[:, I_V] = X[:, dv["V_over_beta"]] * thetas[:, I_BETA]
        if "eta_vp_scale" in dv:
            thetas[:, self.vp] *= X[:, dv["eta_vp_scale"]][:, None]
        if "eta_vm_scale" in dv:
            thetas[:, self.vm] *= X[:, dv["eta_vm_scale"]][:, None]
        effs = np.tile(self.eff, (m, 1))
        for j, i, to_si in self.effect:
            effs[:, i] = X[:, j] * to_si
        pumps = np.empty((m, 2))
        pumps[:, 0] = X[:, dv["pump_gain"]] if "pump_gain" in dv else 1.0
        pumps[:, 1] = (X[:, dv["pump_offset"]] if "pump_offset" in dv else 0.0) * thetas[:, I_DPMAX]
        return np.ascontiguousarray(thetas), np.ascontiguousarray(effs), pumps


def _is_table_name(name: str) -> bool:
    return (name.startswith("eta_vp[") or name.startswith("eta_vm[")) and name.endswith("]")


def _effect_vec(effects) -> np.ndarray:
    if isinstance(effects, np.ndarray):
        if effects.shape != (N_EFFECT_PARAMS,):
            raise ValueError(
                f"an effect vector must have {N_EFFECT_PARAMS} elements, got {effects.shape}"
            )
        return effects.astype(float).copy()
    return effect_vector(list(effects))


def _check_effect_params(spec: GreyBoxSpec, effects) -> None:
    wanted = [n for n in spec.free if n in _EFFECT_PARAMS]
    if not wanted or isinstance(effects, np.ndarray):
        return
    on = {e.name for e in parse_effects(list(effects))}
    for n in wanted:
        if _EFFECT_PARAMS[n][0].name not in on:
            raise ValueError(
                f"{n!r} is free but effect {_EFFECT_PARAMS[n][0].name!r} is not switched on in effects"
            )


def _scales(runs: Sequence[GreyBoxInputs], weights) -> dict[str, float]:
    if isinstance(weights, str):
        if weights != "std":
            raise ValueError(f"weights must be 'std' or a mapping of scales, got {weights!r}")
        out = {}
        for s in TARGETS:
            sd = float(np.concatenate([getattr(r, s) for r in runs]).std())
            if not sd > 0:
                raise ValueError(
                    f"measured {s} is constant over the data: give its scale in weights"
                )
            out[s] = sd
        return out
    missing = set(TARGETS) - set(weights)
    if missing:
        raise ValueError(f"weights lacks the scale of {sorted(missing)}")
    out = {s: float(weights[s]) for s in TARGETS}
    for s, v in out.items():
        if not v > 0:
            raise ValueError(f"the scale of {s} must be positive (inf drops it), got {v}")
    return out


def _covariance(J: np.ndarray, sigma2: float):
    """``σ² (JᵀJ)⁻¹`` by SVD (pseudo-inverse for a singular J) and the column-scaled SVD."""
    J = np.asarray(J, dtype=float)
    _, s, vt = np.linalg.svd(J, full_matrices=False)
    tol = s.max() * max(J.shape) * np.finfo(float).eps if s.size else 0.0
    inv_s2 = np.where(s > tol, 1.0 / np.where(s > tol, s, 1.0) ** 2, 0.0)
    cov = sigma2 * (vt.T * inv_s2) @ vt
    col = np.linalg.norm(J, axis=0)
    Jn = J / np.where(col > 0, col, 1.0)
    _, sn, vtn = np.linalg.svd(Jn, full_matrices=False)
    return cov, sn / (sn.max() if sn.size and sn.max() > 0 else 1.0), vtn, col


def _identifiability_warnings(names, corr, sv, vt, col_norm) -> list[str]:
    out = []
    for i, n in enumerate(names):
        if col_norm[i] == 0.0:
            out.append(f"non-identifiable: {n} has no effect on the simulated p, omega_p, omega_m")
    d = len(names)
    for i in range(d):
        for j in range(i + 1, d):
            if abs(corr[i, j]) > _CORR_WARN:
                out.append(
                    f"poorly identifiable: {names[i]} and {names[j]} are correlated "
                    f"(rho = {corr[i, j]:+.4f}); the data do not separate them"
                )
    for k, s in enumerate(sv):
        if s < _SV_WARN:
            v = vt[k]
            big = [f"{names[i]} ({v[i]:+.2f})" for i in np.argsort(-np.abs(v)) if abs(v[i]) > 0.3]
            out.append(
                f"non-identifiable direction (relative singular value {s:.1e} of the scaled Jacobian): {', '.join(big)}"
            )
    return out


def _check_options(
    runs: list[GreyBoxInputs], td, method: str, multiple_shooting: float | None
) -> float | None:
    """Refuse runs and options :func:`estimate_greybox` cannot honour; the multiple-shooting
    segment length [s] (None: one free run per run)."""
    if not runs:
        raise ValueError("estimate_greybox needs at least one run")
    for r in runs:
        if not r.has_states:
            raise ValueError(f"run {r.name!r} has no measured p, omega_p and omega_m")
    dts = [r.dt for r in runs]
    if max(dts) - min(dts) > 1e-9 * max(dts):
        raise ValueError(f"all runs must have the same sample interval, got {sorted(set(dts))}")
    if td is not None and len(td) != len(runs):
        raise ValueError(f"td has {len(td)} series for {len(runs)} runs")
    if method not in ("trf", "dogbox"):
        raise ValueError(f"method must be 'trf' or 'dogbox' (bounded), got {method!r}")
    reinit = None if multiple_shooting is None else float(multiple_shooting)
    if reinit is not None and not reinit > 0:
        raise ValueError(
            f"multiple_shooting must be a positive segment length [s], got {multiple_shooting}"
        )
    return reinit


def _start(
    spec: GreyBoxSpec, params0: HstParams, effects, start: Mapping[str, float] | None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bounds and start values of the free parameters: ``params0``'s values overridden by
    ``start``, each checked to lie inside its bounds."""
    names = spec.free
    lo, hi = spec.bounds(params0)
    x0 = spec.values(params0, effects)
    for k, v in (start or {}).items():
        if k not in names:
            raise ValueError(f"start value for {k!r}, which is not free")
        x0[names.index(k)] = float(v)
    for n, v, a, b in zip(names, x0, lo, hi):
        if not (a <= v <= b):
            raise ValueError(f"start value {n} = {v:g} is outside its bounds [{a:g}, {b:g}]")
    return lo, hi, x0


def _solve_stages(
    problem: GreyBoxProblem, reinit: float | None, refine: bool, options: dict
) -> tuple[OptimizeResult, list[dict[str, Any]]]:
    """The free-run fit, or a multiple-shooting fit refined (``refine``) on the free run; the
    last solution and a record of each stage."""
    scaling = problem.scaling
    z_lo, z_hi = scaling.z_lo, scaling.z_hi
    stages = []
    if reinit is not None:
        sol = problem.solve(scaling.z0, reinit, "multiple_shooting", options)
        stages.append(_stage_record("multiple_shooting", sol))
        problem.history.append(float(sol.cost))
        if not refine:
            return sol, stages
        z_ms = np.clip(sol.x, z_lo + 1e-10 * (z_hi - z_lo), z_hi - 1e-10 * (z_hi - z_lo))
        sol = problem.solve(z_ms, None, "free_run", options)
    else:
        sol = problem.solve(scaling.z0, None, "free_run", options)
    stages.append(_stage_record("free_run", sol))
    return sol, stages


def _stage_record(stage: str, sol: OptimizeResult) -> dict[str, Any]:
    return {
        "stage": stage,
        "nfev": int(sol.nfev),
        "cost": float(sol.cost),
        "message": str(sol.message),
    }


def _uncertainty(J: np.ndarray, r: np.ndarray, dxdz: np.ndarray, d: int) -> _Uncertainty:
    """``cov = σ² (JᵀJ)⁻¹`` carried from ``z`` to the parameters' units, ``σ² = Σr²/(N − d)``."""
    sigma2 = float(r @ r) / max(r.size - d, 1)
    cov_z, sv_scaled, vt_scaled, col_norm = _covariance(J, sigma2)
    cov = cov_z * np.outer(dxdz, dxdz)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return _Uncertainty(sigma2, cov, se, corr, (sv_scaled, vt_scaled, col_norm))


def _bound_warnings(names, x_hat, lo, hi) -> list[str]:
    """A warning for each estimate at one of its bounds."""
    out = []
    for n, v, a, b in zip(names, x_hat, lo, hi):
        if np.isclose(v, a, rtol=1e-6, atol=1e-12 * max(abs(a), abs(b), 1e-300)) or np.isclose(
            v, b, rtol=1e-6, atol=0.0
        ):
            out.append(
                f"{n} = {v:g} is at its bound [{a:g}, {b:g}]: the optimum may lie outside and "
                "its standard error is not meaningful"
            )
    return out


def _info(
    problem: GreyBoxProblem,
    sol: OptimizeResult,
    stages: list[dict[str, Any]],
    unc: _Uncertainty,
    weights,
    method: str,
    reinit: float | None,
    refine: bool,
    substeps: int,
) -> dict[str, Any]:
    """The result's ``info``: method, options, what drove Td and TL, the stages."""
    loop, tl_loop, td, runs = problem.td_loop, problem.tl_loop, problem.td, problem.runs
    return {
        "method": method,
        "criterion": "simulation error on p, omega_p, omega_m (normalised)",
        "weights": weights if isinstance(weights, str) else dict(weights),
        "multiple_shooting": reinit,
        "substeps": int(substeps),
        "td": "model" if loop is not None else ("series" if td is not None else "probable"),
        "tl": "model"
        if tl_loop is not None
        else ("consistent" if any(r.consistent_T_L for r in runs) else "given"),
        "td_family": None if loop is None else loop.family,
        "n_runs": len(runs),
        "nfev": int(sol.nfev),
        "njev": None if sol.njev is None else int(sol.njev),
        "singular_values_scaled_jacobian": unc.scaled_svd[0].tolist(),
        "initial_state": "measured at sample 0 of every run; Td model history from the probable Td",
        "stages": stages,
        "refine": bool(refine),
    }
