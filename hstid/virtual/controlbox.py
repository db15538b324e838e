"""Komatsu's control box (§3.2, Figure 3.3): pedal → pump current, motor current, engine speed reference.

The box smooths the pedal (first order), then reads three piecewise-linear curves. The
currents it outputs are the mean solenoid currents; the PWM the logger sees on top of them
is added by :mod:`hstid.virtual.sensors`.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from ..units import rpm_to_rad_s
from .settings import ControlBoxSettings

__all__ = ["control_box"]


def control_box(
    pedal: np.ndarray, box: ControlBoxSettings, fs: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Currents and engine-speed reference from the pedal.

    Parameters
    ----------
    pedal : ndarray (n,)
        Pedal position [1].
    box : ControlBoxSettings
    fs : float
        Sample rate [Hz].

    Returns
    -------
    i_p : ndarray (n,)
        Pump control current [A].
    i_m : ndarray (n,)
        Motor control current [A].
    omega_ref : ndarray (n,)
        Engine (= pump) speed reference [rad/s].
    """
    a = math.exp(-1.0 / (box.time_constant * fs))
    smooth, _ = lfilter([1.0 - a], [1.0, -a], pedal, zi=[a * pedal[0]])
    i_p = np.interp(smooth, box.pedal, box.pump_current_a)
    i_m = np.interp(smooth, box.pedal, box.motor_current_a)
    omega_ref = rpm_to_rad_s(np.interp(smooth, box.pedal, box.engine_speed_rpm))
    return i_p, i_m, np.asarray(omega_ref)
