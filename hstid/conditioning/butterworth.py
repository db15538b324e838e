"""Zero-phase Butterworth low-pass filtering (thesis Appendix C.1): the design as
second-order sections and the forward-backward pass, one column or many at once.

Pure numerics: arrays in, arrays out.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np

__all__ = ["design_lowpass", "zero_phase", "zero_phase_columns", "settling_samples"]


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
    # Imported here: scipy.signal takes 1-3 s to import, which `hstid ingest` and --help never pay.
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
        Signal(s) [any unit, kept], time on axis 0.
    sos : ndarray (n_sections, 6)
        Second-order sections of the filter [1].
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
    # Imported here: numba takes 0.7-1.3 s to import, paid only by a process that filters.
    from ._cascade import sosfiltfilt_columns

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
        from scipy import signal  # 1-3 s to import, paid only by a process that filters

        hit = (sos.copy(), signal.sosfilt_zi(sos), settling_samples(sos))
        if len(_PREPARED) > 256:
            _PREPARED.clear()
        _PREPARED[key] = hit
    return hit


#: ``_prepared`` results by design: every run of a campaign uses the same few designs.
_PREPARED: dict[tuple, tuple[np.ndarray, np.ndarray, int]] = {}


def settling_samples(sos: np.ndarray) -> int:
    """Five time constants of the slowest pole of ``sos``, in samples.

    Parameters
    ----------
    sos : ndarray (n_sections, 6)
        Second-order sections of the filter [1].
    """
    radius = max(float(np.abs(np.roots(section[3:])).max(initial=0.0)) for section in sos)
    if radius <= 0.0:
        return 3 * (2 * len(sos) + 1)
    return max(3 * (2 * len(sos) + 1), int(np.ceil(-5.0 / np.log(radius))))
