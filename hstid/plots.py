"""PNG plots of results a person would rather look at than read (matplotlib, no screen).

Plots take SI arrays and convert for display only (N·m, bar, rpm), like the thesis's
figures; nothing here computes a result.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import numpy as np

__all__ = [
    "measured_vs_simulated",
    "complete_model_figure",
    "observer_figure",
    "worst_segment",
    "before_after_figure",
    "DISPLAY",
]

#: SI unit -> (display unit, factor) for axis labels.
DISPLAY = {
    "Pa": ("bar", 1e-5),
    "rad/s": ("rpm", 60 / (2 * np.pi)),
    "N*m": ("N·m", 1.0),
    "m^3/rad": ("cm³/rev", 2 * np.pi * 1e6),
}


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
    zoom: tuple[float, float] | None = None,
) -> Path:
    """The measured (or probable) signal and each model's simulation, like the thesis's
    Figures 6.13, 6.15 and 6.19: the whole record, and below it the ``zoom`` window [s]
    (default: 10 s from 5 s, as the thesis's figures show) where the detail is visible."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    unit, factor = DISPLAY.get(si_unit, (si_unit, 1.0))
    if zoom is None:
        start = float(t[0]) + (5.0 if t[-1] - t[0] > 15.0 else 0.0)
        zoom = (start, min(start + 10.0, float(t[-1])))
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), constrained_layout=True)
    for ax, window in zip(axes, (None, zoom)):
        mask = np.ones(t.size, bool) if window is None else (t >= window[0]) & (t <= window[1])
        ax.plot(t[mask], measured[mask] * factor, color="black", lw=1.2, label=measured_label)
        for name, y in simulated.items():
            ax.plot(t[mask], y[mask] * factor, lw=0.8, label=name)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(f"{ylabel} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[1].set_title(f"detail, {zoom[0]:g}–{zoom[1]:g} s", fontsize=9)
    axes[0].legend(loc="best", fontsize=8, ncol=min(3, 1 + len(simulated)))
    return _save(fig, path, dpi=110)


def complete_model_figure(
    path: str | Path,
    t: np.ndarray,
    measured: Mapping[str, np.ndarray],
    simulated: Mapping[str, np.ndarray],
    *,
    title: str,
    scores: Mapping[str, str],
) -> Path:
    """Pressure, pump speed and motor speed, measured and simulated, like the thesis's
    Figure 6.19. ``measured``/``simulated`` keys: ``p`` [Pa], ``n_p``, ``n_m`` [rad/s]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("p", "pressure p", "Pa"),
        ("n_p", "pump speed", "rad/s"),
        ("n_m", "motor speed", "rad/s"),
    ]
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    for ax, (key, label, si) in zip(axes, panels):
        unit, factor = DISPLAY[si]
        ax.plot(t, measured[key] * factor, color="black", lw=0.9, label="measured")
        ax.plot(
            t,
            simulated[key] * factor,
            color="tab:red",
            lw=0.8,
            label=f"simulated ({scores.get(key, '')})",
        )
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path, dpi=110)


def observer_figure(
    path: str | Path,
    t: np.ndarray,
    p_measured: np.ndarray,
    p_hat: np.ndarray,
    p_std: np.ndarray,
    tl_reference: np.ndarray,
    tl_hat: np.ndarray,
    tl_std: np.ndarray,
    *,
    p_label: str,
    tl_label: str,
    reference_label: str,
    title: str,
) -> Path:
    """The observer on one run: measured p against its estimate with the ±2σ band [Pa], and the
    estimated TL with its ±2σ band against the reference TL (true or probable) [N·m]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(9, 7), sharex=True, constrained_layout=True)
    panels = [
        (axes[0], p_measured, p_hat, p_std, "pressure p", "Pa", "measured", p_label),
        (
            axes[1],
            tl_reference,
            tl_hat,
            tl_std,
            "ground torque TL",
            "N*m",
            reference_label,
            tl_label,
        ),
    ]
    for ax, ref, est, std, label, si, ref_label, est_label in panels:
        unit, f = DISPLAY[si]
        ax.fill_between(
            t,
            (est - 2 * std) * f,
            (est + 2 * std) * f,
            color="tab:red",
            alpha=0.2,
            lw=0,
            label="±2σ",
        )
        ax.plot(t, ref * f, color="black", lw=0.8, label=ref_label)
        ax.plot(t, est * f, color="tab:red", lw=0.7, label=est_label)
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path, dpi=100)


# --------------------------------------------------------------------------- discovery

_DISPLAY = {
    "p": ("pressure p", "bar", 1e-5),
    "n_p": ("pump speed", "rpm", 60 / (2 * np.pi)),
    "n_m": ("motor speed", "rpm", 60 / (2 * np.pi)),
}


def worst_segment(t: np.ndarray, error: np.ndarray, length: float = 10.0) -> tuple[int, int]:
    """Sample range ``[i0, i1)`` of the window of ``length`` [s] with the largest RMS of ``error``."""
    dt = float(np.median(np.diff(t)))
    w = max(int(round(length / dt)), 1)
    e2 = np.nan_to_num(np.asarray(error, dtype=float) ** 2, nan=0.0, posinf=0.0)
    if w >= e2.size:
        return 0, e2.size
    c = np.convolve(e2, np.ones(w), mode="valid")
    i0 = int(np.argmax(c))
    return i0, i0 + w


def before_after_figure(path: str | Path, trace: dict, *, title: str, length: float = 10.0) -> Path:
    """Measured, nominal (before) and discovered (after) p, ωp, ωm over the pressure's worst window."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(trace["t"])
    i0, i1 = worst_segment(t, trace["p/before"] - trace["p/measured"], length)
    fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True, constrained_layout=True)
    for ax, key in zip(axes, ("p", "n_p", "n_m")):
        label, unit, f = _DISPLAY[key]
        ax.plot(
            t[i0:i1], trace[f"{key}/measured"][i0:i1] * f, color="black", lw=0.9, label="measured"
        )
        ax.plot(
            t[i0:i1],
            trace[f"{key}/before"][i0:i1] * f,
            color="tab:blue",
            lw=0.8,
            label="before (nominal)",
        )
        ax.plot(
            t[i0:i1],
            trace[f"{key}/after"][i0:i1] * f,
            color="tab:red",
            lw=0.8,
            label="after (discovered)",
        )
        ax.set_ylabel(f"{label} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    axes[0].set_title(title)
    axes[-1].set_xlabel("time [s]")
    return _save(fig, path, dpi=100)


def _save(fig, path: str | Path, dpi: int = 110) -> Path:
    """Write ``fig`` as PNG (folders created) and free it."""
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path
