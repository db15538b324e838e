"""Following a fleet's machines through time: wear-sensitive parameters estimated run by run,
their trends and the alarms they raise (:mod:`~hstid.fleet.track`)."""

from .track import (
    TRACKED,
    AlarmRule,
    FlowTables,
    RunEstimate,
    Trend,
    estimate_flow_balance,
    steady_mask,
    track_alarm,
    weighted_trend,
)

__all__ = [
    "TRACKED",
    "AlarmRule",
    "FlowTables",
    "RunEstimate",
    "Trend",
    "estimate_flow_balance",
    "steady_mask",
    "track_alarm",
    "weighted_trend",
]
