"""The transmission's physics: parameters, maps, effects and the compiled HST model.

Thesis §3.7, eqs 3.13–3.16 (erratum fixed: ``Qm = Dm ωm / ηvm``). Shared by the virtual
forwarder (:mod:`hstid.virtual`) and the grey-box model.
"""

from .effects import (
    EFFECT_PARAM_NAMES,
    EFFECTS,
    N_EFFECT_PARAMS,
    Effect,
    EffectParam,
    effect_vector,
    parse_effects,
)
from .hst import (
    STATE_NAMES,
    STATE_UNITS,
    HstTrajectory,
    derivatives,
    flows,
    hose_only_pressure,
    initial_state,
    simulate_hst,
    simulate_hst_batch,
)
from .maps import (
    bilinear,
    motor_map,
    pump_map_code,
    pump_map_text,
)
from .params import HstParams

__all__ = [
    "EFFECTS",
    "EFFECT_PARAM_NAMES",
    "N_EFFECT_PARAMS",
    "Effect",
    "EffectParam",
    "effect_vector",
    "parse_effects",
    "HstParams",
    "HstTrajectory",
    "STATE_NAMES",
    "STATE_UNITS",
    "simulate_hst",
    "simulate_hst_batch",
    "hose_only_pressure",
    "flows",
    "derivatives",
    "initial_state",
    "bilinear",
    "motor_map",
    "pump_map_code",
    "pump_map_text",
]
