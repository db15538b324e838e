"""The complete model with its physical parameters estimated by maximum likelihood through the
observer (``hstid greybox --method ml``).

:func:`estimate_complete_model_ml` fits the Td model of the training runs exactly as the
simulation-error estimate does (:func:`hstid.stages.greybox.estimate_complete_model`: it
drives the validation's free run), and estimates the physical parameters of
:data:`ML_PHYSICAL` by the likelihood of the observer's filter
(:func:`hstid.complete.ml.estimate_ml`, thesis §3.7 eqs 3.13–3.16 with TL and Td as
Gauss–Markov states), each training run with free TL and Td means, together with the noise
intensities of :data:`ML_NOISE`; ``[greybox] max_evaluations`` bounds the optimiser's
iterations. The filter reads the
pressure every sample and each speed at the sample its new 10 Hz reading arrived
(:func:`hstid.stages.observe.observer_readings`, §5.2.3), so the estimate needs the ingest
runs beside the torque runs.

The result is a :class:`~hstid.estimators.greybox.GreyBoxResult` like the simulation
estimate's, with the physical names of :class:`~hstid.estimators.greybox.GreyBoxSpec`
(``V_over_beta``: V/β with β fixed, so V = value·β), the per-run means
(``T_L_mean[run]``, ``T_d_mean[run]``) and ``info["method"] = "ml"``: ``greybox.h5`` stores
and rebuilds it with the same code.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..config import Config
from ..data import Run

__all__ = [
    "check_ml_config",
    "METHODS",
    "ML_NOISE",
    "ML_PHYSICAL",
    "ML_SECTIONS",
    "estimate_complete_model_ml",
    "ml_runs",
    "params_record",
]

#: Estimation methods of the complete model's physical parameters.
METHODS = ("simulation", "ml")
#: Physical parameters the likelihood is maximised over (GreyBoxSpec names).
ML_PHYSICAL = ("V_over_beta", "J_mw", "mu_m", "mu_p", "pump_gain", "pump_offset")
#: Noise intensities estimated with them (ObserverNoise fields). Measured on the bundled run 9:
#: with the ``[observer]`` noises fixed the likelihood puts V/β at 3.5–4 times the plant's;
#: with these free −ln L drops by about 12 000 and V/β comes to 1.6–2 times. The pressure
#: reading's noise stays fixed (the sensor's, and the likelihood does not inform it).
ML_NOISE = ("flow_std", "motor_torque_std", "pump_torque_std", "tl_std", "td_std")
#: Config sections the maximum-likelihood estimate reads besides those of the simulation
#: estimate: the observer's noises and substeps, the speed channels' reading rates.
ML_SECTIONS = ("observer", "filter")


def check_ml_config(config: Config) -> None:
    """Refuse a config the maximum-likelihood estimate cannot honour: effects in
    ``[greybox.effects]`` (its observer model runs without them)."""
    if config.greybox.effects:
        from ..errors import ConfigError

        raise ConfigError(
            f"{config.source}: [greybox.effects] {', '.join(config.greybox.effects)}: the maximum-likelihood estimate "
            "does not take effects; use --method simulation"
        )


def ml_runs(
    runs: Mapping[str, Run], ingested: Mapping[str, Run], train: Sequence[str], config: Config
):
    """The filter's view of each training run (:class:`~hstid.complete.ml.MLRun`)."""
    from ..complete.ml import MLRun
    from .observe import observer_inputs, observer_readings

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
):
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
    from ..complete.ml import MLSpec, estimate_ml
    from ..complete.observer import ObserverNoise
    from ..physics.params import HstParams
    from .greybox import complete_model_without_estimate

    gcfg = config.greybox
    check_ml_config(config)
    train = list(train)
    model = complete_model_without_estimate(runs, config, train, method="ml")
    data = ml_runs(runs, ingested, train, config)
    dt = 1.0 / runs[train[0]].fs
    ml = estimate_ml(
        data,
        HstParams.from_config(config),
        ObserverNoise.from_config(config),
        MLSpec(physical=ML_PHYSICAL, noise=ML_NOISE),
        dt=dt,
        substeps=config.observer_settings.substeps,
        max_iterations=gcfg.max_evaluations,
        on_iteration=on_iteration,
    )
    model.result = _as_greybox_result(ml)
    return model


def params_record(result) -> dict[str, dict[str, Any]]:
    """``params`` of the JSON: every parameter's ``value`` and ``units`` (SI), with its
    ``std_error`` where estimated (V from V/β with β fixed) and, for a maximum-likelihood
    estimate, ``identifiable`` and the ``reason`` when it is not."""
    out = result.params.to_dict()
    reasons = result.info.get("identifiable", {})
    for name in result.names:
        target, scale = ("V", result.params.beta) if name == "V_over_beta" else (name, 1.0)
        if target not in out:
            continue
        se = result.std_errors[name]
        out[target]["std_error"] = float(se * scale) if np.isfinite(se) else None
        if name in reasons:
            out[target]["identifiable"] = reasons[name] is None
            out[target]["reason"] = reasons[name]
    return out


def _as_greybox_result(ml):
    """A :class:`~hstid.estimators.greybox.GreyBoxResult` holding the maximum-likelihood estimate."""
    from ..complete.ml import describe
    from ..estimators.greybox import GreyBoxResult
    from ..physics.effects import effect_vector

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
        effect_vector=effect_vector(),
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
            "criterion": "negative log-likelihood of the observer's innovations (p every sample, each new speed reading)",
            "physical": list(ML_PHYSICAL),
            "identifiable": dict(ml.identifiable),
            "run_means": record["run_means"],
            "noise": record["noise"],
            "neg_log_likelihood": record["neg_log_likelihood"],
            "neg_log_likelihood_start": record["neg_log_likelihood_start"],
            "standard_errors": "inverse Fisher information of the innovations at the estimate",
        },
    )
