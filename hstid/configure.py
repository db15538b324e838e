"""The physics objects of a machine config: a :class:`~hstid.config.Config` read into the
parameter objects and maps of :mod:`hstid.physics`, in SI.

The numerical core takes these objects and never a config; this module is the one place
that reads the config's sections for them (units converted by :mod:`hstid.units`):

- :func:`hst_params_from_config`: the transmission's nominal parameters (Appendix C.3);
- :func:`torque_params_from_config`: the parameters of eqs 6.3 and 6.5;
- :func:`pump_map_from_config`, :func:`motor_map_from_config`: the current → displacement
  maps (§6.1.1), and :func:`current_map_from_config`, the pump map read backwards;
- :func:`efficiency_table_si`: a volumetric-efficiency table (Tables 6.1, 6.2) as SI arrays.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .config import Config, Table2D
from .physics.maps import motor_map, pump_map_code, pump_map_text
from .physics.params import DEFAULT_CHECK_GAIN, DEFAULT_OMEGA_EPS, DEFAULT_RELIEF_GAIN, HstParams
from .physics.torques import TorqueParams
from .units import bar_to_pa, cm3_per_rev_to_m3_per_rad, rpm_to_rad_s

__all__ = [
    "current_map_from_config",
    "efficiency_table_si",
    "hst_params_from_config",
    "motor_map_from_config",
    "pump_map_from_config",
    "torque_params_from_config",
]


def hst_params_from_config(
    config: Config, *, gear: str | None = None, J_mw: float | None = None
) -> HstParams:
    """Nominal parameters of the machine in ``config`` (Appendix C.3), converted to SI.

    Parameters
    ----------
    config : Config
        Machine config.
    gear : {"low", "high"}, optional
        Unused by the nominal machine config (its ``inertia.wheels`` is already referred
        to the motor shaft, Appendix C.3); kept so callers state the gear explicitly.
    J_mw : float, optional
        Override of the motor-side inertia [kg·m²] (it depends on gear in reality).
    """
    del gear  # the machine config has one Jw; see the docstring
    vpd, vps, vpv = efficiency_table_si(config.efficiency.volumetric_pump)
    vmd, vms, vmv = efficiency_table_si(config.efficiency.volumetric_motor)
    inertia, fr = config.inertia, config.friction
    return HstParams(
        J_pd=inertia.pump + inertia.engine,
        J_mw=J_mw if J_mw is not None else inertia.motor + inertia.wheels,
        mu_p=fr.pump_viscous,
        K_p=fr.pump_coulomb,
        mu_m=fr.motor_viscous,
        K_m=fr.motor_coulomb,
        eta_tp=config.efficiency.torque_pump,
        eta_tm=config.efficiency.torque_motor,
        V=config.hose.volume,
        beta=config.hose.bulk_modulus,
        p_relief=float(bar_to_pa(config.valves.relief_bar)),
        k_relief=DEFAULT_RELIEF_GAIN,
        k_check=DEFAULT_CHECK_GAIN,
        D_p_max=float(cm3_per_rev_to_m3_per_rad(config.pump.max_displacement_cm3_per_rev)),
        omega_eps=DEFAULT_OMEGA_EPS,
        vp_disp=vpd,
        vp_speed=vps,
        eta_vp=vpv,
        vm_disp=vmd,
        vm_speed=vms,
        eta_vm=vmv,
    )


def torque_params_from_config(config: Config) -> TorqueParams:
    """The parameters of eqs 6.3 and 6.5 at the machine config's nominal values (Appendix C.3)."""
    f, e, j = config.friction, config.efficiency, config.inertia
    return TorqueParams(
        mu_p=f.pump_viscous,
        K_p=f.pump_coulomb,
        eta_tp=e.torque_pump,
        mu_m=f.motor_viscous,
        K_m=f.motor_coulomb,
        eta_tm=e.torque_motor,
        J_pd=j.pump + j.engine,
        J_mw=j.motor + j.wheels,
    )


def pump_map_from_config(config: Config) -> Callable[[np.ndarray], np.ndarray]:
    """The machine config's chosen pump map as a function ``i_p [A] -> Dp [m³/rad]``."""
    pump = config.pump
    d_max = float(cm3_per_rev_to_m3_per_rad(pump.max_displacement_cm3_per_rev))
    if pump.map == "text":
        zero, full = pump.map_text.zero_current_a, pump.map_text.full_current_a
        return lambda i_p: pump_map_text(i_p, zero, full, d_max)
    code = pump.map_code
    offset = float(cm3_per_rev_to_m3_per_rad(code.offset_cm3_per_rev))
    gain = float(cm3_per_rev_to_m3_per_rad(code.gain_cm3_per_rev))
    return lambda i_p: pump_map_code(i_p, offset, gain, code.gain_current_a, d_max)


def motor_map_from_config(config: Config) -> Callable[[np.ndarray], np.ndarray]:
    """The machine config's motor table as a function ``i_m [A] -> Dm [m³/rad]``."""
    cur = np.asarray(config.motor.map.current_a, dtype=float)
    disp = cm3_per_rev_to_m3_per_rad(
        np.asarray(config.motor.map.displacement_cm3_per_rev, dtype=float)
    )
    return lambda i_m: motor_map(i_m, cur, disp)


def current_map_from_config(config: Config) -> tuple[float, float, float]:
    """``(i0, di_dD, D_max)`` of the config's pump map (§6.1.1 text or Appendix C.3 code map,
    both affine between zero and full displacement): the current [A] read back from the
    displacement command [m³/rad] as ``i0 + di_dD·D`` (``i0`` the zero-displacement current)."""
    pump = config.pump
    d_max = float(cm3_per_rev_to_m3_per_rad(pump.max_displacement_cm3_per_rev))
    if pump.map == "text":
        i0, i1 = pump.map_text.zero_current_a, pump.map_text.full_current_a
        return float(i0), float((i1 - i0) / d_max), d_max
    code = pump.map_code
    offset = float(cm3_per_rev_to_m3_per_rad(code.offset_cm3_per_rev))
    gain = float(cm3_per_rev_to_m3_per_rad(code.gain_cm3_per_rev))
    slope = code.gain_current_a / gain
    return float(-offset * slope), float(slope), d_max


def efficiency_table_si(table: Table2D) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A config :class:`~hstid.config.Table2D` as SI arrays.

    Returns
    -------
    displacement : ndarray (r,)
        Row axis [m³/rad].
    speed : ndarray (c,)
        Column axis [rad/s].
    values : ndarray (r, c)
        Efficiencies [1].
    """
    return (
        np.asarray(cm3_per_rev_to_m3_per_rad(np.asarray(table.displacement_cm3_per_rev, float))),
        np.asarray(rpm_to_rad_s(np.asarray(table.speed_rpm, float))),
        np.asarray(table.values, dtype=float),
    )
