"""The complete grey-box model (thesis §6.5, Figure 6.18): the HST with the engine torque in the loop.

The transmission (eqs 3.13–3.15, erratum ``Qm = Dm ωm / ηvm``) is integrated with the
existing per-substep physics (:func:`hstid.physics.kernels.hst_substep`); the engine
torque ``Td`` is either

(a) a given series (open loop, e.g. the simulator's true Td or the probable Td), or
(b) produced **inside the time loop** by a black-box Td model driven by the *simulated*
    Δp = p − p_return (and ωp, ωm, p if the model uses them) and by the measured inputs
    (Figure 6.12: "the measured values for Δp will be exchanged to the simulated values").
    Its ``D_p`` input is, by default, the simulated displacement *in use* (the command after
    the model's delay, override, sag and lag; equal to the clipped command without them):
    the engine is loaded by the displacement the pump really has.

Time axis (style habit 3): sample ``k`` at ``t = k·dt``; inputs are held over
``[k dt, (k+1) dt)``. ``Td(k)`` is computed at the *start* of interval ``k`` from the
simulated state at sample ``k`` (so a model with input delay ``nk = 0`` sees the pressure at
the start of the step, ``nk >= 1`` the pressure of earlier samples) and then held over the
interval, like every other input.

Initial-state policy (style habit 7), stated once:

- the state at sample 0 is the measured ``(ωp, ωm, p)`` (``Dp`` = the clipped command) unless
  ``x0`` is given;
- the Td model's first ``max_lag`` outputs are the *probable* Td (``GreyBoxInputs.T_d``, or
  eq 6.3 ``μp ωp + Kp + Dp Δp / ηtp`` from the measured states with the model's parameters
  when not given), so the model starts from measured history (MATLAB ``compare``'s
  "measured" policy); its simulated inputs (Δp, ωp, …) are the simulated states from sample 0
  on (sample 0 is the measured state);
- optional re-initialisation (multiple shooting, used by the estimator): every
  ``reinit`` samples the states are reset to the measurement after the sample has been
  recorded, while the Td model keeps its own history.

Supported Td models (optionally wrapped in :class:`~hstid.estimators.scaling.ScaledModel`,
whose normalisation is applied inside the loop): every :class:`PolynomialModel` family
(ARX, ARMAX, OE, BJ — the noise part is dropped, the input branches ``B_j/F_j`` are brought
to the common denominator ``A·ΠF_j``) and polynomial NARX (:class:`NarxModel`). Both are
compiled to one representation: ``y(k) = Σ_i θ_i Π_q s_iq(k − l_iq)`` with ``s = 0`` the
(normalised) output and ``s = j + 1`` input ``j``. The neural network family is not
supported in the loop (``ValueError``).

A third loop-model kind carries state: the governor (:class:`GovernorLoopModel`, fitted by
:mod:`hstid.estimators.governor`), a PI speed governor on the *simulated* ωp toward a reference
map of the pump current (``GreyBoxInputs.i_p``, or read back from ``D_p_cmd``), with droop,
limits and a first-order torque lag (:func:`governor_step`); it starts at sample 0 from the
probable Td (:func:`governor_init`).

Example::

    inputs = GreyBoxInputs(t, D_p_cmd, D_m, p_return, T_L, omega_p=wp, omega_m=wm, p=p, T_d=td_probable)
    traj = simulate_greybox(params, inputs, td_model=fitted["T_d"]["armax"], td_inputs=["D_p", "dp"])
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numba import njit, prange

from .hst import HstTrajectory
from .effects import EFFECTS, N_EFFECT_PARAMS, Effect, delayed_sample, effect_vector
from .kernels import (
    I_DPMAX,
    I_ETM,
    I_ETP,
    I_JMW,
    I_KM,
    I_KP,
    I_MUM,
    I_MUP,
    displacement_in_use,
    hst_substep,
    in_envelope,
    stop_outside_envelope,
)
from .params import HstParams

#: Largest engine or load torque [N·m] a closed-loop run may feed the shafts (a thousand times
#: the engine's rating): a loop model whose output passes it has diverged.
TORQUE_LIMIT = 1.0e6

__all__ = [
    "SIMULATED_SIGNALS",
    "EXTERNAL_SIGNALS",
    "DISPLACEMENT_SOURCES",
    "GreyBoxInputs",
    "GreyBoxTrajectory",
    "TdLoopModel",
    "td_loop_model",
    "GovernorLoopModel",
    "current_from_command",
    "governor_reference",
    "governor_init",
    "governor_step",
    "governor_series",
    "GreyBoxSetup",
    "prepare_greybox",
    "simulate_greybox",
    "simulate_greybox_batch",
    "greybox_kernel",
    "greybox_batch_kernel",
]

# Source codes of the Td model's inputs in the kernel.
_SRC_EXT, _SRC_DP, _SRC_P, _SRC_WP, _SRC_WM, _SRC_DU = -1, 0, 1, 2, 3, 4

#: Td-model input names taken from the *simulated* state: Δp = p − p_return [Pa], p [Pa],
#: ωp [rad/s], ωm [rad/s], and ``D_p_used`` [m³/rad]: the pump displacement in use (after
#: delay, override, sag and lag; :func:`~hstid.physics.kernels.displacement_in_use`) in the
#: command's units, ``(D_used − pump_offset) / pump_gain``, so that a model fitted on the
#: command sees what the pump really does.
SIMULATED_SIGNALS = {
    "dp": _SRC_DP,
    "p": _SRC_P,
    "omega_p": _SRC_WP,
    "omega_m": _SRC_WM,
    "D_p_used": _SRC_DU,
}
#: Td-model input names taken from the given inputs (``D_p`` is the *uncorrected* command
#: the Td model was fitted on, i.e. ``GreyBoxInputs.D_p_cmd`` before ``pump_gain``/``pump_offset``).
EXTERNAL_SIGNALS = ("D_p", "D_p_cmd", "D_m", "p_return", "T_L")
#: How a loop model's ``D_p`` input is fed: ``"in_use"`` (default) the simulated displacement in
#: use (``D_p_used``), ``"command"`` the given command series.
DISPLACEMENT_SOURCES = ("in_use", "command")

_DEFAULT_SUBSTEPS = 4
# The per-sample series of GreyBoxInputs.
_SERIES = ("D_p_cmd", "D_m", "p_return", "T_L", "omega_p", "omega_m", "p", "T_d", "alpha_m", "i_p")
# Slot of the delay effect's time in the effect vector.
_E_DELAY = EFFECTS["delay"].slot


# --------------------------------------------------------------------------- inputs / outputs


@dataclass(frozen=True)
class GreyBoxInputs:
    """One run's inputs to the grey-box model (and, optionally, its measured states).

    Attributes
    ----------
    t : ndarray (n,)
        Time [s], uniformly sampled (100 Hz in the pipeline).
    D_p_cmd : ndarray (n,)
        Pump displacement from the pump map of the current, ``Dp(ip)`` [m³/rad].
    D_m : ndarray (n,)
        Motor displacement ``Dm(im)`` [m³/rad].
    p_return : ndarray (n,)
        Return (low-side) pressure [Pa].
    T_L : ndarray (n,)
        Probable ground torque at the motor shaft, eq 6.5 [N·m] (an input, Figure 6.16).
    omega_p, omega_m, p : ndarray (n,), optional
        Measured pump speed [rad/s], motor speed [rad/s], high-side pressure [Pa]: the
        initial state, the estimator's targets and the multiple-shooting nodes.
    T_d : ndarray (n,), optional
        Probable engine torque, eq 6.3 [N·m]: the Td model's initial history (first
        ``max_lag`` samples), and the default open-loop Td of the estimator.
    alpha_m : ndarray (n,), optional
        Measured motor acceleration dωm/dt [rad/s²] (a smoothed derivative of ``omega_m``);
        needed with ``consistent_T_L``.
    i_p : ndarray (n,), optional
        Measured pump current [A]: the input of a governor Td model's speed reference
        (:class:`GovernorLoopModel`). Without it the governor reads the current back from
        ``D_p_cmd`` through the inverse of the pump map it was fitted with.
    consistent_T_L : bool
        Recompute the probable TL inside the model with the model's *own* parameters,
        ``TL = Dm Δp ηtm − μm ωm − Km sign(ωm) − Jmw dωm/dt`` from the measured Δp, ωm and
        ``alpha_m`` (eq 6.5 with its inertia term, §6.4.2), instead of using ``T_L``. A TL
        back-calculated with other parameters than the model's contradicts the motor
        equation the model integrates (with the thesis's inertia-free TL the motor can
        only accelerate through a pressure error); recomputed, the measured trajectory
        satisfies the motor equation for every parameter set, and the estimator is free to
        find the inertia and friction. ``T_L`` is then only reported.
    name : str
        Run name (for messages).
    """

    t: np.ndarray
    D_p_cmd: np.ndarray
    D_m: np.ndarray
    p_return: np.ndarray
    T_L: np.ndarray
    omega_p: np.ndarray | None = None
    omega_m: np.ndarray | None = None
    p: np.ndarray | None = None
    T_d: np.ndarray | None = None
    alpha_m: np.ndarray | None = None
    consistent_T_L: bool = False
    i_p: np.ndarray | None = None
    name: str = ""

    def __post_init__(self) -> None:
        t = np.ascontiguousarray(self.t, dtype=float).reshape(-1)
        n = t.shape[0]
        if n < 2:
            raise ValueError("GreyBoxInputs needs at least two samples")
        steps = np.diff(t)
        dt = float(np.median(steps))
        if not dt > 0 or np.max(np.abs(steps - dt)) > 1e-6 * dt + 1e-12:
            raise ValueError(
                f"GreyBoxInputs {self.name!r}: t must be uniformly sampled and increasing"
            )
        object.__setattr__(self, "t", t)
        for key in _SERIES:
            v = getattr(self, key)
            if v is None:
                continue
            v = np.ascontiguousarray(v, dtype=float).reshape(-1)
            if v.shape != (n,):
                raise ValueError(
                    f"GreyBoxInputs {self.name!r}: {key} has {v.shape[0]} samples, t has {n}"
                )
            if not np.all(np.isfinite(v)):
                raise ValueError(f"GreyBoxInputs {self.name!r}: {key} has non-finite values")
            object.__setattr__(self, key, v)
        if self.consistent_T_L and (not self.has_states or self.alpha_m is None):
            raise ValueError(
                f"GreyBoxInputs {self.name!r}: consistent_T_L needs the measured omega_p, omega_m, p and alpha_m"
            )

    @property
    def n(self) -> int:
        """Number of samples."""
        return self.t.shape[0]

    @property
    def dt(self) -> float:
        """Sample interval [s]."""
        return float((self.t[-1] - self.t[0]) / (self.n - 1))

    @property
    def has_states(self) -> bool:
        """Whether the measured ωp, ωm and p are all present."""
        return self.omega_p is not None and self.omega_m is not None and self.p is not None

    def measured_states(self) -> np.ndarray:
        """Measured (ωp, ωm, p), shape (n, 3) [rad/s, rad/s, Pa]; ``ValueError`` if absent."""
        if not self.has_states:
            raise ValueError(f"GreyBoxInputs {self.name!r} has no measured omega_p, omega_m and p")
        return np.column_stack([self.omega_p, self.omega_m, self.p])

    def segment(self, start: int, stop: int) -> "GreyBoxInputs":
        """Samples ``start:stop`` as new inputs (time restarted at 0)."""
        kw = {
            k: (None if getattr(self, k) is None else getattr(self, k)[start:stop]) for k in _SERIES
        }
        return GreyBoxInputs(
            self.t[start:stop] - self.t[start],
            name=self.name,
            consistent_T_L=self.consistent_T_L,
            **kw,
        )

    def torque_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """TL as ``tl + tl_terms · (ηtm, −μm, −Km, −Jmw)`` for the kernel: (tl (n,), tl_terms (n, 4)).

        Given TL: ``tl = T_L`` and no terms. Consistent TL (eq 6.5 with inertia): ``tl = 0`` and
        the terms ``Dm Δp``, ``ωm``, ``sign(ωm)``, ``dωm/dt`` of the measurement.
        """
        if not self.consistent_T_L:
            return self.T_L, np.zeros((self.n, 4))
        terms = np.column_stack(
            [self.D_m * (self.p - self.p_return), self.omega_m, np.sign(self.omega_m), self.alpha_m]
        )
        return np.zeros(self.n), terms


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


# --------------------------------------------------------------------------- the Td model in the loop


@dataclass(frozen=True)
class TdLoopModel:
    """A Td model compiled for the loop: ``yn(k) = Σ_i θ_i Π_q s_iq(k − l_iq)`` on normalised signals.

    Attributes
    ----------
    family : str
        Family of the source model.
    theta : ndarray (n_terms,)
        Term coefficients.
    term_vars, term_lags : int ndarray (n_terms, n_factors)
        Signal (0 output, ``j+1`` input ``j``, -1 none) and lag [samples] of each factor.
    max_lag : int
        Samples of measured (probable) Td history before the model takes over.
    input_names : tuple of str
        Name of each input (:data:`SIMULATED_SIGNALS` or :data:`EXTERNAL_SIGNALS`).
    u_mean, u_scale : ndarray (n_inputs,)
        Input normalisation ``(u − u_mean) / u_scale`` (SI units).
    y_mean, y_scale : float
        Output normalisation: ``Td = yn · y_scale + y_mean`` [N·m].
    displacement : str
        How an input named ``D_p`` is fed (:data:`DISPLACEMENT_SOURCES`). ``"in_use"``: the
        simulated displacement in use — the engine is loaded by the displacement the pump
        really has, so an effect that cuts or delays it (override, sag, lag, delay) changes the
        model's Td as it changes the pump torque; without such effects it is the clipped
        command. ``"command"``: the given command series, as the model was fitted.
    """

    family: str
    theta: np.ndarray
    term_vars: np.ndarray
    term_lags: np.ndarray
    max_lag: int
    input_names: tuple[str, ...]
    u_mean: np.ndarray
    u_scale: np.ndarray
    y_mean: float
    y_scale: float
    displacement: str = "in_use"

    def __post_init__(self) -> None:
        if self.displacement not in DISPLACEMENT_SOURCES:
            raise ValueError(
                f"displacement must be one of {DISPLACEMENT_SOURCES}, got {self.displacement!r}"
            )

    def _source(self, name: str) -> int:
        if name == "D_p" and self.displacement == "in_use":
            return _SRC_DU
        return SIMULATED_SIGNALS.get(name, _SRC_EXT)

    @property
    def sources(self) -> np.ndarray:
        """Kernel source code of each input (-1 given series, 0.. simulated signals)."""
        return np.array([self._source(n) for n in self.input_names], dtype=np.int64)

    def external(self, inputs: GreyBoxInputs) -> np.ndarray:
        """The given-series inputs (n, n_inputs) in SI; columns of simulated inputs are 0."""
        u = np.zeros((inputs.n, len(self.input_names)))
        for j, name in enumerate(self.input_names):
            if self._source(name) != _SRC_EXT:
                continue
            key = "D_p_cmd" if name == "D_p" else name
            u[:, j] = getattr(inputs, key)
        return u


def td_loop_model(
    model: Any, input_names: Sequence[str] | None = None, *, displacement: str = "in_use"
) -> "TdLoopModel | GovernorLoopModel":
    """Compile a fitted Td model (ScaledModel or bare polynomial / NARX model) for the loop.

    Parameters
    ----------
    model : ScaledModel, PolynomialModel, NarxModel, or a governor
        The Td model, in SI through its normalisation (a bare model is taken as fitted on SI).
        A governor (:class:`GovernorLoopModel`, or an object with ``governor_loop()`` such as
        :class:`hstid.estimators.governor.GovernorTdModel`) is returned as its
        :class:`GovernorLoopModel`; its inputs are fixed (simulated ωp, the pump current) and
        ``input_names`` is ignored.
    input_names : sequence of str, optional
        Name of each model input, each one of :data:`SIMULATED_SIGNALS` (``dp``, ``p``,
        ``omega_p``, ``omega_m``, ``D_p_used``: fed with the simulated states) or
        :data:`EXTERNAL_SIGNALS` (``D_p``, ``D_m``, ``p_return``, ``T_L``: the given series).
        Default: the model's own ``input_names`` (``describe()["input_names"]``).
    displacement : str
        How an input named ``D_p`` is fed: ``"in_use"`` (the simulated displacement in use)
        or ``"command"`` (see :class:`TdLoopModel`).

    Raises
    ------
    ValueError
        Unsupported family (the neural network), unknown or missing input names.
    """
    if isinstance(model, GovernorLoopModel):
        return model
    if hasattr(model, "governor_loop"):
        return model.governor_loop()
    inner, norm = (
        (model.inner, model.norm)
        if hasattr(model, "inner") and hasattr(model, "norm")
        else (model, None)
    )
    family = str(getattr(inner, "family", "?"))
    desc = inner.describe()
    arrays = inner.to_arrays()
    if family == "narx" or "term_vars" in arrays:
        theta = np.asarray(arrays["theta"], dtype=float).reshape(-1)
        tvars = np.asarray(arrays["term_vars"], dtype=np.int64).reshape(len(theta), -1)
        tlags = np.asarray(arrays["term_lags"], dtype=np.int64).reshape(len(theta), -1)
        n_inputs = len(desc["input_names"])
    elif "a" in arrays and "nk" in arrays:
        theta, tvars, tlags, n_inputs = _linear_terms(arrays, desc)
    else:
        raise ValueError(
            f"a Td model of family {family!r} cannot run inside the grey-box loop: only polynomial "
            "(arx, armax, oe, bj) and polynomial NARX models are supported"
        )
    names = tuple(input_names) if input_names is not None else desc.get("input_names")
    if names is None:
        raise ValueError(
            "the Td model does not name its inputs: give td_inputs (e.g. ['D_p', 'dp'])"
        )
    names = tuple(str(s) for s in names)
    if len(names) != n_inputs:
        raise ValueError(f"{len(names)} Td-model input names for a model with {n_inputs} inputs")
    known = set(SIMULATED_SIGNALS) | set(EXTERNAL_SIGNALS)
    for s in names:
        if s not in known:
            raise ValueError(f"unknown Td-model input {s!r}; known: {sorted(known)}")
    if norm is None:
        u_mean, u_scale, y_mean, y_scale = np.zeros(n_inputs), np.ones(n_inputs), 0.0, 1.0
    else:
        u_mean = np.asarray(norm.u_mean, dtype=float).reshape(-1)
        u_scale = np.asarray(norm.u_scale, dtype=float).reshape(-1)
        y_mean, y_scale = float(norm.y_mean), float(norm.y_scale)
        if u_mean.shape != (n_inputs,) or u_scale.shape != (n_inputs,):
            raise ValueError(f"normalisation has {u_mean.shape[0]} inputs, the model {n_inputs}")
    max_lag = int(model.max_lag)
    if tlags.size and tlags.max() > max_lag:
        raise ValueError(f"a term lag {int(tlags.max())} exceeds the model's max_lag {max_lag}")
    return TdLoopModel(
        family, theta, tvars, tlags, max_lag, names, u_mean, u_scale, y_mean, y_scale, displacement
    )


def current_from_command(D_p_cmd, current_map: Sequence[float]) -> np.ndarray:
    """Pump current [A] read back from the displacement command [m³/rad] through an affine pump
    map ``current_map = (i0, di_dD, D_max)``: ``i0 + di_dD·D`` for ``D > 0``, ``i0`` at ``D <= 0``."""
    i0, slope, _ = current_map
    d = np.asarray(D_p_cmd, dtype=float)
    return np.where(d > 0.0, i0 + slope * d, i0)


@dataclass(frozen=True)
class GovernorLoopModel:
    """A governor Td model compiled for the loop: a loop model *with state* (integral, torque).

    The engine torque is a PI speed governor on the **simulated** pump speed (§3.2: the
    engine's control box regulates toward the speed Komatsu's box asks for), with the
    reference a piecewise-linear map of the pump current, droop, torque limits and a
    first-order torque lag (:func:`governor_step`). Fitted by
    :func:`hstid.estimators.governor.fit_governor`.

    Attributes
    ----------
    params : ndarray (N_GOV_PARAMS,)
        ``kp`` [N·m·s/rad], ``ki`` [N·m/rad], ``tau`` [s], ``droop`` [1/(N·m)], ``t_min``,
        ``t_max`` [N·m], ``shift`` [N·m·s/rad] (layout ``GOV_*``). The loop's Td is the
        governor's engine torque plus ``shift·ωp``: with ``shift = μp_model − μp_governor``
        the pump equation the model integrates with its own μp carries the friction the
        governor was fitted with (eq 3.13: ``Td − μp ωp`` is what acts), so a governor fitted
        with its own μp runs unchanged in a model whose μp is the config's.
    knots_i, knots_w : ndarray (K,)
        Knots of the speed reference: pump current [A] (increasing) and speed [rad/s].
    current_map : (float, float, float)
        ``(i0, di_dD, D_max)``: the pump current read back from the displacement command,
        ``i = i0 + di_dD·D`` for ``0 < D``, ``i0`` at ``D <= 0`` (the zero-current point of the
        affine pump map, §6.1.1), used when :class:`GreyBoxInputs` carries no ``i_p``.
    family : str
        ``"governor"``.
    """

    params: np.ndarray
    knots_i: np.ndarray
    knots_w: np.ndarray
    current_map: tuple[float, float, float]
    family: str = "governor"
    max_lag: int = 0

    def __post_init__(self) -> None:
        gp = np.ascontiguousarray(self.params, dtype=float).reshape(-1)
        ki = np.ascontiguousarray(self.knots_i, dtype=float).reshape(-1)
        kw = np.ascontiguousarray(self.knots_w, dtype=float).reshape(-1)
        if gp.shape != (N_GOV_PARAMS,):
            raise ValueError(f"a governor has {N_GOV_PARAMS} parameters, got {gp.shape[0]}")
        if ki.shape != kw.shape or ki.size < 1 or np.any(np.diff(ki) <= 0.0):
            raise ValueError(
                "governor knots: as many currents as speeds, at least one, currents strictly increasing"
            )
        if not (np.all(np.isfinite(gp[:4])) and gp[GOV_TMIN] < gp[GOV_TMAX] and gp[GOV_TAU] >= 0.0):
            raise ValueError(
                f"governor parameters must be finite with tau >= 0 and t_min < t_max, got {gp.tolist()}"
            )
        object.__setattr__(self, "params", gp)
        object.__setattr__(self, "knots_i", ki)
        object.__setattr__(self, "knots_w", kw)
        object.__setattr__(self, "current_map", tuple(float(v) for v in self.current_map))

    def current(self, D_p_cmd) -> np.ndarray:
        """Pump current [A] read back from the displacement command [m³/rad] (:attr:`current_map`)."""
        return current_from_command(D_p_cmd, self.current_map)

    def pump_current(self, inputs: GreyBoxInputs) -> np.ndarray:
        """The reference's input: ``inputs.i_p`` when given, else :meth:`current` of the command."""
        return inputs.i_p if inputs.i_p is not None else self.current(inputs.D_p_cmd)

    def arrays(self, inputs: GreyBoxInputs) -> tuple:
        """Kernel tuple ``(1, params, knots_i, knots_w, i_p series)``."""
        c = np.ascontiguousarray
        return (
            1,
            c(self.params),
            c(self.knots_i),
            c(self.knots_w),
            c(self.pump_current(inputs), dtype=float),
        )


def _no_governor(n: int) -> tuple:
    return (0, np.zeros(N_GOV_PARAMS), np.zeros(1), np.zeros(1), np.zeros(n))


# --------------------------------------------------------------------------- setup and entry points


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
        first sample outside the physical envelope."""
        x, td, _ = self.run_checked(thetas, effs, pumps)
        return x, td

    def run_checked(self, thetas, effs, pumps) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Simulate parameter sets in parallel.

        Parameters
        ----------
        thetas : ndarray (m, n_params)
            Parameter vectors.
        effs : ndarray (m, N_EFFECT_PARAMS)
            Effect vectors.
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
            self.gov_loop or _no_governor(self.n),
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
    gov_loop = _no_governor(n)
    if isinstance(loop, GovernorLoopModel):
        # The governor starts from the probable Td at sample 0 (governor_init); the polynomial
        # loop slot then only carries that history and never takes over.
        gov_loop = loop.arrays(inputs)
        td_init = _probable_td(params, inputs, 1)
        loop, m_start = None, n
    td_loop = _loop_arrays(loop, inputs, td_init, m_start)
    if tl_model is None:
        tl_loop = _loop_arrays(None, inputs, tl, n)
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
        tl_loop = _loop_arrays(tloop, inputs, inputs.T_L, tloop.max_lag)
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
        Reset the states to the measurement every this many seconds (multiple shooting).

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
    thetas : array_like (m, n_params)
        Parameter vectors (:meth:`HstParams.to_vector` layout).
    pumps : array_like (m, 2) or (2,), optional
        ``pump_gain`` [1] and ``pump_offset`` [fraction of D_p_max] per set (default 1, 0).
    effects : as in :func:`simulate_greybox`, or ndarray (m, N_EFFECT_PARAMS)
    (the rest as in :func:`simulate_greybox`, shared by every set)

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


# --------------------------------------------------------------------------- kernels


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
    """One closed-loop run (see the module docstring for the timing and initial-state policy).

    Parameters
    ----------
    theta, eff : ndarray
        Parameter and effect vectors.
    pump_gain, pump_offset : float
        Displacement used = ``pump_gain · dp_cmd + pump_offset`` [1], [m³/rad].
    vpd, vps, vmd, vms : ndarray
        Efficiency-table axes.
    dp_cmd, dm, p_ret, tl : ndarray (n,)
        Pump command [m³/rad], motor displacement [m³/rad], return pressure [Pa], TL [N·m].
    tl_terms : ndarray (n, 4)
        The TL used is ``tl + ηtm·T0 − μm·T1 − Km·T2 − Jmw·T3`` with this theta's parameters
        (:meth:`GreyBoxInputs.torque_terms`; zeros for a given TL).
    td_loop, tl_loop : tuple
        The Td and the TL loop model (:func:`_loop_arrays`): ``(start, history, theta,
        term_vars, term_lags, sources, u_ext, u_mean, u_scale, y_mean, y_scale)`` — the
        output is the given history for samples ``k < start`` (the whole series for a given
        Td, ``start = n``), then the model's terms (:class:`TdLoopModel`) on its inputs:
        source -1 a ``u_ext`` column [SI], 0 Δp, 1 p, 2 ωp, 3 ωm (simulated), normalised by
        ``u_mean``/``u_scale``, output ``yn · y_scale + y_mean``. With no TL model its start is
        ``n`` and TL is ``tl`` + ``tl_terms`` as above. Source 4 is the displacement in use
        in the command's units (``D_p_used``, :data:`SIMULATED_SIGNALS`).
    gov_loop : tuple
        ``(on, params, knots_i, knots_w, i_p)`` (:meth:`GovernorLoopModel.arrays`). With
        ``on`` the Td is the governor's (:func:`governor_step` on the simulated ωp at the start
        of each interval and the pump current ``i_p``, plus ``shift·ωp``), started at sample 0
        from the Td loop's history value (the probable Td) by :func:`governor_init`; the states of a
        multiple-shooting reset do not reset the governor.
    x0 : ndarray (4,)
        Initial state.
    dt : float
        Sample interval [s].
    n_sub : int
        Substeps per sample.
    reinit : int
        Reset the states to ``x_meas`` every ``reinit`` samples (0: never).
    x_meas : ndarray (n, 3)
        Measured (ωp, ωm, p).
    out : ndarray (n, 4)
        Filled with the states (before any reset at that sample).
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
        if s == _SRC_EXT:
            v = u_ext[k, j]
        elif s == _SRC_DP:
            v = x[2] - p_ret_k
        elif s == _SRC_P:
            v = x[2]
        elif s == _SRC_WP:
            v = x[0]
        elif s == _SRC_WM:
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
    """:func:`greybox_kernel` for many parameter sets (``thetas`` (m, P), ``effs`` (m, E),
    ``pumps`` (m, 2)), parallel over sets; ``out`` (m, n, 4), ``td_out`` (m, n), ``valid`` (m,)
    each set's number of valid samples."""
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


# --------------------------------------------------------------------------- the governor Td model (a loop-model kind with state)

#: Layout of a governor's parameter vector in the kernel (:func:`governor_step`).
GOV_KP, GOV_KI, GOV_TAU, GOV_DROOP, GOV_TMIN, GOV_TMAX, GOV_SHIFT = 0, 1, 2, 3, 4, 5, 6
N_GOV_PARAMS = 7


@njit(cache=True)
def governor_reference(i_p, knots_i, knots_w):
    """Speed reference [rad/s] of the pump current ``i_p`` [A]: piecewise linear through the
    knots, held beyond the end knots (one knot: a constant reference)."""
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
    the governor starts without a jump. ``state = (integral [N·m], torque [N·m])``."""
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
    torque [N·m] held over the coming interval and updates ``state`` (integral, torque)."""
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
    torque over interval k; started at ``torque0`` (:func:`governor_init`)."""
    state = np.zeros(2)
    governor_init(omega_p[0], i_p[0], torque0, gp, knots_i, knots_w, state)
    for k in range(omega_p.shape[0]):
        out[k] = governor_step(omega_p[k], i_p[k], gp, knots_i, knots_w, dt, state)


# --------------------------------------------------------------------------- helpers


def _loop_arrays(loop: "TdLoopModel | None", inputs: GreyBoxInputs, init, start: int) -> tuple:
    """Kernel arrays of one loop model: (start, init, theta, vars, lags, sources, u_ext, u_mean,
    u_scale, y_mean, y_scale); with no model, ``init`` is the series for every sample."""
    c = np.ascontiguousarray
    if loop is None:
        return (
            int(start),
            c(init, dtype=float),
            np.zeros(0),
            np.zeros((0, 1), np.int64),
            np.zeros((0, 1), np.int64),
            np.zeros(0, np.int64),
            np.zeros((inputs.n, 0)),
            np.zeros(0),
            np.ones(0),
            0.0,
            1.0,
        )
    return (
        int(start),
        c(init, dtype=float),
        c(loop.theta, dtype=float),
        c(loop.term_vars, dtype=np.int64),
        c(loop.term_lags, dtype=np.int64),
        c(loop.sources, dtype=np.int64),
        c(loop.external(inputs), dtype=float),
        c(loop.u_mean, dtype=float),
        c(loop.u_scale, dtype=float),
        float(loop.y_mean),
        float(loop.y_scale),
    )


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


def _linear_terms(arrays: dict, desc: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Common-denominator difference equation of ``A y = Σ B_j/F_j u_j(t−nk_j)`` as loop terms."""
    nk = [int(k) for k in np.asarray(arrays["nk"]).reshape(-1)]
    n_inputs = int(desc.get("n_inputs", len(nk)))
    a = np.asarray(arrays["a"], dtype=float).reshape(-1)
    b = [np.asarray(arrays[f"b{j + 1}"], dtype=float).reshape(-1) for j in range(n_inputs)]
    f = [
        np.asarray(arrays.get(f"f{j + 1}", [1.0]), dtype=float).reshape(-1) for j in range(n_inputs)
    ]
    den = a.copy()
    for fj in f:
        den = np.convolve(den, fj)
    theta, tvars, tlags = [], [], []
    for i in range(1, len(den)):
        if den[i] != 0.0:
            theta.append(-den[i] / den[0])
            tvars.append(0)
            tlags.append(i)
    for j in range(n_inputs):
        if not len(b[j]):
            continue
        num = np.r_[np.zeros(nk[j]), b[j]]
        for i, fi in enumerate(f):
            if i != j:
                num = np.convolve(num, fi)
        for lag, c in enumerate(num):
            if c != 0.0:
                theta.append(c / den[0])
                tvars.append(j + 1)
                tlags.append(lag)
    th = np.array(theta, dtype=float)
    return (
        th,
        np.array(tvars, dtype=np.int64).reshape(-1, 1),
        np.array(tlags, dtype=np.int64).reshape(-1, 1),
        n_inputs,
    )
