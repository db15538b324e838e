"""Probable torques: the engine torque Td and the ground torque TL back-calculated from
measurements (thesis §6.4.1 eq 6.3, §6.4.2 eq 6.5).

Neither torque is measured. From the pump equation (eq 6.2)
``Jpd dωp/dt = Td − μp ωp − Kp − Dp Δp / ηtp`` and the motor equation (eq 6.4)
``Jmw dωm/dt = Dm Δp ηtm − μm ωm − Km sign(ωm) − TL``::

    Td = μp ωp + Kp + Dp Δp / ηtp  [+ Jpd dωp/dt]
    TL = Dm Δp ηtm − μm ωm − Km sign(ωm)  [− Jmw dωm/dt]

The thesis sets the inertia terms to zero (they are small beside Td, and dropping them makes
TL smoother); here they are an option, the derivative taken through a Savitzky–Golay
filter (a local polynomial fit, which differentiates and smooths in one step).

Note what this means for identification (§6.4.2): any term of the motor equation, Coulomb
friction ``Km`` included, is absorbed into a back-calculated TL — added and subtracted
again — so such an effect cannot be identified from these signals.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import savgol_filter

__all__ = [
    "TorqueParams",
    "ProbableTorques",
    "probable_torques",
    "pump_friction",
    "motor_friction",
    "smoothed_derivative",
]


@dataclass(frozen=True)
class TorqueParams:
    """Parameters of eqs 6.3 and 6.5, SI.

    Attributes
    ----------
    mu_p, mu_m : float
        Viscous friction of the pump and motor shafts [N·m·s/rad].
    K_p, K_m : float
        Coulomb friction [N·m].
    eta_tp, eta_tm : float
        Torque efficiencies [1].
    J_pd, J_mw : float
        Inertias Jp + Jd and Jm + Jw [kg·m²] (used only with ``inertia=True``).
    """

    mu_p: float
    K_p: float
    eta_tp: float
    mu_m: float
    K_m: float
    eta_tm: float
    J_pd: float
    J_mw: float

    def to_dict(self) -> dict[str, float]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class ProbableTorques:
    """Back-calculated torques [N·m] (and the accelerations used, [rad/s²], zero if none)."""

    T_d: np.ndarray
    T_L: np.ndarray
    alpha_p: np.ndarray
    alpha_m: np.ndarray


def probable_torques(
    omega_p: np.ndarray,
    omega_m: np.ndarray,
    dp: np.ndarray,
    D_p: np.ndarray,
    D_m: np.ndarray,
    params: TorqueParams,
    *,
    inertia: bool | str = False,
    fs: float | None = None,
    derivative_window: float = 0.5,
    derivative_polyorder: int = 2,
) -> ProbableTorques:
    """Probable Td and TL, eqs 6.3 and 6.5.

    Parameters
    ----------
    omega_p, omega_m : ndarray (n,)
        Pump and motor speed [rad/s].
    dp : ndarray (n,)
        Pressure difference p − p_return [Pa].
    D_p, D_m : ndarray (n,)
        Pump and motor displacement [m³/rad].
    params : TorqueParams
    inertia : {"none", "pump", "both"} or bool
        Which inertia terms to keep: none (the thesis), ``Jpd dωp/dt`` in Td only, or also
        ``Jmw dωm/dt`` in TL (True means "both", False "none"). The accelerations returned
        are zero for a term left out.
    fs : float
        Sample rate [Hz]; needed with ``inertia``.
    derivative_window : float
        Savitzky–Golay window [s] for the speed derivatives.
    derivative_polyorder : int
        Polynomial order of that filter.
    """
    T_d = pump_friction(omega_p, params) + D_p * dp / params.eta_tp
    T_L = D_m * dp * params.eta_tm - motor_friction(omega_m, params)
    terms = _inertia_terms(inertia)
    zeros = np.zeros_like(omega_p)
    if not terms:
        return ProbableTorques(T_d, T_L, zeros, zeros)
    if fs is None:
        raise ValueError("the inertia terms need the sample rate fs")
    alpha_p = smoothed_derivative(omega_p, fs, derivative_window, derivative_polyorder)
    alpha_m = (
        smoothed_derivative(omega_m, fs, derivative_window, derivative_polyorder)
        if "motor" in terms
        else zeros
    )
    return ProbableTorques(
        T_d + params.J_pd * alpha_p, T_L - params.J_mw * alpha_m, alpha_p, alpha_m
    )


def pump_friction(omega_p: np.ndarray, params: TorqueParams) -> np.ndarray:
    """The pump shaft's friction in eq 6.3, ``μp ωp + Kp`` [N·m]: part of the probable Td.

    Parameters
    ----------
    omega_p : ndarray
        Pump speed [rad/s].
    params : TorqueParams
    """
    return params.mu_p * np.asarray(omega_p) + params.K_p


def motor_friction(omega_m: np.ndarray, params: TorqueParams) -> np.ndarray:
    """The motor shaft's friction in eq 6.5, ``μm ωm + Km sign(ωm)`` [N·m]: what the probable
    TL is net of.

    Parameters
    ----------
    omega_m : ndarray
        Motor speed [rad/s].
    params : TorqueParams
    """
    omega_m = np.asarray(omega_m)
    return params.mu_m * omega_m + params.K_m * np.sign(omega_m)


def _inertia_terms(inertia: bool | str) -> tuple[str, ...]:
    if inertia is True or inertia == "both":
        return ("pump", "motor")
    if inertia is False or inertia == "none":
        return ()
    if inertia == "pump":
        return ("pump",)
    raise ValueError(f"inertia must be 'none', 'pump', 'both' or a bool, got {inertia!r}")


def smoothed_derivative(x: np.ndarray, fs: float, window: float, polyorder: int = 2) -> np.ndarray:
    """Time derivative of ``x`` [unit/s] by a Savitzky–Golay filter over ``window`` seconds.

    The window is rounded to an odd number of samples, at least ``polyorder + 2``; the ends
    use a polynomial fit to the edge window (``mode="interp"``), so there is no edge spike.

    Parameters
    ----------
    x : ndarray (n,)
        Signal [SI], any unit.
    fs : float
        Sample rate [Hz].
    window : float
        Filter window [s].
    polyorder : int
        Polynomial order of the filter.
    """
    n = _odd(max(int(round(window * fs)), polyorder + 2))
    if n > len(x):
        n = _odd(len(x) - 1) if len(x) % 2 == 0 else len(x)
    if n <= polyorder:
        return np.gradient(x) * fs
    return savgol_filter(x, n, polyorder, deriv=1, delta=1.0 / fs, mode="interp")


def _odd(n: int) -> int:
    return n if n % 2 else n + 1
