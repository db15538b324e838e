"""PNG plots of results a person would rather look at than read (matplotlib, no screen).

Plots take SI arrays and convert for display only (N·m, bar, rpm), like the thesis's
figures; nothing here computes a result.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = ["measured_vs_simulated", "DISPLAY"]

#: SI unit -> (display unit, factor) for axis labels.
DISPLAY = {"Pa": ("bar", 1e-5), "rad/s": ("rpm", 60 / (2 * np.pi)), "N*m": ("N·m", 1.0), "m^3/rad": ("cm³/rev", 2 * np.pi * 1e6)}


def measured_vs_simulated(
    path: str | Path,
    t: np.ndarray,
    measured: np.ndarray,
    simulated: Mapping[str, np.ndarray],
    *,
    title: str,
    ylabel: str,
    si_unit: str,
    measured_label: str = "measured",
    window: tuple[float, float] | None = None,
) -> Path:
    """One panel: the measured (or probable) signal and each model's simulation, like the
    thesis's Figures 6.13, 6.15 and 6.19. ``window`` limits the time axis [s]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit, factor = DISPLAY.get(si_unit, (si_unit, 1.0))
    fig, ax = plt.subplots(figsize=(9, 3.6), constrained_layout=True)
    mask = slice(None) if window is None else (t >= window[0]) & (t <= window[1])
    ax.plot(t[mask], measured[mask] * factor, color="black", lw=1.0, label=measured_label)
    for name, y in simulated.items():
        ax.plot(t[mask], y[mask] * factor, lw=0.9, label=name)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(f"{ylabel} [{unit}]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8, ncol=min(3, 1 + len(simulated)))
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
