"""Signal conditioning, pure numerics: missed-reflex repair, zero-phase Butterworth,
decimation and trimming (thesis §5.2.3, Appendix C.1 and C.3).

Nothing here knows files or configs; :mod:`hstid.stages` wires it to artifacts. scipy and
numba are imported on first use, so importing this module (``hstid ingest``, ``--help``)
stays cheap.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "ReflexRepair",
    "repair_missed_reflexes",
    "design_lowpass",
    "zero_phase",
    "zero_phase_columns",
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
            if (
                j < levels.size
                and levels[j] >= threshold
                and ends[j - 1] - starts[k] <= max_samples
            ):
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
        raise ValueError(
            f"cut-off {cutoff_hz} Hz must lie between 0 and the Nyquist frequency {fs_hz / 2.0} Hz"
        )
    return _butter_sos(int(order), float(cutoff_hz), float(fs_hz)).copy()


@functools.lru_cache(maxsize=64)
def _butter_sos(order: int, cutoff_hz: float, fs_hz: float) -> np.ndarray:
    # scipy's design costs about a millisecond; every run of a campaign asks for the same few.
    from scipy import signal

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
    columns = x.reshape(x.shape[0], -1)
    return zero_phase_columns(columns, [sos] * columns.shape[1]).reshape(x.shape)


def zero_phase_columns(
    columns: Sequence[np.ndarray], designs: Sequence[np.ndarray], rows: np.ndarray | None = None
) -> np.ndarray:
    """:func:`zero_phase` of every column with its own design, in one compiled pass.

    Parameters
    ----------
    columns : sequence of m ndarrays (n,)
        Signals over the same time axis (or an array (n, m)).
    designs : sequence of m ndarrays (n_sections, 6)
        Second-order sections of each column.
    rows : ndarray of int, optional
        Samples to return, ascending (e.g. :func:`decimation_indices`); default all.
        Filtering runs over every sample either way; only the output is smaller.

    Returns
    -------
    ndarray (len(rows), m)
    """
    from ._zero_phase import sosfiltfilt_columns

    if isinstance(columns, np.ndarray) and columns.ndim == 2:
        columns = list(columns.T)
    cols = tuple(np.ascontiguousarray(c, dtype=np.float64) for c in columns)
    m = len(cols)
    if m == 0 or len(designs) != m or any(c.shape != cols[0].shape or c.ndim != 1 for c in cols):
        raise ValueError(
            f"need one design per column and columns of equal length ({m} columns, {len(designs)} designs)"
        )
    n = cols[0].size
    prepared = [_prepared(np.asarray(sos, dtype=np.float64)) for sos in designs]
    s_max = max(len(sos) for sos, _, _ in prepared)
    sos_all = np.zeros((m, s_max, 6))
    zi_all = np.zeros((m, s_max, 2))
    n_sections = np.empty(m, dtype=np.int64)
    padlen = np.empty(m, dtype=np.int64)
    for c, (sos, zi, settle) in enumerate(prepared):
        sos_all[c, : len(sos)] = sos
        zi_all[c, : len(sos)] = zi
        n_sections[c] = len(sos)
        padlen[c] = min(n - 1, settle)
    rows = (
        np.arange(n, dtype=np.int64) if rows is None else np.ascontiguousarray(rows, dtype=np.int64)
    )
    if rows.size and (rows[0] < 0 or rows[-1] >= n or np.any(np.diff(rows) <= 0)):
        raise ValueError("rows must be ascending sample indices inside the signal")
    return sosfiltfilt_columns(cols, sos_all, n_sections, zi_all, padlen, rows)


def _prepared(sos: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """``(sos, sosfilt_zi(sos), settling_samples(sos))``, computed once per design."""
    key = (sos.shape, sos.tobytes())
    hit = _PREPARED.get(key)
    if hit is None:
        from scipy import signal

        hit = (sos.copy(), signal.sosfilt_zi(sos), settling_samples(sos))
        if len(_PREPARED) > 256:
            _PREPARED.clear()
        _PREPARED[key] = hit
    return hit


#: ``_prepared`` results by design: every run of a campaign uses the same few designs.
_PREPARED: dict[tuple, tuple[np.ndarray, np.ndarray, int]] = {}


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
