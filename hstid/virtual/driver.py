"""The driver (§5.2.2): holds the pedal at a speed level, or steps between levels, imperfectly.

"He did succeed well at constant velocities but had a harder time with steps": at a
constant level the pedal wanders a little (correlated noise); a step is a ramp of random
duration with a small overshoot that settles.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.signal import lfilter

from .settings import DriverSettings, RunSpec

__all__ = ["pedal_profile"]


def pedal_profile(
    run: RunSpec, driver: DriverSettings, duration: float, fs: float, rng: np.random.Generator
) -> np.ndarray:
    """Pedal position [1] at ``fs`` over ``warmup + duration`` seconds (warm-up at the first level).

    Parameters
    ----------
    run : RunSpec
        Levels and step times [s] (measured from the run's t = 0, after the warm-up).
    driver : DriverSettings
    duration : float
        Run duration [s] (the run's own, or scaled for quick tests).
    fs : float
        Sample rate [Hz].
    rng : numpy Generator

    Returns
    -------
    ndarray (n_warmup + n,)
        Pedal in ``[0, 1]``.
    """
    n_w = int(round(driver.warmup * fs))
    n = int(round(duration * fs))
    t = (np.arange(n_w + n) - n_w) / fs
    levels = [driver.level(name) for name in run.pedal]
    scale = duration / run.duration
    pedal = np.full(t.size, levels[0])
    for k, t_step in enumerate(run.steps):
        t0 = t_step * scale
        ramp = rng.uniform(driver.step_ramp_min, driver.step_ramp_max)
        delta = levels[k + 1] - levels[k]
        frac = np.clip((t - t0) / max(ramp, 1e-3), 0.0, 1.0)
        overshoot = (
            0.15
            * delta
            * np.where(
                t > t0 + ramp,
                np.exp(-(t - t0 - ramp) / 0.8)
                * np.sin(np.clip(t - t0 - ramp, 0, None) * 2.5 + 1e-9),
                0.0,
            )
        )
        pedal += delta * (0.5 - 0.5 * np.cos(np.pi * frac)) + overshoot
    a = math.exp(-1.0 / (driver.wobble_time * fs))
    white = rng.standard_normal(t.size)
    wobble, _ = lfilter(
        [driver.wobble_std * math.sqrt(1 - a * a)],
        [1.0, -a],
        white,
        zi=[a * driver.wobble_std * white[0]],
    )
    return np.clip(pedal + wobble, 0.0, 1.0)
