"""Typed machine configs: load a TOML file, validate every key, hash it.

A config is a tree of frozen dataclasses. The dataclasses *are* the schema: a field's
type says what TOML value it takes, ``metadata`` (:func:`bounded`) gives its range, and a
field without a default is required. :func:`load_toml` walks the tree and refuses, with one
line naming the file and the dotted key,

- a key the schema does not know (a typo must never be silently ignored),
- required keys that are missing (all of them named at once),
- a value of the wrong type (a string where a number belongs, a table where a list belongs),
- a value out of range, or tables whose shapes do not fit together.

Keys are SI unless their name carries the unit (``cutoff_hz``, ``relief_bar``,
``displacement_cm3_per_rev``); conversion to SI happens in the code that uses them
(:mod:`hstid.units`), never in the file.

``[greybox.effects]`` is the one table whose keys are not fields: effect names and their
parameters (``relief_valve = { p_crack_bar = 260.0, gain = 1.4e-9 }``), checked against
:data:`hstid.physics.effects.EFFECTS` (imported only when the table is given).

A file may hold only what differs from a base: a top-level ``base`` naming a bundled config
(``base = "valmet-840"``) or another file, merged under it before validation (:func:`load_toml`).

The hash (:meth:`Config.hash`) is the SHA-256 of a canonical JSON form, so it does not
change with key order, comments or whitespace; artifacts record it. It is the hash of the
merged config: a file that changes nothing of its base has the base's hash.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
import os
import re
import tomllib
import types
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Literal

from .errors import ConfigError

__all__ = [
    "Config",
    "GovernorTdConfig",
    "DEFAULT_GOVERNOR",
    "ObserverConfig",
    "DEFAULT_OBSERVER",
    "PumpConfig",
    "MotorConfig",
    "FilterChannel",
    "Table1D",
    "Table2D",
    "FilterConfig",
    "IngestConfig",
    "bounded",
    "load_config",
    "load_config_chain",
    "bundled_configs",
    "bundled_names",
    "BASE_KEY",
    "toml_text",
    "config_template",
    "default_config",
    "default_config_path",
    "config_from_dict",
    "from_dict",
    "config_from_json",
    "load_toml",
    "canonical_hash",
    "config_from_toml",
    "config_text_with_effects",
    "effects_table_toml",
    "CHANNELS",
]

#: The canonical logger columns, in the thesis's order (hst-model.md, Signals).
CHANNELS = ("t", "p_return", "p", "i_p", "i_m", "n_p", "n_m")

CONFIG_SCHEMA = "hstid.config/1"

#: The top-level key of a config file naming the config it takes every other key from.
BASE_KEY = "base"


def bounded(
    lo: float | None = None, hi: float | None = None, *, default: Any = dataclasses.MISSING
):
    """A dataclass field whose value (or every element, for lists) must lie in ``[lo, hi]``."""
    return field(default=default, metadata={"range": (lo, hi)})


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class MachineConfig:
    name: str


@dataclass(frozen=True)
class PumpMapText:
    """§6.1.1: zero displacement below ``zero_current_a``, linear to the maximum at ``full_current_a``."""

    zero_current_a: float = bounded(-1.0, 3.0)
    full_current_a: float = bounded(-1.0, 3.0)

    def check(self, key: str) -> None:
        if self.full_current_a <= self.zero_current_a:
            raise ValueError(f"{key}.full_current_a must be above {key}.zero_current_a")


@dataclass(frozen=True)
class PumpMapCode:
    """Appendix C.3: ``Dp = max(0, offset + i_p * gain / gain_current)`` [cm³/rev]."""

    offset_cm3_per_rev: float = bounded(-1000.0, 1000.0)
    gain_cm3_per_rev: float = bounded(0.0, 10000.0)
    gain_current_a: float = bounded(1e-6, 10.0)


@dataclass(frozen=True)
class PumpConfig:
    map: Literal["text", "code"]
    max_displacement_cm3_per_rev: float = bounded(1.0, 2000.0)
    map_text: PumpMapText = field(default=None)  # type: ignore[assignment]
    map_code: PumpMapCode = field(default=None)  # type: ignore[assignment]


@dataclass(frozen=True)
class Table1D:
    current_a: list[float] = bounded(-1.0, 3.0)
    displacement_cm3_per_rev: list[float] = bounded(0.0, 2000.0)

    def check(self, key: str) -> None:
        _check_same_length(
            key,
            "current_a",
            self.current_a,
            "displacement_cm3_per_rev",
            self.displacement_cm3_per_rev,
        )
        _check_increasing(f"{key}.current_a", self.current_a)


@dataclass(frozen=True)
class MotorConfig:
    map: Table1D


@dataclass(frozen=True)
class Table2D:
    """Efficiency table: rows displacement [cm³/rev], columns speed [rpm], values in (0, 1]."""

    displacement_cm3_per_rev: list[float] = bounded(0.0, 2000.0)
    speed_rpm: list[float] = bounded(0.0, 20000.0)
    values: list[list[float]] = bounded(0.01, 1.0)

    def check(self, key: str) -> None:
        _check_increasing(f"{key}.displacement_cm3_per_rev", self.displacement_cm3_per_rev)
        _check_increasing(f"{key}.speed_rpm", self.speed_rpm)
        rows, cols = len(self.displacement_cm3_per_rev), len(self.speed_rpm)
        if len(self.values) != rows or any(len(r) != cols for r in self.values):
            raise ValueError(
                f"{key}.values must be {rows} rows (displacements) × {cols} columns (speeds)"
            )


@dataclass(frozen=True)
class EfficiencyConfig:
    torque_pump: float = bounded(0.01, 1.0)
    torque_motor: float = bounded(0.01, 1.0)
    volumetric_pump: Table2D = field(default=None)  # type: ignore[assignment]
    volumetric_motor: Table2D = field(default=None)  # type: ignore[assignment]


@dataclass(frozen=True)
class InertiaConfig:
    """[kg·m²]"""

    pump: float = bounded(0.0, 1e4)
    engine: float = bounded(0.0, 1e4)
    motor: float = bounded(0.0, 1e4)
    wheels: float = bounded(0.0, 1e5)


@dataclass(frozen=True)
class FrictionConfig:
    """Viscous [N·m·s/rad] and Coulomb [N·m] friction of pump+engine and motor+wheels."""

    pump_viscous: float = bounded(0.0, 1e4)
    pump_coulomb: float = bounded(0.0, 1e5)
    motor_viscous: float = bounded(0.0, 1e4)
    motor_coulomb: float = bounded(0.0, 1e5)


@dataclass(frozen=True)
class HoseConfig:
    """Length [m], bore [m], bulk modulus [Pa]."""

    length: float = bounded(1e-3, 1e3)
    bore: float = bounded(1e-4, 1.0)
    bulk_modulus: float = bounded(1e6, 1e11)

    @property
    def volume(self) -> float:
        """Hose volume [m³], eq 6.1."""
        return self.length * math.pi * self.bore**2 / 4.0


@dataclass(frozen=True)
class ValveConfig:
    relief_bar: float = bounded(1.0, 2000.0)
    override_bar: float = bounded(1.0, 2000.0)
    charge_bar: float = bounded(0.0, 200.0)

    def check(self, key: str) -> None:
        if not self.charge_bar < self.override_bar < self.relief_bar:
            raise ValueError(f"{key}: need charge_bar < override_bar < relief_bar")


@dataclass(frozen=True)
class GearboxConfig:
    gear: Literal["low", "high"]
    ratio_low: float = bounded(0.01, 1000.0)
    ratio_high: float = bounded(0.01, 1000.0)

    def ratio(self, gear: str | None = None) -> float:
        """Motor speed / drive-shaft speed in ``gear`` (default: the configured gear)."""
        return self.ratio_low if (gear or self.gear) == "low" else self.ratio_high


@dataclass(frozen=True)
class CampaignConfig:
    """Runs whose gear differs from ``[gearbox] gear`` (an explicit ``--gear`` overrides both)."""

    high_gear_runs: list[str] = field(default_factory=list)
    low_gear_runs: list[str] = field(default_factory=list)

    def gear_of(self, run: str, default: str) -> str:
        if run in self.high_gear_runs:
            return "high"
        if run in self.low_gear_runs:
            return "low"
        return default


@dataclass(frozen=True)
class SensorConfig:
    n_m_shaft: Literal["motor", "drive_shaft"]


@dataclass(frozen=True)
class ColumnMap:
    t: str
    p_return: str
    p: str
    i_p: str
    i_m: str
    n_p: str
    n_m: str

    def check(self, key: str) -> None:
        headers = [getattr(self, c) for c in CHANNELS]
        twice = sorted({h for h in headers if headers.count(h) > 1})
        if twice:
            raise ValueError(f"{key}: two channels are mapped to the same header {twice[0]!r}")


@dataclass(frozen=True)
class ColumnUnits:
    t: Literal["s", "ms"]
    p_return: Literal["bar"]
    p: Literal["bar"]
    i_p: Literal["A", "mA"]
    i_m: Literal["A", "mA"]
    n_p: Literal["rpm"]
    n_m: Literal["rpm"]


@dataclass(frozen=True)
class RangeConfig:
    pressure_min_bar: float
    pressure_max_bar: float
    current_min_a: float
    current_max_a: float
    speed_min_rpm: float
    speed_max_rpm: float

    def check(self, key: str) -> None:
        for q in ("pressure", "current", "speed"):
            unit = {"pressure": "bar", "current": "a", "speed": "rpm"}[q]
            if getattr(self, f"{q}_min_{unit}") >= getattr(self, f"{q}_max_{unit}"):
                raise ValueError(f"{key}.{q}_min_{unit} must be below {key}.{q}_max_{unit}")

    def limits(self, column: str) -> tuple[float, float, str]:
        """Allowed range of a canonical column, in that column's file unit (bar, A, rpm)."""
        if column in ("p", "p_return"):
            return self.pressure_min_bar, self.pressure_max_bar, "bar"
        if column in ("i_p", "i_m"):
            return self.current_min_a, self.current_max_a, "A"
        return self.speed_min_rpm, self.speed_max_rpm, "rpm"


@dataclass(frozen=True)
class ReflexConfig:
    channels: list[Literal["n_p", "n_m"]]
    drop_fraction: float = bounded(0.01, 0.99)
    max_dip_duration: float = bounded(1e-3, 10.0)
    min_speed_rpm: float = bounded(0.0, 1e4)


@dataclass(frozen=True)
class IngestConfig:
    max_interval_jitter: float = bounded(0.0, 0.99)
    min_samples: int = bounded(2, None)
    expected_sample_rate_hz: float = bounded(0.0, 1e7)
    columns: ColumnMap = field(default=None)  # type: ignore[assignment]
    column_units: ColumnUnits = field(default=None)  # type: ignore[assignment]
    ranges: RangeConfig = field(default=None)  # type: ignore[assignment]
    reflex: ReflexConfig = field(default=None)  # type: ignore[assignment]
    #: How a CSV or a workbook is laid out; each absent key (None) is detected from the file.
    #: The cell separator of a CSV ("\t": a tab).
    separator: Literal["auto", ",", ";", "\t"] | None = None
    #: The decimal mark of a CSV's numbers ("," needs a separator other than ",").
    decimal: Literal["auto", ".", ","] | None = None
    #: The 0-based line (CSV) or row (workbook) of the header; lines above it are skipped.
    header_row: int | None = bounded(0, 10000, default=None)
    #: Lines right under the header holding units ("s,bar,bar,A,A,rpm,rpm"), skipped.
    unit_rows: int | None = bounded(0, 100, default=None)

    def check(self, key: str) -> None:
        if self.decimal == "," and self.separator == ",":
            raise ValueError(
                f"{key}.decimal = ',' needs {key}.separator = ';', '\\t' or 'auto', not ',': "
                "a comma cannot both separate cells and mark decimals"
            )


@dataclass(frozen=True)
class FilterChannel:
    """One Butterworth low-pass: ``order`` and cut-off [Hz] (−3 dB of one pass).

    ``hold_rate_hz`` > 0 marks a sample-and-hold channel (a sensor updating at that rate,
    logged faster): its staircase is first replaced by straight lines through the readings
    (:func:`hstid.conditioning.held.interpolate_held`), then filtered. 0: filter as logged.
    """

    order: int = bounded(1, 12)
    cutoff_hz: float = bounded(1e-6, 1e6)
    hold_rate_hz: float = bounded(0.0, 1e6)


@dataclass(frozen=True)
class FilterChannels:
    p_return: FilterChannel
    p: FilterChannel
    i_p: FilterChannel
    i_m: FilterChannel
    n_p: FilterChannel
    n_m: FilterChannel


@dataclass(frozen=True)
class FilterConfig:
    decimation: int = bounded(1, 10000)
    trim_start_samples: int = bounded(0, None)
    trim_end_samples: int = bounded(0, None)
    channels: FilterChannels = field(default=None)  # type: ignore[assignment]


@dataclass(frozen=True)
class TorqueConfig:
    """Probable-torque back-calculation (§6.4, eqs 6.3, 6.5)."""

    inertia: Literal["none", "pump", "both"]
    derivative_window: float = bounded(0.01, 60.0)
    derivative_polyorder: int = bounded(1, 5)


FitFamily = Literal["arx", "armax", "oe", "narx", "nn"]
TorqueSignal = Literal["D_p", "D_m", "dp", "omega_p", "omega_m", "p_return"]


# A family's ``select`` lists the structure keys chosen on the training data by held-out
# free-run error (hstid.estimators.structure) instead of taken from the table; absent (the
# bundled default): every order is the table's.


@dataclass(frozen=True)
class ArxOrders:
    na: int = bounded(0, 50)
    nb: int = bounded(1, 50)
    nk: int = bounded(0, 50)
    select: list[Literal["na", "nb", "nk"]] | None = None


@dataclass(frozen=True)
class ArmaxOrders:
    na: int = bounded(0, 50)
    nb: int = bounded(1, 50)
    nc: int = bounded(0, 50)
    nk: int = bounded(0, 50)
    focus: Literal["prediction", "simulation"] = "prediction"
    select: list[Literal["na", "nb", "nc", "nk"]] | None = None


@dataclass(frozen=True)
class OeOrders:
    nb: int = bounded(1, 50)
    nf: int = bounded(0, 50)
    nk: int = bounded(0, 50)
    select: list[Literal["nb", "nf", "nk"]] | None = None


@dataclass(frozen=True)
class NarxOrders:
    ny: int = bounded(0, 20)
    nu: int = bounded(1, 20)
    nk: int = bounded(0, 20)
    degree: int = bounded(1, 4)
    max_terms: int = bounded(1, 200)
    focus: Literal["prediction", "simulation"] = "simulation"
    selection: Literal["frols", "simulation"] = "frols"
    select: list[Literal["ny", "nu", "nk", "degree", "output_degree", "max_terms"]] | None = None
    # Highest number of output factors in a term (absent: 1, the output terms linear).
    output_degree: int | None = bounded(0, 4, default=None)

    def check(self, key: str) -> None:
        if self.output_degree is not None and self.output_degree > self.degree:
            raise ValueError(f"{key}.output_degree must not exceed {key}.degree")


@dataclass(frozen=True)
class NeuralOrders:
    ny: int = bounded(0, 20)
    nu: int = bounded(1, 20)
    nk: int = bounded(0, 20)
    hidden: list[int] = bounded(1, 1024)
    epochs: int = bounded(1, 100000)
    seed: int = bounded(0, None)
    select: list[Literal["ny", "nu", "nk", "hidden"]] | None = None


@dataclass(frozen=True)
class FitConfig:
    """Black-box models of Td and TL (§6.3, §6.4)."""

    train: list[str]
    models: list[FitFamily]
    td_inputs: list[TorqueSignal]
    tl_inputs: list[TorqueSignal]
    arx: ArxOrders = field(default=None)  # type: ignore[assignment]
    armax: ArmaxOrders = field(default=None)  # type: ignore[assignment]
    oe: OeOrders = field(default=None)  # type: ignore[assignment]
    narx: NarxOrders = field(default=None)  # type: ignore[assignment]
    nn: NeuralOrders = field(default=None)  # type: ignore[assignment]

    def check(self, key: str) -> None:
        for name in ("train", "models", "td_inputs", "tl_inputs"):
            if not getattr(self, name):
                raise ValueError(f"{key}.{name} must not be empty")


@dataclass(frozen=True)
class GovernorTdConfig:
    """The governor Td model (``[greybox] td_model = "governor"``, :mod:`hstid.complete.governor`):
    PI on the simulated pump speed toward a reference map of the pump current (§3.2)."""

    knots: int = bounded(1, 10)
    friction: Literal["fixed", "fit"]
    lag: bool
    droop: bool
    torque_min: float = bounded(-1e5, 0.0)
    torque_max: float = bounded(1.0, 1e5)

    def check(self, key: str) -> None:
        if not self.torque_min < self.torque_max:
            raise ValueError(f"{key}: torque_min must be below torque_max")


#: The governor Td model's settings when ``[greybox.governor]`` is absent.
DEFAULT_GOVERNOR = GovernorTdConfig(
    knots=3, friction="fixed", lag=True, droop=True, torque_min=-1e5, torque_max=1e5
)


@dataclass(frozen=True)
class GreyBoxConfig:
    """The complete model and its parameter estimation (§6.5)."""

    train: list[str]
    td_model: Literal["arx", "armax", "oe", "narx", "governor"]
    tl_source: Literal["probable", "consistent", "model"]
    tl_model: Literal["arx", "armax", "oe", "narx"]
    free: list[str]
    lower: list[float]
    upper: list[float]
    max_evaluations: int = bounded(1, 100000)
    substeps: int = bounded(1, 100)
    governor: GovernorTdConfig | None = None
    #: ``[greybox.effects]``: effect name -> {parameter: value in the parameter's unit}, the
    #: vocabulary of :data:`hstid.physics.effects.EFFECTS`; an empty table is an absent one.
    effects: dict[str, dict[str, float]] | None = None

    def __post_init__(self) -> None:
        if self.effects == {}:
            object.__setattr__(self, "effects", None)

    @property
    def governor_settings(self) -> GovernorTdConfig:
        """``[greybox.governor]``, or :data:`DEFAULT_GOVERNOR` when the table is absent."""
        return self.governor if self.governor is not None else DEFAULT_GOVERNOR

    def effect_objects(self) -> list:
        """The effects of ``[greybox.effects]`` switched on in the complete model, as
        :class:`~hstid.physics.effects.Effect` objects in effect-vector order (a parameter not
        given takes the effect's default); empty when the table is absent."""
        if not self.effects:
            return []
        from .physics.effects import EFFECTS  # here: it loads numba (~0.5 s), for the table only

        return [cls(**self.effects[name]) for name, cls in EFFECTS.items() if name in self.effects]

    def check(self, key: str) -> None:
        if self.effects:
            _check_effects(f"{key}.effects", self.effects)
        if not self.train or not self.free:
            raise ValueError(f"{key}.train and {key}.free must not be empty")
        for name in ("lower", "upper"):
            values = getattr(self, name)
            if values and len(values) != len(self.free):
                raise ValueError(
                    f"{key}.{name} must be empty or have one entry per free parameter ({len(self.free)})"
                )
        if self.lower and self.upper:
            for n, lo, hi in zip(self.free, self.lower, self.upper):
                if not lo < hi:
                    raise ValueError(
                        f"{key}: bounds of '{n}' must have lower < upper, got [{lo}, {hi}]"
                    )


@dataclass(frozen=True)
class ObserverConfig:
    """The ground-torque observer's stochastic model (``hstid observe``, :mod:`hstid.complete.observer`):
    reading noises per sensor, process noises per state, the torques' Gauss–Markov spread and time."""

    pressure_noise_bar: float = bounded(1e-4, 100.0)
    speed_quantum_rpm: float = bounded(0.0, 100.0)
    speed_jitter_rpm: float = bounded(1e-3, 1000.0)
    pump_torque_noise: float = bounded(1e-3, 1e4)
    motor_torque_noise: float = bounded(1e-3, 1e4)
    flow_noise: float = bounded(1e-9, 1.0)
    tl_std: float = bounded(1e-3, 1e5)
    tl_time_constant: float = bounded(1e-3, 1e6)
    td_std: float = bounded(1e-3, 1e5)
    td_time_constant: float = bounded(1e-3, 1e6)
    substeps: int = bounded(1, 100)
    window: float = bounded(0.05, 1e4)


#: The observer's settings when ``[observer]`` is absent (the bundled config's values).
DEFAULT_OBSERVER = ObserverConfig(
    pressure_noise_bar=1.0,
    speed_quantum_rpm=1.0,
    speed_jitter_rpm=3.0,
    pump_torque_noise=10.0,
    motor_torque_noise=10.0,
    flow_noise=3.0e-5,
    tl_std=200.0,
    tl_time_constant=2.0,
    td_std=200.0,
    td_time_constant=2.0,
    substeps=2,
    window=2.0,
)


@dataclass(frozen=True)
class DatasheetConfig:
    """Appendix C.3's data-sheet vectors (reference only, not used by the model)."""

    efficiency_torque_pump: list[float]
    efficiency_volumetric_pump: list[float]
    efficiency_torque_motor: list[float]
    efficiency_volumetric_motor: list[float]
    pump_angle_deg: list[float]
    motor_angle_deg: list[float]
    load_torque: list[float]
    engine_torque: list[float]
    motor_shaft_speed_rpm: list[float]
    pressure_bar: list[float]
    motor_displacement_cm3_per_rev: list[float]
    pump_displacement_cm3_per_rev: list[float]
    vehicle_speed_km_per_h: list[float]


@dataclass(frozen=True)
class Config:
    """A validated machine config. Build with :func:`load_config`, never by hand."""

    schema: Literal["hstid.config/1"]
    machine: MachineConfig
    pump: PumpConfig
    motor: MotorConfig
    efficiency: EfficiencyConfig
    inertia: InertiaConfig
    friction: FrictionConfig
    hose: HoseConfig
    valves: ValveConfig
    gearbox: GearboxConfig
    campaign: CampaignConfig
    sensors: SensorConfig
    ingest: IngestConfig
    filter: FilterConfig
    torque: TorqueConfig
    fit: FitConfig
    greybox: GreyBoxConfig
    datasheet: DatasheetConfig | None = None
    observer: ObserverConfig | None = None
    #: where the config was read from (not part of the hash)
    source: str = field(default="<dict>", compare=False)

    @property
    def observer_settings(self) -> ObserverConfig:
        """``[observer]``, or :data:`DEFAULT_OBSERVER` when the table is absent."""
        return self.observer if self.observer is not None else DEFAULT_OBSERVER

    def to_dict(self) -> dict[str, Any]:
        """The config as plain TOML-like data (without ``source``)."""
        return json.loads(self.to_json())

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): what artifacts store and :meth:`hash` hashes."""
        return self._canonical_json

    def hash(self) -> str:
        """SHA-256 of the canonical JSON form: stable under key order, comments and whitespace."""
        return self._hash

    @functools.cached_property
    def _canonical_json(self) -> str:
        # The config is frozen, so its canonical form is computed once per object.
        d = dataclasses.asdict(self)
        d.pop("source")
        # An absent optional table (None) is left out, at any depth: adding one leaves the
        # hash of every config without it unchanged.
        return json.dumps(_drop_none(d), sort_keys=True, separators=(",", ":"))

    @functools.cached_property
    def _hash(self) -> str:
        return hashlib.sha256(self._canonical_json.encode()).hexdigest()

    def to_toml(self) -> str:
        """The config as TOML in the schema's order (without ``source``): loads back as it."""
        d = dataclasses.asdict(self)
        d.pop("source")
        return toml_text(_drop_none(d))

    def section_hash(self, *sections: str) -> str:
        """Hash of only the named sections: a stage's skip key, so an unrelated edit reruns nothing."""
        d = self.to_dict()
        return canonical_hash({s: d.get(s) for s in sections})

    def replace(self, **changes: Any) -> "Config":
        """A copy with top-level sections or nested values changed: ``replace(gearbox={"gear": "high"})``."""
        d = self.to_dict()
        _deep_update(d, changes)
        return config_from_dict(d, source=self.source)


# --------------------------------------------------------------------------- loading


def default_config_path() -> Path:
    """Path of the bundled Valmet 840.2 config (``configs/valmet-840.toml``)."""
    return Path(str(resources.files("hstid") / "resources" / "valmet-840.toml"))


def default_config() -> Config:
    """The bundled Valmet 840.2 config, validated."""
    return load_config(default_config_path())


def load_config(path: str | Path | None = None) -> Config:
    """Read and validate a machine config; ``None`` gives the bundled default. The file may
    hold only what differs from a base (``base = "valmet-840"`` or a path, see :func:`load_toml`).

    Raises
    ------
    ConfigError
        One line naming the file and the dotted key at fault.
    """
    if path is None:
        return default_config()
    return load_toml(path, Config)


def load_config_chain(path: str | Path | None = None) -> tuple[Config, list[str]]:
    """:func:`load_config`, and the chain of files it was merged from: ``path`` first, then
    each base (a bundled config by its name, a file by its path)."""
    return _load_with_bases(default_config_path() if path is None else path, Config)


def load_toml(path: str | Path, schema: type):
    """Read TOML at ``path``, merge it over its chain of bases and validate the result against
    the dataclass ``schema``.

    A top-level ``base`` names the file's base: a bundled config (:func:`bundled_configs`, by
    name) or a path, relative to the folder of the file that names it. The file is merged over
    its base key by key in tables, a list or value replacing the base's; a base may have a
    base of its own, and a chain that comes back to a file is refused. A file without ``base``
    is validated as it is.
    """
    return _load_with_bases(path, schema)[0]


def config_from_toml(text: str, *, source: str = "<text>") -> Config:
    """Validate TOML text as a machine config (same checks as :func:`load_config`); ``source``
    names it in messages, and a relative ``base`` is read from ``source``'s folder."""
    data = _parse_toml(text, source)
    return _build_merged(Config, data, source, Path(source).parent, None)[0]


def bundled_configs() -> dict[str, Path]:
    """The configs shipped with hstid (``hstid/resources/*.toml``): name -> path."""
    folder = resources.files("hstid") / "resources"
    names = sorted(p.name for p in folder.iterdir() if p.name.endswith(".toml"))
    return {n.removesuffix(".toml"): Path(str(folder / n)) for n in names}


def _load_with_bases(path: str | Path, schema: type) -> tuple[Any, list[str]]:
    path = Path(path)
    return _build_merged(schema, _read_toml(path, path), path, path.parent, path)


def _read_toml(path: Path, shown: str | Path) -> dict[str, Any]:
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{shown}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{shown}: cannot read config ({exc})") from None
    return _parse_toml(text, shown)


def _parse_toml(text: str, source: str | Path) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None


def _build_merged(
    schema: type, data: dict, source: str | Path, folder: Path, path: Path | None
) -> tuple[Any, list[str]]:
    """``data`` (read from ``source``, at ``path`` if a file) merged over its bases, checked
    complete and validated; with the chain of names it was merged from."""
    merged, chain = _merge_bases(schema, data, str(source), folder, path)
    _check_complete(schema, merged, source, chain)
    # A mistake may sit in a base: the message names the chain beside the key.
    shown = source if len(chain) == 1 else f"{source} (over {' -> '.join(chain[1:])})"
    return _build(schema, merged, shown, "", source=str(source)), chain


def _merge_bases(
    schema: type, data: dict, source: str, folder: Path, path: Path | None
) -> tuple[dict, list[str]]:
    """The layers of ``data``'s base chain merged, the deepest base first; the chain's names."""
    layers, chain = [data], [source]
    seen = [path.resolve()] if path is not None else []
    while BASE_KEY in layers[-1]:
        ref = layers[-1].pop(BASE_KEY)
        base, name = _base_path(schema, ref, chain[-1], folder)
        if base.resolve() in seen:
            raise ConfigError(
                f"{source}: the base chain {' -> '.join([*chain, name])} comes back to a file it "
                "has read; remove one of these base keys"
            )
        seen.append(base.resolve())
        layer = _read_toml(base, f"{name} (base of {chain[-1]})")
        _check_base_schema(schema, layer, chain[-1], ref)
        layers.append(layer)
        chain.append(name)
        folder = base.parent
    merged = layers[-1]
    for layer in reversed(layers[:-1]):
        _deep_update(merged, layer)  # tables key by key, a list or value replaced
    return merged, chain


def _base_path(schema: type, ref: Any, where: str, folder: Path) -> tuple[Path, str]:
    """The file a ``base`` value names, and how the chain shows it (a bundled name or a path)."""
    bundled = bundled_names(schema)
    if not isinstance(ref, str) or not ref.strip():
        raise ConfigError(
            f"{where}: key '{BASE_KEY}' must be a string naming a bundled config "
            f"({', '.join(bundled) or 'none'}) or a file, got {_toml_type(ref)}"
        )
    if ref in bundled_configs():  # one of another schema is refused by its schema value
        return bundled_configs()[ref], ref
    path = Path(os.path.normpath(folder / Path(ref).expanduser()))
    if path.is_file():
        return path, str(path)
    if Path(ref).suffix or "/" in ref or "\\" in ref:
        raise ConfigError(f"{where}: base file {json.dumps(ref)} not found ({path})")
    raise ConfigError(
        f"{where}: base = {json.dumps(ref)} is neither a bundled config ({', '.join(bundled) or 'none'}) "
        f"nor a file ({path} does not exist)"
    )


def _check_base_schema(schema: type, layer: dict, where: str, ref: str) -> None:
    """Refuse a base of another kind of file (a ``schema`` value ``schema`` does not take)."""
    wanted = _schema_names(schema)
    found = layer.get("schema")
    if wanted and found is not None and found not in wanted:
        bundled = ", ".join(bundled_names(schema)) or "none"
        raise ConfigError(
            f"{where}: base = {json.dumps(ref)} is a {found!r} file, not a {wanted[0]!r} one "
            f"(bundled {wanted[0]!r} configs: {bundled})"
        )


def _schema_names(schema: type) -> tuple[str, ...]:
    """The values ``schema``'s ``schema`` field takes (empty if it has none)."""
    tp = typing.get_type_hints(schema).get("schema")
    return typing.get_args(tp) if typing.get_origin(tp) is Literal else ()


@functools.cache
def bundled_names(schema: type = Config) -> tuple[str, ...]:
    """Names of the bundled configs ``schema`` reads (by their ``schema`` value)."""
    wanted = _schema_names(schema)
    return tuple(
        name
        for name, path in bundled_configs().items()
        if not wanted or tomllib.loads(path.read_text(encoding="utf-8")).get("schema") in wanted
    )


def _check_complete(schema: type, data: dict, source: str | Path, chain: list[str]) -> None:
    """Refuse, in one line naming them all, a config that lacks required keys; say how to take
    them from a bundled config. A config with unknown keys is left to :func:`_build`, whose
    message names the first unknown one (a typo also shows as a missing key)."""
    unknown, missing = _absent_keys(schema, data, "")
    if unknown or not missing:
        return
    if len(missing) == 1:
        what = f"missing key '{missing[0]}'"
    else:
        shown = ", ".join(missing[:6]) + (", …" if len(missing) > 6 else "")
        what = f"missing {shown} ({len(missing)} keys)"
    bundled = bundled_names(schema)
    if not bundled:
        raise ConfigError(f"{source}: {what}")
    if len(chain) > 1:
        hint = (
            f"the base chain {' -> '.join(chain)} ends in an incomplete file; "
            f'end it with base = "{bundled[0]}"'
        )
    else:
        hint = f'start it with base = "{bundled[0]}" to take the rest from the bundled config'
        if schema is Config:
            hint += ", or run hstid config init"
    raise ConfigError(f"{source}: {what}; {hint}")


def _absent_keys(cls: type, data: dict, prefix: str) -> tuple[list[str], list[str]]:
    """The dotted keys of ``data`` that ``cls`` does not know, and those it requires that
    ``data`` lacks (a missing table counts once; only the tables given are looked into)."""
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls) if f.name != "source"]
    unknown = [f"{prefix}{k}" for k in data if k not in fields]
    missing: list[str] = []
    for name in fields:
        tp = hints[name]
        if name not in data:
            if not _is_optional(tp):
                missing.append(f"{prefix}{name}")
            continue
        inner = _strip_optional(tp)
        if dataclasses.is_dataclass(inner) and isinstance(data[name], dict):
            u, m = _absent_keys(inner, data[name], f"{prefix}{name}.")
            unknown += u
            missing += m
    return unknown, missing


def _strip_optional(tp: Any) -> Any:
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        return next(a for a in typing.get_args(tp) if a is not type(None))
    return tp


def from_dict(schema: type, data: dict[str, Any], *, source: str = "<dict>"):
    """Validate a plain dict against the dataclass ``schema`` (the checks of :func:`load_toml`);
    a None value is an absent key, as :func:`dataclasses.asdict` writes one."""
    return _build(schema, _drop_none_deep(data), source, "", source=source)


def config_from_dict(data: dict[str, Any], *, source: str = "<dict>") -> Config:
    """Validate a plain dict as a machine config (same checks as :func:`load_config`)."""
    return _build(Config, data, source, "", source=source)


def config_from_json(text: str, *, source: str = "<artifact>") -> Config:
    """Rebuild a config from the canonical JSON an artifact recorded."""
    return config_from_dict(json.loads(text), source=source)


def canonical_hash(data: Any) -> str:
    """SHA-256 hex digest of ``data`` as canonical JSON."""
    blob = json.dumps(data, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(blob.encode()).hexdigest()


# --------------------------------------------------------------------------- writing

#: A TOML table header line (``[a.b]``, not an array of tables), its dotted name in group 1.
_TABLE_HEADER = re.compile(r"^\s*\[(?!\[)\s*([A-Za-z0-9_\-. ]+?)\s*\]\s*(#.*)?$")


_BARE_KEY = re.compile(r"^[A-Za-z0-9_-]+$")


def toml_text(data: dict[str, Any], prefix: str = "") -> str:
    """``data`` as TOML: the values of a table first, then its tables (``[a.b]``), each
    number written so that it reads back exactly. Takes the shapes of a config: tables,
    strings, numbers, booleans and lists of them (no lists of tables)."""
    values = [(k, v) for k, v in data.items() if not isinstance(v, dict)]
    tables = [(k, v) for k, v in data.items() if isinstance(v, dict)]
    out = f"[{prefix}]\n" if prefix and (values or not tables) else ""
    out += "".join(f"{_toml_key(k)} = {_toml_value(v)}\n" for k, v in values)
    for k, v in tables:
        out += ("\n" if out else "") + toml_text(v, f"{prefix}.{_toml_key(k)}" if prefix else k)
    return out


def _toml_key(key: str) -> str:
    return key if _BARE_KEY.match(key) else json.dumps(key, ensure_ascii=False)


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return json.dumps(value, ensure_ascii=False)  # a JSON string is a TOML basic string
    if isinstance(value, (int, float)):
        return repr(value)  # inf, -inf and nan are TOML's spellings too
    if isinstance(value, list) and not any(isinstance(v, dict) for v in value):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {type(value).__name__} {value!r} as a config value")


#: The keys ``hstid config init`` offers, by table: (table, keys, what they are, with units).
#: The template shows each with its base's value, commented out.
_TEMPLATE: tuple[tuple[str, tuple[str, ...], str], ...] = (
    ("machine", ("name",), "the machine's name, shown in reports"),
    (
        "ingest",
        ("expected_sample_rate_hz", "separator", "decimal", "header_row", "unit_rows"),
        "the logger's rate [Hz] (0 accepts any); the files' layout, found in the file when left out",
    ),
    ("ingest.columns", CHANNELS, "header of each channel in the file (canonical name = header)"),
    (
        "ingest.column_units",
        CHANNELS,
        "unit of each column: t in s or ms; pressures in bar; currents in A or mA; speeds in rpm",
    ),
    ("sensors", ("n_m_shaft",), 'the shaft n_m was measured on: "motor" or "drive_shaft"'),
    ("gearbox", ("gear", "ratio_low", "ratio_high"), "motor speed = drive-shaft speed × ratio"),
    ("campaign", ("high_gear_runs", "low_gear_runs"), "runs whose gear differs from [gearbox]"),
    (
        "filter",
        ("decimation", "trim_start_samples", "trim_end_samples"),
        "keep every decimation-th sample; samples dropped at the start and the end",
    ),
    *(
        (
            f"filter.channels.{c}",
            ("order", "cutoff_hz"),
            f"Butterworth low-pass of {c}: cut-off [Hz]",
        )
        for c in CHANNELS[1:]
    ),
    ("fit", ("train", "models"), "black-box models: training run(s), families"),
    (
        "greybox",
        ("train", "td_model", "tl_source", "free", "max_evaluations"),
        "the complete model: training run(s), Td model, TL source, free parameters",
    ),
)


#: Values the template shows for keys a base may leave out (then found in the file).
_TEMPLATE_EXAMPLES = {
    "ingest": {"separator": "auto", "decimal": "auto", "header_row": 0, "unit_rows": 0}
}


def config_template(base: str, config: Config) -> str:
    """A config file holding only ``base = "<base>"``, with the keys people change most shown
    commented out at ``config``'s values (``config``: the base, loaded): it loads as the base,
    and a line uncommented and edited overrides that key alone."""
    values = config.to_dict()
    lines = [
        "# hstid machine config: only what differs from its base; every key left out is the base's.",
        "# To override a key, uncomment it and its table's header and change its value: a table",
        "# merges key by key over the base's, a list replaces the base's. `hstid config show",
        "# --config THIS.toml` prints the merged config. Keys are SI unless the name carries",
        "# the unit (_bar, _rpm, _a, _hz).",
        f"{BASE_KEY} = {_toml_value(base)}",
    ]
    for table, keys, what in _TEMPLATE:
        section = _dotted(values, table)
        if isinstance(section, dict):
            section = {**_TEMPLATE_EXAMPLES.get(table, {}), **section}
        shown = [k for k in keys if isinstance(section, dict) and k in section]
        if shown:
            lines += ["", f"# [{table}]  # {what}"]
            lines += [f"# {k} = {_toml_value(section[k])}" for k in shown]
    effects = (values.get("greybox") or {}).get("effects") or {
        "relief_valve": {"p_crack_bar": 260.0, "gain": 1.4e-9}
    }
    lines += ["", "# [greybox.effects]  # effects of the complete model (hstid simulate --effect)"]
    lines += ["# " + row for row in effects_table_toml(effects).splitlines()[1:]]
    return "\n".join(lines) + "\n"


def _dotted(data: dict[str, Any], key: str) -> Any:
    for part in key.split("."):
        data = data.get(part) if isinstance(data, dict) else None
    return data


def effects_table_toml(effects: dict[str, dict[str, float]], comment: str = "") -> str:
    """``[greybox.effects]`` as TOML: one line ``name = { param = value, ... }`` per effect,
    values in the parameters' units, written so that they read back exactly."""
    head = "[greybox.effects]" + (f"  # {comment}" if comment else "")
    rows = [
        f"{name} = {{ {', '.join(f'{k} = {float(v)!r}' for k, v in values.items())} }}"
        for name, values in effects.items()
    ]
    return "\n".join([head, *rows]) + "\n"


def config_text_with_effects(
    text: str, effects: dict[str, dict[str, float]], comment: str = "", *, source: str = "<text>"
) -> str:
    """A machine config's TOML ``text`` with ``[greybox.effects]`` set to ``effects``: the table
    (and any ``[greybox.effects.NAME]`` table) replaced where it stands, or appended when the text
    has none; every other line, comments included, as it was. ``source``: the file ``text`` was
    read from, whose folder a relative ``base`` is read from.

    Raises
    ------
    ValueError
        The result does not read back as ``text``'s config with these effects (the text gives
        the effects in another form, e.g. an inline ``effects = {...}`` under ``[greybox]``).
    """
    table = effects_table_toml(effects, comment)
    kept: list[str] = []
    placed = False
    for name, lines in _table_blocks(text):
        if name is None or not (name == "greybox.effects" or name.startswith("greybox.effects.")):
            kept.extend(lines)
            continue
        if not placed:
            kept.append(table)
            placed = True
        kept.extend(_trailing_comments(lines))
    out = "".join(kept)
    if not placed:
        out += ("" if out.endswith("\n") else "\n") + "\n" + table
    _check_effects_written(text, out, effects, source)
    return out


def _table_blocks(text: str) -> list[tuple[str | None, list[str]]]:
    """The lines of ``text`` grouped by table: (dotted name without spaces, lines from its header
    to the next header); the lines before the first header under None."""
    blocks: list[tuple[str | None, list[str]]] = [(None, [])]
    for line in text.splitlines(keepends=True):
        m = _TABLE_HEADER.match(line)
        if m:
            blocks.append((m.group(1).replace(" ", ""), [line]))
        else:
            blocks[-1][1].append(line)
    return blocks


def _trailing_comments(lines: list[str]) -> list[str]:
    """The comment and blank lines at the end of a table's block (they introduce the next table)."""
    tail: list[str] = []
    for line in reversed(lines[1:]):
        if line.strip() and not line.lstrip().startswith("#"):
            break
        tail.insert(0, line)
    return tail


def _check_effects_written(
    before: str, after: str, effects: dict[str, dict[str, float]], source: str
) -> None:
    """``after`` must read back as the config of ``before`` with ``[greybox.effects]`` = ``effects``."""
    try:
        wanted = config_from_toml(before, source=source).to_dict()
        wanted["greybox"]["effects"] = effects
        same = (
            config_from_toml(after, source=source).to_dict() == config_from_dict(wanted).to_dict()
        )
    except ConfigError as exc:
        raise ValueError(f"the config with the effects does not read back: {exc}") from None
    if not same:
        raise ValueError(
            "the config with the effects does not read back as written; give [greybox.effects] as its own table"
        )


# --------------------------------------------------------------------------- validation


def _build(cls: type, data: Any, file: object, prefix: str, *, source: str | None = None):
    if not isinstance(data, dict):
        raise ConfigError(f"{file}: key '{prefix.rstrip('.') or '<root>'}' must be a table")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.name != "source"}
    for key in data:
        if key not in fields:
            raise ConfigError(f"{file}: unknown key '{prefix}{key}'")
    values: dict[str, Any] = {}
    for name, f in fields.items():
        key = f"{prefix}{name}"
        if name not in data:
            if _is_optional(hints[name]):
                values[name] = None
                continue
            raise ConfigError(f"{file}: missing key '{key}'")
        values[name] = _coerce(hints[name], data[name], file, key, f.metadata.get("range"))
    if source is not None and "source" in {f.name for f in dataclasses.fields(cls)}:
        values["source"] = source
    obj = cls(**values)
    check = getattr(obj, "check", None)
    if check is not None:
        try:
            check(prefix.rstrip("."))
        except ValueError as exc:
            raise ConfigError(f"{file}: {exc}") from None
    return obj


def _drop_none(d: dict) -> dict:
    return {k: (_drop_none(v) if isinstance(v, dict) else v) for k, v in d.items() if v is not None}


def _drop_none_deep(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _drop_none_deep(v) for k, v in value.items() if v is not None}
    if isinstance(value, list):
        return [_drop_none_deep(v) for v in value]
    return value


def _is_optional(tp: Any) -> bool:
    return typing.get_origin(tp) in (typing.Union, types.UnionType) and type(
        None
    ) in typing.get_args(tp)


def _coerce(tp: Any, value: Any, file: object, key: str, rng: tuple | None):
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        (inner,) = [a for a in typing.get_args(tp) if a is not type(None)]
        return _coerce(inner, value, file, key, rng)
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, file, f"{key}.")
    if origin is Literal:
        choices = typing.get_args(tp)
        if value not in choices:
            shown = ", ".join(repr(c) for c in choices)
            raise ConfigError(f"{file}: key '{key}' = {value!r} is not one of {shown}")
        return value
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"{file}: key '{key}' must be a table, got {_toml_type(value)}")
        _, inner = typing.get_args(tp)
        return {k: _coerce(inner, v, file, f"{key}.{k}", rng) for k, v in value.items()}
    if origin is list:
        if not isinstance(value, list):
            raise ConfigError(f"{file}: key '{key}' must be a list, got {_toml_type(value)}")
        (inner,) = typing.get_args(tp)
        return [_coerce(inner, v, file, f"{key}[{i}]", rng) for i, v in enumerate(value)]
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{file}: key '{key}' must be a number, got {_toml_type(value)}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{file}: key '{key}' must be finite")
    elif tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{file}: key '{key}' must be an integer, got {_toml_type(value)}")
    elif tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{file}: key '{key}' must be a string, got {_toml_type(value)}")
        return value
    elif tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{file}: key '{key}' must be true or false, got {_toml_type(value)}")
        return value
    else:  # pragma: no cover - a schema bug, not a user's mistake
        raise TypeError(f"unsupported config type {tp!r} for {key}")
    if rng is not None:
        lo, hi = rng
        if (lo is not None and value < lo) or (hi is not None and value > hi):
            raise ConfigError(f"{file}: key '{key}' = {value!r} is out of range [{lo}, {hi}]")
    return value


def _toml_type(value: Any) -> str:
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, dict):
        return "a table"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, str):
        return f"the string {value!r}"
    return type(value).__name__


def _check_effects(key: str, effects: dict[str, dict[str, float]]) -> None:
    """Every effect of ``[greybox.effects]`` known, each parameter its own and inside its
    bounds (:class:`~hstid.physics.effects.EffectParam`, in the parameter's unit)."""
    from .physics.effects import EFFECTS  # here: it loads numba (~0.5 s), for the table only

    for name, values in effects.items():
        if name not in EFFECTS:
            raise ValueError(
                f"unknown key '{key}.{name}': not an effect (known: {', '.join(EFFECTS)})"
            )
        params = {p.name: p for p in EFFECTS[name].params}
        for param, value in values.items():
            if param not in params:
                raise ValueError(
                    f"unknown key '{key}.{name}.{param}': effect '{name}' has the parameters {', '.join(params)}"
                )
            p = params[param]
            if not p.lo <= value <= p.hi:
                raise ValueError(
                    f"key '{key}.{name}.{param}' = {value!r} is out of range [{p.lo:g}, {p.hi:g}] {p.unit}"
                )


def _check_increasing(key: str, xs: list[float]) -> None:
    if len(xs) < 2:
        raise ValueError(f"{key} needs at least two points")
    if any(b <= a for a, b in zip(xs, xs[1:])):
        raise ValueError(f"{key} must be strictly increasing")


def _check_same_length(key: str, a_name: str, a: list, b_name: str, b: list) -> None:
    if len(a) != len(b):
        raise ValueError(
            f"{key}.{a_name} and {key}.{b_name} must have the same length ({len(a)} vs {len(b)})"
        )


def _deep_update(d: dict, changes: dict) -> None:
    for k, v in changes.items():
        if isinstance(v, dict) and isinstance(d.get(k), dict):
            _deep_update(d[k], v)
        else:
            d[k] = v
