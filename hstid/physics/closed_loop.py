"""Compiled kernels of the complete model (thesis §6.5, Figure 6.18): the HST with loop models.

:func:`greybox_kernel` integrates the transmission (eqs 3.13–3.15, erratum
``Qm = Dm ωm / ηvm``) with the per-substep physics of
:func:`hstid.physics.kernels.hst_substep`, the engine torque ``Td`` and the ground torque
``TL`` each either a given series or the output of a loop model computed inside the time loop
from the *simulated* state (a difference equation on normalised signals, :func:`_loop_step`),
and optionally the engine's speed governor (:func:`governor_step`, a loop model with state).
:func:`greybox_batch_kernel` runs many parameter sets in parallel.

The kernels take arrays and scalars only; :mod:`hstid.complete.loops` compiles fitted models
into those arrays and :mod:`hstid.complete.simulation` states the timing and initial-state
policy and builds the arguments.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .effects import EFFECTS, delayed_sample
from .kernels import (
    I_DPMAX,
    I_ETM,
    I_JMW,
    I_KM,
    I_MUM,
    displacement_in_use,
    hst_substep,
    in_envelope,
    stop_outside_envelope,
)

__all__ = [
    "TORQUE_LIMIT",
    "SRC_EXT",
    "SRC_DP",
    "SRC_P",
    "SRC_WP",
    "SRC_WM",
    "SRC_DU",
    "GOV_KP",
    "GOV_KI",
    "GOV_TAU",
    "GOV_DROOP",
    "GOV_TMIN",
    "GOV_TMAX",
    "GOV_SHIFT",
    "N_GOV_PARAMS",
    "greybox_kernel",
    "greybox_batch_kernel",
    "governor_reference",
    "governor_init",
    "governor_step",
    "governor_series",
]

#: Largest engine or load torque [N·m] a closed-loop run may feed the shafts (a thousand times
#: the engine's rating): a loop model whose output passes it has diverged.
TORQUE_LIMIT = 1.0e6

#: Source code of a loop model's input in the kernel: a given series (``SRC_EXT``), or the
#: simulated Δp = p − p_return, p, ωp, ωm, or the displacement in use in command units.
SRC_EXT, SRC_DP, SRC_P, SRC_WP, SRC_WM, SRC_DU = -1, 0, 1, 2, 3, 4

# Slot of the delay effect's time in the effect vector.
_E_DELAY = EFFECTS["delay"].slot


@njit(cache=True)
def greybox_kernel(
    theta,
    eff,
    pump_gain,
    pump_offset,
    vpd,
    vps,
    vmd,
    vms,
    dp_cmd,
    dm,
    p_ret,
    tl,
    tl_terms,
    td_loop,
    tl_loop,
    gov_loop,
    x0,
    dt,
    n_sub,
    reinit,
    x_meas,
    out,
    td_out,
):
    """One closed-loop run (timing and initial state: :mod:`hstid.complete.simulation`).

    One long loop on purpose: the per-sample state (the HST, the Td/TL/governor loop states,
    the delay buffers) lives in local variables of one compiled function instead of being
    passed between kernels every substep.

    Parameters
    ----------
    theta, eff : ndarray
        Parameter and effect vectors [SI].
    pump_gain, pump_offset : float
        Displacement used = ``pump_gain · dp_cmd + pump_offset`` [1], [m³/rad].
    vpd, vps, vmd, vms : ndarray
        Efficiency-table axes [m³/rad], [rad/s].
    dp_cmd, dm, p_ret, tl : ndarray (n,)
        Pump command [m³/rad], motor displacement [m³/rad], return pressure [Pa], TL [N·m].
    tl_terms : ndarray (n, 4)
        Torque terms [SI]: the TL used is ``tl + ηtm·T0 − μm·T1 − Km·T2 − Jmw·T3`` with
        this theta's parameters (:meth:`~hstid.complete.inputs.GreyBoxInputs.torque_terms`;
        zeros for a given TL).
    td_loop, tl_loop : tuple
        The Td and the TL loop model (:func:`hstid.complete.loops.loop_arrays`): ``(start, history, theta,
        term_vars, term_lags, sources, u_ext, u_mean, u_scale, y_mean, y_scale)`` — the
        output is the given history for samples ``k < start`` (the whole series for a given
        Td, ``start = n``), then the model's terms (:class:`~hstid.complete.loops.TdLoopModel`) on its inputs:
        source -1 a ``u_ext`` column [SI], 0 Δp, 1 p, 2 ωp, 3 ωm (simulated), normalised by
        ``u_mean``/``u_scale``, output ``yn · y_scale + y_mean``. With no TL model its start is
        ``n`` and TL is ``tl`` + ``tl_terms`` as above. Source 4 is the displacement in use
        in the command's units (``D_p_used``, :data:`~hstid.complete.loops.SIMULATED_SIGNALS`).
    gov_loop : tuple
        ``(on, params, knots_i, knots_w, i_p)`` (:meth:`~hstid.complete.loops.GovernorLoopModel.arrays`). With
        ``on`` the Td is the governor's (:func:`governor_step` on the simulated ωp at the start
        of each interval and the pump current ``i_p``, plus ``shift·ωp``), started at sample 0
        from the Td loop's history value (the probable Td) by :func:`governor_init`; the states of a
        multiple-shooting reset do not reset the governor.
    x0 : ndarray (4,)
        Initial state (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    reinit : int
        Reset the states to ``x_meas`` every ``reinit`` samples (0: never).
    x_meas : ndarray (n, 3)
        Measured (ωp [rad/s], ωm [rad/s], p [Pa]).
    out : ndarray (n, 4)
        Filled with the states [SI] (before any reset at that sample).
    td_out : ndarray (n,)
        Filled with Td [N·m].

    Returns
    -------
    int
        Number of valid samples: the run stops at the first sample whose state leaves the
        physical envelope (:func:`~hstid.physics.kernels.in_envelope`) or whose Td or TL
        exceeds ``TORQUE_LIMIT``, and ``out``/``td_out`` are NaN from there on.
    """
    n = dp_cmd.shape[0]
    (
        m_start,
        td_init,
        tm_theta,
        tm_vars,
        tm_lags,
        in_src,
        u_ext,
        u_mean,
        u_scale,
        y_mean,
        y_scale,
    ) = td_loop
    un = np.zeros((n, in_src.shape[0]))
    yn = np.zeros(n)
    (
        l_start,
        tl_init,
        lm_theta,
        lm_vars,
        lm_lags,
        l_src,
        lu_ext,
        lu_mean,
        lu_scale,
        ly_mean,
        ly_scale,
    ) = tl_loop
    l_un = np.zeros((n, l_src.shape[0]))
    l_yn = np.zeros(n)
    g_on, g_par, g_ki, g_kw, g_ip = gov_loop
    g_state = np.zeros(2)
    x = x0.copy()
    if x[3] < 0.0:  # "not given": the clipped corrected command
        x[3] = min(max(pump_gain * dp_cmd[0] + pump_offset, 0.0), theta[I_DPMAX])
    h = dt / n_sub
    delay = eff[_E_DELAY]
    d_max = theta[I_DPMAX]
    for j in range(4):
        out[0, j] = x[j]
    for k in range(n):
        raw0 = dp_cmd[k] if delay <= 0.0 else delayed_sample(dp_cmd, k * dt, delay, dt)
        d_used = (
            displacement_in_use(x, pump_gain * raw0 + pump_offset, p_ret[k], theta, eff)
            - pump_offset
        ) / pump_gain
        td_k = _loop_step(
            k,
            x,
            p_ret[k],
            d_used,
            m_start,
            td_init,
            tm_theta,
            tm_vars,
            tm_lags,
            in_src,
            u_ext,
            u_mean,
            u_scale,
            y_mean,
            y_scale,
            un,
            yn,
        )
        if g_on:
            if k == 0:
                governor_init(
                    x[0], g_ip[0], td_k - g_par[GOV_SHIFT] * x[0], g_par, g_ki, g_kw, g_state
                )
            td_k = (
                governor_step(x[0], g_ip[k], g_par, g_ki, g_kw, dt, g_state)
                + g_par[GOV_SHIFT] * x[0]
            )
        td_out[k] = td_k
        if k == n - 1:
            break
        if l_start < n:
            tl_k = _loop_step(
                k,
                x,
                p_ret[k],
                d_used,
                l_start,
                tl_init,
                lm_theta,
                lm_vars,
                lm_lags,
                l_src,
                lu_ext,
                lu_mean,
                lu_scale,
                ly_mean,
                ly_scale,
                l_un,
                l_yn,
            )
        else:
            tl_k = (
                tl[k]
                + theta[I_ETM] * tl_terms[k, 0]
                - theta[I_MUM] * tl_terms[k, 1]
                - theta[I_KM] * tl_terms[k, 2]
                - theta[I_JMW] * tl_terms[k, 3]
            )
        if not (abs(td_k) <= TORQUE_LIMIT and abs(tl_k) <= TORQUE_LIMIT):
            return _stop_closed_loop(out, td_out, k + 1)
        for s in range(n_sub):
            raw = dp_cmd[k] if delay <= 0.0 else delayed_sample(dp_cmd, k * dt + s * h, delay, dt)
            hst_substep(
                x,
                pump_gain * raw + pump_offset,
                dm[k],
                p_ret[k],
                td_k,
                tl_k,
                theta,
                eff,
                vpd,
                vps,
                vmd,
                vms,
                h,
            )
            if not in_envelope(x):
                return _stop_closed_loop(out, td_out, k + 1)
        for j in range(4):
            out[k + 1, j] = x[j]
        if reinit > 0 and (k + 1) % reinit == 0:
            x[0] = x_meas[k + 1, 0]
            x[1] = x_meas[k + 1, 1]
            x[2] = x_meas[k + 1, 2]
            x[3] = min(max(pump_gain * dp_cmd[k + 1] + pump_offset, 0.0), d_max)
    return n


@njit(cache=True)
def _stop_closed_loop(out, td_out, k):
    """Mark a diverged closed-loop run: states and Td NaN from sample ``k`` on; returns ``k``."""
    for i in range(k, td_out.shape[0]):
        td_out[i] = np.nan
    return stop_outside_envelope(out, k)


@njit(cache=True)
def _loop_step(
    k,
    x,
    p_ret_k,
    d_used_k,
    start,
    init,
    theta,
    tvars,
    tlags,
    src,
    u_ext,
    u_mean,
    u_scale,
    y_mean,
    y_scale,
    un,
    yn,
):
    """Output of a loop model at sample k [SI]: its inputs from the simulated state at the start
    of the interval (``d_used_k`` the displacement in use in command units) or the given series,
    the history ``init`` before ``start``."""
    for j in range(src.shape[0]):
        s = src[j]
        if s == SRC_EXT:
            v = u_ext[k, j]
        elif s == SRC_DP:
            v = x[2] - p_ret_k
        elif s == SRC_P:
            v = x[2]
        elif s == SRC_WP:
            v = x[0]
        elif s == SRC_WM:
            v = x[1]
        else:
            v = d_used_k
        un[k, j] = (v - u_mean[j]) / u_scale[j]
    if k < start:
        yn[k] = (init[k] - y_mean) / y_scale
        return init[k]
    acc = 0.0
    for i in range(theta.shape[0]):
        v = theta[i]
        for q in range(tvars.shape[1]):
            var = tvars[i, q]
            if var == 0:
                v *= yn[k - tlags[i, q]]
            elif var > 0:
                v *= un[k - tlags[i, q], var - 1]
        acc += v
    yn[k] = acc
    return acc * y_scale + y_mean


@njit(cache=True, parallel=True)
def greybox_batch_kernel(
    thetas,
    effs,
    pumps,
    vpd,
    vps,
    vmd,
    vms,
    dp_cmd,
    dm,
    p_ret,
    tl,
    tl_terms,
    td_loop,
    tl_loop,
    gov_loop,
    x0,
    dt,
    n_sub,
    reinit,
    x_meas,
    out,
    td_out,
    valid,
):
    """:func:`greybox_kernel` for many parameter sets, parallel over sets.

    Parameters
    ----------
    thetas, effs : ndarray (m, P), (m, E)
        Parameter and effect vectors [SI], one set a row.
    pumps : ndarray (m, 2)
        Each set's ``(pump_gain [1], pump_offset [m³/rad])``.
    vpd, vps, vmd, vms : ndarray
        Efficiency-table axes [m³/rad], [rad/s].
    dp_cmd, dm, p_ret, tl : ndarray (n,)
        Pump command [m³/rad], motor displacement [m³/rad], return pressure [Pa], TL [N·m].
    tl_terms : ndarray (n, 4)
        Torque terms [SI] of the TL (as in :func:`greybox_kernel`).
    td_loop, tl_loop, gov_loop : tuple
        The loop models' arrays, shared by every set (as in :func:`greybox_kernel`).
    x0 : ndarray (4,)
        Initial state (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    reinit : int
        Reset the states to ``x_meas`` every ``reinit`` samples (0: never).
    x_meas : ndarray (n, 3)
        Measured (ωp [rad/s], ωm [rad/s], p [Pa]).
    out : ndarray (m, n, 4)
        Filled with each set's states [SI].
    td_out : ndarray (m, n)
        Filled with each set's Td [N·m].
    valid : ndarray (m,) of int64
        Filled with each set's number of valid samples.
    """
    for i in prange(thetas.shape[0]):
        valid[i] = greybox_kernel(
            thetas[i],
            effs[i],
            pumps[i, 0],
            pumps[i, 1],
            vpd,
            vps,
            vmd,
            vms,
            dp_cmd,
            dm,
            p_ret,
            tl,
            tl_terms,
            td_loop,
            tl_loop,
            gov_loop,
            x0,
            dt,
            n_sub,
            reinit,
            x_meas,
            out[i],
            td_out[i],
        )


# --------------------------------------------------------------------------- the governor (a loop model with state)

#: Layout of a governor's parameter vector in the kernel (:func:`governor_step`).
GOV_KP, GOV_KI, GOV_TAU, GOV_DROOP, GOV_TMIN, GOV_TMAX, GOV_SHIFT = 0, 1, 2, 3, 4, 5, 6
N_GOV_PARAMS = 7


@njit(cache=True)
def governor_reference(i_p, knots_i, knots_w):
    """Speed reference [rad/s] of the pump current ``i_p`` [A]: piecewise linear through the
    knots, held beyond the end knots (one knot: a constant reference).

    Parameters
    ----------
    i_p : float
        Pump current [A].
    knots_i, knots_w : ndarray (k,)
        Reference knots: pump currents [A] and speeds [rad/s].
    """
    n = knots_i.shape[0]
    if n == 1 or i_p <= knots_i[0]:
        return knots_w[0]
    if i_p >= knots_i[n - 1]:
        return knots_w[n - 1]
    j = 0
    while i_p > knots_i[j + 1]:
        j += 1
    w = (i_p - knots_i[j]) / (knots_i[j + 1] - knots_i[j])
    return knots_w[j] + w * (knots_w[j + 1] - knots_w[j])


@njit(cache=True)
def governor_init(omega_p, i_p, torque, gp, knots_i, knots_w, state):
    """Start a governor at the torque ``torque`` [N·m] (clipped to its limits) with the speed
    ``omega_p`` [rad/s]: the integral is set so that the PI command equals that torque, so
    the governor starts without a jump.

    Parameters
    ----------
    omega_p : float
        Pump speed [rad/s].
    i_p : float
        Pump current [A].
    torque : float
        Starting torque [N·m].
    gp : ndarray (N_GOV_PARAMS,)
        Governor parameters [SI]: ``kp`` [N·m·s/rad], ``ki`` [N·m/rad], ``tau`` [s], ``droop``
        [1/(N·m)], ``t_min``, ``t_max`` [N·m], ``shift`` [N·m·s/rad] (``GOV_*`` slots).
    knots_i, knots_w : ndarray (k,)
        Reference knots: pump currents [A] and speeds [rad/s].
    state : ndarray (2,)
        Filled with (integral [N·m], torque [N·m]).
    """
    t0 = min(max(torque, gp[GOV_TMIN]), gp[GOV_TMAX])
    target = governor_reference(i_p, knots_i, knots_w) * (1.0 - gp[GOV_DROOP] * t0)
    state[0] = t0 - gp[GOV_KP] * (target - omega_p)
    state[1] = t0


@njit(cache=True)
def governor_step(omega_p, i_p, gp, knots_i, knots_w, dt, state):
    """One sample of the engine governor (§3.2: the engine's control box holds the speed the
    Komatsu box asks for): PI on the pump speed toward ``ref(i_p)·(1 − droop·T)``, command
    limited to ``[t_min, t_max]`` (integration stopped while saturated, unless it unwinds),
    then a first-order torque lag of time constant ``tau`` (0: none). Returns the engine
    torque [N·m] held over the coming interval and updates ``state`` (integral, torque).

    Parameters
    ----------
    omega_p : float
        Pump speed at the start of the interval [rad/s].
    i_p : float
        Pump current [A].
    gp : ndarray (N_GOV_PARAMS,)
        Governor parameters [SI]: ``kp`` [N·m·s/rad], ``ki`` [N·m/rad], ``tau`` [s], ``droop``
        [1/(N·m)], ``t_min``, ``t_max`` [N·m], ``shift`` [N·m·s/rad] (``GOV_*`` slots).
    knots_i, knots_w : ndarray (k,)
        Reference knots: pump currents [A] and speeds [rad/s].
    dt : float
        Sample interval [s].
    state : ndarray (2,)
        (integral [N·m], torque [N·m]), updated in place.
    """
    kp, ki, tau = gp[GOV_KP], gp[GOV_KI], gp[GOV_TAU]
    t_min, t_max = gp[GOV_TMIN], gp[GOV_TMAX]
    torque = state[1]
    target = governor_reference(i_p, knots_i, knots_w) * (1.0 - gp[GOV_DROOP] * torque)
    err = target - omega_p
    raw = kp * err + state[0]
    cmd = min(max(raw, t_min), t_max)
    if raw == cmd or (raw > t_max and err < 0.0) or (raw < t_min and err > 0.0):
        state[0] += ki * err * dt
    a = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
    torque += (cmd - torque) * a
    state[1] = torque
    return torque


@njit(cache=True)
def governor_series(omega_p, i_p, torque0, gp, knots_i, knots_w, dt, out):
    """The governor driven by a given speed series (e.g. the *measured* ωp): ``out[k]`` is the
    torque over interval k; started at ``torque0`` (:func:`governor_init`).

    Parameters
    ----------
    omega_p : ndarray (n,)
        Pump speed [rad/s].
    i_p : ndarray (n,)
        Pump current [A].
    torque0 : float
        Starting torque [N·m].
    gp : ndarray (N_GOV_PARAMS,)
        Governor parameters [SI]: ``kp`` [N·m·s/rad], ``ki`` [N·m/rad], ``tau`` [s], ``droop``
        [1/(N·m)], ``t_min``, ``t_max`` [N·m], ``shift`` [N·m·s/rad] (``GOV_*`` slots).
    knots_i, knots_w : ndarray (k,)
        Reference knots: pump currents [A] and speeds [rad/s].
    dt : float
        Sample interval [s].
    out : ndarray (n,)
        Filled with the engine torque [N·m].
    """
    state = np.zeros(2)
    governor_init(omega_p[0], i_p[0], torque0, gp, knots_i, knots_w, state)
    for k in range(omega_p.shape[0]):
        out[k] = governor_step(omega_p[k], i_p[k], gp, knots_i, knots_w, dt, state)
