"""Python entry points to the HST model: free-run simulation, batches, flows, the §6.2 test.

Time-axis convention: time first, shape ``(n_samples, n_channels)``.

- ``u`` (n, 3): pump displacement command ``Dp(i_p)`` [m³/rad], motor displacement
  ``Dm(i_m)`` [m³/rad], return pressure [Pa] — the thesis's u (eq 3.17).
- ``d`` (n, 2): engine torque ``Td`` [N·m], load torque ``TL`` at the motor shaft [N·m]
  (positive resists motion, eq 3.14) — the thesis's d.
- ``x`` (n, 4): ``ωp`` [rad/s], ``ωm`` [rad/s], ``p`` [Pa], ``Dp`` [m³/rad].

Prediction mode: these are *free-run* simulations from a stated initial
state; nothing is reset to measurements along the way.

Example (the grey-box model)::

    params = hst_params_from_config(config)      # hstid.configure
    traj = simulate_hst(params, u, d, x0=(wp0, wm0, p0), dt=0.01, effects=["swashplate_lag:tau=0.05"])
    states = simulate_hst_batch(params, thetas, u, d, x0, dt=0.01)   # (m, n, 4)
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from .effects import N_EFFECT_PARAMS, Effect, effect_vector
from .kernels import (
    hose_only_kernel,
    hst_derivatives,
    hst_flows,
    simulate_batch_kernel,
    simulate_kernel,
)
from .params import HstParams

__all__ = [
    "STATE_NAMES",
    "STATE_UNITS",
    "HstTrajectory",
    "simulate_hst",
    "simulate_hst_batch",
    "hose_only_pressure",
    "flows",
    "derivatives",
    "initial_state",
]

STATE_NAMES = ("omega_p", "omega_m", "p", "D_p")
STATE_UNITS = ("rad/s", "rad/s", "Pa", "m^3/rad")


@dataclass(frozen=True)
class HstTrajectory:
    """A free-run simulation result.

    Attributes
    ----------
    t : ndarray (n,)
        Time [s], starting at 0.
    x : ndarray (n, 4)
        States (:data:`STATE_NAMES`, SI); NaN from the first sample outside the physical
        envelope (:func:`~hstid.physics.kernels.in_envelope`).
    valid : int
        Number of valid samples (``n`` for a run that stayed in the envelope).
    """

    t: np.ndarray
    x: np.ndarray
    valid: int = field(default=-1, kw_only=True)

    def __post_init__(self) -> None:
        if self.valid < 0:
            object.__setattr__(self, "valid", self.x.shape[0])

    @property
    def stable(self) -> bool:
        """True if the run stayed inside the physical envelope to its end."""
        return self.valid == self.x.shape[0]

    @property
    def omega_p(self) -> np.ndarray:
        """Pump speed [rad/s]."""
        return self.x[:, 0]

    @property
    def omega_m(self) -> np.ndarray:
        """Motor speed [rad/s]."""
        return self.x[:, 1]

    @property
    def p(self) -> np.ndarray:
        """High-side pressure [Pa]."""
        return self.x[:, 2]

    @property
    def D_p(self) -> np.ndarray:
        """Actual pump displacement [m³/rad]."""
        return self.x[:, 3]

    def to_pandas(self):
        """The trajectory as a DataFrame indexed by time (pandas imported only here)."""
        import pandas as pd  # here: pandas loads in ~0.5 s, for this method only

        return pd.DataFrame(self.x, index=pd.Index(self.t, name="t"), columns=list(STATE_NAMES))


def initial_state(omega_p: float, omega_m: float, p: float, d_p: float = 0.0) -> np.ndarray:
    """State vector (4,) from its parts.

    Parameters
    ----------
    omega_p, omega_m : float
        Pump and motor speeds [rad/s].
    p : float
        High-side pressure [Pa].
    d_p : float
        Pump displacement [m³/rad].
    """
    return np.array([omega_p, omega_m, p, d_p], dtype=float)


def simulate_hst(
    params: HstParams,
    u,
    d,
    x0,
    *,
    dt: float,
    effects: Iterable[Effect | str] | np.ndarray = (),
    substeps: int = 2,
) -> HstTrajectory:
    """Free-run simulation of the HST with given inputs and torques (eqs 3.13–3.16).

    Parameters
    ----------
    params : HstParams
        Model parameters (SI).
    u : array_like (n, 3)
        ``Dp_cmd`` [m³/rad], ``Dm`` [m³/rad], ``p_return`` [Pa], held over each interval.
    d : array_like (n, 2)
        ``Td`` [N·m], ``TL`` [N·m] at the motor shaft.
    x0 : array_like (3,) or (4,)
        Initial ``ωp`` [rad/s], ``ωm`` [rad/s], ``p`` [Pa] (and ``Dp`` [m³/rad]; default the
        first command).
    dt : float
        Sample interval of ``u`` and ``d`` [s].
    effects : iterable of Effect or spec str, or ndarray (N_EFFECT_PARAMS,)
        Effects switched on in the model.
    substeps : int
        Integration substeps per sample (step ``dt/substeps``).

    Returns
    -------
    HstTrajectory
    """
    u, d = _check_inputs(u, d)
    x0 = _initial(x0, u)
    out = np.empty((u.shape[0], 4))
    grid = params.grid()
    valid = simulate_kernel(
        params.to_vector(),
        _effects(effects),
        *grid,
        *_columns(u, d),
        x0,
        float(dt),
        int(_check_substeps(substeps)),
        out,
    )
    return HstTrajectory(t=np.arange(u.shape[0]) * float(dt), x=out, valid=int(valid))


def simulate_hst_batch(
    params: HstParams,
    thetas,
    u,
    d,
    x0,
    *,
    dt: float,
    effects: Iterable[Effect | str] | np.ndarray = (),
    substeps: int = 2,
) -> np.ndarray:
    """Simulate many parameter vectors on the same inputs, in parallel.

    Parameters
    ----------
    params : HstParams
        Template: supplies the efficiency-table axes (structure).
    thetas : array_like (m, n_params)
        Parameter vectors [SI] (:meth:`HstParams.to_vector` layout).
    u : array_like (n, 3)
        ``Dp_cmd`` [m³/rad], ``Dm`` [m³/rad], ``p_return`` [Pa], held over each interval.
    d : array_like (n, 2)
        ``Td`` [N·m], ``TL`` [N·m] at the motor shaft.
    x0 : array_like (3,) or (4,)
        Initial ``ωp`` [rad/s], ``ωm`` [rad/s], ``p`` [Pa] (and ``Dp`` [m³/rad]).
    dt : float
        Sample interval of ``u`` and ``d`` [s].
    substeps : int
        Integration substeps per sample.
    effects : iterable of Effect or str, or ndarray (N_EFFECT_PARAMS,) or (m, N_EFFECT_PARAMS)
        Effects shared by all sets, or one effect vector per set.

    Returns
    -------
    ndarray (m, n, 4)
        States of every set; NaN from a set's first sample outside the physical envelope.
    """
    thetas = np.ascontiguousarray(np.atleast_2d(np.asarray(thetas, dtype=float)))
    n_params = len(params.to_vector())
    if thetas.shape[1] != n_params:
        raise ValueError(f"thetas must have {n_params} columns, got {thetas.shape[1]}")
    if isinstance(effects, np.ndarray) and effects.ndim == 2:
        effs = np.ascontiguousarray(effects, dtype=float)
        if effs.shape != (thetas.shape[0], N_EFFECT_PARAMS):
            raise ValueError(
                f"effects must be ({thetas.shape[0]}, {N_EFFECT_PARAMS}), got {effs.shape}"
            )
    else:
        effs = np.ascontiguousarray(np.tile(_effects(effects), (thetas.shape[0], 1)))
    u, d = _check_inputs(u, d)
    x0 = _initial(x0, u)
    out = np.empty((thetas.shape[0], u.shape[0], 4))
    valid = np.empty(thetas.shape[0], dtype=np.int64)
    simulate_batch_kernel(
        thetas,
        effs,
        *params.grid(),
        *_columns(u, d),
        x0,
        float(dt),
        int(_check_substeps(substeps)),
        out,
        valid,
    )
    return out


def hose_only_pressure(
    params: HstParams, u, omega_p, omega_m, p0: float, *, dt: float, effects=()
) -> np.ndarray:
    """Thesis §6.2: integrate the hose equation alone with (measured) speeds.

    No feedback from the pressure to the speeds and no valves: a steady flow error makes
    the pressure ramp without bound, which is the thesis's finding.

    Parameters
    ----------
    params : HstParams
    u : array_like (n, 3)
        ``Dp_cmd`` [m³/rad], ``Dm`` [m³/rad], ``p_return`` [Pa].
    omega_p, omega_m : array_like (n,)
        Pump and motor speed [rad/s].
    p0 : float
        Initial pressure [Pa].
    dt : float
        Sample interval [s].
    effects : effects in the model (only leakage and air_in_oil act here).

    Returns
    -------
    ndarray (n,)
        Pressure [Pa].
    """
    u = np.asarray(u, dtype=float)
    wp = np.ascontiguousarray(omega_p, dtype=float)
    wm = np.ascontiguousarray(omega_m, dtype=float)
    return hose_only_kernel(
        params.to_vector(),
        _effects(effects),
        *params.grid(),
        np.ascontiguousarray(u[:, 0]),
        np.ascontiguousarray(u[:, 1]),
        np.ascontiguousarray(u[:, 2]),
        wp,
        wm,
        float(p0),
        float(dt),
    )


def flows(params: HstParams, x, u, *, effects=()) -> dict[str, np.ndarray]:
    """Flows and torques along a trajectory (for balances and truth).

    Parameters
    ----------
    params : HstParams
    x : array_like (n, 4)
        States (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    u : array_like (n, 3)
        ``Dp_cmd`` [m³/rad], ``Dm`` [m³/rad], ``p_return`` [Pa], held over each interval.
    effects : iterable of Effect or str, or ndarray (N_EFFECT_PARAMS,)
        Effects in the model.

    Returns
    -------
    dict of str -> ndarray (n,)
        ``Q_p, Q_m, Q_l, Q_v, Q_c`` [m³/s], ``T_p, T_m, T_fp, T_fm`` [N·m], ``D_p`` [m³/rad].
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    theta, eff, grid = params.to_vector(), _effects(effects), params.grid()
    keys = ("Q_p", "Q_m", "Q_l", "Q_v", "Q_c", "T_p", "T_m", "T_fp", "T_fm", "D_p")
    res = np.empty((x.shape[0], len(keys)))
    for k in range(x.shape[0]):
        res[k] = hst_flows(np.ascontiguousarray(x[k]), u[k, 0], u[k, 1], u[k, 2], theta, eff, *grid)
    return {key: res[:, j] for j, key in enumerate(keys)}


def derivatives(params: HstParams, x, u, d, *, effects=()) -> np.ndarray:
    """Right-hand side ``dx/dt = f(x, u, d; θ)`` along a trajectory (eq 3.16, erratum fixed).

    Parameters
    ----------
    params : HstParams
    x : array_like (n, 4)
        States (ωp [rad/s], ωm [rad/s], p [Pa], Dp [m³/rad]).
    u : array_like (n, 3)
        ``Dp_cmd`` [m³/rad], ``Dm`` [m³/rad], ``p_return`` [Pa], held over each interval.
    d : array_like (n, 2)
        ``Td`` [N·m], ``TL`` [N·m] at the motor shaft.
    effects : iterable of Effect or str, or ndarray (N_EFFECT_PARAMS,)
        Effects in the model.

    Returns
    -------
    ndarray (n, 4)
        [rad/s², rad/s², Pa/s, m³/(rad·s)].
    """
    x = np.atleast_2d(np.asarray(x, dtype=float))
    u = np.atleast_2d(np.asarray(u, dtype=float))
    d = np.atleast_2d(np.asarray(d, dtype=float))
    theta, eff, grid = params.to_vector(), _effects(effects), params.grid()
    out = np.empty((x.shape[0], 4))
    for k in range(x.shape[0]):
        out[k] = hst_derivatives(
            np.ascontiguousarray(x[k]),
            u[k, 0],
            u[k, 1],
            u[k, 2],
            d[k, 0],
            d[k, 1],
            theta,
            eff,
            *grid,
        )
    return out


# --------------------------------------------------------------------------- helpers


def _effects(effects) -> np.ndarray:
    if isinstance(effects, np.ndarray):
        if effects.shape != (N_EFFECT_PARAMS,):
            raise ValueError(
                f"an effect vector must have {N_EFFECT_PARAMS} elements, got {effects.shape}"
            )
        return np.ascontiguousarray(effects, dtype=float)
    return effect_vector(list(effects))


def _check_inputs(u, d) -> tuple[np.ndarray, np.ndarray]:
    u = np.asarray(u, dtype=float)
    d = np.asarray(d, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"u must be (n, 3) = (Dp_cmd, Dm, p_return), got {u.shape}")
    if d.shape != (u.shape[0], 2):
        raise ValueError(f"d must be ({u.shape[0]}, 2) = (Td, TL), got {d.shape}")
    if u.shape[0] < 1:
        raise ValueError("inputs must have at least one sample")
    return u, d


def _columns(u: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, ...]:
    return tuple(np.ascontiguousarray(a) for a in (u[:, 0], u[:, 1], u[:, 2], d[:, 0], d[:, 1]))


def _initial(x0: Sequence[float], u: np.ndarray) -> np.ndarray:
    x0 = np.asarray(x0, dtype=float).ravel()
    if x0.shape == (3,):
        x0 = np.append(x0, max(u[0, 0], 0.0))
    if x0.shape != (4,):
        raise ValueError(f"x0 must be (ωp, ωm, p) or (ωp, ωm, p, Dp), got {x0.shape}")
    return x0


def _check_substeps(substeps: int) -> int:
    if int(substeps) < 1:
        raise ValueError("substeps must be at least 1")
    return int(substeps)
