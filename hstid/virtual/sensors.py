"""The logger's view of the machine (§5.1, §5.2.3): what a Multi-System 5050 would have recorded.

- Pressures at 1 kHz: true pressure + pump ripple (``pistons`` × shaft frequency, larger at
  large displacement) + white noise.
- Currents at 1 kHz: the mean solenoid current + the PWM the logger sees (a square wave of
  ``pwm_amplitude_a`` peak to peak around the mean) + noise: raw traces look as messy as
  Figure 5.4, and the Butterworth filters of Appendix C.1 are needed.
- Speeds: infrared reflex sensors (§5.1.1). A reading is ``60 / (reflexes · period)``: the
  speed averaged over the last reflex period before the reading. Readings are taken at
  ``speed_rate_hz`` (10 Hz) and held, quantised to ``speed_quantum_rpm``. A missed reflex
  doubles the measured period, so that reading is *half* the true speed; it recovers at the
  next reading (§5.2.3: "missed the reflex resulting in that the rotation value was too low").
- ``n_m`` is the motor shaft speed, or with ``n_m_shaft="drive_shaft"`` the drive-shaft speed
  (motor / gear ratio, §5.2.1) measured by its own sensor.
"""

from __future__ import annotations

import math

import numpy as np

from ..units import pa_to_bar, rad_s_to_rpm
from .settings import SensorSettings

__all__ = ["measure", "speed_readings", "COLUMNS"]

COLUMNS = ("t", "p_return", "p", "i_p", "i_m", "n_p", "n_m")


def measure(
    t: np.ndarray,
    truth: dict[str, np.ndarray],
    sensors: SensorSettings,
    *,
    d_p_max: float,
    n_skip: int,
    fs: float,
    n_m_shaft: str,
    gear_ratio: float,
    rng: np.random.Generator,
) -> tuple[np.ndarray, dict]:
    """The logged table (n, 7) in file units (s, bar, bar, A, A, rpm, rpm).

    Parameters
    ----------
    t : ndarray (n,)
        Logged time [s] from 0.
    truth : dict
        True 1 kHz series *including the warm-up* (``omega_p``, ``omega_m`` [rad/s], ``p``,
        ``p_return`` [Pa], ``D_p`` [m³/rad], ``i_p``, ``i_m`` [A]).
    sensors : SensorSettings
    d_p_max : float
        Full pump displacement [m³/rad] (ripple scale).
    n_skip : int
        Warm-up samples to drop.
    fs : float
        Sample rate [Hz].
    n_m_shaft : {"motor", "drive_shaft"}
    gear_ratio : float
        Motor / drive-shaft speed [1].
    rng : numpy Generator

    Returns
    -------
    table : ndarray (n, 7)
    record : dict
        Where missed reflexes happened (row indices per speed column), for the truth file.
    """
    n_all = truth["p"].size
    t_all = np.arange(n_all) / fs
    phase = sensors.pistons * np.cumsum(truth["omega_p"]) / fs
    disp = np.clip(truth["D_p"] / d_p_max, 0.0, 1.0)
    ripple = np.sin(phase) + 0.3 * np.sin(2.0 * phase + 0.7)
    p = pa_to_bar(truth["p"]) + sensors.pressure_ripple_bar * (0.25 + 0.75 * disp) * ripple
    p = p + sensors.pressure_noise_bar * rng.standard_normal(n_all)
    p_ret = pa_to_bar(truth["p_return"]) + sensors.return_ripple_bar * (
        0.25 + 0.75 * disp
    ) * np.sin(phase + 1.9)
    p_ret = p_ret + sensors.return_noise_bar * rng.standard_normal(n_all)
    i_p = _pwm(truth["i_p"], t_all, sensors.pump_pwm_hz, sensors, rng)
    i_m = _pwm(truth["i_m"], t_all, sensors.motor_pwm_hz, sensors, rng)
    if n_m_shaft == "drive_shaft":
        motor_like, reflex_m = truth["omega_m"] / gear_ratio, sensors.reflexes_drive_shaft
    else:
        motor_like, reflex_m = truth["omega_m"], sensors.reflexes_motor
    n_p, miss_p = speed_readings(
        truth["omega_p"],
        fs,
        sensors,
        sensors.reflexes_pump,
        sensors.miss_probability_pump,
        n_skip,
        rng,
    )
    n_m, miss_m = speed_readings(
        motor_like, fs, sensors, reflex_m, sensors.miss_probability_motor, n_skip, rng
    )
    sl = slice(n_skip, n_skip + t.size)
    table = np.column_stack([t, p_ret[sl], p[sl], i_p[sl], i_m[sl], n_p, n_m])
    return table, {"missed_reflex_rows_n_p": miss_p, "missed_reflex_rows_n_m": miss_m}


def speed_readings(
    omega: np.ndarray,
    fs: float,
    sensors: SensorSettings,
    reflexes: int,
    miss_probability: float,
    n_skip: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, list[int]]:
    """Sampled-and-held reflex-sensor readings [rpm] of a true speed [rad/s] after ``n_skip``.

    Returns
    -------
    readings : ndarray (len(omega) - n_skip,)
        Held readings, one new value every ``fs / speed_rate_hz`` rows.
    missed : list of int
        Rows (0-based, after the skip) where a reading with a missed reflex starts.
    """
    rpm = rad_s_to_rpm(np.abs(omega))
    csum = np.concatenate([[0.0], np.cumsum(rpm)])
    n = omega.size - n_skip
    hold = int(round(fs / sensors.speed_rate_hz))
    rows = np.arange(0, n, hold)
    k = rows + n_skip
    # Period of one reflex at the current speed, in samples (at least one sample).
    period = 60.0 / (reflexes * np.maximum(rpm[k], 1e-3)) * fs
    m = np.clip(np.rint(period), 1, k + 1).astype(np.int64)
    mean_rpm = (csum[k + 1] - csum[k + 1 - m]) / m
    missed = rng.random(rows.size) < miss_probability
    mean_rpm = np.where(missed, 0.5 * mean_rpm, mean_rpm)
    q = sensors.speed_quantum_rpm
    reading = np.rint(mean_rpm / q) * q
    held = np.repeat(reading, hold)[:n]
    return held, [int(r) for r in rows[missed]]


def _pwm(
    i_mean: np.ndarray,
    t: np.ndarray,
    freq: float,
    sensors: SensorSettings,
    rng: np.random.Generator,
) -> np.ndarray:
    """Mean current + a logged PWM square wave (random phase) + noise [A]."""
    phase = 2.0 * math.pi * freq * t + rng.uniform(0.0, 2.0 * math.pi)
    square = np.where(np.sin(phase) >= 0.0, 0.5, -0.5)
    return (
        i_mean
        + sensors.pwm_amplitude_a * square
        + sensors.current_noise_a * rng.standard_normal(t.size)
    )
