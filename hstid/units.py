"""The only place where file and config units become SI, and back.

Inside hstid everything is SI: pressure in Pa, angular speed in rad/s, displacement
in m³/rad, current in A, time in s. Logger files and configs use bar, rpm, cm³/rev and
mA; they are converted here, at the edge, and nowhere else.

Units trap (hst-model.md): D [m³/rad] = D [cm³/rev] · 1e-6 / (2π).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "PA_PER_BAR",
    "RAD_S_PER_RPM",
    "M3_RAD_PER_CM3_REV",
    "bar_to_pa",
    "pa_to_bar",
    "rpm_to_rad_s",
    "rad_s_to_rpm",
    "cm3_per_rev_to_m3_per_rad",
    "m3_per_rad_to_cm3_per_rev",
    "ma_to_a",
    "a_to_ma",
    "FILE_UNITS",
    "SI_UNITS",
    "to_si",
    "from_si",
]

PA_PER_BAR = 1e5
RAD_S_PER_RPM = 2.0 * math.pi / 60.0
M3_RAD_PER_CM3_REV = 1e-6 / (2.0 * math.pi)


def bar_to_pa(x):
    """Pressure [bar] -> [Pa]."""
    return np.multiply(x, PA_PER_BAR)


def pa_to_bar(x):
    """Pressure [Pa] -> [bar]."""
    return np.divide(x, PA_PER_BAR)


def rpm_to_rad_s(x):
    """Angular speed [rpm] -> [rad/s]."""
    return np.multiply(x, RAD_S_PER_RPM)


def rad_s_to_rpm(x):
    """Angular speed [rad/s] -> [rpm]."""
    return np.divide(x, RAD_S_PER_RPM)


def cm3_per_rev_to_m3_per_rad(x):
    """Displacement [cm³/rev] -> [m³/rad]."""
    return np.multiply(x, M3_RAD_PER_CM3_REV)


def m3_per_rad_to_cm3_per_rev(x):
    """Displacement [m³/rad] -> [cm³/rev]."""
    return np.divide(x, M3_RAD_PER_CM3_REV)


def ma_to_a(x):
    """Current [mA] -> [A]."""
    return np.multiply(x, 1e-3)


def a_to_ma(x):
    """Current [A] -> [mA]."""
    return np.multiply(x, 1e3)


#: Units of the canonical logger columns (CSV header ``t,p_return,p,i_p,i_m,n_p,n_m``).
FILE_UNITS = {
    "t": "s",
    "p_return": "bar",
    "p": "bar",
    "i_p": "A",
    "i_m": "A",
    "n_p": "rpm",
    "n_m": "rpm",
}

#: SI name and unit of each canonical column once ingested.
SI_UNITS = {
    "t": ("t", "s"),
    "p_return": ("p_return", "Pa"),
    "p": ("p", "Pa"),
    "i_p": ("i_p", "A"),
    "i_m": ("i_m", "A"),
    "n_p": ("omega_p", "rad/s"),
    "n_m": ("omega_m", "rad/s"),
}

_TO_SI = {"s": 1.0, "bar": PA_PER_BAR, "A": 1.0, "mA": 1e-3, "rpm": RAD_S_PER_RPM}


def to_si(values, unit: str):
    """Convert ``values`` given in ``unit`` (one of s, ms, bar, A, mA, rpm) to SI."""
    if unit == "ms":
        # Divided, not multiplied by 1e-3: n ms / 1000 is the double nearest n/1000 s, the
        # one a file giving the same time in s reads, so both files ingest to the same bits.
        return np.divide(values, 1e3)
    return np.multiply(values, _TO_SI[unit])


def from_si(values, unit: str):
    """Convert SI ``values`` to ``unit`` (one of s, bar, A, mA, rpm)."""
    return np.divide(values, _TO_SI[unit])
