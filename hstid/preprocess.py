"""Signal conditioning, pure numerics: missed-reflex repair, zero-phase Butterworth,
decimation and trimming (thesis §5.2.3, Appendix C.1 and C.3).

Nothing here knows files or configs; :mod:`hstid.stages` wires it to artifacts.
"""

from __future__ import annotations

from dataclasses import dataclass

import functools

import numpy as np
from numba import njit
from scipy import signal

__all__ = [
    "ReflexRepair",
    "repair_missed_reflexes",
    "design_lowpass",
    "zero_phase",
    "settling_samples",
    "decimation_indices",
]


@dataclass(frozen=True)
class ReflexRepair:
    """Result of :func:`repair_missed_reflexes`.

    Attributes
    ----------
    values : ndarray (n,)
        Repaired signal.
    events : int
        Number of missed-reflex events repaired (a run of low held values counts once).
    samples : int
        Number of samples replaced.
    """

    values: np.ndarray
    events: int
    samples: int


def repair_missed_reflexes(
    x: np.ndarray, *, drop_fraction: float, max_samples: int, min_level: float
) -> ReflexRepair:
    """Replace the low readings of a missed reflex with the previous value (§5.2.3).

    The speed channels are sampled and held at 10 Hz, so the signal is a sequence of
    *held values* (runs of equal samples). A missed reflex makes one or a few held values
    read too low, after which the reading recovers. A dip is repaired when it is more than
    ``drop_fraction`` below the last good value and the signal comes back above that
    threshold within ``max_samples``; a drop that does not recover is a real deceleration
    and is kept.

    Parameters
    ----------
    x : ndarray (n,)
        Speed signal, any unit.
    drop_fraction : float
        Relative drop that marks a suspect value, e.g. 0.2 for 20 %.
    max_samples : int
        Longest dip, in samples, that still counts as a missed reflex.
    min_level : float
        Last good values at or below this level (same unit as ``x``) are never repaired: the
        shaft may really be stopping.
    """
    x = np.asarray(x, dtype=np.float64)
    out = x.copy()
    if x.size < 3:
        return ReflexRepair(out, 0, 0)
    starts = np.flatnonzero(np.r_[True, x[1:] != x[:-1]])
    levels = x[starts]
    ends = np.r_[starts[1:], x.size]
    events = samples = 0
    last_good = levels[0]
    k = 1
    while k < levels.size:
        threshold = (1.0 - drop_fraction) * last_good
        if last_good > min_level and levels[k] < threshold:
            j = k
            while j < levels.size and levels[j] < threshold and ends[j] - starts[k] <= max_samples:
                j += 1
            if j < levels.size and levels[j] >= threshold and ends[j - 1] - starts[k] <= max_samples:
                out[starts[k] : ends[j - 1]] = last_good
                events += 1
                samples += int(ends[j - 1] - starts[k])
                k = j
                continue
        last_good = levels[k]
        k += 1
    return ReflexRepair(out, events, samples)


def design_lowpass(order: int, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    """Butterworth low-pass as second-order sections.

    Parameters
    ----------
    order : int
        Filter order of one pass (the zero-phase result has twice the attenuation slope).
    cutoff_hz : float
        −3 dB frequency of one pass [Hz]; after :func:`zero_phase` the gain there is 0.5.
    fs_hz : float
        Sample rate [Hz]. The thesis's ``butter(n, Wn)`` has ``cutoff_hz = Wn · fs_hz / 2``.
    """
    if not 0.0 < cutoff_hz < fs_hz / 2.0:
        raise ValueError(f"cut-off {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs_hz / 2.0} Hz")
    return _butter_sos(int(order), float(cutoff_hz), float(fs_hz)).copy()


@functools.lru_cache(maxsize=64)
def _butter_sos(order: int, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    # scipy's design costs about a millisecond; every run of a campaign asks for the same few.
    return signal.butter(order, cutoff_hz, btype="low", output="sos", fs=fs_hz)


def zero_phase(x: np.ndarray, sos: np.ndarray) -> np.ndarray:
    """Filter forward and backward (MATLAB ``filtfilt``): zero phase, squared magnitude.

    The ends are padded by odd extension over :func:`settling_samples` (five time constants
    of the slowest pole) with initial conditions matched to the edge, so a constant stays
    constant and a ramp stays a ramp at the ends. MATLAB's ``filtfilt`` (and so the thesis,
    Appendix C.1) pads only ``3 · (n_coefficients − 1)`` samples, which for the 2.5 Hz speed
    filter at 1 kHz leaves an edge error of about 1 % of a ramp's span; away from the ends
    the two agree to rounding.

    Parameters
    ----------
    x : ndarray (n,) or (n, k)
        Signal(s), time on axis 0.
    sos : ndarray (n_sections, 6)
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    padlen = min(n - 1, settling_samples(sos))
    columns = x.reshape(n, -1)
    zi = signal.sosfilt_zi(sos)  # (n_sections, 2): steady state for a unit step
    out = _sosfiltfilt_columns(np.ascontiguousarray(sos, dtype=np.float64), zi, np.ascontiguousarray(columns), padlen)
    return out.reshape(x.shape)


@njit(cache=True)
def _sosfilt_rows(sos, zi, x, reverse):
    """Direct-form II transposed cascade along axis 0 of ``x`` (n, m), in place (backwards in
    time with ``reverse``), states starting at ``zi`` scaled by the first sample of each
    column. All columns advance in the same loop: their recursions are independent, so the
    CPU overlaps them."""
    n, m = x.shape
    z1 = np.empty(m)
    z2 = np.empty(m)
    # zi is the cascade's steady state per unit *cascade* input, so every section's state is
    # scaled by the first sample entering the cascade, not by that section's own input.
    x_first = x[n - 1].copy() if reverse else x[0].copy()
    for s in range(sos.shape[0]):
        b0, b1, b2, a1, a2 = sos[s, 0], sos[s, 1], sos[s, 2], sos[s, 4], sos[s, 5]
        for c in range(m):
            z1[c] = zi[s, 0] * x_first[c]
            z2[c] = zi[s, 1] * x_first[c]
        for k in range(n):
            i = n - 1 - k if reverse else k
            for c in range(m):
                xi = x[i, c]
                yi = b0 * xi + z1[c]
                z1[c] = b1 * xi - a1 * yi + z2[c]
                z2[c] = b2 * xi - a2 * yi
                x[i, c] = yi
    return x


@njit(cache=True)
def _sosfiltfilt_columns(sos, zi, x, padlen):
    """``scipy.signal.sosfiltfilt(sos, x, axis=0, padtype="odd", padlen=padlen)``, compiled:
    the same odd extension and edge-matched initial states (equal to rounding)."""
    n, m = x.shape
    ext = np.empty((n + 2 * padlen, m))
    for c in range(m):
        x0, xn = x[0, c], x[n - 1, c]
        for i in range(padlen):
            ext[i, c] = 2.0 * x0 - x[padlen - i, c]
            ext[n + padlen + i, c] = 2.0 * xn - x[n - 2 - i, c]
    ext[padlen : padlen + n] = x
    # scipy scales the initial state of each pass by the first sample that pass sees.
    _sosfilt_rows(sos, zi, ext, False)
    _sosfilt_rows(sos, zi, ext, True)
    return ext[padlen : padlen + n].copy()


def settling_samples(sos: np.ndarray) -> int:
    """Five time constants of the slowest pole of ``sos``, in samples."""
    radius = max(float(np.abs(np.roots(section[3:])).max(initial=0.0)) for section in sos)
    if radius <= 0.0:
        return 3 * (2 * len(sos) + 1)
    return max(3 * (2 * len(sos) + 1), int(np.ceil(-5.0 / np.log(radius))))


def decimation_indices(n: int, factor: int, trim_start: int, trim_end: int) -> np.ndarray:
    """Indices kept by the thesis's ``x(start:factor:end-trim_end)`` (Appendix C.3).

    Parameters
    ----------
    n : int
        Number of samples at the full rate.
    factor : int
        Keep every ``factor``-th sample.
    trim_start, trim_end : int
        Full-rate samples dropped at the start and at the end.
    """
    stop = n - trim_end
    if stop <= trim_start:
        return np.empty(0, dtype=np.int64)
    return np.arange(trim_start, stop, factor, dtype=np.int64)
