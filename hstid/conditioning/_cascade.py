"""Compiled zero-phase second-order-section cascades, the kernels behind
:func:`hstid.conditioning.butterworth.zero_phase_columns`.

Every column has its own cascade, padding length and initial state; all columns advance
sample by sample in one loop, so the independent recursions (columns, and sections of a
cascade at successive samples) overlap in the CPU instead of each waiting on its own
latency. The arithmetic per section is scipy's ``sosfilt`` (direct form II transposed) in
the same order, so the result equals ``scipy.signal.sosfiltfilt`` to rounding.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["sosfiltfilt_columns"]


@njit(cache=True, nogil=True)
def _initial_states(sos, n_sections, zi, ext, lo, hi, reverse):
    """States of every section at the start of a pass: ``zi`` scaled by the first sample
    entering each cascade (not by each section's own input: ``zi`` is the cascade's steady
    state per unit cascade input)."""
    m = ext.shape[1]
    z1 = np.zeros((m, sos.shape[1]))
    z2 = np.zeros((m, sos.shape[1]))
    for c in range(m):
        first = ext[hi[c] - 1, c] if reverse else ext[lo[c], c]
        for s in range(n_sections[c]):
            z1[c, s] = zi[c, s, 0] * first
            z2[c, s] = zi[c, s, 1] * first
    return z1, z2


@njit(cache=True, nogil=True, inline="always")
def _cascade_step(sos, n_sections, z1, z2, c, v):
    """One sample ``v`` through column ``c``'s cascade (scipy's direct form II transposed,
    same operation order); updates the states, returns the output."""
    for s in range(n_sections):
        y = sos[c, s, 0] * v + z1[c, s]
        z1[c, s] = sos[c, s, 1] * v - sos[c, s, 4] * y + z2[c, s]
        z2[c, s] = sos[c, s, 2] * v - sos[c, s, 5] * y
        v = y
    return v


@njit(cache=True, nogil=True)
def sosfiltfilt_columns(columns, sos, n_sections, zi, padlen, rows):
    """``scipy.signal.sosfiltfilt(sos[c], columns[c], padtype="odd", padlen=padlen[c])`` for
    every column ``c``, returning only the samples ``rows``.

    Parameters
    ----------
    columns : tuple of m ndarrays (n,)
        Signals, each in its own unit.
    sos : ndarray (m, s_max, 6)
        Second-order sections [1]; column ``c`` uses sections ``sos[c, :n_sections[c]]``.
    n_sections : ndarray (m,) of int
        Sections of each column's cascade.
    zi : ndarray (m, s_max, 2)
        ``scipy.signal.sosfilt_zi`` of each column's cascade [1] (per unit step).
    padlen : ndarray (m,) of int
        Odd-extension length of each column, at most ``n - 1``.
    rows : ndarray (r,) of int
        Samples to return, ascending (all of them for ``arange(n)``).

    Returns
    -------
    ndarray (r, m)
    """
    m = len(columns)
    n = columns[0].size
    pad = 0
    for c in range(m):
        pad = max(pad, padlen[c])
    # Column c occupies ext[lo[c]:hi[c], c]: its odd extension, then the signal, then the other.
    ext = np.empty((n + 2 * pad, m))
    lo = np.empty(m, dtype=np.int64)
    hi = np.empty(m, dtype=np.int64)
    for c in range(m):
        x = columns[c]
        p = padlen[c]
        lo[c] = pad - p
        hi[c] = pad + n + p
        for i in range(p):
            ext[pad - p + i, c] = 2.0 * x[0] - x[p - i]
            ext[pad + n + i, c] = 2.0 * x[n - 1] - x[n - 2 - i]
        for i in range(n):
            ext[pad + i, c] = x[i]
    length = ext.shape[0]
    # Forward, in place. All columns advance sample by sample; section s of column c at
    # sample i needs only its own state and section s-1's output, so the CPU overlaps them.
    z1, z2 = _initial_states(sos, n_sections, zi, ext, lo, hi, False)
    for i in range(length):
        for c in range(m):
            if i < lo[c] or i >= hi[c]:
                continue
            v = _cascade_step(sos, n_sections[c], z1, z2, c, ext[i, c])
            ext[i, c] = v
    # Backward: only the requested samples are stored.
    out = np.empty((rows.size, m))
    z1, z2 = _initial_states(sos, n_sections, zi, ext, lo, hi, True)
    j = rows.size - 1
    for k in range(length):
        i = length - 1 - k
        take = j >= 0 and i == pad + rows[j]
        for c in range(m):
            if i < lo[c] or i >= hi[c]:
                continue
            v = _cascade_step(sos, n_sections[c], z1, z2, c, ext[i, c])
            if take:
                out[j, c] = v
        if take:
            j -= 1
    return out
