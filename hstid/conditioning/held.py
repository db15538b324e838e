"""Sample-and-hold channels: undo the staircase of a slow sensor logged at a fast rate.

The reflex sensors of the pump and motor speeds give a new reading ten times a second
(§5.2.3) and the 1 kHz logger repeats it until the next one: a staircase whose steps are as
large as the speed changes in 0.1 s. A low-pass filter alone (the thesis's first-order
Butterworth at 5 Hz and 2.5 Hz, Appendix C.1) leaves part of the 10 Hz step ripple and lags,
and any derivative of it (the inertia terms of eqs 6.3, 6.5) is dominated by the steps.

What the staircase really holds is one sample per update. :func:`interpolate_held` finds
the update instants (the rows where the value changes, on a grid of ``fs / rate`` rows
whose phase is estimated from the data), puts each reading at the instant it was taken and
joins the readings by straight lines. The configured Butterworth then only has to smooth the
corners; the filtered speed follows the true one far more closely than with the filter
alone (docs/results.md).

This module is pure numerics: arrays in, arrays out.
"""

from __future__ import annotations

import numpy as np

__all__ = ["update_phase", "interpolate_held"]


def update_phase(x: np.ndarray, hold: int) -> int | None:
    """Row phase (``0 … hold−1``) of the updates of a held signal, or None if it never changes.

    The phase is the most common remainder, modulo ``hold``, of the rows where the value
    changes: a reading equal to the previous one (a constant speed) leaves no trace, but the
    others all fall on the same grid.

    Parameters
    ----------
    x : ndarray (n,)
        The logged staircase [any unit].
    hold : int
        Rows per reading (logging rate / reading rate).
    """
    x = np.asarray(x)
    changes = np.flatnonzero(x[1:] != x[:-1]) + 1
    if changes.size == 0:
        return None
    return int(np.argmax(np.bincount(changes % hold, minlength=hold)))


def interpolate_held(x: np.ndarray, fs: float, rate_hz: float) -> np.ndarray:
    """Piecewise-linear reconstruction of a signal sampled at ``rate_hz`` and held at ``fs``.

    Parameters
    ----------
    x : ndarray (n,)
        The logged staircase [any unit].
    fs : float
        Logging rate [Hz].
    rate_hz : float
        The sensor's update rate [Hz]; ``fs / rate_hz`` rows per step (rounded).

    Returns
    -------
    ndarray (n,)
        The readings at their update rows, joined by straight lines; before the first and
        after the last update row the signal is held (no extrapolation). A signal that never
        changes, or one too short for two updates, is returned unchanged (as float).
    """
    x = np.asarray(x, dtype=float)
    hold = int(round(fs / rate_hz))
    if hold < 2 or x.size < 2 * hold:
        return x.copy()
    phase = update_phase(x, hold)
    if phase is None:
        return x.copy()
    rows = np.arange(phase, x.size, hold)
    if phase > 0:
        # Rows before the first update hold a reading taken one step earlier, before the record.
        rows = np.concatenate([[phase - hold], rows])
    values = x[np.maximum(rows, 0)]
    return np.interp(np.arange(x.size, dtype=float), rows.astype(float), values)
