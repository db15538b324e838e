"""The complete model of the transmission (thesis §3.7, §6.5): estimated on training runs and
validated by free-run simulation on every run.

:func:`estimate_complete_model` fits the Td model on the training run(s) (Figure 6.11), runs it
in the loop on the *simulated* Δp (Figures 6.12, 6.18), drives the motor with the probable TL
(Figure 6.16) or a TL model, switches on the effects of ``[greybox.effects]``
(:mod:`hstid.physics.effects`, fixed at the given values unless ``[greybox] free`` names one of
their parameters), and estimates the free parameters of ``[greybox]`` by the simulation error
on p, ωp and ωm (:func:`hstid.complete.estimation.estimate_greybox`).
:func:`estimate_complete_model_ml` fits the same Td model and estimates the physical parameters
of :data:`ML_PHYSICAL` by maximum likelihood through the observer's filter
(:func:`hstid.complete.ml.estimate_ml`), each training run with free TL and Td means, together
with the noise intensities of :data:`ML_NOISE`; the filter reads the pressure every sample and
each speed at the sample its new 10 Hz reading arrived
(:func:`hstid.complete.runs.observer_readings`, §5.2.3), so it needs the ingest runs beside
the torque runs. Its result is a :class:`~hstid.complete.estimation.GreyBoxResult` like the
simulation estimate's (``V_over_beta``: V/β with β fixed; the per-run means ``T_L_mean[run]``,
``T_d_mean[run]``; ``info["method"] = "ml"``).

:func:`validate_runs` free-run simulates every run and scores it (Figure 6.19).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..configure import current_map_from_config, hst_params_from_config
from ..data import Run
from ..errors import ConfigError, InputError
from ..estimators.scaling import Normalisation, ScaledModel
from ..physics.effects import EFFECTS, effect_vector
from ..estimators.families import estimate_family, experiment_of
from ..units import PA_PER_BAR, RAD_S_PER_RPM
from ..validation.metrics import compare, fit_percent, is_bounded, rmse
from .estimation import GreyBoxResult, GreyBoxSpec, estimate_greybox
from .governor import GOVERNOR_INPUTS, fit_governor
from .inputs import GreyBoxInputs
from .ml import MLRun, MLSpec, describe, estimate_ml
from .observer import UNSUPPORTED_EFFECTS, ObserverNoise
from .runs import governor_data, greybox_inputs, observer_inputs, observer_readings
from .simulation import GreyBoxTrajectory, simulate_greybox

__all__ = [
    "CompleteModel",
    "observer_noise_from_config",
    "RunValidation",
    "INITIAL_STATE_POLICY",
    "SIGNALS",
    "METHODS",
    "ML_NOISE",
    "ML_PHYSICAL",
    "check_ml_config",
    "check_train",
    "complete_model_without_estimate",
    "estimate_complete_model",
    "estimate_complete_model_ml",
    "ml_runs",
    "validate_runs",
]

#: How every validation simulation starts (stated in every score).
INITIAL_STATE_POLICY = (
    "free-run simulation of the complete model; states (omega_p, omega_m, p) from the measurement at the first "
    "sample; the Td model's first max_lag outputs from the probable Td (eq 6.3), then driven by the simulated dp"
)

#: Signal key in scores -> (trajectory attribute, measured signal, display unit, SI per display unit).
SIGNALS = {
    "p": ("p", "p", "bar", PA_PER_BAR),
    "n_p": ("omega_p", "omega_p", "rpm", RAD_S_PER_RPM),
    "n_m": ("omega_m", "omega_m", "rpm", RAD_S_PER_RPM),
}


@dataclass
class CompleteModel:
    """The estimated complete model: HST parameters, the Td model, the estimation record.

    ``skipped`` is True for a model read back from an up-to-date ``greybox.h5`` (``path``)
    instead of estimated (:func:`hstid.stages.greybox.build_complete_model`). ``effects`` names the effects switched
    on (``[greybox.effects]``); their values are in ``result.effect_vector`` (SI).
    """

    result: GreyBoxResult | None
    td_model: Any  # ScaledModel, or a GovernorTdModel (td_family "governor")
    td_family: str
    td_inputs: list[str]
    train: list[str]
    consistent_T_L: bool = False
    derivative_window: float = 0.5
    derivative_polyorder: int = 2
    tl_model: ScaledModel | None = None
    tl_family: str | None = None
    tl_inputs: list[str] | None = None
    skipped: bool = False
    path: Path | None = None
    effects: list[str] = field(default_factory=list)
    method: str = "simulation"

    def inputs(self, run: Run) -> GreyBoxInputs:
        """The model's inputs for one torque-stage run, with this model's TL policy.

        Parameters
        ----------
        run : Run
        """
        return greybox_inputs(
            run,
            consistent_T_L=self.consistent_T_L,
            derivative_window=self.derivative_window,
            derivative_polyorder=self.derivative_polyorder,
        )

    def simulate(self, run: Run, **kw) -> GreyBoxTrajectory:
        """Free-run simulation of one torque-stage run (see :data:`INITIAL_STATE_POLICY`).

        Parameters
        ----------
        run : Run
        **kw : dict
            Further options of :func:`~hstid.complete.simulation.simulate_greybox`.
        """
        return simulate_greybox(
            self.result.params,
            self.inputs(run),
            td_model=self.td_model,
            td_inputs=self.td_inputs,
            tl_model=self.tl_model,
            tl_inputs=self.tl_inputs,
            pump_gain=self.result.pump.get("pump_gain", 1.0),
            pump_offset=self.result.pump.get("pump_offset", 0.0),
            effects=self.result.effect_vector,
            **kw,
        )


@dataclass
class RunValidation:
    """Scores of the complete model on one run, and the simulated signals."""

    run: str
    fit_percent: dict[str, float]
    rmse: dict[str, float]
    stable: bool
    td_fit_percent: float | None
    t: np.ndarray = field(repr=False)
    simulated: dict[str, np.ndarray] = field(repr=False)
    measured: dict[str, np.ndarray] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """``{"p": fit %, "n_p": ..., "n_m": ..., "rmse": {"p_bar": ...}, ...}`` (None if unstable)."""
        d: dict[str, Any] = {
            k: (round(v, 3) if self.stable and np.isfinite(v) else None)
            for k, v in self.fit_percent.items()
        }
        d["rmse"] = {
            f"{k}_{SIGNALS[k][2]}": (round(v, 3) if self.stable and np.isfinite(v) else None)
            for k, v in self.rmse.items()
        }
        d["T_d_model_fit_percent"] = (
            None if self.td_fit_percent is None else round(self.td_fit_percent, 3)
        )
        d["stable"] = self.stable
        d["initial_state"] = INITIAL_STATE_POLICY
        return d


def complete_model_without_estimate(
    runs: Mapping[str, Run], config: Config, train: Sequence[str], *, method: str = "simulation"
) -> CompleteModel:
    """The complete model of the training runs before its parameters are estimated: the Td
    model fitted (and the TL model, with ``tl_source = "model"``), the TL policy, ``result``
    None.

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs by name.
    config : Config
    train : sequence of str
        Names of the training runs.
    method : str
        Estimation method the model is for (``"simulation"`` or ``"ml"``).
    """
    gcfg = config.greybox
    check_train(runs, train)
    if gcfg.td_model == "governor":
        inputs = list(GOVERNOR_INPUTS)
        td_model = _governor_model(runs, train, config)
    else:
        inputs = list(config.fit.td_inputs)
        td_model = _torque_model(runs, train, config, gcfg.td_model, inputs, "T_d")
    effects = gcfg.effect_objects()
    model = CompleteModel(
        None,
        td_model,
        gcfg.td_model,
        inputs,
        list(train),
        gcfg.tl_source == "consistent",
        config.torque.derivative_window,
        config.torque.derivative_polyorder,
        effects=[e.name for e in effects],
        method=method,
    )
    if gcfg.tl_source == "model":
        model.tl_inputs = list(config.fit.tl_inputs)
        model.tl_family = gcfg.tl_model
        model.tl_model = _torque_model(runs, train, config, gcfg.tl_model, model.tl_inputs, "T_L")
    return model


def estimate_complete_model(
    runs: Mapping[str, Run],
    config: Config,
    *,
    train: Sequence[str] | None = None,
    on_iteration=None,
) -> CompleteModel:
    """Fit the Td model and estimate the free parameters on the training runs.

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs by name.
    config : Config
    train : sequence of str, optional
        Names of the training runs (default the config's).
    on_iteration : callable, optional
        Called at every iteration (:func:`~hstid.complete.estimation.estimate_greybox`).
    """
    gcfg = config.greybox
    train = list(train or gcfg.train)
    model = complete_model_without_estimate(runs, config, train)
    inputs, td_model = model.td_inputs, model.td_model
    effects = gcfg.effect_objects()
    try:
        spec = GreyBoxSpec(tuple(gcfg.free), lower=gcfg.lower or None, upper=gcfg.upper or None)
    except ValueError as exc:
        raise InputError(f"{config.source}: [greybox] {exc}") from None
    model.result = estimate_greybox(
        [model.inputs(runs[r]) for r in train],
        hst_params_from_config(config),
        spec,
        td_model=td_model,
        td_inputs=inputs,
        tl_model=model.tl_model,
        tl_inputs=model.tl_inputs,
        effects=effects,
        max_nfev=gcfg.max_evaluations,
        substeps=gcfg.substeps,
        on_iteration=on_iteration,
    )
    return model


#: Estimation methods of the complete model's physical parameters.
METHODS = ("simulation", "ml")
#: Physical parameters the likelihood is maximised over (GreyBoxSpec names).
ML_PHYSICAL = ("V_over_beta", "J_mw", "mu_m", "mu_p", "pump_gain", "pump_offset")
#: Noise intensities estimated with them (ObserverNoise fields): with the ``[observer]`` noises
#: fixed the likelihood lets V/β absorb the model's flow and torque errors. The pressure
#: reading's noise stays fixed (the sensor's, and the likelihood does not inform it).
ML_NOISE = ("flow_std", "motor_torque_std", "pump_torque_std", "tl_std", "td_std")


def check_ml_config(config: Config) -> None:
    """Refuse a config the maximum-likelihood estimate cannot honour: an effect of
    ``[greybox.effects]`` the observer cannot act with (:data:`UNSUPPORTED_EFFECTS`), or an
    effect parameter among ``[greybox] free`` (the estimate holds the effects at their values).

    Parameters
    ----------
    config : Config
    """
    gcfg = config.greybox
    unsupported = [e for e in gcfg.effects or () if e in UNSUPPORTED_EFFECTS]
    if unsupported:
        raise ConfigError(
            f"{config.source}: [greybox.effects] {unsupported[0]}: the maximum-likelihood "
            f"estimate cannot act with it ({UNSUPPORTED_EFFECTS[unsupported[0]]}); "
            "use --method simulation"
        )
    freed = [n for n in gcfg.free or () if n.split(".")[0] in EFFECTS]
    if freed:
        raise ConfigError(
            f"{config.source}: [greybox] free: {freed[0]}: the maximum-likelihood estimate holds "
            "the effects at their [greybox.effects] values; remove it from free or use "
            "--method simulation"
        )


def ml_runs(
    runs: Mapping[str, Run], ingested: Mapping[str, Run], train: Sequence[str], config: Config
) -> list[MLRun]:
    """The filter's view of each training run (:class:`~hstid.complete.ml.MLRun`).

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs by name.
    ingested : mapping of str -> Run
        The same runs at the ingest stage (the held readings before filtering).
    train : sequence of str
        Names of the training runs.
    config : Config
    """
    rates = {
        "omega_p": config.filter.channels.n_p.hold_rate_hz,
        "omega_m": config.filter.channels.n_m.hold_rate_hz,
    }
    missing = [r for r in train if r not in ingested]
    if missing:
        raise ValueError(f"the maximum-likelihood estimate needs the ingest run of {missing[0]!r}")
    return [
        MLRun(observer_inputs(runs[r]), observer_readings(runs[r], ingested[r], rates), r)
        for r in train
    ]


def estimate_complete_model_ml(
    runs: Mapping[str, Run],
    ingested: Mapping[str, Run],
    config: Config,
    *,
    train: Sequence[str],
    on_iteration=None,
) -> CompleteModel:
    """Fit the Td model and estimate the physical parameters by maximum likelihood (module docstring).

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs, including the training runs.
    ingested : mapping of str -> Run
        Ingest-stage runs of the same names (the held speed readings).
    config : Config
    train : sequence of str
    on_iteration : callable, optional
        Called at every iteration of the optimiser.

    Returns
    -------
    CompleteModel
        ``method`` is ``"ml"``.
    """
    gcfg = config.greybox
    check_ml_config(config)
    train = list(train)
    model = complete_model_without_estimate(runs, config, train, method="ml")
    data = ml_runs(runs, ingested, train, config)
    dt = 1.0 / runs[train[0]].fs
    effects = effect_vector(gcfg.effect_objects())
    ml = estimate_ml(
        data,
        hst_params_from_config(config),
        observer_noise_from_config(config),
        MLSpec(physical=ML_PHYSICAL, noise=ML_NOISE),
        dt=dt,
        substeps=config.observer_settings.substeps,
        max_iterations=gcfg.max_evaluations,
        on_iteration=on_iteration,
        effects=effects,
    )
    model.result = _as_greybox_result(ml, effects)
    return model


def check_train(runs: Mapping[str, Run], train: Sequence[str]) -> None:
    """Refuse training runs that are not among ``runs``.

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs by name.
    train : sequence of str
        Names of the training runs.
    """
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"training run '{missing[0]}' is not among the runs given ({', '.join(sorted(runs)) or 'none'})"
        )


def _torque_model(
    runs: Mapping[str, Run],
    train: Sequence[str],
    config: Config,
    family: str,
    inputs: list[str],
    target: str,
) -> ScaledModel:
    """A black-box model of ``target`` (``T_d`` or ``T_L``) fitted on the training runs, in SI."""
    est = [experiment_of(runs[r], inputs, target) for r in train]
    norm = Normalisation.of(est)
    result = estimate_family(family, norm.apply(est), getattr(config.fit, family), inputs, target)
    return ScaledModel(result.model, norm)


def _governor_model(runs: Mapping[str, Run], train: Sequence[str], config: Config):
    """The governor Td model (``[greybox.governor]``) fitted on the training runs' probable Td
    (eq 6.3 with ``[friction] pump_viscous``), driven by their measured ωp and pump current."""
    g = config.greybox.governor_settings
    cmap = current_map_from_config(config)
    try:
        return fit_governor(
            [governor_data(runs[r], cmap) for r in train],
            current_map=cmap,
            mu_p_probable=config.friction.pump_viscous,
            knots=g.knots,
            friction=g.friction,
            lag=g.lag,
            droop=g.droop,
            torque_min=g.torque_min,
            torque_max=g.torque_max,
        )
    except ValueError as exc:
        raise InputError(f"{config.source}: [greybox.governor] {exc}") from None


def _td_fit_percent(model: CompleteModel, run: Run) -> float | None:
    """The Td model's own free-run fit % on one run (None if its simulation is unbounded): a
    black-box model on its measured inputs, the governor driven by the measured ωp and i_p."""
    if model.td_family == "governor":
        f = model.td_model.fit_percent(governor_data(run, model.td_model.loop.current_map))
        return f if np.isfinite(f) else None
    e = experiment_of(run, model.td_inputs, "T_d")
    td = compare(model.td_model, e.u, e.y, mode="simulation", initial="measured")
    return float(td.fit_percent) if td.stable else None


def validate_runs(model: CompleteModel, runs: Mapping[str, Run]) -> list[RunValidation]:
    """Free-run simulate every run with the complete model and score p, ωp, ωm.

    Parameters
    ----------
    model : CompleteModel
    runs : mapping of str -> Run
        Torque-stage runs by name.
    """
    out = []
    for name, run in runs.items():
        with np.errstate(all="ignore"):
            traj = model.simulate(run)
        measured = {
            "p": run.signals["dp"] + run.signals["p_return"],
            "n_p": run.signals["omega_p"],
            "n_m": run.signals["omega_m"],
        }
        simulated = {k: np.asarray(getattr(traj, SIGNALS[k][0])) for k in SIGNALS}
        stable = all(is_bounded(simulated[k], measured[k]) for k in SIGNALS)
        fits = {
            k: float(fit_percent(measured[k], simulated[k])) if stable else float("nan")
            for k in SIGNALS
        }
        errors = {
            k: float(rmse(measured[k], simulated[k])) / SIGNALS[k][3] if stable else float("nan")
            for k in SIGNALS
        }
        out.append(
            RunValidation(
                name, fits, errors, stable, _td_fit_percent(model, run), run.t, simulated, measured
            )
        )
    return out


def _as_greybox_result(ml, effects: np.ndarray) -> GreyBoxResult:
    """A :class:`~hstid.complete.estimation.GreyBoxResult` holding the maximum-likelihood estimate
    made with the effect vector ``effects`` (SI)."""
    record = describe(ml)
    se = {n: (float(v) if np.isfinite(v) else float("nan")) for n, v in ml.std_errors.items()}
    return GreyBoxResult(
        params=ml.params,
        estimates=dict(ml.estimates),
        std_errors=se,
        names=ml.names,
        units=ml.units,
        initial=dict(ml.initial),
        bounds=dict(ml.bounds),
        covariance=np.where(np.isfinite(ml.covariance), ml.covariance, np.nan),
        correlation=ml.correlation,
        pump=dict(ml.pump),
        effect_vector=np.asarray(effects, dtype=float),
        cost_history=[ml.neg_log_likelihood_start, ml.neg_log_likelihood],
        n_evaluations=ml.n_evaluations,
        n_iterations=ml.n_iterations,
        time=ml.time,
        success=ml.success,
        message=ml.message,
        warnings=list(ml.warnings),
        noise_variance=float("nan"),
        n_residuals=ml.n_readings,
        scales={},
        fit={},
        info={
            "method": "ml",
            "criterion": "negative log-likelihood of the observer's innovations "
            "(p every sample, each new speed reading)",
            "physical": list(ML_PHYSICAL),
            "identifiable": dict(ml.identifiable),
            "run_means": record["run_means"],
            "noise": record["noise"],
            "neg_log_likelihood": record["neg_log_likelihood"],
            "neg_log_likelihood_start": record["neg_log_likelihood_start"],
            "standard_errors": "inverse Fisher information of the innovations at the estimate",
        },
    )


def observer_noise_from_config(config: Config) -> ObserverNoise:
    """The observer's noise model from the config's ``[observer]`` section (bar, rpm converted).

    Parameters
    ----------
    config : Config
    """
    o = config.observer_settings
    return ObserverNoise(
        pressure_std=o.pressure_noise_bar * PA_PER_BAR,
        speed_quantum=o.speed_quantum_rpm * RAD_S_PER_RPM,
        speed_jitter_std=o.speed_jitter_rpm * RAD_S_PER_RPM,
        pump_torque_std=o.pump_torque_noise,
        motor_torque_std=o.motor_torque_noise,
        flow_std=o.flow_noise,
        tl_std=o.tl_std,
        tl_time_constant=o.tl_time_constant,
        td_std=o.td_std,
        td_time_constant=o.td_time_constant,
    )
