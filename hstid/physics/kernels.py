"""Compiled (numba) kernels of the HST equations, thesis §3.7 eqs 3.13–3.16, erratum fixed.

State ``x = (ωp, ωm, p, Dp)``: pump speed [rad/s], motor speed [rad/s], high-side pressure
[Pa] and actual pump displacement [m³/rad] (a state only when ``swashplate_lag`` is on;
otherwise it is the algebraic displacement of the last step, kept for the record).
Inputs per sample: ``Dp_cmd`` [m³/rad] (the pump map of the current, before effects), ``Dm``
[m³/rad], ``p_return`` [Pa]; disturbances ``Td``, ``TL`` [N·m]. ``theta`` is
:meth:`HstParams.to_vector`, ``eff`` is :func:`~hstid.physics.effects.effect_vector`.

The equations (Δp = p − p_return):

- pump shaft (3.13): ``J_pd ω̇p = Td − μp ωp − Kp sign ωp − Dp Δp / ηtp``
- motor shaft (3.14): ``J_mw ω̇m = Dm Δp ηtm − μm ωm − Km sign ωm − TL``
- hose (3.15, erratum fixed: Qm uses ωm): ``(V/β) ṗ = Dp ωp ηvp − Dm ωm / ηvm − Ql − Qv + Qc``
  with leakage ``Ql``, relief flows ``Qv`` (415 bar safety valve, optional lower valve)
  and the charge check valve ``Qc`` that holds p ≥ p_return.

Integration (one substep of length h): the displacement is updated first (effects), then the
shaft speeds with the pressure of the start of the step (viscous friction and the linear
zone of Coulomb friction implicit), then the pressure with the *new* speeds, implicitly in p:
valves, leakage and the override/sag slope of the pump flow enter as conductances, so the
step solves a piecewise-linear equation exactly (active-set iteration). That is a
symplectic-Euler/implicit-Euler split: unconditionally stable for the stiff valve terms
(no ringing, no step collapse), first order in h.

Divergence: a closed loop (a loop model gone unstable, a parameter set far from the data) can
still run away. Every simulation kernel stops at the first sample whose state leaves the
physical envelope (:func:`in_envelope`: speeds beyond ``OMEGA_LIMIT``, pressure outside
``[P_LOW, P_HIGH]``, anything not finite), fills the rest of its output with NaN and returns
the number of valid samples, so that a diverging run is marked unstable on purpose instead of
overflowing, and the numbers do not depend on how far a CPU's rounding lets it run.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from .effects import (
    RATE_NEVER,
    air_bulk_modulus,
    coulomb_torque,
    delayed_sample,
    leakage_conductance,
    override_factor,
    relief_flow_terms,
    sag_factor,
    swashplate_lag_step,
)
from .maps import _segment, bilinear_scalar

__all__ = [
    "I_JPD",
    "I_JMW",
    "I_MUP",
    "I_KP",
    "I_MUM",
    "I_KM",
    "I_ETP",
    "I_ETM",
    "I_V",
    "I_BETA",
    "I_PREL",
    "I_KREL",
    "I_KCHK",
    "I_DPMAX",
    "I_WEPS",
    "N_SCALARS",
    "hst_substep",
    "hst_derivatives",
    "hst_flows",
    "displacement_in_use",
    "simulate_kernel",
    "simulate_batch_kernel",
    "hose_only_kernel",
    "in_envelope",
    "stop_outside_envelope",
    "OMEGA_LIMIT",
    "P_LOW",
    "P_HIGH",
]

# Positions in theta (HstParams.to_vector; SCALAR_NAMES order).
I_JPD, I_JMW, I_MUP, I_KP, I_MUM, I_KM, I_ETP, I_ETM = 0, 1, 2, 3, 4, 5, 6, 7
I_V, I_BETA, I_PREL, I_KREL, I_KCHK, I_DPMAX, I_WEPS = 8, 9, 10, 11, 12, 13, 14
N_SCALARS = 15

# Positions in the effect vector (effects.EFFECTS order).
_E_TAU, _E_RATE, _E_OVP, _E_OVB, _E_RVP, _E_RVG = 0, 1, 2, 3, 4, 5
_E_KM, _E_KP, _E_LEAK, _E_AIR, _E_KAPPA, _E_DELAY, _E_SAG = 6, 7, 8, 9, 10, 11, 12

#: The physical envelope of a simulation: shaft speeds [rad/s] (about 95 000 rpm, far beyond
#: any engine or motor) and high-side pressure [Pa] (−1 000 bar to 10 000 bar, far beyond any
#: valve setting). A trajectory outside it has diverged.
OMEGA_LIMIT = 1.0e4
P_LOW, P_HIGH = -1.0e8, 1.0e9


# Inlined (numba IR) into the callers' substep loops: one function then holds the loop, and the
# reference counting of the array arguments bound at every call can be pruned or made void.
@njit(cache=True, inline="always")
def hst_substep(x, dp_cmd, dm, p_ret, td, tl, theta, eff, vpd, vps, vmd, vms, h):
    """Advance the state ``x`` (4,) in place by one substep ``h`` [s] (see the module docstring).

    Parameters
    ----------
    x : ndarray (4,)
        (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]); updated in place.
    dp_cmd : float
        Pump displacement command [m³/rad] (already delayed by the caller).
    dm : float
        Motor displacement [m³/rad].
    p_ret : float
        Return pressure [Pa].
    td, tl : float
        Engine torque and load torque at the motor shaft [N·m].
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].
    h : float
        Substep [s].
    """
    wp, wm, p, d_old = x[0], x[1], x[2], x[3]
    d_max = theta[I_DPMAX]
    dpress = p - p_ret

    # Pump displacement: command, cut by override and sag, then (optionally) lagged.
    cmd = min(max(dp_cmd, 0.0), d_max)
    f_ov, df_ov = override_factor(p, eff[_E_OVP], eff[_E_OVB])
    f_sag, df_sag = sag_factor(dpress, eff[_E_SAG])
    target = cmd * f_ov * f_sag
    d_new = swashplate_lag_step(d_old, target, h, eff[_E_TAU], eff[_E_RATE], d_max)
    # Without a lag the displacement is algebraic in p: its slope enters the implicit step.
    algebraic = eff[_E_TAU] <= 0.0 and abs(d_new - target) <= 1e-15
    dd_dp = cmd * (df_ov * f_sag + f_ov * df_sag) if algebraic else 0.0

    eta_vp = _efficiency(vpd, vps, theta, N_SCALARS, d_new, abs(wp))
    eta_vm = _efficiency(vmd, vms, theta, N_SCALARS + len(vpd) * len(vps), dm, abs(wm))

    # Shafts with the pressure at the start of the step (eqs 3.13, 3.14).
    t_pump = d_new * dpress / theta[I_ETP]
    t_motor = dm * dpress * theta[I_ETM]
    wp_new = _shaft_step(
        wp, td - t_pump, theta[I_JPD], theta[I_MUP], theta[I_KP] + eff[_E_KP], theta[I_WEPS], h
    )
    wm_new = _shaft_step(
        wm, t_motor - tl, theta[I_JMW], theta[I_MUM], theta[I_KM] + eff[_E_KM], theta[I_WEPS], h
    )

    # Hose (eq 3.15) implicit in p with the new speeds.
    q_p = d_new * wp_new * eta_vp
    dq_p = dd_dp * wp_new * eta_vp  # ≤ 0: more pressure, less pump flow
    q_m = dm * wm_new / eta_vm
    cap = theta[I_V] / air_bulk_modulus(p, theta[I_BETA], eff[_E_AIR], eff[_E_KAPPA])
    g_leak = leakage_conductance(eff[_E_LEAK])
    x[0] = wp_new
    x[1] = wm_new
    x[2] = _implicit_pressure(p, p_ret, cap / h, q_p, dq_p, q_m, g_leak, theta, eff)
    x[3] = d_new


@njit(cache=True)
def hst_derivatives(x, dp_cmd, dm, p_ret, td, tl, theta, eff, vpd, vps, vmd, vms):
    """Continuous-time right-hand side ``dx/dt`` of the same model, ``f(x, u, d, θ)`` (eq 3.16).

    Without ``swashplate_lag`` the displacement is algebraic: its derivative is returned as 0
    and the displacement used is the command cut by override and sag (``x[3]`` is ignored).

    Parameters
    ----------
    x : ndarray (4,)
        State (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dp_cmd : float
        Pump displacement command [m³/rad].
    dm : float
        Motor displacement [m³/rad].
    p_ret : float
        Return pressure [Pa].
    td, tl : float
        Engine torque and load torque at the motor shaft [N·m].
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].

    Returns
    -------
    ndarray (4,)
        (ω̇p [rad/s²], ω̇m [rad/s²], ṗ [Pa/s], Ḋp [m³/(rad·s)]).
    """
    q_p, q_m, q_l, q_v, q_c, t_pump, t_motor, t_fp, t_fm, d = hst_flows(
        x, dp_cmd, dm, p_ret, theta, eff, vpd, vps, vmd, vms
    )
    out = np.empty(4)
    out[0] = (td - t_fp - t_pump) / theta[I_JPD]
    out[1] = (t_motor - t_fm - tl) / theta[I_JMW]
    cap = theta[I_V] / air_bulk_modulus(x[2], theta[I_BETA], eff[_E_AIR], eff[_E_KAPPA])
    out[2] = (q_p - q_m - q_l - q_v + q_c) / cap
    if eff[_E_TAU] > 0.0:
        rate = (d - x[3]) / eff[_E_TAU]
        lim = eff[_E_RATE] * theta[I_DPMAX]
        out[3] = min(max(rate, -lim), lim)
    else:
        out[3] = 0.0
    return out


@njit(cache=True)
def hst_flows(x, dp_cmd, dm, p_ret, theta, eff, vpd, vps, vmd, vms):
    """Flows and torques of the model at state ``x`` (for balances, truth and tests).

    Parameters
    ----------
    x : ndarray (4,)
        State (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dp_cmd : float
        Pump displacement command [m³/rad].
    dm : float
        Motor displacement [m³/rad].
    p_ret : float
        Return pressure [Pa].
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].

    Returns
    -------
    tuple of float
        ``Qp, Qm, Ql, Qv, Qc`` [m³/s] (pump out, motor in, leakage, relief valves, check valve
        in), ``Tp, Tm`` [N·m] (pump load torque, motor torque), ``Tfp, Tfm`` [N·m]
        (frictions), ``Dp`` [m³/rad] (the displacement in use).
    """
    wp, wm, p = x[0], x[1], x[2]
    dpress = p - p_ret
    d = displacement_in_use(x, dp_cmd, p_ret, theta, eff)
    nvp, nvm = len(vpd), len(vps)
    tab_vp = theta[N_SCALARS : N_SCALARS + nvp * nvm].reshape((nvp, nvm))
    off = N_SCALARS + nvp * nvm
    tab_vm = theta[off : off + len(vmd) * len(vms)].reshape((len(vmd), len(vms)))
    q_p = d * wp * bilinear_scalar(vpd, vps, tab_vp, d, abs(wp))
    q_m = dm * wm / bilinear_scalar(vmd, vms, tab_vm, dm, abs(wm))
    q_l = leakage_conductance(eff[_E_LEAK]) * dpress
    g1, r1 = relief_flow_terms(p, theta[I_PREL], theta[I_KREL])
    g2, r2 = relief_flow_terms(p, eff[_E_RVP], eff[_E_RVG])
    q_v = g1 * (p - r1) + g2 * (p - r2)
    q_c = theta[I_KCHK] * (p_ret - p) if p < p_ret else 0.0
    t_pump = d * dpress / theta[I_ETP]
    t_motor = dm * dpress * theta[I_ETM]
    t_fp = theta[I_MUP] * wp + coulomb_torque(wp, theta[I_KP] + eff[_E_KP], theta[I_WEPS])
    t_fm = theta[I_MUM] * wm + coulomb_torque(wm, theta[I_KM] + eff[_E_KM], theta[I_WEPS])
    return q_p, q_m, q_l, q_v, q_c, t_pump, t_motor, t_fp, t_fm, d


@njit(cache=True)
def displacement_in_use(x, dp_cmd, p_ret, theta, eff):
    """The pump displacement [m³/rad] at state ``x``: the state ``x[3]`` when a swashplate lag
    or rate limit makes it one, else the clipped command cut by override and sag at ``x[2]``.

    Parameters
    ----------
    x : ndarray (4,)
        State (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dp_cmd : float
        Pump displacement command [m³/rad].
    p_ret : float
        Return pressure [Pa].
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    """
    if eff[_E_TAU] > 0.0 or eff[_E_RATE] < 0.5 * RATE_NEVER:
        return x[3]
    f_ov, _ = override_factor(x[2], eff[_E_OVP], eff[_E_OVB])
    f_sag, _ = sag_factor(x[2] - p_ret, eff[_E_SAG])
    return min(max(dp_cmd, 0.0), theta[I_DPMAX]) * f_ov * f_sag


@njit(cache=True)
def simulate_kernel(theta, eff, vpd, vps, vmd, vms, dp_cmd, dm, p_ret, td, tl, x0, dt, n_sub, out):
    """Free-run simulation with given inputs and disturbances (the grey-box model's kernel).

    Inputs are sampled at ``dt`` and held over each interval (sample ``k`` over
    ``[k dt, (k+1) dt)``); ``out[k]`` is the state at ``k dt``, ``out[0] = x0``. The
    ``delay`` effect reads ``dp_cmd`` at ``t − delay``.

    Parameters
    ----------
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].
    dp_cmd, dm, p_ret, td, tl : ndarray (n,)
        Pump displacement command [m³/rad], motor displacement [m³/rad], return pressure
        [Pa], engine torque [N·m], load torque [N·m].
    x0 : ndarray (4,)
        Initial state (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    out : ndarray (n, 4)
        Filled with the states [SI] (NaN from the first sample outside the envelope).

    Returns
    -------
    int
        Number of valid samples (``n`` for a run that stayed in the envelope).
    """
    n = dp_cmd.shape[0]
    x = x0.copy()
    h = dt / n_sub
    delay = eff[_E_DELAY]
    for j in range(4):
        out[0, j] = x[j]
    for k in range(n - 1):
        for s in range(n_sub):
            u = dp_cmd[k] if delay <= 0.0 else delayed_sample(dp_cmd, k * dt + s * h, delay, dt)
            hst_substep(x, u, dm[k], p_ret[k], td[k], tl[k], theta, eff, vpd, vps, vmd, vms, h)
            if not in_envelope(x):
                return stop_outside_envelope(out, k + 1)
        for j in range(4):
            out[k + 1, j] = x[j]
    return n


@njit(cache=True, parallel=True)
def simulate_batch_kernel(
    thetas, effs, vpd, vps, vmd, vms, dp_cmd, dm, p_ret, td, tl, x0, dt, n_sub, out, valid
):
    """:func:`simulate_kernel` for many parameter sets at once (parallel over sets).

    Parameters
    ----------
    thetas : ndarray (m, n_params)
        Parameter vectors [SI], one a row.
    effs : ndarray (m, n_effect_params)
        Effect vectors [SI], one a row.
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].
    dp_cmd, dm, p_ret, td, tl : ndarray (n,)
        Pump displacement command [m³/rad], motor displacement [m³/rad], return pressure
        [Pa], engine torque [N·m], load torque [N·m], shared by every set.
    x0 : ndarray (4,)
        Initial state (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    out : ndarray (m, n, 4)
        Filled with each set's states [SI].
    valid : ndarray (m,) of int64
        Filled with each set's number of valid samples.
    """
    for i in prange(thetas.shape[0]):
        valid[i] = simulate_kernel(
            thetas[i], effs[i], vpd, vps, vmd, vms, dp_cmd, dm, p_ret, td, tl, x0, dt, n_sub, out[i]
        )


@njit(cache=True)
def hose_only_kernel(theta, eff, vpd, vps, vmd, vms, dp_cmd, dm, p_ret, omega_p, omega_m, p0, dt):
    """The thesis's §6.2 pressure simulation: the hose equation alone, driven by measured speeds.

    ``(V/β) ṗ = Dp ωp ηvp − Dm ωm / ηvm`` integrated by forward Euler, with no valves and no
    feedback from p to the speeds — on purpose: this is the model that drifts (§6.2).

    Parameters
    ----------
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    vpd, vps, vmd, vms : ndarray
        Efficiency table axes [m³/rad], [rad/s].
    dp_cmd, dm, p_ret : ndarray (n,)
        Pump displacement command [m³/rad], motor displacement [m³/rad], return pressure [Pa].
    omega_p, omega_m : ndarray (n,)
        Measured pump and motor speeds [rad/s].
    p0 : float
        Pressure at sample 0 [Pa].
    dt : float
        Sample interval [s].

    Returns
    -------
    ndarray (n,)
        Pressure [Pa].
    """
    n = dp_cmd.shape[0]
    out = np.empty(n)
    p = p0
    nvp, nvm = len(vpd), len(vps)
    tab_vp = theta[N_SCALARS : N_SCALARS + nvp * nvm].reshape((nvp, nvm))
    off = N_SCALARS + nvp * nvm
    tab_vm = theta[off : off + len(vmd) * len(vms)].reshape((len(vmd), len(vms)))
    d_max = theta[I_DPMAX]
    for k in range(n):
        out[k] = p
        d = min(max(dp_cmd[k], 0.0), d_max)
        q_p = d * omega_p[k] * bilinear_scalar(vpd, vps, tab_vp, d, abs(omega_p[k]))
        q_m = dm[k] * omega_m[k] / bilinear_scalar(vmd, vms, tab_vm, dm[k], abs(omega_m[k]))
        cap = theta[I_V] / air_bulk_modulus(p, theta[I_BETA], eff[_E_AIR], eff[_E_KAPPA])
        p += dt * (q_p - q_m - leakage_conductance(eff[_E_LEAK]) * (p - p_ret[k])) / cap
    return out


# --------------------------------------------------------------------------- helpers


@njit(cache=True)
def in_envelope(x):
    """True while the state ``x`` (ωp, ωm, p, Dp) is finite and inside the physical envelope
    (``|ω| ≤ OMEGA_LIMIT`` [rad/s], ``P_LOW ≤ p ≤ P_HIGH`` [Pa]). NaN fails every comparison.

    Parameters
    ----------
    x : ndarray (4,)
        State (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    """
    return (
        abs(x[0]) <= OMEGA_LIMIT
        and abs(x[1]) <= OMEGA_LIMIT
        and P_LOW <= x[2] <= P_HIGH
        and abs(x[3]) <= 1.0
    )


@njit(cache=True)
def stop_outside_envelope(out, k):
    """Mark a diverged run: every sample from ``k`` on (all columns of ``out``) becomes NaN;
    returns ``k``, the number of valid samples.

    Parameters
    ----------
    out : ndarray (n, m)
        Simulated states [SI], overwritten from row ``k`` on.
    k : int
        First invalid sample.
    """
    for i in range(k, out.shape[0]):
        for j in range(out.shape[1]):
            out[i, j] = np.nan
    return k


@njit(cache=True)
def _shaft_step(w, torque, inertia, mu, k_coulomb, w_eps, h):
    """One implicit-in-friction step of ``J ω̇ = torque − μ ω − K sat(ω/ε)``.

    Viscous friction is implicit (stable for any μ h / J). Coulomb friction is explicit
    outside its linear zone and implicit inside it (it is then a viscous term K/ε), so a
    shaft near standstill neither chatters nor overshoots through zero.
    """
    if abs(w) < w_eps:
        return (w + h * torque / inertia) / (1.0 + h * (mu + k_coulomb / w_eps) / inertia)
    return (w + h * (torque - coulomb_torque(w, k_coulomb, w_eps)) / inertia) / (
        1.0 + h * mu / inertia
    )


@njit(cache=True)
def _implicit_pressure(p, p_ret, c_h, q_p, dq_p, q_m, g_leak, theta, eff):
    """Solve ``c_h (p' − p) = q_p + dq_p (p' − p) − q_m − Ql(p') − Qv(p') + Qc(p')`` for p'.

    Every pressure-dependent flow is piecewise linear in p', so the solution is exact once the
    right set of open valves is found; the set is monotone in p', and a few passes settle it.
    """
    p_new = p
    for _ in range(6):
        g1, r1 = relief_flow_terms(p_new, theta[I_PREL], theta[I_KREL])
        g2, r2 = relief_flow_terms(p_new, eff[_E_RVP], eff[_E_RVG])
        g3 = theta[I_KCHK] if p_new < p_ret else 0.0
        num = c_h * p + q_p - dq_p * p - q_m + g_leak * p_ret + g1 * r1 + g2 * r2 + g3 * p_ret
        den = c_h - dq_p + g_leak + g1 + g2 + g3
        trial = num / den
        if trial == p_new:
            break
        # Stop when the trial lands on the same side of every valve as the guess.
        same = (
            (trial > theta[I_PREL]) == (p_new > theta[I_PREL])
            and (trial > eff[_E_RVP]) == (p_new > eff[_E_RVP])
            and (trial < p_ret) == (p_new < p_ret)
        )
        p_new = trial
        if same:
            break
    return p_new


@njit(cache=True, inline="always")
def _efficiency(disp_axis, speed_axis, theta, offset, d, w):
    """:func:`~hstid.physics.maps.bilinear_scalar` of the efficiency table that ``theta`` holds
    row-major from ``offset`` (rows along ``disp_axis`` [m³/rad], columns along ``speed_axis``
    [rad/s]) at displacement ``d`` and speed ``w``: the same arithmetic, read in place, so a
    substep makes no array view of the table.
    """
    i, wx = _segment(disp_axis, d)
    j, wy = _segment(speed_axis, w)
    a = offset + i * speed_axis.shape[0] + j
    b = a + speed_axis.shape[0]
    v00 = theta[a]
    v01 = theta[a + 1]
    v10 = theta[b]
    v11 = theta[b + 1]
    return (1.0 - wx) * ((1.0 - wy) * v00 + wy * v01) + wx * ((1.0 - wy) * v10 + wy * v11)
