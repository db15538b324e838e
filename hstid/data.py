"""The one in-memory form of a run: a time axis and named SI signals.

Time convention (written down once): every signal is a 1-D array over the same time
axis ``t`` [s]; stacked, signals are (n_samples, n_channels), time first.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Run", "SIGNAL_UNITS", "TORQUE_UNITS", "UNITS", "sample_rate", "sample_rate_of_interval"]


def sample_rate(t: np.ndarray) -> float:
    """Sample rate [Hz] of the time axis ``t`` [s] from its median interval, to 9 digits."""
    return sample_rate_of_interval(float(np.median(np.diff(t))))


def sample_rate_of_interval(dt: float) -> float:
    """``1 / dt`` [Hz] rounded to 9 significant digits, so float dust in ``t`` does not show."""
    return float(f"{1.0 / dt:.9g}")


#: SI signals of an ingested or filtered run, with units.
SIGNAL_UNITS = {
    "p_return": "Pa",
    "p": "Pa",
    "i_p": "A",
    "i_m": "A",
    "omega_p": "rad/s",
    "omega_m": "rad/s",
}

#: Signals of the torque stage (eqs 6.3, 6.5), with units.
TORQUE_UNITS = {
    "T_d": "N*m",
    "T_L": "N*m",
    "D_p": "m^3/rad",
    "D_m": "m^3/rad",
    "dp": "Pa",
    "omega_p": "rad/s",
    "omega_m": "rad/s",
    "p_return": "Pa",
    "alpha_p": "rad/s^2",
    "alpha_m": "rad/s^2",
}

#: Every named signal hstid knows, with its SI unit.
UNITS = {**SIGNAL_UNITS, **TORQUE_UNITS}


@dataclass
class Run:
    """One test run in SI units.

    Attributes
    ----------
    name : str
        ``run_01`` …, the file stem or ``.mat`` variable name.
    t : ndarray (n,)
        Time [s], strictly increasing.
    signals : dict of str -> ndarray (n,)
        ``p_return``, ``p`` [Pa]; ``i_p``, ``i_m`` [A]; ``omega_p``, ``omega_m`` [rad/s]
        (``omega_m`` is always the motor shaft, whatever shaft the logger measured).
    meta : dict
        Provenance: source file, gear, the shaft ``n_m`` was measured on, repairs.
    """

    name: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def fs(self) -> float:
        """Sample rate [Hz]: as recorded at ingest, else from the median interval."""
        return float(self.meta["fs_hz"]) if "fs_hz" in self.meta else sample_rate(self.t)

    @property
    def n_samples(self) -> int:
        return len(self.t)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.t if name == "t" else self.signals[name]

    def units(self, name: str) -> str:
        return "s" if name == "t" else UNITS.get(name, "")

    def to_pandas(self):
        """The run as a DataFrame indexed by time [s]; columns carry their unit: ``p [Pa]``."""
        import pandas as pd  # 0.6 s to import: paid only by a caller that asks for a DataFrame

        data = {f"{k} [{self.units(k)}]": v for k, v in self.signals.items()}
        return pd.DataFrame(data, index=pd.Index(self.t, name="t [s]"))
