"""The complete model of the transmission (thesis §3.7, §6.5) as a stochastic model: the
ground-torque observer (:mod:`hstid.complete.observer`)."""

from .observer import (
    SENSORS,
    STATES,
    Observability,
    ObserverInputs,
    ObserverModel,
    ObserverNoise,
    ObserverReadings,
    ObserverResult,
    observability,
    run_observer,
    simulate_observer_model,
)

__all__ = [
    "SENSORS",
    "STATES",
    "Observability",
    "ObserverInputs",
    "ObserverModel",
    "ObserverNoise",
    "ObserverReadings",
    "ObserverResult",
    "observability",
    "run_observer",
    "simulate_observer_model",
]
