"""The closed-loop virtual forwarder: HST physics + engine governor + vehicle on the ground.

One compiled loop per run. Each substep it

1. reads the ground at the vehicle's position and turns it into the load torque at the
   motor shaft, ``TL = (r/N)·(F_rolling·sat(v/v0) + F_stump·min(1, v/v1) + F_slope + c·v)``
   (eq 3.14 sign: positive resists); ``N`` is gearbox × axle ratio, so the same track
   loads the motor 3.1× harder in high gear;
2. runs the engine governor: PI on pump speed toward the control box's reference (with
   droop), torque limited, with a first-order torque build-up — the engine is a torque
   source on the pump shaft (§3.2; its torque is ``Td``);
3. advances the HST state with :func:`hstid.physics.kernels.hst_substep` — exactly the
   physics the grey-box model uses;
4. moves the return (low-side) pressure toward the charge level plus a flow-dependent rise
   and a peak at stumps (§6.1.3: nearly constant, peaks at stumps).

A stump's resistance fades as the vehicle crawls (``v1``): a wheel at walking pace deflects
and rolls around it, so a big stump in high gear cannot stall the machine for ever.

Speed: the substep loop works on views of its array arguments that hold no reference
(:func:`_unowned`). numba would otherwise count a reference, with an atomic operation, each time
the inlined substep binds an array, at a cost above the physics'; and the threads of a batch,
which share the tables, would contend for the same cache lines.
"""

from __future__ import annotations

import math

from numba import njit, prange, types
from numba.core import cgutils
from numba.extending import intrinsic

from ..physics.effects import delayed_sample
from ..physics.kernels import hst_substep

__all__ = [
    "forwarder_kernel",
    "forwarder_batch_kernel",
    "N_OUT",
    "OUT_NAMES",
    "V_ROLL_EPS",
    "V_STUMP",
]

#: Recorded per sample: states, then torques, return pressure and position.
OUT_NAMES = ("omega_p", "omega_m", "p", "D_p", "Td", "TL", "p_return", "position")
N_OUT = len(OUT_NAMES)
#: Speed below which rolling resistance fades linearly (static friction regularised) [m/s].
V_ROLL_EPS = 0.02
#: Speed below which stump resistance fades [m/s].
V_STUMP = 0.05

# gov = (kp, ki, torque_max, torque_min, time_constant, droop)
# veh = (r_over_n, drag)
# ret = (charge [Pa], flow coefficient [Pa/(m³/s)], stump [Pa per unit stump force],
#        time_constant [s], nominal force [N])


@njit(cache=True, nogil=True)
def forwarder_kernel(
    theta,
    eff,
    vpd,
    vps,
    vmd,
    vms,
    dp_cmd,
    dm,
    w_ref,
    drift,
    gov,
    veh,
    ret,
    g_roll,
    g_stump,
    g_slope,
    ds,
    x0,
    extra0,
    dt,
    n_sub,
    out,
):
    """Simulate the closed-loop forwarder; fills ``out`` (n, N_OUT) (see :data:`OUT_NAMES`).

    Parameters
    ----------
    theta, eff, vpd, vps, vmd, vms : plant parameters, effect vector, table axes (SI).
    dp_cmd, dm : ndarray (n,)
        Pump displacement command and motor displacement [m³/rad] from the true maps.
    w_ref : ndarray (n,)
        Engine speed reference [rad/s].
    drift : ndarray (n,)
        Slow drift of the charge pressure [Pa].
    gov, veh, ret : ndarray
        Governor, vehicle and return-line constants (see the comment above).
    g_roll, g_stump, g_slope : ndarray (k,)
        Ground forces along the track every ``ds`` metres [N].
    x0 : ndarray (4,)
        Initial HST state.
    extra0 : ndarray (4,)
        Initial governor integral [N·m], engine torque [N·m], position [m], return pressure [Pa].
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    out : ndarray (n, N_OUT)
        ωp, ωm, p and position at each sample time; the pump displacement, torques and
        return pressure as their mean over the interval that starts there (what acted on
        the plant during that interval: what a zero-order-hold replay needs).
    """
    # Views without reference counting for the arrays the substep loop passes on.
    theta, eff = _unowned(theta), _unowned(eff)
    vpd, vps, vmd, vms = _unowned(vpd), _unowned(vps), _unowned(vmd), _unowned(vms)
    g_roll, g_stump, g_slope = _unowned(g_roll), _unowned(g_stump), _unowned(g_slope)
    dp_cmd = _unowned(dp_cmd)
    n = dp_cmd.shape[0]
    h = dt / n_sub
    x = x0.copy()
    integ, t_eng, pos, p_ret = extra0[0], extra0[1], extra0[2], extra0[3]
    kp, ki, t_max, t_min, tau_e, droop = gov[0], gov[1], gov[2], gov[3], gov[4], gov[5]
    r_over_n, drag = veh[0], veh[1]
    charge, flow_k, stump_k, tau_r, nominal = ret[0], ret[1], ret[2], ret[3], ret[4]
    a_eng = 1.0 - math.exp(-h / tau_e)
    a_ret = 1.0 - math.exp(-h / tau_r)
    delay = eff[11]
    for k in range(n):
        for j in range(4):
            out[k, j] = x[j]
        out[k, 7] = pos
        sum_td = 0.0
        sum_tl = 0.0
        sum_pr = 0.0
        sum_d = 0.0
        for s in range(n_sub):
            v = x[1] * r_over_n
            f_roll = _lookup(g_roll, pos, ds)
            f_stump = _lookup(g_stump, pos, ds)
            f_slope = _lookup(g_slope, pos, ds)
            fade_roll = min(max(v / V_ROLL_EPS, -1.0), 1.0)
            fade_stump = min(max(v / V_STUMP, 0.0), 1.0)
            tl = r_over_n * (f_roll * fade_roll + f_stump * fade_stump + f_slope + drag * v)
            # Governor: PI with droop, anti-windup by conditional integration, torque lag.
            target = w_ref[k] * (1.0 - droop * t_eng / t_max)
            err = target - x[0]
            raw = kp * err + integ
            cmd = min(max(raw, t_min), t_max)
            if raw == cmd or (raw > t_max and err < 0.0) or (raw < t_min and err > 0.0):
                integ += ki * err * h
            t_eng += (cmd - t_eng) * a_eng
            u = dp_cmd[k] if delay <= 0.0 else delayed_sample(dp_cmd, k * dt + s * h, delay, dt)
            sum_td += t_eng
            sum_tl += tl
            sum_pr += p_ret
            hst_substep(x, u, dm[k], p_ret, t_eng, tl, theta, eff, vpd, vps, vmd, vms, h)
            sum_d += x[3]
            pos += x[1] * r_over_n * h
            q_m = dm[k] * abs(x[1])
            bump = max(f_stump, 0.0) / nominal * fade_stump
            p_ret += (charge + drift[k] + flow_k * q_m + stump_k * bump - p_ret) * a_ret
        out[k, 3] = sum_d / n_sub
        out[k, 4] = sum_td / n_sub
        out[k, 5] = sum_tl / n_sub
        out[k, 6] = sum_pr / n_sub


@njit(cache=True, parallel=True)
def forwarder_batch_kernel(
    thetas,
    effs,
    vpd,
    vps,
    vmd,
    vms,
    dp_cmd,
    dm,
    w_ref,
    drift,
    gov,
    veh,
    ret,
    g_roll,
    g_stump,
    g_slope,
    ds,
    x0,
    extra0,
    dt,
    n_sub,
    out,
):
    """:func:`forwarder_kernel` for many plant parameter sets (parallel); ``out`` is (m, n, N_OUT)."""
    for i in prange(thetas.shape[0]):
        forwarder_kernel(
            thetas[i],
            effs[i],
            vpd,
            vps,
            vmd,
            vms,
            dp_cmd,
            dm,
            w_ref,
            drift,
            gov,
            veh,
            ret,
            g_roll,
            g_stump,
            g_slope,
            ds,
            x0,
            extra0,
            dt,
            n_sub,
            out[i],
        )


@njit(cache=True)
def _lookup(table, pos, ds):
    """Linear interpolation of a ground table at ``pos`` [m], held at its ends."""
    f = pos / ds
    if f <= 0.0:
        return table[0]
    i = int(f)
    if i >= table.shape[0] - 1:
        return table[table.shape[0] - 1]
    w = f - i
    return table[i] + w * (table[i + 1] - table[i])


@intrinsic
def _unowned(typingctx, array):
    """A view of ``array`` (same data, shape and strides) that holds no reference to its memory.

    numba counts references on every array variable with atomic operations, and a loop that
    binds arrays to a function's arguments each substep (:func:`hst_substep` is inlined) pays
    them each substep. The view has no memory-info pointer, so those operations do nothing.
    It is valid while ``array`` lives: only for the arguments of the kernel, which its caller
    holds for the whole call.
    """
    if not isinstance(array, types.Array):
        return None

    def codegen(context, builder, signature, args):
        view = context.make_array(array)(context, builder, value=args[0])
        view.meminfo = cgutils.get_null_value(view.meminfo.type)
        view.parent = cgutils.get_null_value(view.parent.type)
        return view._getvalue()

    return array(array), codegen
