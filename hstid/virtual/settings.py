"""The virtual forwarder's settings (``configs/virtual-840.toml``): true plant, governor, ground, sensors, campaign.

Loaded with :func:`hstid.config.load_toml` against the frozen dataclasses below, so an
unknown, missing, mistyped or out-of-range key is a one-line :class:`~hstid.errors.ConfigError`.
Keys are SI unless the name carries the unit (``relief_bar``, ``speed_quantum_rpm``).

:func:`true_params` turns the ``[plant]`` and ``[vehicle]`` sections and the machine
config's gearbox into the :class:`~hstid.physics.HstParams` of the simulated plant; the
effective motor-side inertia depends on the gear (vehicle mass referred through the
gearbox and axles).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from datetime import date
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np

from ..config import Config, Table2D, bounded, canonical_hash, load_toml
from ..configure import efficiency_table_si
from ..physics.params import DEFAULT_OMEGA_EPS, HstParams
from ..units import bar_to_pa, cm3_per_rev_to_m3_per_rad

__all__ = [
    "VirtualSettings",
    "PlantSettings",
    "VehicleSettings",
    "GroundSettings",
    "ReturnLineSettings",
    "GovernorSettings",
    "ControlBoxSettings",
    "DriverSettings",
    "SensorSettings",
    "CampaignSettings",
    "FleetSettings",
    "RunSpec",
    "load_settings",
    "default_settings",
    "default_settings_path",
    "settings_hash",
    "true_params",
    "effective_motor_inertia",
    "overall_ratio",
]


@dataclass(frozen=True)
class PumpMapSettings:
    """True pump map: zero below ``zero_current_a``, linear to full at ``full_current_a``."""

    zero_current_a: float = bounded(0.0, 3.0)
    full_current_a: float = bounded(0.0, 3.0)

    def check(self, key: str) -> None:
        if self.full_current_a <= self.zero_current_a:
            raise ValueError(f"{key}.full_current_a must be above {key}.zero_current_a")


@dataclass(frozen=True)
class MotorMapSettings:
    """True motor map: the machine table with currents shifted [A] and displacements scaled [1]."""

    current_shift_a: float = bounded(-0.5, 0.5)
    displacement_scale: float = bounded(0.5, 2.0)


@dataclass(frozen=True)
class PlantSettings:
    """True plant values (SI unless the key names its unit)."""

    inertia_pump: float = bounded(0.0, 100.0)
    inertia_engine: float = bounded(0.0, 100.0)
    inertia_motor: float = bounded(0.0, 100.0)
    pump_viscous: float = bounded(0.0, 20.0)
    pump_coulomb: float = bounded(0.0, 500.0)
    motor_viscous: float = bounded(0.0, 20.0)
    motor_coulomb: float = bounded(0.0, 500.0)
    torque_efficiency_pump: float = bounded(0.5, 1.0)
    torque_efficiency_motor: float = bounded(0.5, 1.0)
    bulk_modulus: float = bounded(1e7, 2e9)
    hose_length: float = bounded(0.01, 100.0)
    hose_bore: float = bounded(1e-3, 0.5)
    relief_bar: float = bounded(10.0, 600.0)
    relief_gain: float = bounded(1e-11, 1e-6)
    check_gain: float = bounded(1e-11, 1e-5)
    max_displacement_cm3_per_rev: float = bounded(1.0, 2000.0)
    pump_map: PumpMapSettings = field(default=None)  # type: ignore[assignment]
    motor_map: MotorMapSettings = field(default=None)  # type: ignore[assignment]
    volumetric_pump: Table2D = field(default=None)  # type: ignore[assignment]
    volumetric_motor: Table2D = field(default=None)  # type: ignore[assignment]


@dataclass(frozen=True)
class VehicleSettings:
    """Vehicle mass [kg], wheel radius [m], drive shaft → wheel ratio [1], inertias [kg·m²]."""

    mass: float = bounded(100.0, 1e6)
    wheel_radius: float = bounded(0.1, 5.0)
    axle_ratio: float = bounded(1.0, 1000.0)
    wheel_inertia: float = bounded(0.0, 1e5)
    driveline_inertia: float = bounded(0.0, 100.0)


@dataclass(frozen=True)
class GroundSettings:
    """Track resistance: rolling, slope, roughness, stumps (distances in m, forces as fractions)."""

    rolling_resistance: float = bounded(0.0, 1.0)
    drag: float = bounded(0.0, 1e6)
    slope_std: float = bounded(0.0, 0.5)
    slope_length: float = bounded(0.1, 1e4)
    roughness_std: float = bounded(0.0, 2.0)
    roughness_length: float = bounded(0.02, 100.0)
    stump_spacing: float = bounded(0.5, 1e5)
    stump_force_min: float = bounded(0.0, 20.0)
    stump_force_max: float = bounded(0.0, 20.0)
    stump_width_min: float = bounded(0.02, 10.0)
    stump_width_max: float = bounded(0.02, 10.0)
    axle_offsets: list[float] = bounded(0.0, 50.0)
    axle_shares: list[float] = bounded(0.0, 5.0)
    descent_fraction: float = bounded(0.0, 1.0)

    def check(self, key: str) -> None:
        if (
            self.stump_force_max < self.stump_force_min
            or self.stump_width_max < self.stump_width_min
        ):
            raise ValueError(f"{key}: stump_*_max must not be below stump_*_min")
        if len(self.axle_offsets) != len(self.axle_shares):
            raise ValueError(f"{key}.axle_offsets and {key}.axle_shares must have the same length")


@dataclass(frozen=True)
class ReturnLineSettings:
    """Low-side pressure: charge level [bar], flow rise [bar/(L/min)], stump peak [bar], lag [s], drift."""

    charge_bar: float = bounded(0.0, 100.0)
    flow_bar_per_lpm: float = bounded(0.0, 1.0)
    stump_bar: float = bounded(0.0, 50.0)
    time_constant: float = bounded(1e-4, 10.0)
    drift_bar: float = bounded(0.0, 10.0)
    drift_time: float = bounded(0.01, 1000.0)


@dataclass(frozen=True)
class GovernorSettings:
    """Engine speed governor: PI gains, torque limits [N·m], torque lag [s], droop [1]."""

    kp: float = bounded(0.0, 1e4)
    ki: float = bounded(0.0, 1e5)
    torque_max: float = bounded(1.0, 1e5)
    torque_min: float = bounded(-1e5, 0.0)
    time_constant: float = bounded(1e-4, 5.0)
    droop: float = bounded(0.0, 0.5)


@dataclass(frozen=True)
class ControlBoxSettings:
    """Pedal [1] → pump current [A], motor current [A], engine speed reference [rpm]; smoothing [s]."""

    pedal: list[float] = bounded(0.0, 1.0)
    pump_current_a: list[float] = bounded(0.0, 3.0)
    motor_current_a: list[float] = bounded(0.0, 3.0)
    engine_speed_rpm: list[float] = bounded(0.0, 5000.0)
    time_constant: float = bounded(1e-3, 10.0)

    def check(self, key: str) -> None:
        n = len(self.pedal)
        for name in ("pump_current_a", "motor_current_a", "engine_speed_rpm"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"{key}.{name} must have as many values as {key}.pedal ({n})")
        if any(b <= a for a, b in zip(self.pedal, self.pedal[1:])):
            raise ValueError(f"{key}.pedal must be strictly increasing")


@dataclass(frozen=True)
class DriverSettings:
    """Pedal of the three speed levels [1], wander [1] and [s], step ramp times [s], warm-up [s]."""

    low: float = bounded(0.0, 1.0)
    mid: float = bounded(0.0, 1.0)
    high: float = bounded(0.0, 1.0)
    wobble_std: float = bounded(0.0, 0.5)
    wobble_time: float = bounded(0.01, 100.0)
    step_ramp_min: float = bounded(0.0, 10.0)
    step_ramp_max: float = bounded(0.0, 10.0)
    warmup: float = bounded(0.0, 120.0)

    def check(self, key: str) -> None:
        if self.step_ramp_max < self.step_ramp_min:
            raise ValueError(f"{key}.step_ramp_max must not be below {key}.step_ramp_min")

    def level(self, name: str) -> float:
        """Pedal position of a named speed level."""
        return float(getattr(self, name))


@dataclass(frozen=True)
class SensorSettings:
    """Logger and sensors (§5.1.1): noise, ripple, PWM, 10 Hz speed sampling, missed reflexes."""

    pressure_noise_bar: float = bounded(0.0, 50.0)
    pressure_ripple_bar: float = bounded(0.0, 50.0)
    return_noise_bar: float = bounded(0.0, 50.0)
    return_ripple_bar: float = bounded(0.0, 50.0)
    pistons: int = bounded(1, 50)
    pump_pwm_hz: float = bounded(1.0, 499.0)
    motor_pwm_hz: float = bounded(1.0, 499.0)
    pwm_amplitude_a: float = bounded(0.0, 2.0)
    current_noise_a: float = bounded(0.0, 1.0)
    speed_rate_hz: float = bounded(0.1, 1000.0)
    speed_quantum_rpm: float = bounded(1e-3, 100.0)
    reflexes_pump: int = bounded(1, 100)
    reflexes_motor: int = bounded(1, 100)
    reflexes_drive_shaft: int = bounded(1, 100)
    miss_probability_pump: float = bounded(0.0, 0.5)
    miss_probability_motor: float = bounded(0.0, 0.5)


@dataclass(frozen=True)
class RunSpec:
    """One test run: name, gear, duration [s], pedal levels and the times [s] it steps between them."""

    name: str
    gear: Literal["low", "high"]
    duration: float = bounded(1.0, 3600.0)
    pedal: list[Literal["low", "mid", "high"]] = field(default=None)  # type: ignore[assignment]
    step_times: list[float] | None = None

    @property
    def steps(self) -> list[float]:
        """Times of the pedal steps [s] (empty for a constant-speed run)."""
        return list(self.step_times or [])

    def check(self, key: str) -> None:
        st = self.steps
        if len(st) != len(self.pedal) - 1:
            raise ValueError(f"{key}.step_times must have one entry fewer than {key}.pedal")
        if any(b <= a for a, b in zip(st, st[1:])):
            raise ValueError(f"{key}.step_times must be strictly increasing")
        if st and not (0.0 < st[0] and st[-1] < self.duration):
            raise ValueError(f"{key}.step_times must lie inside (0, duration)")


@dataclass(frozen=True)
class CampaignSettings:
    """Logger sample rate [Hz], integration substeps per sample, and the runs."""

    sample_rate_hz: float = bounded(10.0, 100000.0)
    substeps: int = bounded(1, 1000)
    runs: list[RunSpec] = field(default=None)  # type: ignore[assignment]

    def check(self, key: str) -> None:
        names = [r.name for r in self.runs]
        if len(set(names)) != len(names):
            raise ValueError(f"{key}.runs: run names must be unique")


@dataclass(frozen=True)
class FleetSettings:
    """The fleet campaign (``[fleet]``): how machines are drawn, dated and worn.

    Rates are changes per week of service, drawn uniformly in ``[*_min, *_max]``:
    ``leakage_rate`` [m³/(s·Pa) per week] of the ``leakage`` effect's ``coeff``,
    ``eta_vp_scale_rate`` [1 per week] of the factor on the pump's volumetric-efficiency
    table (negative: it falls), ``swashplate_tau_rate`` [s per week] of the
    ``swashplate_lag`` effect's ``tau``.
    """

    start_date: str
    plant_variation: float = bounded(0.0, 3.0)
    wearing_fraction: float = bounded(0.0, 1.0)
    leakage_rate_min: float = bounded(0.0, 1e-10)
    leakage_rate_max: float = bounded(0.0, 1e-10)
    eta_vp_scale_rate_min: float = bounded(-0.05, 0.0)
    eta_vp_scale_rate_max: float = bounded(-0.05, 0.0)
    swashplate_tau_rate_min: float = bounded(0.0, 0.1)
    swashplate_tau_rate_max: float = bounded(0.0, 0.1)

    def check(self, key: str) -> None:
        try:
            day = date.fromisoformat(self.start_date)
        except ValueError:
            raise ValueError(f"{key}.start_date must be a date YYYY-MM-DD") from None
        if day.weekday() != 0:
            raise ValueError(f"{key}.start_date must be a Monday, got {self.start_date}")
        for name in ("leakage_rate", "eta_vp_scale_rate", "swashplate_tau_rate"):
            if getattr(self, f"{name}_max") < getattr(self, f"{name}_min"):
                raise ValueError(f"{key}.{name}_max must not be below {key}.{name}_min")


@dataclass(frozen=True)
class VirtualSettings:
    """The whole virtual forwarder. Build with :func:`load_settings`.

    ``fleet`` is what the fleet campaign reads beside the plant; :meth:`to_dict` and the hash
    leave it out, so a thesis campaign's truth does not depend on it (the fleet campaign
    records it in its own truth files).
    """

    schema: Literal["hstid.virtual/1"]
    plant: PlantSettings
    vehicle: VehicleSettings
    ground: GroundSettings
    return_line: ReturnLineSettings
    governor: GovernorSettings
    control_box: ControlBoxSettings
    driver: DriverSettings
    sensors: SensorSettings
    campaign: CampaignSettings
    fleet: FleetSettings | None = None

    def to_dict(self) -> dict:
        """Plain data (what the truth file records and the hash hashes), without ``fleet``."""
        data = dataclasses.asdict(self)
        del data["fleet"]
        return data

    def hash(self) -> str:
        """SHA-256 of the canonical JSON form."""
        return settings_hash(self)


def default_settings_path() -> Path:
    """Path of the bundled settings (``configs/virtual-840.toml``)."""
    return Path(str(resources.files("hstid") / "resources" / "virtual-840.toml"))


def default_settings() -> VirtualSettings:
    """The bundled virtual-840 settings, validated."""
    return load_settings(None)


def load_settings(path: str | Path | None = None) -> VirtualSettings:
    """Read and validate virtual forwarder settings; ``None`` gives the bundled default.

    Raises
    ------
    ConfigError
        One line naming the file and the dotted key.
    """
    return load_toml(default_settings_path() if path is None else path, VirtualSettings)


def settings_hash(settings: VirtualSettings) -> str:
    """SHA-256 of the settings' canonical JSON (key order and comments do not matter)."""
    return canonical_hash(settings.to_dict())


def overall_ratio(config: Config, settings: VirtualSettings, gear: str) -> float:
    """Motor speed / wheel speed in ``gear`` [1]: gearbox (§5.2.1) × axle ratio."""
    return config.gearbox.ratio(gear) * settings.vehicle.axle_ratio


def effective_motor_inertia(config: Config, settings: VirtualSettings, gear: str) -> float:
    """Motor + driveline + wheels + vehicle mass referred to the motor shaft [kg·m²].

    ``J_mw = Jm + J_line + (J_wheels + m r²) / N²`` with ``N`` the overall ratio in ``gear``.
    """
    v = settings.vehicle
    n = overall_ratio(config, settings, gear)
    return (
        settings.plant.inertia_motor
        + v.driveline_inertia
        + (v.wheel_inertia + v.mass * v.wheel_radius**2) / n**2
    )


def true_params(config: Config, settings: VirtualSettings, gear: str) -> HstParams:
    """The simulated plant's true :class:`HstParams` in ``gear``."""
    pl = settings.plant
    vpd, vps, vpv = efficiency_table_si(pl.volumetric_pump)
    vmd, vms, vmv = efficiency_table_si(pl.volumetric_motor)
    return HstParams(
        J_pd=pl.inertia_pump + pl.inertia_engine,
        J_mw=effective_motor_inertia(config, settings, gear),
        mu_p=pl.pump_viscous,
        K_p=pl.pump_coulomb,
        mu_m=pl.motor_viscous,
        K_m=pl.motor_coulomb,
        eta_tp=pl.torque_efficiency_pump,
        eta_tm=pl.torque_efficiency_motor,
        V=pl.hose_length * math.pi * pl.hose_bore**2 / 4.0,
        beta=pl.bulk_modulus,
        p_relief=float(bar_to_pa(pl.relief_bar)),
        k_relief=pl.relief_gain,
        k_check=pl.check_gain,
        D_p_max=float(cm3_per_rev_to_m3_per_rad(pl.max_displacement_cm3_per_rev)),
        omega_eps=DEFAULT_OMEGA_EPS,
        vp_disp=vpd,
        vp_speed=vps,
        eta_vp=vpv,
        vm_disp=vmd,
        vm_speed=vms,
        eta_vm=vmv,
    )


def true_motor_table(config: Config, settings: VirtualSettings) -> tuple[np.ndarray, np.ndarray]:
    """The true motor map: (current [A], displacement [m³/rad]) of the shifted, scaled machine table."""
    mm = settings.plant.motor_map
    cur = np.asarray(config.motor.map.current_a, float) + mm.current_shift_a
    disp = (
        cm3_per_rev_to_m3_per_rad(np.asarray(config.motor.map.displacement_cm3_per_rev, float))
        * mm.displacement_scale
    )
    return cur, np.asarray(disp)
