"""Maximum-likelihood estimation of the HST's physical parameters through the observer.

The prediction-error method of stochastic grey-box models (Kristensen, Madsen and Jørgensen,
"Parameter estimation in stochastic grey-box models", Automatica 40(2), 2004; CTSM): the
observer's extended Kalman filter (:func:`hstid.complete.observer.run_observer`) on the
complete model of the thesis (§3.7, eqs 3.13–3.16) with the ground torque TL and the engine
torque Td as Gauss–Markov states yields, for every training run, the negative log-likelihood
of the readings

    −ln L(θ) = ½ Σ_k Σ_j [ln(2π s_kj) + ε_kj² / s_kj]

over the sequential innovations ``ε`` and their variances ``s``. The estimate minimises its
sum over the training runs (each run filtered from its own initial state: the first readings,
the torques at their means) over

- *physical* parameters, named as in :class:`hstid.complete.estimation.GreyBoxSpec`
  (``V_over_beta`` [m³/Pa] — the hose capacitance V/β with β fixed, so ``V`` follows —,
  ``J_mw`` [kg·m²], ``mu_m``, ``mu_p`` [N·m·s/rad], ``pump_gain`` [1], ``pump_offset``
  [fraction of D_p_max], …);
- the means of TL and Td as a free constant *per run* (``T_L_mean[run]``, ``T_d_mean[run]``
  [N·m]). In the observer of the stage the means are the probable torques of eqs 6.3 and
  6.5, computed with the model's own μm and μp: a wrong μm then moves the TL mean with it
  and the likelihood cannot tell the two apart. A free constant leaves the friction to be
  seen in how the motor torque follows the speed;
- optionally noise intensities of :class:`~hstid.complete.observer.ObserverNoise`
  (``tl_std`` [N·m], ``pressure_std`` [Pa], …), named ``noise.<field>``.

With noise intensities free, the physical parameters and torque means are first estimated
with the noises held at their start values, and the joint estimate starts from there. Each
estimate is a bounded Gauss–Newton search (Fisher scoring, Levenberg–Marquardt damped),
checked by a bounded quasi-Newton search (L-BFGS-B) from where it stopped and finished anew
by Gauss–Newton if that found a lower −ln L. The unknowns are ``z = log(x / x0)`` for a
parameter with a positive box, ``z = x / x_typ`` otherwise (the transform of the simulation-error estimate,
:class:`hstid.complete.estimation.ParameterScaling`). At every sample the readings' joint
innovation ``e_k`` and its covariance ``S_k = H P_{k|k−1} Hᵀ + R`` give the likelihood term
``½ (ln det 2πS_k + e_kᵀ S_k⁻¹ e_k)`` (the same sum the filter accumulates reading by
reading); their sensitivities to each unknown, by forward differences over a fifth of its
standard error in ``z`` (within :data:`SENSITIVITY_STEP`), give the gradient and the Fisher information

    F_ij = Σ_k [ ∂_i e_kᵀ S_k⁻¹ ∂_j e_k + ½ tr(S_k⁻¹ ∂_i S_k S_k⁻¹ ∂_j S_k) ],

the expected Hessian of ``−ln L``. The step is not infinitesimal on purpose: the model's
efficiency tables are bilinear (Tables 6.1, 6.2), so ``−ln L`` has kinks at the scale of a
newton-metre of TL mean that a tiny difference step would read as curvature.

Standard errors are robust: the sandwich ``F⁻¹ B F⁻¹`` of quasi-maximum likelihood (White,
"Maximum likelihood estimation of misspecified models", Econometrica 50(1), 1982), ``B`` the
long-run covariance of the per-sample scores with a Bartlett window as long as the torque
states' correlation time (:func:`robust_window`). ``F⁻¹`` alone holds only if the
stochastic model is the plant's; on a machine it is an approximation (a governor for a
Gauss–Markov engine torque, a ground for a Gauss–Markov TL, filtered readings for white
ones), the innovations stay correlated and ``F⁻¹`` understates the uncertainty, while the
sandwich carries that correlation. ``F⁻¹``'s standard errors are kept beside
(``std_errors_model``). A parameter whose standard error exceeds its value,
whose correlation with another exceeds :data:`CORRELATION_LIMIT`, that lies in a direction
the data do not inform, or that sits at its bound, is reported as not identifiable with the
reason.

Pure numerics: arrays in, arrays out; no files.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize

from ..physics.params import HstParams
from .estimation import GreyBoxSpec, ParameterScaling
from .observer import (
    SENSOR_STATE,
    SENSORS,
    ObserverInputs,
    ObserverModel,
    ObserverNoise,
    ObserverReadings,
    run_observer,
)

__all__ = [
    "CORRELATION_LIMIT",
    "MAX_STEP",
    "SENSITIVITY_STEP",
    "QUASI_NEWTON_STEP",
    "DEFAULT_PHYSICAL",
    "NOISE_FIELDS",
    "MLRun",
    "MLSpec",
    "MLResult",
    "estimate_ml",
    "neg_log_likelihood",
    "robust_window",
    "start_means",
]

#: Physical parameters estimated by default.
DEFAULT_PHYSICAL = ("V_over_beta", "J_mw", "mu_m", "mu_p", "pump_gain", "pump_offset")
#: Noise intensities that may be estimated (fields of ObserverNoise), each as ``noise.<field>``.
NOISE_FIELDS = (
    "pressure_std",
    "speed_jitter_std",
    "pump_torque_std",
    "motor_torque_std",
    "flow_std",
    "tl_std",
    "td_std",
)
#: Above this |correlation| two parameters are reported as not identifiable.
CORRELATION_LIMIT = 0.95
#: Range of the forward-difference steps of the innovation sensitivities, in the scaled
#: unknowns ``z``: a fifth of each unknown's standard error from the last Fisher information,
#: within this range (the upper end is also the first step).
SENSITIVITY_STEP = (1e-4, 1e-2)
#: Forward-difference step of the innovation sensitivities in the quasi-Newton phase, in ``z``.
QUASI_NEWTON_STEP = 1e-3
#: Longest step of one unknown per iteration, in ``z`` (0.5: a factor 1.65 on a log-scaled
#: parameter): far from the optimum the Gauss–Newton model of −ln L is poor, and a friction
#: thrown against its floor would find no way back.
MAX_STEP = 0.5
#: Positive lower bounds for the frictions, so that they are log-scaled [N·m·s/rad].
_FRICTION_FLOOR = 1e-3
#: Box of a per-run torque mean [N·m].
_MEAN_BOX = (-5.0e3, 5.0e3)
#: Box of a noise intensity, as factors of its start value.
_NOISE_BOX = (1e-2, 1e2)


@dataclass(frozen=True)
class MLRun:
    """One training run as the filter sees it: known inputs, readings, a name."""

    inputs: ObserverInputs
    readings: ObserverReadings
    name: str = "run"


@dataclass(frozen=True)
class MLSpec:
    """What the likelihood is maximised over; everything else stays at the start values.

    Attributes
    ----------
    physical : tuple of str
        Free physical parameters (names of :class:`~hstid.complete.estimation.GreyBoxSpec`).
    run_means : tuple of str
        Torque means free per run: any of ``"T_L_mean"``, ``"T_d_mean"``.
    noise : tuple of str
        Free noise intensities, fields of :data:`NOISE_FIELDS`.
    lower, upper : mapping of str -> float
        Bounds overriding the defaults, by parameter name (physical or ``noise.<field>``).
    """

    physical: tuple[str, ...] = DEFAULT_PHYSICAL
    run_means: tuple[str, ...] = ("T_L_mean", "T_d_mean")
    noise: tuple[str, ...] = ()
    lower: Mapping[str, float] = field(default_factory=dict)
    upper: Mapping[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        bad = [m for m in self.run_means if m not in ("T_L_mean", "T_d_mean")]
        if bad:
            raise ValueError(f"unknown run mean {bad[0]!r}; choose from T_L_mean, T_d_mean")
        bad = [n for n in self.noise if n not in NOISE_FIELDS]
        if bad:
            raise ValueError(
                f"unknown noise intensity {bad[0]!r}; choose from {', '.join(NOISE_FIELDS)}"
            )
        if self.physical:
            GreyBoxSpec(tuple(self.physical))

    def names(self, runs: Sequence[MLRun]) -> tuple[str, ...]:
        """Every free parameter in vector order: physical, then each run's means, then noises.

        Parameters
        ----------
        runs : sequence of MLRun
            Training runs.
        """
        means = tuple(f"{m}[{r.name}]" for r in runs for m in self.run_means)
        return tuple(self.physical) + means + tuple(f"noise.{n}" for n in self.noise)

    def physical_spec(self, params: HstParams) -> GreyBoxSpec:
        """The physical part as a GreyBoxSpec, frictions floored above zero (log-scaled).

        Parameters
        ----------
        params : HstParams
            Nominal parameters.
        """
        lo = [
            self.lower.get(n, _FRICTION_FLOOR if n in ("mu_m", "mu_p", "K_m", "K_p") else None)
            for n in self.physical
        ]
        hi = [self.upper.get(n) for n in self.physical]
        return GreyBoxSpec(tuple(self.physical), lower=lo, upper=hi)


@dataclass(frozen=True)
class MLResult:
    """What :func:`estimate_ml` returns.

    Attributes
    ----------
    params : HstParams
        Start parameters with the physical estimates applied (V from V/β with β fixed).
    pump : dict
        ``pump_gain`` [1] and ``pump_offset`` [fraction of D_p_max].
    noise : ObserverNoise
        Noise intensities at the estimate.
    run_means : dict of str -> dict
        Per run ``{"T_L_mean": …, "T_d_mean": …}`` [N·m] (estimated or the start values).
    names, units : tuple of str
        Free parameters in the order of the matrices, and their units.
    estimates, initial : dict of str -> float
    std_errors : dict of str -> float
        Robust standard errors (the sandwich covariance, module docstring).
    std_errors_model : dict of str -> float
        Standard errors from the Fisher information alone (valid if the stochastic model is
        the plant's).
    bounds : dict of str -> (float, float)
    covariance, correlation : ndarray (d, d)
        Sandwich covariance at the estimate in the parameters' units; correlations.
    identifiable : dict of str -> str or None
        None for an identified parameter, else why it is not (σ above the value, a
        correlation above :data:`CORRELATION_LIMIT`, no information, at a bound).
    neg_log_likelihood : float
        −ln L at the estimate, summed over the runs.
    neg_log_likelihood_start : float
    n_readings : int
    n_evaluations : int
        Filter runs over all training runs (the sensitivities included).
    n_iterations : int
    time : float
        Wall time [s].
    success : bool
    message : str
    warnings : list of str
    """

    params: HstParams
    pump: dict[str, float]
    noise: ObserverNoise
    run_means: dict[str, dict[str, float]]
    names: tuple[str, ...]
    units: tuple[str, ...]
    estimates: dict[str, float]
    std_errors: dict[str, float]
    std_errors_model: dict[str, float]
    initial: dict[str, float]
    bounds: dict[str, tuple[float, float]]
    covariance: np.ndarray
    correlation: np.ndarray
    identifiable: dict[str, str | None]
    neg_log_likelihood: float
    neg_log_likelihood_start: float
    n_readings: int
    n_evaluations: int
    n_iterations: int
    time: float
    success: bool
    message: str
    warnings: list[str] = field(default_factory=list)
    effects: np.ndarray | None = None

    def model(self, run_name: str, dt: float, substeps: int) -> ObserverModel:
        """The observer's model of one training run at the estimate.

        Parameters
        ----------
        run_name : str
            Training run.
        dt : float
            Sample interval [s].
        substeps : int
            Integration substeps per sample.
        """
        m = self.run_means[run_name]
        return ObserverModel(
            self.params,
            self.noise,
            m["T_L_mean"],
            m["T_d_mean"],
            dt,
            substeps,
            self.pump["pump_gain"],
            self.pump["pump_offset"],
            self.effects,
        )


def neg_log_likelihood(model: ObserverModel, run: MLRun) -> tuple[float, int]:
    """−ln L of one run's readings under ``model`` (inf if the filter left the envelope), and
    the number of readings.

    Parameters
    ----------
    model : ObserverModel
    run : MLRun
    """
    with np.errstate(all="ignore"):
        res = run_observer(model, run.inputs, run.readings, smooth=False)
    return float(res.filtered.neg_log_likelihood), int(res.filtered.n_readings)


def start_means(
    params: HstParams, run: MLRun, *, pump_gain: float = 1.0, pump_offset: float = 0.0
) -> dict[str, float]:
    """Start values of a run's torque means [N·m]: eqs 6.5 and 6.3 (§6.4, inertia left out)
    with ``params``, averaged over the samples where both speeds were read.

    Parameters
    ----------
    params : HstParams
    run : MLRun
    pump_gain : float
        Gain on the displacement command [1].
    pump_offset : float
        Displacement offset [m³/rad].
    """
    y, mask = run.readings.y, run.readings.mask
    at = mask[:, 0] & mask[:, 1] & mask[:, 2]
    if not at.any():
        raise ValueError(f"run {run.name!r} has no sample with p and both speeds read")
    dp = y[at, 0] - run.inputs.p_return[at]
    wp, wm = y[at, 1], y[at, 2]
    d_p = np.clip(
        pump_gain * run.inputs.D_p_cmd[at] + pump_offset * params.D_p_max, 0.0, params.D_p_max
    )
    tl = params.eta_tm * run.inputs.D_m[at] * dp - params.mu_m * wm - params.K_m * np.sign(wm)
    td = params.mu_p * wp + params.K_p * np.sign(wp) + d_p * dp / params.eta_tp
    return {"T_L_mean": float(np.mean(tl)), "T_d_mean": float(np.mean(td))}


def estimate_ml(
    runs: Sequence[MLRun],
    params0: HstParams,
    noise0: ObserverNoise,
    spec: MLSpec = MLSpec(),
    *,
    dt: float,
    substeps: int = 2,
    pump0: Mapping[str, float] | None = None,
    means0: Mapping[str, Mapping[str, float]] | None = None,
    max_iterations: int = 60,
    tolerance: float = 2e-2,
    on_iteration: Callable[[dict], None] | None = None,
    effects: np.ndarray | None = None,
) -> MLResult:
    """Maximum-likelihood estimate of ``spec``'s parameters through the observer's filter.

    Parameters
    ----------
    runs : sequence of MLRun
        Training runs (names unique), filtered one after another, each from its first readings.
    params0 : HstParams
        Start values; every parameter not free stays at its value here.
    noise0 : ObserverNoise
        Noise intensities (start values of the free ones).
    spec : MLSpec
    dt : float
        Sample interval of the runs [s].
    substeps : int
        Integrator substeps per sample.
    pump0 : mapping, optional
        Start ``pump_gain`` [1] and ``pump_offset`` [fraction of D_p_max] (default 1, 0).
    means0 : mapping run -> {"T_L_mean", "T_d_mean"}, optional
        Start torque means per run (default :func:`start_means`).
    max_iterations : int
        Gauss–Newton iterations at most.
    tolerance : float
        Converged when the decrease of −ln L the next step predicts, or the last step
        achieved, is below this [1] (a few hundredths: far below what moves an estimate by a
        standard error, above the ripple of the bilinear tables).
    on_iteration : callable, optional
        Called after every iteration with ``{"iteration", "neg_log_likelihood", "time"}``.
    effects : ndarray (N_EFFECT_PARAMS,), optional
        Effect vector [SI, per parameter] (:mod:`hstid.physics.effects`) the observer acts with,
        held at its values (none of its parameters is estimated); None: every effect off.

    Returns
    -------
    MLResult
    """
    t_start = time.perf_counter()
    runs = list(runs)
    _check_runs(runs)
    first = None
    if spec.physical and spec.noise:
        first = _physical_first(
            runs,
            params0,
            noise0,
            spec,
            dt,
            substeps,
            pump0,
            means0,
            max_iterations,
            tolerance,
            effects,
        )
        params0, pump0, means0 = first.params, first.pump, first.run_means
    pump0 = {"pump_gain": 1.0, "pump_offset": 0.0, **(pump0 or {})}
    phys = spec.physical_spec(params0) if spec.physical else None
    names = spec.names(runs)
    x0, lo, hi, units = _start_and_box(spec, phys, runs, params0, noise0, pump0, means0)
    tr = ParameterScaling(x0, lo, hi)
    unpack = _Unpacker(spec, phys, runs, params0, noise0, pump0, means0, dt, substeps, effects)
    count = {"evaluations": 0}

    def terms(z: np.ndarray) -> list[_Innovations] | None:
        count["evaluations"] += 1
        out = []
        for run, model in zip(runs, unpack.models(tr.x(z))):
            inn = _innovations(model, run)
            if inn is None:
                return None
            out.append(inn)
        return out

    z = tr.z0.copy()
    cur = terms(z)
    if cur is None:
        raise ValueError(
            "the filter leaves the physical envelope at the start values: start from other parameters"
        )
    nll_start = first.neg_log_likelihood_start if first is not None else sum(t.nll for t in cur)
    n_readings = sum(t.n_readings for t in cur)
    progress = _Progress(on_iteration, names, tr, t_start)
    gn = _gauss_newton(terms, z, cur, tr, max_iterations, tolerance, progress)
    # Fisher scoring can stop where its quadratic model sees no decrease although a lower
    # −ln L lies further on; a quasi-Newton search from there either finds it (and Gauss–Newton
    # finishes anew) or confirms the point.
    z_qn, cur_qn = _quasi_newton(
        terms, gn.z, tr, sum(t.nll for t in gn.cur), max_iterations, tolerance
    )
    if sum(t.nll for t in cur_qn) < sum(t.nll for t in gn.cur) - tolerance:
        gn = _gauss_newton(terms, z_qn, cur_qn, tr, max_iterations, tolerance, progress)
    z, cur, message, success = gn.z, gn.cur, gn.message, gn.success
    _, fisher, contributions = _scores(
        terms, z, cur, tr, _sensitivity_steps(gn.fisher), per_sample=True
    )
    x_hat = tr.x(z)
    _, _, se_model, _ = _covariance(fisher, tr.dxdz(z))
    window = robust_window(noise0, dt)
    cov, corr, se, informed = _covariance(
        fisher, tr.dxdz(z), _robust_score_covariance(contributions, window)
    )
    reasons = _identifiability(names, x_hat, se, corr, informed, lo, hi)
    warnings = [f"not identifiable: {n}: {why}" for n, why in reasons.items() if why]
    if not success:
        warnings.append(f"the optimiser stopped without convergence: {message}")
    params, pump, noise, means = unpack.parts(x_hat)
    return MLResult(
        params=params,
        pump=pump,
        noise=noise,
        run_means=means,
        names=names,
        units=units,
        estimates=dict(zip(names, map(float, x_hat))),
        std_errors=dict(zip(names, map(float, se))),
        std_errors_model=dict(zip(names, map(float, se_model))),
        initial=dict(zip(names, map(float, x0))),
        bounds={n: (float(a), float(b)) for n, a, b in zip(names, lo, hi)},
        covariance=cov,
        correlation=corr,
        identifiable=reasons,
        neg_log_likelihood=float(sum(t.nll for t in cur)),
        neg_log_likelihood_start=float(nll_start),
        n_readings=int(n_readings),
        n_evaluations=int(count["evaluations"]) + (first.n_evaluations if first else 0),
        n_iterations=int(progress.count),
        time=time.perf_counter() - t_start,
        success=bool(success),
        message=message,
        warnings=warnings,
        effects=None if effects is None else np.asarray(effects, dtype=float),
    )


# --------------------------------------------------------------------------- helpers

_LOG_2PI = float(np.log(2.0 * np.pi))


def _check_runs(runs: Sequence[MLRun]) -> None:
    if not runs:
        raise ValueError("the maximum-likelihood estimate needs at least one training run")
    names = [r.name for r in runs]
    if len(set(names)) != len(names):
        raise ValueError(f"training runs must have distinct names, got {names}")


def _start_and_box(spec, phys, runs, params0, noise0, pump0, means0):
    """Start vector, box and units of every free parameter (order of :meth:`MLSpec.names`)."""
    x0, lo, hi, units = [], [], [], []
    if phys is not None:
        v = phys.values(params0)
        for j, n in enumerate(phys.free):
            if n in pump0:
                v[j] = pump0[n]
        a, b = phys.bounds(params0)
        x0 += list(v)
        lo += list(a)
        hi += list(b)
        units += list(phys.units())
    for r in runs:
        m = _run_start(r, params0, pump0, means0)
        for name in spec.run_means:
            x0.append(m[name])
            lo.append(_MEAN_BOX[0])
            hi.append(_MEAN_BOX[1])
            units.append("N*m")
    for n in spec.noise:
        v = float(getattr(noise0, n))
        x0.append(v)
        lo.append(spec.lower.get(f"noise.{n}", v * _NOISE_BOX[0]))
        hi.append(spec.upper.get(f"noise.{n}", v * _NOISE_BOX[1]))
        units.append(_NOISE_UNITS[n])
    x0, lo, hi = np.array(x0, float), np.array(lo, float), np.array(hi, float)
    bad = [i for i in range(len(x0)) if not (lo[i] <= x0[i] <= hi[i])]
    if bad:
        i = bad[0]
        raise ValueError(
            f"start value {spec.names(runs)[i]} = {x0[i]:g} is outside its box [{lo[i]:g}, {hi[i]:g}]"
        )
    return x0, lo, hi, tuple(units)


_NOISE_UNITS = {
    "pressure_std": "Pa",
    "speed_jitter_std": "rad/s",
    "pump_torque_std": "N*m",
    "motor_torque_std": "N*m",
    "flow_std": "m^3/s",
    "tl_std": "N*m",
    "td_std": "N*m",
}


def _run_start(run: MLRun, params0: HstParams, pump0, means0) -> dict[str, float]:
    if means0 is not None and run.name in means0:
        return {k: float(v) for k, v in means0[run.name].items()}
    return start_means(params0, run, pump_gain=pump0["pump_gain"], pump_offset=pump0["pump_offset"])


class _Unpacker:
    """Free values → the observer's model of every run (parameters, pump map, means, noise)."""

    def __init__(
        self, spec, phys, runs, params0, noise0, pump0, means0, dt, substeps, effects
    ) -> None:
        self.spec, self.phys, self.runs = spec, phys, runs
        self.effects = None if effects is None else np.asarray(effects, dtype=float)
        self.params0, self.noise0, self.pump0 = params0, noise0, dict(pump0)
        self.means0 = {r.name: _run_start(r, params0, pump0, means0) for r in runs}
        self.dt, self.substeps = float(dt), int(substeps)
        self.n_phys = len(spec.physical)

    def parts(self, x: np.ndarray):
        """``(params, pump, noise, run_means)`` at the free values ``x``."""
        params, pump = self.params0, dict(self.pump0)
        if self.phys is not None:
            params, _, applied = self.phys.apply(self.params0, x[: self.n_phys])
            for k in ("pump_gain", "pump_offset"):
                if k in self.phys.free:
                    pump[k] = applied[k]
        k = self.n_phys
        means = {}
        for r in self.runs:
            m = dict(self.means0[r.name])
            for name in self.spec.run_means:
                m[name] = float(x[k])
                k += 1
            means[r.name] = m
        noise = dataclasses.replace(
            self.noise0, **{n: float(x[k + i]) for i, n in enumerate(self.spec.noise)}
        )
        return params, pump, noise, means

    def models(self, x: np.ndarray) -> list[ObserverModel]:
        params, pump, noise, means = self.parts(x)
        return [
            ObserverModel(
                params,
                noise,
                means[r.name]["T_L_mean"],
                means[r.name]["T_d_mean"],
                self.dt,
                self.substeps,
                pump["pump_gain"],
                pump["pump_offset"],
                self.effects,
            )
            for r in self.runs
        ]


@dataclass(frozen=True)
class _Innovations:
    """One run's joint innovations, grouped by which sensors read at a sample: per group the
    innovations ``e`` (m, q), their covariances ``S`` (m, q, q), the samples they belong to
    ``rows`` (m,), and ``−ln L`` of the run over its ``n_samples`` samples."""

    groups: tuple[tuple[np.ndarray, np.ndarray], ...]
    nll: float
    n_readings: int
    rows: tuple[np.ndarray, ...] = ()
    n_samples: int = 0


def _innovations(model: ObserverModel, run: MLRun) -> _Innovations | None:
    """The joint innovations of one run (None if the filter left the envelope)."""
    with np.errstate(all="ignore"):
        res = run_observer(model, run.inputs, run.readings, smooth=False).filtered
    if res.valid < run.inputs.n or not np.isfinite(res.neg_log_likelihood):
        return None
    mask = run.readings.mask
    r = model.noise.reading_variance()
    state = np.array([SENSOR_STATE[s] for s in SENSORS])
    groups, group_rows, nll = [], [], 0.0
    for pattern in np.unique(mask, axis=0):
        if not pattern.any():
            continue
        rows = np.flatnonzero(np.all(mask == pattern, axis=1))
        cols = state[pattern]
        e = run.readings.y[np.ix_(rows, np.flatnonzero(pattern))] - res.x_pred[np.ix_(rows, cols)]
        S = res.P_pred[rows][:, cols][:, :, cols] + np.diag(r[pattern])[None, :, :]
        _, logdet = np.linalg.slogdet(S)
        quad = np.einsum("mi,mi->m", e, np.linalg.solve(S, e[:, :, None])[:, :, 0])
        nll += 0.5 * float(np.sum(cols.size * _LOG_2PI + logdet + quad))
        groups.append((e, S))
        group_rows.append(rows)
    return _Innovations(tuple(groups), nll, int(mask.sum()), tuple(group_rows), int(mask.shape[0]))


def _scores(
    terms,
    z: np.ndarray,
    cur: list[_Innovations],
    tr: ParameterScaling,
    steps: np.ndarray,
    *,
    information: bool = True,
    per_sample: bool = False,
):
    """Gradient of −ln L and Fisher information in ``z`` (None without ``information``) from
    forward-difference sensitivities (steps ``steps`` in ``z``) of the innovations and their
    covariances (module docstring); with ``per_sample`` also each run's score contributions
    per sample, a list of (n_samples, d) arrays (:func:`_robust_score_covariance`)."""
    d = z.size
    grad = np.zeros(d)
    fisher = np.zeros((d, d)) if information else None
    contributions = [np.zeros((t.n_samples, d)) for t in cur] if per_sample else None
    owners = [(k, rows) for k, t in enumerate(cur) for rows in t.rows]
    de: list[list[np.ndarray]] = []
    dS: list[list[np.ndarray]] = []
    for i in range(d):
        h = steps[i] if z[i] + steps[i] <= tr.z_hi[i] else -steps[i]
        zi = z.copy()
        zi[i] += h
        moved = terms(zi)
        if moved is None:
            zi[i] = z[i] - h
            h = -h
            moved = terms(zi)
        if moved is None:
            raise ValueError(
                f"the filter leaves the physical envelope on both sides of unknown {i}: cannot take its sensitivity"
            )
        de.append([(m_e - c_e) / h for (m_e, _), (c_e, _) in _pairs(moved, cur)])
        dS.append([(m_s - c_s) / h for (_, m_s), (_, c_s) in _pairs(moved, cur)])
    for g, (e, S) in enumerate(_flat(cur)):
        Sinv = np.linalg.inv(S)
        a = np.einsum("mij,mj->mi", Sinv, e)  # S⁻¹ e
        SdS = [np.einsum("mij,mjk->mik", Sinv, dS[i][g]) for i in range(d)]  # S⁻¹ ∂S
        for i in range(d):
            per_row = (
                np.einsum("mi,mi->m", de[i][g], a)
                + 0.5 * np.trace(SdS[i], axis1=1, axis2=2)
                - 0.5 * np.einsum("mi,mij,mj->m", a, dS[i][g], a)
            )
            grad[i] += float(np.sum(per_row))
            if contributions is not None:
                run, rows = owners[g]
                contributions[run][rows, i] += per_row
            if fisher is None:
                continue
            wi = np.einsum("mij,mj->mi", Sinv, de[i][g])
            for j in range(i, d):
                v = float(
                    np.sum(
                        np.einsum("mi,mi->m", wi, de[j][g])
                        + 0.5 * np.einsum("mij,mji->m", SdS[i], SdS[j])
                    )
                )
                fisher[i, j] = fisher[j, i] = v
    if per_sample:
        return grad, fisher, contributions
    return grad, fisher


def robust_window(noise: ObserverNoise, dt: float) -> int:
    """Largest lag of the robust score covariance [samples]: the longest correlation time of
    the model's torque states, over which a misfit of the stochastic model keeps the
    innovations correlated.

    Parameters
    ----------
    noise : ObserverNoise
    dt : float
        Sample interval [s].
    """
    tau = max(noise.tl_time_constant, noise.td_time_constant)
    return max(1, int(math.ceil(tau / dt))) if math.isfinite(tau) else 2**31


def _physical_first(
    runs, params0, noise0, spec, dt, substeps, pump0, means0, iterations, tol, effects
):
    """Start values of the joint estimate: the physical parameters and torque means estimated
    with the noises held at ``noise0``. Started together, a noise intensity an order of
    magnitude off pulls the physics along with it (a large motor-torque noise and a large
    J_mw explain the speeds equally), and the joint search settles in that basin. Returns the
    physical estimate (:class:`MLResult`)."""
    first = estimate_ml(
        runs,
        params0,
        noise0,
        dataclasses.replace(spec, noise=()),
        dt=dt,
        substeps=substeps,
        pump0=pump0,
        means0=means0,
        max_iterations=iterations,
        tolerance=tol,
        effects=effects,
    )
    return first


@dataclass
class _GaussNewtonEnd:
    """Where a Gauss–Newton phase stopped: the point, its innovations and Fisher information."""

    z: np.ndarray
    cur: list
    fisher: np.ndarray
    message: str
    success: bool
    iterations: int


class _Progress:
    """Reports every iteration to the caller's ``on_iteration`` (numbered across phases)."""

    def __init__(self, on_iteration, names, tr: ParameterScaling, t_start: float) -> None:
        self.on_iteration, self.names, self.tr, self.t_start = on_iteration, names, tr, t_start
        self.count = 0

    def __call__(self, z: np.ndarray, cur) -> None:
        self.count += 1
        if self.on_iteration is not None:
            self.on_iteration(
                {
                    "iteration": self.count,
                    "neg_log_likelihood": float(sum(t.nll for t in cur)),
                    "estimates": dict(zip(self.names, self.tr.x(z).tolist())),
                    "time": time.perf_counter() - self.t_start,
                }
            )


def _gauss_newton(terms, z, cur, tr: ParameterScaling, max_iterations, tolerance, progress):
    """The damped Gauss–Newton (Fisher scoring) phase from ``z`` until −ln L stops falling
    by ``tolerance`` (module docstring)."""
    steps = np.full(z.size, SENSITIVITY_STEP[1])
    damping, message, success, it = 1e-2, "maximum number of iterations reached", False, 0
    grad, fisher = _scores(terms, z, cur, tr, steps)
    for it in range(1, max_iterations + 1):
        step, predicted = _damped_step(grad, fisher, damping, z, tr)
        if predicted < tolerance:
            message, success = (
                "converged: the next step predicts a decrease of -ln L below the tolerance",
                True,
            )
            break
        trial = terms(z + step)
        f_cur = sum(t.nll for t in cur)
        f_trial = sum(t.nll for t in trial) if trial is not None else np.inf
        if f_trial < f_cur:
            z, cur = z + step, trial
            damping = max(damping / 4.0, 1e-6)
            steps = _sensitivity_steps(fisher)
            if f_cur - f_trial < tolerance:
                message, success = (
                    "converged: the last step lowered -ln L by less than the tolerance",
                    True,
                )
                break
            grad, fisher = _scores(terms, z, cur, tr, steps)
        else:
            damping *= 4.0
            if damping > 1e6:
                message, success = (
                    "converged: no step along the damped Gauss-Newton direction lowers -ln L",
                    True,
                )
                break
        progress(z, cur)
    if success and message.startswith("converged: the last step"):
        grad, fisher = _scores(terms, z, cur, tr, steps)
    return _GaussNewtonEnd(z, cur, fisher, message, success, it)


def _quasi_newton(terms, z0, tr: ParameterScaling, nll0: float, max_iterations: int, tolerance):
    """Bounded L-BFGS (``scipy.optimize``, L-BFGS-B) on −ln L in ``z`` from ``z0``, with the
    gradient of :func:`_scores` (sensitivity steps :data:`QUASI_NEWTON_STEP`). Its line search
    accepts only steps that lower −ln L, where Fisher scoring stops once its quadratic model
    predicts no decrease. A point where the filter leaves the envelope counts as infinitely
    unlikely. Returns the lowest point met and its innovations (``z0`` if none was lower)."""
    steps = np.full(z0.size, QUASI_NEWTON_STEP)
    best = {"z": z0.copy(), "cur": None, "nll": np.inf}
    # Above every −ln L the filter can reach from the start, yet finite for the line search.
    wall = abs(nll0) * 10.0 + 1e6

    def value_and_gradient(z):
        cur = terms(z)
        if cur is None:
            return wall, np.zeros(z.size)
        nll = sum(t.nll for t in cur)
        try:
            grad, _ = _scores(terms, z, cur, tr, steps, information=False)
        except ValueError:
            return wall, np.zeros(z.size)
        if nll < best["nll"]:
            best.update(z=z.copy(), cur=cur, nll=nll)
        return nll, grad

    bounds = [
        (None if not np.isfinite(a) else float(a), None if not np.isfinite(b) else float(b))
        for a, b in zip(tr.z_lo, tr.z_hi)
    ]
    minimize(
        value_and_gradient,
        z0,
        jac=True,
        method="L-BFGS-B",
        bounds=bounds,
        options={
            "maxiter": max_iterations,
            "ftol": tolerance / max(abs(nll0), 1.0),
            "gtol": 1e-6,
            "maxls": 30,
        },
    )
    if best["cur"] is None:
        return z0, terms(z0)
    return best["z"], best["cur"]


def _sensitivity_steps(fisher: np.ndarray) -> np.ndarray:
    """Difference step per unknown: a fifth of its standard error in ``z`` (diag of ``F⁻¹``),
    within :data:`SENSITIVITY_STEP`."""
    with np.errstate(divide="ignore", invalid="ignore"):
        sd = np.sqrt(np.abs(np.diag(np.linalg.pinv(fisher))))
    return np.clip(np.nan_to_num(0.2 * sd, nan=SENSITIVITY_STEP[1]), *SENSITIVITY_STEP)


def _pairs(a: list[_Innovations], b: list[_Innovations]):
    return zip(_flat(a), _flat(b))


def _flat(terms: list[_Innovations]):
    return [g for t in terms for g in t.groups]


def _damped_step(
    grad: np.ndarray, fisher: np.ndarray, damping: float, z: np.ndarray, tr: ParameterScaling
) -> tuple[np.ndarray, float]:
    """Levenberg–Marquardt step ``(F + λ diag F) δ = −g``, no component longer than
    :data:`MAX_STEP`, kept inside the box (an unknown pushed against its bound is held
    there), and the decrease of −ln L it predicts."""
    d = z.size
    free = np.ones(d, dtype=bool)
    for _ in range(d + 1):
        step = np.zeros(d)
        idx = np.flatnonzero(free)
        if idx.size == 0:
            break
        A = fisher[np.ix_(idx, idx)]
        A = A + damping * np.diag(np.maximum(np.diag(A), 1e-12))
        step[idx] = np.linalg.solve(A, -grad[idx])
        step *= min(1.0, MAX_STEP / max(float(np.max(np.abs(step))), 1e-300))
        blocked = free & (
            ((z + step) <= tr.z_lo) & (step < 0) | ((z + step) >= tr.z_hi) & (step > 0)
        )
        if not blocked.any():
            break
        at_bound = blocked & (
            (np.isclose(z, tr.z_lo) & (step < 0)) | (np.isclose(z, tr.z_hi) & (step > 0))
        )
        if at_bound.any():
            free &= ~at_bound
            continue
        # Shorten the whole step to stop at the first bound it meets.
        with np.errstate(divide="ignore", invalid="ignore"):
            room = np.where(
                step > 0, (tr.z_hi - z) / step, np.where(step < 0, (tr.z_lo - z) / step, np.inf)
            )
        step *= min(1.0, 0.999 * float(np.min(room)))
        break
    predicted = float(-(grad @ step) - 0.5 * step @ fisher @ step)
    return step, predicted


def _robust_score_covariance(contributions: list[np.ndarray], window: int) -> np.ndarray:
    """Long-run covariance of the score, ``Σ_runs [Γ_0 + Σ_{l=1..L} (1 − l/(L+1)) (Γ_l + Γ_lᵀ)]``
    with ``Γ_l = Σ_k g_k g_{k−l}ᵀ`` over each run's per-sample score contributions ``g_k``
    (Bartlett weights, Newey and West 1987), ``L`` = ``window`` samples or a quarter of the run,
    whichever is shorter.

    Parameters
    ----------
    contributions : list of ndarray (n_samples, d)
        Per run, the score contribution of every sample (zero where nothing was read).
    window : int
        Largest lag ``L`` [samples].
    """
    d = contributions[0].shape[1]
    out = np.zeros((d, d))
    for g in contributions:
        out += g.T @ g
        width = min(window, g.shape[0] // 4)
        for lag in range(1, width + 1):
            gamma = g[lag:].T @ g[:-lag]
            out += (1.0 - lag / (width + 1.0)) * (gamma + gamma.T)
    return out


def _covariance(fisher: np.ndarray, dxdz: np.ndarray, score_covariance: np.ndarray | None = None):
    """Covariance (parameter units), correlation, standard errors and, per parameter, whether
    the data inform it (no weight in a null direction of the Fisher information), from ``F`` in
    ``z``: ``F⁻¹``, or with ``score_covariance`` ``B`` the sandwich ``F⁻¹ B F⁻¹``, both on the
    informed subspace of ``F``."""
    w, v = np.linalg.eigh(0.5 * (fisher + fisher.T))
    good = w > 1e-10 * max(float(np.max(np.abs(w))), 1e-300)
    cov_z = (v[:, good] / w[good]) @ v[:, good].T
    if score_covariance is not None:
        cov_z = cov_z @ score_covariance @ cov_z
    informed = np.sum(v[:, ~good] ** 2, axis=1) < 1e-6
    cov = cov_z * np.outer(dxdz, dxdz)
    se = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    se = np.where(informed, se, np.inf)
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov / np.outer(se, se)
    corr = np.where(np.isfinite(corr), corr, 0.0)
    np.fill_diagonal(corr, 1.0)
    return cov, corr, se, informed


def _identifiability(names, x, se, corr, curvature_ok, lo, hi) -> dict[str, str | None]:
    """Per parameter None, or why it is not identifiable."""
    out: dict[str, str | None] = {}
    for i, n in enumerate(names):
        why = []
        if not curvature_ok[i]:
            why.append(
                "the readings carry no information along it (a null direction of the Fisher information)"
            )
        elif se[i] > abs(x[i]):
            why.append(f"its standard error {se[i]:.3g} exceeds its value {x[i]:.3g}")
        partners = [
            f"{names[j]} (rho = {corr[i, j]:+.3f})"
            for j in range(len(names))
            if j != i and abs(corr[i, j]) > CORRELATION_LIMIT
        ]
        if partners:
            why.append(f"correlated with {', '.join(partners)}")
        if np.isclose(x[i], lo[i], rtol=1e-6, atol=0.0) or np.isclose(
            x[i], hi[i], rtol=1e-6, atol=0.0
        ):
            why.append(f"at its bound [{lo[i]:g}, {hi[i]:g}]")
        out[n] = "; ".join(why) or None
    return out


def describe(result: MLResult) -> dict[str, Any]:
    """JSON-ready record of an estimate (floats, lists, strings).

    Parameters
    ----------
    result : MLResult
    """
    return {
        "names": list(result.names),
        "estimates": {
            n: {
                "value": result.estimates[n],
                "std_error": _finite(result.std_errors[n]),
                "std_error_model": _finite(result.std_errors_model[n]),
                "unit": u,
                "initial": result.initial[n],
                "bounds": list(result.bounds[n]),
                "identifiable": result.identifiable[n] is None,
                "reason": result.identifiable[n],
            }
            for n, u in zip(result.names, result.units)
        },
        "run_means": {r: dict(m) for r, m in result.run_means.items()},
        "noise": {k: float(getattr(result.noise, k)) for k in result.noise.__dataclass_fields__},
        "neg_log_likelihood": float(result.neg_log_likelihood),
        "neg_log_likelihood_start": float(result.neg_log_likelihood_start),
        "n_readings": int(result.n_readings),
        "n_evaluations": int(result.n_evaluations),
        "n_iterations": int(result.n_iterations),
        "time": float(result.time),
        "success": bool(result.success),
        "message": str(result.message),
        "warnings": list(result.warnings),
    }


def _finite(v: float):
    return float(v) if np.isfinite(v) else None
