"""Typed machine configs: load a TOML file, validate every key, hash it.

A config is a tree of frozen dataclasses. The dataclasses *are* the schema: a field's
type says what TOML value it takes, ``metadata`` (:func:`bounded`) gives its range, and a
field without a default is required. :func:`load_toml` walks the tree and refuses, with one
line naming the file and the dotted key,

- a key the schema does not know (a typo must never be silently ignored),
- a required key that is missing,
- a value of the wrong type (a string where a number belongs, a table where a list belongs),
- a value out of range, or tables whose shapes do not fit together.

Keys are SI unless their name carries the unit (``cutoff_hz``, ``relief_bar``,
``displacement_cm3_per_rev``); conversion to SI happens in the code that uses them
(:mod:`hstid.units`), never in the file.

``[greybox.effects]`` is the one table whose keys are not fields: effect names and their
parameters (``relief_valve = { p_crack_bar = 260.0, gain = 1.4e-9 }``), checked against
:data:`hstid.physics.effects.EFFECTS` (imported only when the table is given).

The hash (:meth:`Config.hash`) is the SHA-256 of a canonical JSON form, so it does not
change with key order, comments or whitespace; artifacts record it.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import math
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
    t: Literal["s"]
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


@dataclass(frozen=True)
class ArxOrders:
    na: int = bounded(0, 50)
    nb: int = bounded(1, 50)
    nk: int = bounded(0, 50)


@dataclass(frozen=True)
class ArmaxOrders:
    na: int = bounded(0, 50)
    nb: int = bounded(1, 50)
    nc: int = bounded(0, 50)
    nk: int = bounded(0, 50)
    focus: Literal["prediction", "simulation"] = "prediction"


@dataclass(frozen=True)
class OeOrders:
    nb: int = bounded(1, 50)
    nf: int = bounded(0, 50)
    nk: int = bounded(0, 50)


@dataclass(frozen=True)
class NarxOrders:
    ny: int = bounded(0, 20)
    nu: int = bounded(1, 20)
    nk: int = bounded(0, 20)
    degree: int = bounded(1, 4)
    max_terms: int = bounded(1, 200)
    focus: Literal["prediction", "simulation"] = "simulation"
    selection: Literal["frols", "simulation"] = "frols"


@dataclass(frozen=True)
class NeuralOrders:
    ny: int = bounded(0, 20)
    nu: int = bounded(1, 20)
    nk: int = bounded(0, 20)
    hidden: list[int] = bounded(1, 1024)
    epochs: int = bounded(1, 100000)
    seed: int = bounded(0, None)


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
    """Read and validate a machine config; ``None`` gives the bundled default.

    Raises
    ------
    ConfigError
        One line naming the file and the dotted key at fault.
    """
    if path is None:
        return default_config()
    return load_toml(path, Config)


def load_toml(path: str | Path, schema: type):
    """Read TOML at ``path`` and validate it against the dataclass ``schema``."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config ({exc})") from None
    return _from_toml_text(text, schema, path)


def config_from_toml(text: str, *, source: str = "<text>") -> Config:
    """Validate TOML text as a machine config (same checks as :func:`load_config`); ``source``
    names it in messages."""
    return _from_toml_text(text, Config, source)


def _from_toml_text(text: str, schema: type, source: str | Path):
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{source}: not valid TOML ({exc})") from None
    return _build(schema, data, source, "", source=str(source))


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
    text: str, effects: dict[str, dict[str, float]], comment: str = ""
) -> str:
    """A machine config's TOML ``text`` with ``[greybox.effects]`` set to ``effects``: the table
    (and any ``[greybox.effects.NAME]`` table) replaced where it stands, or appended when the text
    has none; every other line, comments included, as it was.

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
    _check_effects_written(text, out, effects)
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


def _check_effects_written(before: str, after: str, effects: dict[str, dict[str, float]]) -> None:
    """``after`` must read back as the config of ``before`` with ``[greybox.effects]`` = ``effects``."""
    try:
        wanted = config_from_toml(before).to_dict()
        wanted["greybox"]["effects"] = effects
        same = config_from_toml(after).to_dict() == config_from_dict(wanted).to_dict()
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
