"""The filter stage's chain for one run (thesis Appendix C.1, C.3): each channel's held
readings joined by lines (:mod:`.held`, sample-and-hold channels only), its own zero-phase
Butterworth (:mod:`.butterworth`), then every channel decimated and trimmed alike.

Pure numerics: arrays and per-channel settings in, arrays out.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .butterworth import design_lowpass, zero_phase_columns
from .held import interpolate_held

__all__ = ["channel_design", "condition_signals", "decimation_indices"]


def channel_design(order: int, cutoff_hz: float, hold_rate_hz: float, fs_hz: float) -> dict:
    """One channel's filter: ``{"order", "cutoff_hz", "hold_rate_hz", "fs_hz", "sos"}``.

    Parameters
    ----------
    order : int
        Butterworth order of one pass.
    cutoff_hz : float
        −3 dB frequency of one pass [Hz].
    hold_rate_hz : float
        Update rate of a sample-and-hold sensor [Hz], whose readings are joined by lines
        before filtering; 0 filters the channel as logged.
    fs_hz : float
        Sample rate of the channel [Hz].

    Raises
    ------
    ValueError
        The cut-off does not lie between 0 and the Nyquist frequency.
    """
    return {
        "order": order,
        "cutoff_hz": cutoff_hz,
        "hold_rate_hz": hold_rate_hz,
        "fs_hz": fs_hz,
        "sos": design_lowpass(order, cutoff_hz, fs_hz),
    }


def condition_signals(
    signals: Mapping[str, np.ndarray], designs: Mapping[str, Mapping[str, Any]], keep: np.ndarray
) -> dict[str, np.ndarray]:
    """Every signal through its :func:`channel_design`, at the rows ``keep`` only.

    Parameters
    ----------
    signals : mapping name -> ndarray (n,)
        Signals over one time axis at ``fs_hz`` [any unit, each keeps its own].
    designs : mapping name -> dict
        :func:`channel_design` of each signal.
    keep : ndarray of int
        Full-rate rows kept, ascending (:func:`decimation_indices`).

    Returns
    -------
    dict name -> ndarray (len(keep),)
    """
    names = list(signals)
    # Every channel in one compiled pass, each with its own design; only the kept rows come out.
    smooth = zero_phase_columns(
        [_unheld(signals[n], designs[n]) for n in names], [designs[n]["sos"] for n in names], keep
    )
    return {name: np.ascontiguousarray(smooth[:, k]) for k, name in enumerate(names)}


def _unheld(x: np.ndarray, design: Mapping[str, Any]) -> np.ndarray:
    """A sample-and-hold channel's staircase as straight lines through its readings (else as is)."""
    rate = design["hold_rate_hz"]
    return interpolate_held(x, design["fs_hz"], rate) if rate > 0 else x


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
