"""Missed reflexes of the 10 Hz speed sensors (thesis §5.2.3): a held reading that is too
low for one or a few updates, then recovers, is replaced by the last good reading.

Pure numerics: arrays in, arrays out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ReflexRepair", "repair_missed_reflexes"]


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
        Speed signal [any unit, e.g. rad/s].
    drop_fraction : float
        Relative drop that marks a suspect value [1], e.g. 0.2 for 20 %.
    max_samples : int
        Longest dip, in samples, that still counts as a missed reflex.
    min_level : float
        Last good values at or below this level [unit of x] are never repaired: the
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
