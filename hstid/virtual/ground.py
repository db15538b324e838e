"""The forest track (§5.2.2, §6.4.2): rolling resistance, slope, roughness and stumps along the way.

The ground is a function of the distance travelled ``s`` [m], tabulated on a fine grid
before the run and read by the simulation kernel at the vehicle's position, so a stump's
pulse lasts as long as the wheels take to climb it: short at speed, long when crawling.

Forces at the wheels [N], positive resisting motion:

- ``rolling`` — rolling resistance ``m g Crr cos θ`` plus roughness (correlated noise over
  ``roughness_length``), non-conservative: it vanishes at standstill;
- ``stump`` — for each stump and each axle a raised-cosine climb pulse followed by a smaller
  push forward on the way down; axles hit the same stump one after another;
- ``slope`` — ``m g sin θ`` of a grade that wanders with correlation ``slope_length``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.signal import lfilter

from .settings import GroundSettings, VehicleSettings

__all__ = ["GroundProfile", "make_ground", "GRAVITY"]

GRAVITY = 9.81
#: Resolution of the ground tables [m].
GROUND_STEP = 0.01


@dataclass(frozen=True)
class GroundProfile:
    """Ground forces along the track, sampled every ``ds`` metres from ``s = 0``.

    Attributes
    ----------
    ds : float
        Grid step [m].
    rolling : ndarray (k,)
        Rolling resistance + roughness [N].
    stump : ndarray (k,)
        Stump pulses [N].
    slope : ndarray (k,)
        Grade force ``m g sin θ`` [N].
    nominal : float
        Rolling force on level ground ``m g Crr`` [N] (stump pulses are scaled by it).
    stumps : ndarray (j, 3)
        Position [m], peak force [N] and width [m] of each stump (first axle).
    """

    ds: float
    rolling: np.ndarray
    stump: np.ndarray
    slope: np.ndarray
    nominal: float
    stumps: np.ndarray


def make_ground(
    ground: GroundSettings, vehicle: VehicleSettings, length: float, rng: np.random.Generator
) -> GroundProfile:
    """Draw a random track of ``length`` metres.

    Parameters
    ----------
    ground, vehicle : settings sections.
    length : float
        Track length to tabulate [m]; the kernel holds the last value beyond it.
    rng : numpy Generator
        Source of every random number (seeded by the caller).
    """
    ds = GROUND_STEP
    n = int(math.ceil(length / ds)) + 2
    weight = vehicle.mass * GRAVITY
    nominal = weight * ground.rolling_resistance
    grade = _ou(rng.standard_normal(n), ds / ground.slope_length, ground.slope_std)
    theta = np.arctan(grade)
    rough = _ou(
        _ou(rng.standard_normal(n), ds / ground.roughness_length, 1.0),
        ds / ground.roughness_length,
        1.0,
    )
    rough *= ground.roughness_std / max(float(np.std(rough)), 1e-12)
    rolling = nominal * (np.cos(theta) + rough)
    slope = weight * np.sin(theta)
    stump, stumps = _stumps(ground, nominal, n, ds, rng)
    return GroundProfile(
        ds=ds, rolling=rolling, stump=stump, slope=slope, nominal=nominal, stumps=stumps
    )


def _ou(white: np.ndarray, a_step: float, std: float) -> np.ndarray:
    """Stationary first-order Gauss-Markov sequence with correlation ``exp(-a_step)`` per sample."""
    a = math.exp(-a_step)
    y, _ = lfilter([std * math.sqrt(1.0 - a * a)], [1.0, -a], white[1:], zi=[a * std * white[0]])
    return np.concatenate([[std * white[0]], y])


def _stumps(ground: GroundSettings, nominal: float, n: int, ds: float, rng: np.random.Generator):
    length = (n - 1) * ds
    pos = []
    s = rng.uniform(0.2, 1.0) * ground.stump_spacing
    while s < length:
        pos.append(s)
        s += rng.exponential(ground.stump_spacing)
    out = np.zeros(n)
    rec = np.zeros((len(pos), 3))
    for j, s0 in enumerate(pos):
        peak = rng.uniform(ground.stump_force_min, ground.stump_force_max) * nominal
        width = rng.uniform(ground.stump_width_min, ground.stump_width_max)
        rec[j] = (s0, peak, width)
        for offset, share in zip(ground.axle_offsets, ground.axle_shares):
            _add_pulse(out, s0 + offset, width, peak * share, ground.descent_fraction, ds)
    return out, rec


def _add_pulse(
    out: np.ndarray, start: float, width: float, peak: float, descent: float, ds: float
) -> None:
    """Raised-cosine climb over ``width``, then a push forward ``descent·peak`` over ``0.6·width``."""
    down = 0.6 * width
    i0 = int(start / ds)
    i1 = min(out.size, int((start + width + down) / ds) + 1)
    if i0 >= out.size:
        return
    s = np.arange(i0, i1) * ds - start
    climb = (s >= 0) & (s < width)
    fall = (s >= width) & (s < width + down)
    out[i0:i1][climb] += peak * np.sin(np.pi * s[climb] / width) ** 2
    out[i0:i1][fall] -= descent * peak * np.sin(np.pi * (s[fall] - width) / down) ** 2
