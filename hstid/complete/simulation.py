"""Simulation of the complete grey-box model (thesis §6.5, Figure 6.18): the HST with the
engine torque in the loop.

The transmission (eqs 3.13–3.15, erratum ``Qm = Dm ωm / ηvm``) is integrated by the compiled
:func:`~hstid.physics.closed_loop.greybox_kernel`; the engine torque ``Td`` is either

(a) a given series (open loop, e.g. the simulator's true Td or the probable Td), or
(b) produced **inside the time loop** by a loop model (:mod:`hstid.complete.loops`: a
    black-box Td model driven by the *simulated* Δp and the measured inputs, or the governor).

The ground torque ``TL`` is the given probable TL, the TL recomputed with the model's own
parameters (``GreyBoxInputs.consistent_T_L``), or a TL loop model.

Time axis: sample ``k`` at ``t = k·dt``; inputs are held over ``[k dt, (k+1) dt)``.
``Td(k)`` is computed at the *start* of interval ``k`` from the simulated state at sample
``k`` (so a model with input delay ``nk = 0`` sees the pressure at the start of the step,
``nk >= 1`` the pressure of earlier samples) and then held over the interval, like every
other input.

Initial-state policy, stated once:

- the state at sample 0 is the measured ``(ωp, ωm, p)`` (``Dp`` = the clipped command) unless
  ``x0`` is given;
- the Td model's first ``max_lag`` outputs are the *probable* Td (``GreyBoxInputs.T_d``, or
  eq 6.3 ``μp ωp + Kp + Dp Δp / ηtp`` from the measured states with the model's parameters
  when not given), so the model starts from measured history (MATLAB ``compare``'s
  "measured" policy); its simulated inputs (Δp, ωp, …) are the simulated states from sample 0
  on (sample 0 is the measured state); a governor starts at sample 0 from the probable Td
  (:func:`~hstid.physics.closed_loop.governor_init`);
- optional re-initialisation (multiple shooting, used by the estimator): every
  ``reinit`` samples the states are reset to the measurement after the sample has been
  recorded, while the Td model keeps its own history.

Example::

    inputs = GreyBoxInputs(t, D_p_cmd, D_m, p_return, T_L, omega_p=wp, omega_m=wm, p=p, T_d=td)
    traj = simulate_greybox(params, inputs, td_model=fitted["T_d"]["armax"], td_inputs=["D_p", "dp"])
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..physics.closed_loop import greybox_batch_kernel
from ..physics.effects import N_EFFECT_PARAMS, Effect, effect_vector
from ..physics.hst import HstTrajectory
from ..physics.kernels import I_DPMAX, I_ETP, I_KP, I_MUP
from ..physics.params import HstParams
from .inputs import GreyBoxInputs
from .loops import GovernorLoopModel, TdLoopModel, loop_arrays, no_governor, td_loop_model

__all__ = [
    "GreyBoxTrajectory",
    "GreyBoxSetup",
    "prepare_greybox",
    "simulate_greybox",
    "simulate_greybox_batch",
]

_DEFAULT_SUBSTEPS = 4


@dataclass(frozen=True)
class GreyBoxTrajectory(HstTrajectory):
    """A closed-loop (or open-loop) grey-box simulation: the HST states of
    :class:`~hstid.physics.hst.HstTrajectory` plus the engine torque that drove them.

    Attributes
    ----------
    t : ndarray (n,)
        Time [s].
    x : ndarray (n, 4)
        States ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad] (:data:`hstid.physics.STATE_NAMES`).
    T_d : ndarray (n,)
        Engine torque used over each interval [N·m] (the Td model's output, or the series).
    p_return : ndarray (n,)
        Return pressure [Pa] (to form Δp).
    valid : int
        Number of valid samples; states and ``T_d`` are NaN from the first sample outside the
        physical envelope (:attr:`stable` False).
    """

    T_d: np.ndarray
    p_return: np.ndarray

    @property
    def dp(self) -> np.ndarray:
        """Simulated pressure difference p − p_return [Pa]."""
        return self.x[:, 2] - self.p_return

    def to_pandas(self):
        """The trajectory as a DataFrame indexed by time (pandas imported only here)."""
        frame = super().to_pandas()
        frame["dp"] = self.dp
        frame["T_d"] = self.T_d
        return frame


@dataclass
class GreyBoxSetup:
    """Everything the kernel needs for one run except the parameter sets (built once, run often).

    Use :meth:`run` with parameter vectors (``HstParams.to_vector`` layout), effect vectors
    and pump-map corrections; :func:`prepare_greybox` builds it.
    """

    n: int
    dt: float
    substeps: int
    grid: tuple[np.ndarray, ...]
    dp_cmd: np.ndarray
    dm: np.ndarray
    p_ret: np.ndarray
    tl: np.ndarray
    tl_terms: np.ndarray
    td_loop: tuple
    tl_loop: tuple
    x0: np.ndarray
    reinit: int
    x_meas: np.ndarray
    t: np.ndarray
    gov_loop: tuple = ()

    def run(self, thetas, effs, pumps) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`run_checked` without the valid-sample counts: states and Td, NaN from a set's
        first sample outside the physical envelope.

        Parameters
        ----------
        thetas : ndarray (m, n_params)
            Parameter vectors [SI].
        effs : ndarray (m, N_EFFECT_PARAMS)
            Effect vectors [SI].
        pumps : ndarray (m, 2)
            ``pump_gain`` [1] and ``pump_offset`` [m³/rad] (absolute) per set.
        """
        x, td, _ = self.run_checked(thetas, effs, pumps)
        return x, td

    def run_checked(self, thetas, effs, pumps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Simulate parameter sets in parallel.

        Parameters
        ----------
        thetas : ndarray (m, n_params)
            Parameter vectors [SI].
        effs : ndarray (m, N_EFFECT_PARAMS)
            Effect vectors [SI].
        pumps : ndarray (m, 2)
            ``pump_gain`` [1] and ``pump_offset`` [m³/rad] (absolute) per set.

        Returns
        -------
        x : ndarray (m, n, 4)
            States; NaN from a set's first sample outside the physical envelope.
        td : ndarray (m, n)
            Engine torque [N·m]; NaN likewise.
        valid : ndarray (m,) of int
            Number of valid samples per set (``n`` for a set that stayed in the envelope).
        """
        thetas = np.ascontiguousarray(np.atleast_2d(thetas), dtype=float)
        m = thetas.shape[0]
        effs = np.ascontiguousarray(np.broadcast_to(effs, (m, N_EFFECT_PARAMS)), dtype=float)
        pumps = np.ascontiguousarray(np.broadcast_to(pumps, (m, 2)), dtype=float)
        out = np.empty((m, self.n, 4))
        td = np.empty((m, self.n))
        valid = np.empty(m, dtype=np.int64)
        greybox_batch_kernel(
            thetas,
            effs,
            pumps,
            *self.grid,
            self.dp_cmd,
            self.dm,
            self.p_ret,
            self.tl,
            self.tl_terms,
            self.td_loop,
            self.tl_loop,
            self.gov_loop or no_governor(self.n),
            self.x0,
            self.dt,
            self.substeps,
            self.reinit,
            self.x_meas,
            out,
            td,
            valid,
        )
        return out, td, valid


def prepare_greybox(
    params: HstParams,
    inputs: GreyBoxInputs,
    *,
    td_model: Any = None,
    td=None,
    td_inputs: Sequence[str] | None = None,
    tl_model: Any = None,
    tl_inputs: Sequence[str] | None = None,
    x0=None,
    substeps: int = _DEFAULT_SUBSTEPS,
    reinit_interval: float | None = None,
) -> GreyBoxSetup:
    """Build the kernel arguments for one run (see :func:`simulate_greybox` for the parameters).

    ``params`` supplies the table axes and, when ``inputs.T_d`` is absent, the friction and
    efficiency of eq 6.3 for the probable Td history.

    Parameters
    ----------
    params : HstParams
        Transmission parameters (SI).
    inputs : GreyBoxInputs
        Inputs of the run.
    td_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box Td model run inside the loop (as in :func:`simulate_greybox`).
    td : array_like (n,), optional
        Engine torque series [N·m] (open loop).
    td_inputs : sequence of str, optional
        Names of the Td model's inputs.
    tl_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box TL model run inside the loop instead of the given TL.
    tl_inputs : sequence of str, optional
        Names of the TL model's inputs.
    x0 : array_like (3,) or (4,), optional
        Initial (ωp [rad/s], ωm [rad/s], p [Pa][, Dp [m³/rad]]); default the measurement.
    substeps : int
        Integration substeps per sample.
    reinit_interval : float, optional
        Reset the states to the measurement every this many seconds [s].
    """
    n, dt = inputs.n, inputs.dt
    substeps = int(substeps)
    if substeps < 1:
        raise ValueError("substeps must be at least 1")
    if td_model is not None and td is not None:
        raise ValueError("give either td_model (closed loop) or td (a series), not both")
    if td_model is None and td is None:
        if inputs.T_d is None:
            raise ValueError("no engine torque: give td_model, a td series or GreyBoxInputs.T_d")
        td = inputs.T_d
    x_meas = inputs.measured_states() if inputs.has_states else np.zeros((n, 3))
    x0 = _initial_state(x0, inputs, params)
    tl, tl_terms = inputs.torque_terms()
    if td is not None:
        td = np.ascontiguousarray(td, dtype=float).reshape(-1)
        if td.shape != (n,):
            raise ValueError(f"td has {td.shape[0]} samples, the inputs {n}")
        loop = None
        td_init, m_start = td, n
    else:
        loop = (
            td_model
            if isinstance(td_model, (TdLoopModel, GovernorLoopModel))
            else td_loop_model(td_model, td_inputs)
        )
        m_start = loop.max_lag
        td_init = _probable_td(params, inputs, m_start)
    gov_loop = no_governor(n)
    if isinstance(loop, GovernorLoopModel):
        # The governor starts from the probable Td at sample 0 (governor_init); the polynomial
        # loop slot then only carries that history and never takes over.
        gov_loop = loop.arrays(inputs)
        td_init = _probable_td(params, inputs, 1)
        loop, m_start = None, n
    td_loop = loop_arrays(loop, inputs, td_init, m_start)
    if tl_model is None:
        tl_loop = loop_arrays(None, inputs, tl, n)
    else:
        if inputs.consistent_T_L:
            raise ValueError(
                "a TL model and consistent_T_L exclude each other: the model replaces the back-calculated TL"
            )
        tloop = (
            tl_model if isinstance(tl_model, TdLoopModel) else td_loop_model(tl_model, tl_inputs)
        )
        if isinstance(tloop, GovernorLoopModel):
            raise ValueError("a governor is an engine-torque model: it cannot be the TL model")
        # Before the model takes over, TL is the probable TL (the model's measured history).
        tl_loop = loop_arrays(tloop, inputs, inputs.T_L, tloop.max_lag)
    reinit = 0
    if reinit_interval is not None:
        if not inputs.has_states:
            raise ValueError("re-initialisation needs the measured states")
        reinit = max(int(round(float(reinit_interval) / dt)), 1)
    c = np.ascontiguousarray
    return GreyBoxSetup(
        n=n,
        dt=dt,
        substeps=substeps,
        grid=params.grid(),
        dp_cmd=c(inputs.D_p_cmd),
        dm=c(inputs.D_m),
        p_ret=c(inputs.p_return),
        tl=c(tl),
        tl_terms=c(tl_terms, dtype=float),
        td_loop=td_loop,
        tl_loop=tl_loop,
        x0=x0,
        reinit=reinit,
        x_meas=c(x_meas, dtype=float),
        t=inputs.t - inputs.t[0],
        gov_loop=gov_loop,
    )


def simulate_greybox(
    params: HstParams,
    inputs: GreyBoxInputs,
    *,
    td_model: Any = None,
    td=None,
    td_inputs: Sequence[str] | None = None,
    tl_model: Any = None,
    tl_inputs: Sequence[str] | None = None,
    effects: Iterable[Effect | str] | np.ndarray = (),
    x0=None,
    substeps: int = _DEFAULT_SUBSTEPS,
    pump_gain: float = 1.0,
    pump_offset: float = 0.0,
    reinit_interval: float | None = None,
) -> GreyBoxTrajectory:
    """Free-run simulation of the complete grey-box model (Figure 6.18).

    Parameters
    ----------
    params : HstParams
        Transmission parameters (SI).
    inputs : GreyBoxInputs
        Inputs of the run (Dp(ip), Dm(im), p_return, TL; measured states optional).
    td_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box Td model run inside the loop on the simulated Δp (closed loop).
    td : array_like (n,), optional
        Engine torque series [N·m] (open loop). With neither ``td_model`` nor ``td``,
        ``inputs.T_d`` is the series.
    td_inputs : sequence of str, optional
        Names of the Td model's inputs (default the model's ``input_names``); see
        :func:`td_loop_model`.
    tl_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box TL model run inside the loop instead of the given TL (§6.4.2, Figure 6.15:
        "or a TL model when the user asks"): its simulated inputs (Δp, ωm, …) are the
        simulated states, its first ``max_lag`` outputs the probable TL ``inputs.T_L``.
    tl_inputs : sequence of str, optional
        Names of the TL model's inputs (e.g. ``["D_m", "dp"]``).
    effects : iterable of Effect or spec str, or ndarray (N_EFFECT_PARAMS,)
        Hidden effects switched on in the model.
    x0 : array_like (3,) or (4,), optional
        Initial (ωp [rad/s], ωm [rad/s], p [Pa][, Dp [m³/rad]]); default the measurement at
        sample 0 and the clipped corrected command.
    substeps : int
        Integration substeps per sample (step ``dt / substeps``).
    pump_gain : float
        Gain [1] of the current→displacement map correction: the model uses
        ``pump_gain · D_p_cmd + pump_offset · D_p_max``.
    pump_offset : float
        Offset of that correction as a fraction of ``D_p_max`` [1].
    reinit_interval : float, optional
        Reset the states to the measurement every this many seconds [s] (multiple shooting).

    Returns
    -------
    GreyBoxTrajectory
    """
    setup = prepare_greybox(
        params,
        inputs,
        td_model=td_model,
        td=td,
        td_inputs=td_inputs,
        tl_model=tl_model,
        tl_inputs=tl_inputs,
        x0=x0,
        substeps=substeps,
        reinit_interval=reinit_interval,
    )
    pumps = np.array([[float(pump_gain), float(pump_offset) * params.D_p_max]])
    x, tdo, valid = setup.run_checked(
        params.to_vector()[None, :], _effects(effects)[None, :], pumps
    )
    return GreyBoxTrajectory(
        t=setup.t, x=x[0], T_d=tdo[0], p_return=setup.p_ret, valid=int(valid[0])
    )


def simulate_greybox_batch(
    params: HstParams,
    inputs: GreyBoxInputs,
    thetas,
    *,
    pumps=None,
    td_model: Any = None,
    td=None,
    td_inputs: Sequence[str] | None = None,
    tl_model: Any = None,
    tl_inputs: Sequence[str] | None = None,
    effects: Iterable[Effect | str] | np.ndarray = (),
    x0=None,
    substeps: int = _DEFAULT_SUBSTEPS,
    reinit_interval: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`simulate_greybox` for many parameter vectors at once (parallel, ``prange``).

    Parameters
    ----------
    params : HstParams
        Template (table axes; probable-Td history when ``inputs.T_d`` is absent).
    inputs : GreyBoxInputs
        Inputs of the run, shared by every set.
    thetas : array_like (m, n_params)
        Parameter vectors [SI] (:meth:`HstParams.to_vector` layout).
    pumps : array_like (m, 2) or (2,), optional
        ``pump_gain`` [1] and ``pump_offset`` [fraction of D_p_max] per set (default 1, 0).
    td_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box Td model run inside the loop (as in :func:`simulate_greybox`).
    td : array_like (n,), optional
        Engine torque series [N·m] (open loop).
    td_inputs : sequence of str, optional
        Names of the Td model's inputs.
    tl_model : ScaledModel, PolynomialModel, NarxModel or TdLoopModel, optional
        Black-box TL model run inside the loop instead of the given TL.
    tl_inputs : sequence of str, optional
        Names of the TL model's inputs.
    effects : iterable of Effect or spec str, or ndarray (m, N_EFFECT_PARAMS)
        Effects shared by every set, or one effect vector per set.
    x0 : array_like (3,) or (4,), optional
        Initial (ωp [rad/s], ωm [rad/s], p [Pa][, Dp [m³/rad]]); default the measurement.
    substeps : int
        Integration substeps per sample.
    reinit_interval : float, optional
        Reset the states to the measurement every this many seconds [s].

    Returns
    -------
    x : ndarray (m, n, 4)
        States of every set.
    td : ndarray (m, n)
        Engine torque of every set [N·m].
    """
    thetas = np.ascontiguousarray(np.atleast_2d(np.asarray(thetas, dtype=float)))
    m = thetas.shape[0]
    if thetas.shape[1] != len(params.to_vector()):
        raise ValueError(
            f"thetas must have {len(params.to_vector())} columns, got {thetas.shape[1]}"
        )
    if isinstance(effects, np.ndarray) and effects.ndim == 2:
        effs = np.ascontiguousarray(effects, dtype=float)
        if effs.shape != (m, N_EFFECT_PARAMS):
            raise ValueError(f"effects must be ({m}, {N_EFFECT_PARAMS}), got {effs.shape}")
    else:
        effs = np.tile(_effects(effects), (m, 1))
    pumps = np.broadcast_to(
        np.array([1.0, 0.0]) if pumps is None else np.asarray(pumps, dtype=float), (m, 2)
    ).copy()
    pumps[:, 1] *= thetas[:, I_DPMAX]
    setup = prepare_greybox(
        params,
        inputs,
        td_model=td_model,
        td=td,
        td_inputs=td_inputs,
        tl_model=tl_model,
        tl_inputs=tl_inputs,
        x0=x0,
        substeps=substeps,
        reinit_interval=reinit_interval,
    )
    return setup.run(thetas, effs, pumps)


def _effects(effects) -> np.ndarray:
    if isinstance(effects, np.ndarray):
        if effects.shape != (N_EFFECT_PARAMS,):
            raise ValueError(
                f"an effect vector must have {N_EFFECT_PARAMS} elements, got {effects.shape}"
            )
        return np.ascontiguousarray(effects, dtype=float)
    return effect_vector(list(effects))


def _initial_state(x0, inputs: GreyBoxInputs, params: HstParams) -> np.ndarray:
    """Initial state; a Dp of -1 tells the kernel to use the clipped corrected command."""
    d0 = -1.0
    if x0 is None:
        if not inputs.has_states:
            raise ValueError("no initial state: give x0 or the measured omega_p, omega_m and p")
        return np.array([inputs.omega_p[0], inputs.omega_m[0], inputs.p[0], d0])
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.shape == (3,):
        x0 = np.append(x0, d0)
    if x0.shape != (4,):
        raise ValueError(f"x0 must be (ωp, ωm, p) or (ωp, ωm, p, Dp), got {x0.shape}")
    return np.ascontiguousarray(x0)


def _probable_td(params: HstParams, inputs: GreyBoxInputs, m: int) -> np.ndarray:
    """The Td model's initial history: ``inputs.T_d``, else eq 6.3 from the measured states."""
    if inputs.T_d is not None:
        return inputs.T_d
    if m == 0:
        return np.zeros(inputs.n)
    if not inputs.has_states:
        raise ValueError(
            "the Td model needs an initial history: give GreyBoxInputs.T_d or the measured states"
        )
    theta = params.to_vector()
    dpress = inputs.p - inputs.p_return
    return theta[I_MUP] * inputs.omega_p + theta[I_KP] + inputs.D_p_cmd * dpress / theta[I_ETP]
