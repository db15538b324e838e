"""Drawn plants: the virtual forwarder with its physical parameters drawn around the nominal one.

A claim about identification holds only if it holds on plants nobody tuned on. At variation
scale ``s`` every parameter of :data:`PLANT_RANGES` is drawn independently:

- a *factor* range ``(lo, hi)`` multiplies the nominal value by ``exp(U(s·ln lo, s·ln hi))``
  (log-uniform, so ×0.5 and ×2 are equally likely at ``s = 1``);
- a *shift* range ``(lo, hi)`` adds ``U(s·lo, s·hi)`` in the key's own unit.

The volumetric-efficiency tables (thesis Tables 6.1, 6.2) move as a whole by a shift and cell by
cell by a smaller one, then are clipped to ``[0.3, 0.99]``. The engine-speed reference levels of
the control box move by one common factor and each by a small one, then are kept increasing.
``s = 0`` is the nominal plant exactly; ``s = 1`` the documented ranges, which span what the
thesis (§3, §6.1, Appendix C.3) and the data sheets leave open for a machine of this class.

The draw comes from its own random stream of the seed, so the same seed gives the same plant
and the same run noise, and the plant does not change with the number of runs simulated.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from ..config import from_dict
from .settings import VirtualSettings

__all__ = [
    "PLANT_RANGES",
    "TABLE_SHIFT",
    "TABLE_CELL_SHIFT",
    "REFERENCE_LEVEL_FACTOR",
    "ParameterRange",
    "PlantDraw",
    "draw_plant",
]


@dataclass(frozen=True)
class ParameterRange:
    """How one settings key varies at scale 1: ``kind`` "factor" (multiplies, log-uniform)
    or "shift" (adds, uniform, in the key's unit); ``why`` says what the range stands for."""

    kind: str
    lo: float
    hi: float
    why: str

    def draw(self, nominal: float, scale: float, rng: np.random.Generator) -> float:
        """The drawn value of a key whose nominal value is ``nominal``."""
        if self.kind == "factor":
            return float(
                nominal
                * math.exp(rng.uniform(scale * math.log(self.lo), scale * math.log(self.hi)))
            )
        return float(nominal + rng.uniform(scale * self.lo, scale * self.hi))


def _factor(lo: float, hi: float, why: str) -> ParameterRange:
    return ParameterRange("factor", lo, hi, why)


def _shift(lo: float, hi: float, why: str) -> ParameterRange:
    return ParameterRange("shift", lo, hi, why)


#: Dotted settings key → its range at variation scale 1.
PLANT_RANGES: dict[str, ParameterRange] = {
    "plant.inertia_engine": _factor(
        0.6, 1.7, "flywheel and crank of another engine build (thesis Jd = 0.17 kg·m²)"
    ),
    "plant.inertia_pump": _factor(0.7, 1.4, "pump size within the Series 90 frame"),
    "plant.inertia_motor": _factor(0.7, 1.4, "motor size within the Series 51 frame"),
    "vehicle.mass": _factor(0.85, 1.6, "empty to loaded (14 t machine, 11 t payload)"),
    "vehicle.wheel_inertia": _factor(0.7, 1.4, "tyres, chains and hubs"),
    "plant.pump_viscous": _factor(
        0.5, 2.0, "engine, pump and charge-pump drag: oil temperature and wear"
    ),
    "plant.pump_coulomb": _factor(0.5, 2.0, "pump-side dry friction"),
    "plant.motor_viscous": _factor(0.5, 2.0, "motor, gearbox and bogie drag"),
    "plant.motor_coulomb": _shift(
        0.0, 15.0, "motor-side dry friction [N·m] (zero on the nominal plant)"
    ),
    "plant.torque_efficiency_pump": _shift(
        -0.03, 0.03, "ηtp around the data sheet's value (§6.1.4)"
    ),
    "plant.torque_efficiency_motor": _shift(
        -0.03, 0.02, "ηtm around the data sheet's value (§6.1.4)"
    ),
    "plant.bulk_modulus": _factor(
        0.6, 1.5, "oil, entrained air and hose wall (thesis β = 3.7e8 Pa, §6.2)"
    ),
    "plant.hose_length": _factor(0.8, 1.4, "hose volume: routing and fittings (eq 6.1)"),
    "governor.kp": _factor(0.5, 2.0, "another engine governor's proportional gain"),
    "governor.ki": _factor(0.5, 2.0, "and its integral gain"),
    "governor.time_constant": _factor(0.6, 1.7, "torque build-up: injection and turbo"),
    "governor.droop": _factor(0.5, 1.5, "speed droop at full torque"),
    "governor.torque_max": _factor(0.85, 1.15, "full-load torque of another engine rating"),
}

#: Shift of a whole volumetric-efficiency table at scale 1 (±, in efficiency units).
TABLE_SHIFT = 0.03
#: Further shift of each table cell at scale 1 (±).
TABLE_CELL_SHIFT = 0.01
#: Factor range of the engine-speed reference levels at scale 1: common, then per level.
REFERENCE_LEVEL_FACTOR = (0.93, 1.07)
_REFERENCE_LEVEL_SPREAD = (0.98, 1.02)
_EFFICIENCY_CLIP = (0.3, 0.99)
_TORQUE_EFFICIENCY_MAX = 0.995
_PLANT_STREAM = 0x504C414E54  # the draw's own stream of the seed ("PLANT")


@dataclass(frozen=True)
class PlantDraw:
    """A drawn plant: the settings to simulate and what was drawn.

    Attributes
    ----------
    settings : VirtualSettings
        The nominal settings with the drawn values in place.
    scale : float
        Variation scale [1] (0: nominal).
    seed : int
        Seed of the draw.
    values : dict of str -> float or list
        Every drawn key (dotted, as in the settings file) with its value, in the key's unit.
    """

    settings: VirtualSettings
    scale: float
    seed: int
    values: dict

    def to_dict(self) -> dict:
        """Plain data for the truth file."""
        return {
            "scale": self.scale,
            "seed": self.seed,
            "values": self.values,
            "ranges": _ranges_as_dict(),
        }


def draw_plant(settings: VirtualSettings, scale: float, seed: int) -> PlantDraw:
    """Draw a plant around ``settings`` at variation ``scale`` [1] with ``seed``.

    Parameters
    ----------
    settings : VirtualSettings
        The nominal virtual forwarder.
    scale : float
        0 gives ``settings`` unchanged; 1 the ranges of :data:`PLANT_RANGES`; values in between
        (or above) scale every range's logarithm (factors) or width (shifts).
    seed : int
        Non-negative seed; the draw has its own random stream of it.

    Returns
    -------
    PlantDraw

    Raises
    ------
    ValueError
        Negative scale or seed, or a draw outside the settings' own bounds (a scale far above 1).
    """
    if not (scale >= 0.0 and math.isfinite(scale)):
        raise ValueError(f"plant variation scale must be a finite number >= 0, got {scale}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    if scale == 0.0:
        return PlantDraw(settings, 0.0, int(seed), {})
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), _PLANT_STREAM]))
    data = settings.to_dict()
    values: dict = {}
    for key, rng_spec in PLANT_RANGES.items():
        section, name = key.split(".")
        value = rng_spec.draw(data[section][name], scale, rng)
        if name.startswith("torque_efficiency"):
            value = min(value, _TORQUE_EFFICIENCY_MAX)
        data[section][name] = value
        values[key] = value
    for table in ("volumetric_pump", "volumetric_motor"):
        data["plant"][table]["values"] = _drawn_table(data["plant"][table]["values"], scale, rng)
        values[f"plant.{table}.values"] = data["plant"][table]["values"]
    data["control_box"]["engine_speed_rpm"] = _drawn_levels(
        data["control_box"]["engine_speed_rpm"], scale, rng
    )
    values["control_box.engine_speed_rpm"] = data["control_box"]["engine_speed_rpm"]
    return PlantDraw(
        from_dict(VirtualSettings, data, source=f"plant drawn at scale {scale} with seed {seed}"),
        float(scale),
        int(seed),
        values,
    )


def _drawn_table(
    values: list[list[float]], scale: float, rng: np.random.Generator
) -> list[list[float]]:
    """A volumetric-efficiency table moved as a whole and cell by cell, clipped."""
    v = np.asarray(values, dtype=float)
    v = (
        v
        + rng.uniform(-scale * TABLE_SHIFT, scale * TABLE_SHIFT)
        + rng.uniform(-scale * TABLE_CELL_SHIFT, scale * TABLE_CELL_SHIFT, v.shape)
    )
    return np.clip(v, *_EFFICIENCY_CLIP).round(4).tolist()


def _drawn_levels(levels: list[float], scale: float, rng: np.random.Generator) -> list[float]:
    """Engine-speed reference levels [rpm] moved by one common factor and each by a small one,
    kept strictly increasing."""
    common = math.exp(
        rng.uniform(
            scale * math.log(REFERENCE_LEVEL_FACTOR[0]), scale * math.log(REFERENCE_LEVEL_FACTOR[1])
        )
    )
    lo, hi = (scale * math.log(b) for b in _REFERENCE_LEVEL_SPREAD)
    out = [float(x * common * math.exp(rng.uniform(lo, hi))) for x in levels]
    for i in range(1, len(out)):
        out[i] = max(out[i], out[i - 1] + 1.0)
    return [round(x, 1) for x in out]


def _ranges_as_dict() -> dict[str, Mapping]:
    table_ranges = {
        "plant.volumetric_pump.values": {
            "kind": "shift",
            "lo": -TABLE_SHIFT,
            "hi": TABLE_SHIFT,
            "cell": TABLE_CELL_SHIFT,
        },
        "plant.volumetric_motor.values": {
            "kind": "shift",
            "lo": -TABLE_SHIFT,
            "hi": TABLE_SHIFT,
            "cell": TABLE_CELL_SHIFT,
        },
        "control_box.engine_speed_rpm": {
            "kind": "factor",
            "lo": REFERENCE_LEVEL_FACTOR[0],
            "hi": REFERENCE_LEVEL_FACTOR[1],
        },
    }
    return {
        **{k: {"kind": r.kind, "lo": r.lo, "hi": r.hi} for k, r in PLANT_RANGES.items()},
        **table_ranges,
    }
