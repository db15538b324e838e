"""Current → displacement maps and the bilinear efficiency lookup (thesis §6.1.1, §6.1.4).

Every function here works in SI: current [A], displacement [m³/rad], speed [rad/s]. The
maps come in two flavours that give the same numbers: plain numpy functions for array
work outside the kernels, and ``@njit`` scalar functions (``*_scalar``) that the
kernels in :mod:`hstid.physics.kernels` call inside their time loop.

- Pump, thesis text (§6.1.1, Figure 6.1): zero below ``i_zero``, linear to the maximum
  displacement at ``i_full``.
- Pump, thesis code (Appendix C.3): ``Dp = max(0, offset + i_p * gain / gain_current)``;
  hstid also clamps it to the maximum displacement (the code did not, the swashplate does).
- Motor (§6.1.1, Appendix C.3): piecewise-linear table, constant outside its end points.
- Volumetric efficiency (Tables 6.1, 6.2): bilinear in (displacement, speed), clamped to
  the table's edges (the thesis chose the edges to cover every operating point).
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = [
    "pump_map_text",
    "pump_map_code",
    "motor_map",
    "bilinear",
    "bilinear_scalar",
    "interp1_scalar",
]


def pump_map_text(i_p, i_zero: float, i_full: float, d_max: float):
    """Thesis-text pump map (§6.1.1): linear from ``i_zero`` to ``i_full``, clamped.

    Parameters
    ----------
    i_p : array_like
        Pump control current [A].
    i_zero : float
        Current where displacement leaves zero [A].
    i_full : float
        Current of full displacement [A].
    d_max : float
        Maximum displacement [m³/rad].

    Returns
    -------
    ndarray
        Pump displacement command [m³/rad], in ``[0, d_max]``.
    """
    frac = (np.asarray(i_p, dtype=float) - i_zero) / (i_full - i_zero)
    return d_max * np.clip(frac, 0.0, 1.0)


def pump_map_code(i_p, offset: float, gain: float, gain_current: float, d_max: float):
    """Thesis-code pump map (Appendix C.3): ``offset + i_p * gain / gain_current``, clamped.

    Parameters
    ----------
    i_p : array_like
        Pump control current [A].
    offset : float
        Displacement at zero current [m³/rad] (−82 cm³/rev in the thesis).
    gain : float
        Displacement gained per ``gain_current`` [m³/rad] (147 cm³/rev).
    gain_current : float
        Current of that gain [A] (0.550 A).
    d_max : float
        Maximum displacement [m³/rad]; the thesis code had no upper clamp.

    Returns
    -------
    ndarray
        Pump displacement command [m³/rad], in ``[0, d_max]``.
    """
    d = offset + np.asarray(i_p, dtype=float) * gain / gain_current
    return np.clip(d, 0.0, d_max)


def motor_map(i_m, current, displacement):
    """Motor table (§6.1.1): piecewise linear, held constant beyond its end points.

    Parameters
    ----------
    i_m : array_like
        Motor control current [A].
    current : array_like (k,)
        Table currents, strictly increasing [A].
    displacement : array_like (k,)
        Table displacements [m³/rad].

    Returns
    -------
    ndarray
        Motor displacement [m³/rad].
    """
    return np.interp(
        np.asarray(i_m, dtype=float), np.asarray(current, float), np.asarray(displacement, float)
    )


def bilinear(x_axis, y_axis, values, x, y):
    """Bilinear lookup clamped to the table's edges (Tables 6.1, 6.2), vectorised.

    Parameters
    ----------
    x_axis : ndarray (r,)
        Row axis, strictly increasing (displacement [m³/rad]).
    y_axis : ndarray (c,)
        Column axis, strictly increasing (speed [rad/s]).
    values : ndarray (r, c)
        Table values (an efficiency [1]).
    x, y : array_like
        Query points, broadcast together [m³/rad], [rad/s].

    Returns
    -------
    ndarray
        Interpolated values, the shape of the broadcast query.
    """
    xa = np.asarray(x_axis, float)
    ya = np.asarray(y_axis, float)
    v = np.asarray(values, float)
    xb, yb = np.broadcast_arrays(np.asarray(x, float), np.asarray(y, float))
    flat = _bilinear_many(
        xa, ya, v, np.ascontiguousarray(xb.ravel()), np.ascontiguousarray(yb.ravel())
    )
    return flat.reshape(xb.shape)


@njit(cache=True)
def interp1_scalar(axis, values, x):
    """Piecewise-linear interpolation of one point, held constant outside ``axis``.

    Parameters
    ----------
    axis : ndarray (k,)
        Strictly increasing abscissae [SI].
    values : ndarray (k,)
        Ordinates [SI].
    x : float
        Query point [SI], in the axis's unit.
    """
    n = axis.shape[0]
    if x <= axis[0]:
        return values[0]
    if x >= axis[n - 1]:
        return values[n - 1]
    k = 1
    while axis[k] < x:
        k += 1
    w = (x - axis[k - 1]) / (axis[k] - axis[k - 1])
    return values[k - 1] + w * (values[k] - values[k - 1])


@njit(cache=True)
def bilinear_scalar(x_axis, y_axis, values, x, y):
    """Bilinear lookup of one point, clamped to the table's edges (kernel :func:`bilinear`).

    Parameters
    ----------
    x_axis, y_axis : ndarray (r,), (c,)
        Strictly increasing axes: displacement [m³/rad], speed [rad/s].
    values : ndarray (r, c)
        Table values (an efficiency [1]).
    x, y : float
        Query point [m³/rad], [rad/s].
    """
    i, wx = _segment(x_axis, x)
    j, wy = _segment(y_axis, y)
    v00 = values[i, j]
    v01 = values[i, j + 1]
    v10 = values[i + 1, j]
    v11 = values[i + 1, j + 1]
    return (1.0 - wx) * ((1.0 - wy) * v00 + wy * v01) + wx * ((1.0 - wy) * v10 + wy * v11)


@njit(cache=True)
def _bilinear_many(x_axis, y_axis, values, xs, ys):
    out = np.empty(xs.shape[0])
    for k in range(xs.shape[0]):
        out[k] = bilinear_scalar(x_axis, y_axis, values, xs[k], ys[k])
    return out


@njit(cache=True)
def _segment(axis, x):
    """Index of the segment holding ``x`` and the weight inside it, clamped to the axis."""
    n = axis.shape[0]
    if x <= axis[0]:
        return 0, 0.0
    if x >= axis[n - 1]:
        return n - 2, 1.0
    k = 1
    while axis[k] < x:
        k += 1
    return k - 1, (x - axis[k - 1]) / (axis[k] - axis[k - 1])
