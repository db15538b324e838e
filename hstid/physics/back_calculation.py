"""The torque back-calculation of one run (thesis §6.1.1, §6.4, eqs 6.3 and 6.5): pump and
motor displacements from the control currents, the pressure difference Δp = p − p_return,
then the probable torques Td and TL (:func:`hstid.physics.torques.probable_torques`).

Pure numerics: parameter objects and arrays in, arrays out (SI).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np

from .torques import TorqueParams, probable_torques

__all__ = ["back_calculate_torques"]


def back_calculate_torques(
    signals: Mapping[str, np.ndarray],
    pump_map: Callable[[np.ndarray], np.ndarray],
    motor_map: Callable[[np.ndarray], np.ndarray],
    params: TorqueParams,
    *,
    inertia: bool | str = False,
    fs: float | None = None,
    derivative_window: float = 0.5,
    derivative_polyorder: int = 2,
) -> dict[str, np.ndarray]:
    """The signals of a torque artifact from one filtered run (names and units of
    :data:`hstid.data.TORQUE_UNITS`).

    Parameters
    ----------
    signals : mapping name -> ndarray (n,)
        ``p``, ``p_return`` [Pa], ``i_p``, ``i_m`` [A], ``omega_p``, ``omega_m`` [rad/s].
    pump_map : callable
        ``i_p`` [A] -> pump displacement Dp [m³/rad] (§6.1.1).
    motor_map : callable
        ``i_m`` [A] -> motor displacement Dm [m³/rad] (§6.1.1).
    params : TorqueParams
        Friction, efficiencies and inertias of eqs 6.3 and 6.5.
    inertia : {"none", "pump", "both"} or bool
        Inertia terms kept (:func:`~hstid.physics.torques.probable_torques`).
    fs : float, optional
        Sample rate [Hz]; needed with ``inertia``.
    derivative_window : float
        Savitzky–Golay window [s] of the speed derivatives.
    derivative_polyorder : int
        Polynomial order of that filter.

    Returns
    -------
    dict name -> ndarray (n,)
        ``T_d``, ``T_L`` [N·m], ``D_p``, ``D_m`` [m³/rad], ``dp``, ``p_return`` [Pa],
        ``omega_p``, ``omega_m`` [rad/s], ``alpha_p``, ``alpha_m`` [rad/s²].
    """
    D_p = pump_map(signals["i_p"])
    D_m = motor_map(signals["i_m"])
    dp = signals["p"] - signals["p_return"]
    torques = probable_torques(
        signals["omega_p"],
        signals["omega_m"],
        dp,
        D_p,
        D_m,
        params,
        inertia=inertia,
        fs=fs,
        derivative_window=derivative_window,
        derivative_polyorder=derivative_polyorder,
    )
    return {
        "T_d": torques.T_d,
        "T_L": torques.T_L,
        "D_p": D_p,
        "D_m": D_m,
        "dp": dp,
        "omega_p": signals["omega_p"],
        "omega_m": signals["omega_m"],
        "p_return": signals["p_return"],
        "alpha_p": torques.alpha_p,
        "alpha_m": torques.alpha_m,
    }
