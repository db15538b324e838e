"""The ground-torque observer: the HST of §3.7 as a stochastic state-space model, filtered.

The complete model (thesis §3.7, eqs 3.13–3.16) has two inputs nobody measures, the engine
torque Td and the ground torque TL. The thesis back-calculates them from the measured Δp and
speeds (§6.4, eqs 6.3 and 6.5) and feeds the probable TL to the simulation (§6.5); an online
estimate of TL from what is measured was the goal left undone (§7.2, §8). Here both torques
are states of a stochastic model and an extended Kalman filter
(:func:`hstid.estimators.kalman.kalman_filter`) estimates them together with the shaft speeds
and the pressure:

- state ``x = (ωp [rad/s], ωm [rad/s], p [Pa], TL [N·m], Td [N·m])`` (:data:`STATES`);
- transition over one sample ``dt``: the model's own integrator
  (:func:`hstid.physics.kernels.hst_substep`, ``substeps`` substeps) driven by the inputs
  Dp_cmd, Dm, p_return held over the sample and by the torque states; each torque is a
  first-order Gauss–Markov process toward a mean,
  ``dT = −(T − T̄)/τ dt + σ dW``, discretised exactly:
  ``T_{k+1} = T̄ + a (T_k − T̄) + w``, ``a = exp(−dt/τ)``, ``var w = s² (1 − a²)`` with ``s``
  the stationary standard deviation;
- process noise per state (:meth:`ObserverModel.process_covariance`): the torque errors of
  the shaft equations (eqs 3.13, 3.14) and the flow error of the hose equation (eq 3.15) over
  one sample, the Gauss–Markov increments of TL and Td;
- readings (:data:`SENSORS`): the pressure ``p`` every sample; the 10 Hz speed readings
  ``n_p``, ``n_m`` only at the sample where a new one arrived (§5.2.3), with the variance of
  the reading's quantisation ``step²/12`` plus the reflex jitter.

Why Td is a state and not the complete model's Td model plus a bias: the Td models of the
complete model (ARMAX, NARX, the governor) carry their own lagged outputs or an integrator as
hidden state that would join the filter's state, and the governor's integral hides the engine
torque level exactly as an unknown Td does (what the speeds alone cannot tell the filter then
is the same); a Gauss–Markov Td needs one state and makes no claim the data cannot check.

With the pressure measured every state is observable (TL through the motor equation 3.14, Td
through the pump equation 3.13). Without it, and without a pressure-dependent flow loss in
the hose equation, the pressure *level* is not: a common shift of p, of TL by ``ηtm Dm δp``
and of Td by ``Dp δp / ηtp`` changes no speed. :func:`observability` measures this along the
trajectory; the filter's pressure band then rests on the torques' stationary spread only.

Pure numerics: arrays in, arrays out; no files.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from ..estimators.kalman import KalmanResult, kalman_filter, rts_smoother
from ..conditioning.held import update_phase
from ..physics.effects import EFFECTS, delayed_sample, effect_vector
from ..physics.kernels import hst_substep, in_envelope
from ..physics.params import HstParams

__all__ = [
    "STATES",
    "STATE_UNITS",
    "SENSORS",
    "SENSOR_STATE",
    "OBSERVABILITY_SCALES",
    "ObserverNoise",
    "ObserverModel",
    "ObserverInputs",
    "ObserverReadings",
    "ObserverResult",
    "Observability",
    "observer_transition",
    "run_observer",
    "initial_state",
    "initial_covariance",
    "observability",
    "simulate_observer_model",
    "reading_rows",
    "delayed_command",
    "UNSUPPORTED_EFFECTS",
]

#: The observer's states, in vector order.
STATES = ("omega_p", "omega_m", "p", "T_L", "T_d")
#: SI unit of each state.
STATE_UNITS = {"omega_p": "rad/s", "omega_m": "rad/s", "p": "Pa", "T_L": "N*m", "T_d": "N*m"}
#: The sensors, in reading-column order: high-side pressure, pump speed, motor speed.
SENSORS = ("p", "n_p", "n_m")
#: The state each sensor reads.
SENSOR_STATE = {"p": 2, "n_p": 0, "n_m": 1}
#: A state counts as observable over a window when the Cramér–Rao standard deviation of its
#: value at the window's start, from that window's readings alone, is below this: 1 rad/s
#: (≈ 10 rpm) for the speeds, 5 bar for the pressure, 20 N·m for the torques.
OBSERVABILITY_SCALES = {"omega_p": 1.0, "omega_m": 1.0, "p": 5.0e5, "T_L": 20.0, "T_d": 20.0}

_I_WP, _I_WM, _I_P, _I_TL, _I_TD = 0, 1, 2, 3, 4


@dataclass(frozen=True)
class ObserverNoise:
    """Noise intensities of the stochastic model, SI (``[observer]`` of the config, converted).

    Attributes
    ----------
    pressure_std : float
        Standard deviation of a pressure reading [Pa] (sensor noise and the pump ripple left
        after the filter stage).
    speed_quantum : float
        Resolution of a speed reading [rad/s]; its variance is ``quantum² / 12``.
    speed_jitter_std : float
        Standard deviation of a speed reading's reflex jitter [rad/s].
    pump_torque_std, motor_torque_std : float
        Torque error of the pump and motor shaft equations (3.13, 3.14) [N·m], white over a sample.
    flow_std : float
        Flow error of the hose equation (3.15) [m³/s], white over a sample.
    tl_std, td_std : float
        Stationary standard deviation of TL and Td about their means [N·m].
    tl_time_constant, td_time_constant : float
        Correlation times of TL and Td [s].
    """

    pressure_std: float
    speed_quantum: float
    speed_jitter_std: float
    pump_torque_std: float
    motor_torque_std: float
    flow_std: float
    tl_std: float
    tl_time_constant: float
    td_std: float
    td_time_constant: float

    def reading_variance(self) -> np.ndarray:
        """Variance of each sensor's reading (:data:`SENSORS` order) [Pa², (rad/s)², (rad/s)²]."""
        speed = self.speed_quantum**2 / 12.0 + self.speed_jitter_std**2
        return np.array([self.pressure_std**2, speed, speed])


@dataclass(frozen=True)
class ObserverModel:
    """The stochastic HST model the observer filters with.

    Attributes
    ----------
    params : HstParams
        Transmission parameters (SI): the grey-box estimate or the config's nominal values.
    noise : ObserverNoise
    tl_mean, td_mean : float
        Means the Gauss–Markov TL and Td revert to [N·m].
    dt : float
        Sample interval [s].
    substeps : int
        Integrator substeps per sample.
    pump_gain : float
        Gain of the pump-map correction [1]: the model uses ``pump_gain · Dp_cmd + pump_offset · Dp_max``.
    pump_offset : float
        Offset of that correction, a fraction of ``Dp_max`` [1].
    effects : ndarray (N_EFFECT_PARAMS,) or None
        Effect vector (SI, :mod:`hstid.physics.effects`) of the complete model; None: every
        effect off. The transition acts with every effect but the swashplate lag
        (:data:`UNSUPPORTED_EFFECTS`); the delay reads the pump command ``delay`` seconds late
        at each sample.
    """

    params: HstParams
    noise: ObserverNoise
    tl_mean: float
    td_mean: float
    dt: float
    substeps: int = 4
    pump_gain: float = 1.0
    pump_offset: float = 0.0
    effects: np.ndarray | None = None

    def effects_si(self) -> np.ndarray:
        """The effect vector the transition simulates with (SI)."""
        return effect_vector() if self.effects is None else np.asarray(self.effects, dtype=float)

    def decay(self) -> tuple[float, float]:
        """Per-sample decay ``a = exp(−dt/τ)`` of TL and of Td (1 for an infinite τ)."""
        return math.exp(-self.dt / self.noise.tl_time_constant), math.exp(
            -self.dt / self.noise.td_time_constant
        )

    def process_covariance(self) -> np.ndarray:
        """Process-noise covariance over one sample (5, 5), diagonal, in the states' units squared.

        Speeds: ``(σ_T dt / J)²``; pressure: ``(σ_Q dt β / V)²``; torques: ``s² (1 − a²)``.
        """
        n, p = self.noise, self.params
        a_l, a_d = self.decay()
        return np.diag(
            [
                (n.pump_torque_std * self.dt / p.J_pd) ** 2,
                (n.motor_torque_std * self.dt / p.J_mw) ** 2,
                (n.flow_std * self.dt * p.beta / p.V) ** 2,
                n.tl_std**2 * (1.0 - a_l**2),
                n.td_std**2 * (1.0 - a_d**2),
            ]
        )

    def stationary_std(self) -> np.ndarray:
        """Prior standard deviations of the torque states (TL, Td) [N·m]."""
        return np.array([self.noise.tl_std, self.noise.td_std])

    def transition_args(self, inputs: "ObserverInputs") -> tuple:
        """The ``args`` of :func:`observer_transition` for one run's inputs.

        Parameters
        ----------
        inputs : ObserverInputs
        """
        a_l, a_d = self.decay()
        d_cmd = (
            self.pump_gain * np.asarray(inputs.D_p_cmd, dtype=float)
            + self.pump_offset * self.params.D_p_max
        )
        eff = self.effects_si()
        d_cmd = delayed_command(d_cmd, float(eff[EFFECTS["delay"].slot]), self.dt)
        c = np.ascontiguousarray
        return (
            c(self.params.to_vector()),
            c(eff),
            *self.params.grid(),
            c(d_cmd),
            c(inputs.D_m, dtype=float),
            c(inputs.p_return, dtype=float),
            float(self.dt),
            int(self.substeps),
            float(a_l),
            float(self.tl_mean),
            float(a_d),
            float(self.td_mean),
        )


@dataclass(frozen=True)
class ObserverInputs:
    """One run's known inputs at the filter's samples (SI, ``n`` samples at ``dt``).

    Attributes
    ----------
    D_p_cmd : ndarray (n,)
        Pump displacement command from the pump map of the current [m³/rad].
    D_m : ndarray (n,)
        Motor displacement [m³/rad].
    p_return : ndarray (n,)
        Return pressure [Pa].
    """

    D_p_cmd: np.ndarray
    D_m: np.ndarray
    p_return: np.ndarray

    @property
    def n(self) -> int:
        return int(np.shape(self.D_p_cmd)[0])


@dataclass(frozen=True)
class ObserverReadings:
    """The readings the filter sees (SI).

    Attributes
    ----------
    y : ndarray (n, 3)
        Pressure [Pa], pump speed [rad/s], motor speed [rad/s] (:data:`SENSORS` order).
    mask : ndarray (n, 3) of bool
        True where the sensor delivered a new reading at that sample.
    """

    y: np.ndarray
    mask: np.ndarray

    def only(self, sensors: Sequence[str]) -> "ObserverReadings":
        """The same readings with every sensor not in ``sensors`` removed from the mask.

        Parameters
        ----------
        sensors : sequence of str
            Sensors kept (names of :data:`SENSORS`).
        """
        keep = np.array([s in sensors for s in SENSORS])
        return ObserverReadings(self.y, self.mask & keep[None, :])


@dataclass(frozen=True)
class ObserverResult:
    """A filter and smoother run of the observer.

    Attributes
    ----------
    filtered : KalmanResult
        The filter's record (one-step predictions, filtered estimates, innovations).
    x_smooth, P_smooth : ndarray (n, 5), (n, 5, 5)
        Rauch–Tung–Striebel estimates given the whole run.
    measure : tuple of str
        The sensors the filter used.
    """

    filtered: KalmanResult
    x_smooth: np.ndarray
    P_smooth: np.ndarray
    measure: tuple[str, ...]

    @property
    def std_pred(self) -> np.ndarray:
        """Standard deviation of each one-step prediction (n, 5)."""
        return _diag_std(self.filtered.P_pred)

    @property
    def std_filt(self) -> np.ndarray:
        """Standard deviation of each filtered estimate (n, 5)."""
        return _diag_std(self.filtered.P_filt)

    @property
    def std_smooth(self) -> np.ndarray:
        """Standard deviation of each smoothed estimate (n, 5)."""
        return _diag_std(self.P_smooth)


@dataclass(frozen=True)
class Observability:
    """Observability of the states along a trajectory, per window.

    Attributes
    ----------
    window : float
        Window length [s].
    starts : ndarray (w,) of int
        First sample of each window.
    singular_values : ndarray (w, 5)
        Singular values of each window's observability Gramian with the states scaled by
        :data:`OBSERVABILITY_SCALES` (descending; dimensionless information).
    rank : ndarray (w,) of int
        Numerical rank of each scaled Gramian (singular values above ``1e-9`` of the largest).
    crb_std : ndarray (w, 5)
        Cramér–Rao standard deviation of each state at the window's start from that window's
        readings alone (in the states' units; inf where the Gramian is singular).
    measure : tuple of str
    """

    window: float
    starts: np.ndarray
    singular_values: np.ndarray
    rank: np.ndarray
    crb_std: np.ndarray
    measure: tuple[str, ...]

    def observable_fraction(self) -> dict[str, float]:
        """Per state, the fraction of windows where it is observable (CRB std below its scale)."""
        scales = np.array([OBSERVABILITY_SCALES[s] for s in STATES])
        ok = self.crb_std < scales[None, :]
        return {s: float(np.mean(ok[:, i])) if ok.shape[0] else 0.0 for i, s in enumerate(STATES)}

    def summary(self) -> dict:
        """JSON-ready: per state the observable fraction, the median CRB std, and a sentence."""
        frac = self.observable_fraction()
        med = {
            s: float(np.median(self.crb_std[:, i])) if self.crb_std.shape[0] else float("inf")
            for i, s in enumerate(STATES)
        }
        verdict = {s: _verdict(frac[s]) for s in STATES}
        return {
            "measure": list(self.measure),
            "window_s": self.window,
            "n_windows": int(self.starts.size),
            "rank_median": int(np.median(self.rank)) if self.rank.size else 0,
            "n_states": len(STATES),
            "states": {
                s: {
                    "observable_fraction": round(frac[s], 4),
                    "crb_std_median": _finite_or_none(med[s]),
                    "crb_std_unit": STATE_UNITS[s],
                    "verdict": verdict[s],
                }
                for s in STATES
            },
            "text": self.text(),
        }

    def text(self) -> str:
        """The report in words."""
        frac = self.observable_fraction()
        good = [s for s in STATES if frac[s] >= 0.9]
        weak = [s for s in STATES if 0.1 <= frac[s] < 0.9]
        bad = [s for s in STATES if frac[s] < 0.1]
        parts = [
            f"With {', '.join(self.measure)} measured, over {self.starts.size} windows of {self.window:g} s:"
        ]
        if good:
            parts.append(f"observable: {', '.join(good)}.")
        if weak:
            parts.append(f"only weakly observable (in part of the windows): {', '.join(weak)}.")
        if bad:
            parts.append(f"not observable: {', '.join(bad)}.")
        if "p" not in self.measure and "p" in weak + bad:
            parts.append(
                "The pressure level is not pinned by the speeds: without a pressure-dependent flow "
                "loss a common shift of p, TL and Td changes no speed; the estimate's band rests on "
                "the torques' prior spread."
            )
        return " ".join(parts)


def run_observer(
    model: ObserverModel,
    inputs: ObserverInputs,
    readings: ObserverReadings,
    *,
    measure: Sequence[str] = SENSORS,
    x0=None,
    P0=None,
    smooth: bool = True,
) -> ObserverResult:
    """Filter (and smooth) one run with the observer.

    Parameters
    ----------
    model : ObserverModel
    inputs : ObserverInputs
    readings : ObserverReadings
    measure : sequence of str
        Sensors the filter may use (subset of :data:`SENSORS`); the others are ignored.
    x0 : array_like (5,), optional
        Prior mean at sample 0 (ωp [rad/s], ωm [rad/s], p [Pa], TL [N·m], Td [N·m]); default
        :func:`initial_state` of the first readings.
    P0 : array_like (5, 5), optional
        Prior covariance at sample 0 [SI] (squares of the states' units); default
        :func:`initial_covariance`.
    smooth : bool
        Also run the Rauch–Tung–Striebel smoother (else ``x_smooth`` is NaN).

    Returns
    -------
    ObserverResult
    """
    measure = tuple(s for s in SENSORS if s in measure)
    seen = readings.only(measure)
    x0 = initial_state(model, inputs, seen) if x0 is None else np.asarray(x0, dtype=float)
    P0 = initial_covariance(model, seen) if P0 is None else np.asarray(P0, dtype=float)
    H = _measurement_matrix()
    step = np.array([1e-4, 1e-4, 1.0, 1e-3, 1e-3])
    res = kalman_filter(
        observer_transition,
        model.transition_args(inputs),
        x0,
        P0,
        model.process_covariance(),
        H,
        model.noise.reading_variance(),
        seen.y,
        seen.mask,
        fd_step=step,
        jacobian="forward",
    )
    if smooth:
        xs, Ps = rts_smoother(res)
    else:
        xs, Ps = np.full_like(res.x_filt, np.nan), np.full_like(res.P_filt, np.nan)
    return ObserverResult(res, xs, Ps, measure)


def initial_state(
    model: ObserverModel, inputs: ObserverInputs, readings: ObserverReadings
) -> np.ndarray:
    """Prior mean at sample 0: each measured state from its first reading, the pressure (when
    not measured) from the motor equation at rest with TL at its mean, the torques at their
    means.

    Parameters
    ----------
    model : ObserverModel
    inputs : ObserverInputs
    readings : ObserverReadings
    """
    p = model.params
    first = [
        readings.y[np.argmax(readings.mask[:, j]), j] if readings.mask[:, j].any() else np.nan
        for j in range(3)
    ]
    wp = first[1] if np.isfinite(first[1]) else 0.0
    wm = first[2] if np.isfinite(first[2]) else 0.0
    if np.isfinite(first[0]):
        pressure = first[0]
    else:
        dm = max(float(inputs.D_m[0]), 1e-9)
        pressure = float(inputs.p_return[0]) + (model.tl_mean + p.mu_m * wm) / (p.eta_tm * dm)
    return np.array([wp, wm, pressure, model.tl_mean, model.td_mean])


def initial_covariance(model: ObserverModel, readings: ObserverReadings) -> np.ndarray:
    """Prior covariance at sample 0 (diagonal): a measured state within a few reading
    standard deviations, an unmeasured speed within 50 rad/s, an unmeasured pressure within
    the torques' spread referred to the motor (``tl_std / (ηtm · Dm_max)``), the torques their
    stationary spread.

    Parameters
    ----------
    model : ObserverModel
    readings : ObserverReadings
    """
    r = model.noise.reading_variance()
    measured = readings.mask.any(axis=0)
    p = model.params
    dm_max = float(np.max(p.vm_disp))
    p_spread = model.noise.tl_std / (p.eta_tm * dm_max)
    var = [
        9.0 * r[1] + 4.0 if measured[1] else 50.0**2,
        9.0 * r[2] + 4.0 if measured[2] else 50.0**2,
        9.0 * r[0] if measured[0] else p_spread**2,
        model.noise.tl_std**2,
        model.noise.td_std**2,
    ]
    return np.diag(var)


def observability(
    result: KalmanResult,
    readings: ObserverReadings,
    model: ObserverModel,
    *,
    measure: Sequence[str] = SENSORS,
    window: float = 2.0,
) -> Observability:
    """Observability of the linearisation along the filtered trajectory, window by window.

    Over each window of ``window`` seconds the Gramian ``O = Σ_k Ψ_kᵀ Hᵀ R⁻¹ H Ψ_k`` sums, at
    every sample ``k`` where a sensor of ``measure`` delivered a reading, the information
    that reading carries about the state at the window's start (``Ψ_k = Φ_{k−1} ⋯ Φ_{k0}``,
    the filter's Jacobians of the transition). The torque states' decay toward their means is
    left out of ``Φ`` (``a`` set to 1): that pull is prior information, not measurement.

    Parameters
    ----------
    result : KalmanResult
        The filter's run (its Jacobians of the transition).
    readings : ObserverReadings
    model : ObserverModel
    measure : sequence of str
        Sensors counted (subset of :data:`SENSORS`).
    window : float
        Window length [s].

    Returns
    -------
    Observability
    """
    measure = tuple(s for s in SENSORS if s in measure)
    seen = readings.only(measure)
    n = result.valid
    w = max(int(round(window / model.dt)), 2)
    jac = np.array(result.jacobians[:n], copy=True)
    jac[:, _I_TL, _I_TL] = 1.0
    jac[:, _I_TD, _I_TD] = 1.0
    scales = np.array([OBSERVABILITY_SCALES[s] for s in STATES])
    rinv = 1.0 / model.noise.reading_variance()
    starts = np.arange(0, max(n - w + 1, 0), w)
    sv = np.empty((starts.size, 5))
    rank = np.empty(starts.size, dtype=np.int64)
    crb = np.empty((starts.size, 5))
    for i, k0 in enumerate(starts):
        gram = _window_gramian(jac, seen.mask, rinv, int(k0), int(k0 + w))
        scaled = gram * np.outer(scales, scales)
        s = np.linalg.svd(scaled, compute_uv=False)
        sv[i] = s
        rank[i] = int(np.sum(s > 1e-9 * max(s[0], 1e-300)))
        crb[i] = _crb_std(scaled) * scales
    return Observability(float(window), starts, sv, rank, crb, measure)


def simulate_observer_model(
    model: ObserverModel,
    inputs: ObserverInputs,
    x0,
    rng: np.random.Generator,
    *,
    reading_every: int = 10,
) -> tuple[np.ndarray, ObserverReadings]:
    """Simulate the stochastic model itself: states with process noise, noisy readings.

    Parameters
    ----------
    model : ObserverModel
    inputs : ObserverInputs
    x0 : array_like (5,)
        State at sample 0 (ωp [rad/s], ωm [rad/s], p [Pa], TL [N·m], Td [N·m]).
    rng : numpy Generator
    reading_every : int
        A speed reading every this many samples (10 at 100 Hz for the 10 Hz sensors).

    Returns
    -------
    x : ndarray (n, 5)
        True states (NaN from a sample outside the envelope on).
    readings : ObserverReadings
        Pressure every sample, speeds every ``reading_every`` samples, with the model's noise.
    """
    args = model.transition_args(inputs)
    q = np.sqrt(np.diag(model.process_covariance()))
    n = inputs.n
    x = np.empty((n, 5))
    x[0] = np.asarray(x0, dtype=float)
    for k in range(n - 1):
        x[k + 1] = observer_transition(x[k], k, args) + q * rng.standard_normal(5)
    r = np.sqrt(model.noise.reading_variance())
    y = x[:, [_I_P, _I_WP, _I_WM]] + r[None, :] * rng.standard_normal((n, 3))
    mask = np.zeros((n, 3), dtype=bool)
    mask[:, 0] = True
    mask[::reading_every, 1:] = True
    return x, ObserverReadings(y, mask)


def reading_rows(held: np.ndarray, hold: int) -> np.ndarray:
    """Rows where a sample-and-hold channel logged at a fast rate delivered a new reading.

    The readings fall on a grid of ``hold`` rows whose phase is that of the value changes
    (:func:`hstid.conditioning.held.update_phase`); a reading equal to the previous one is still a reading.

    Parameters
    ----------
    held : ndarray (n,)
        The logged staircase [SI].
    hold : int
        Rows per reading (fast rate / reading rate).

    Returns
    -------
    ndarray of int
        Row indices (empty if the channel never changes).
    """
    phase = update_phase(held, hold)
    if phase is None:
        return np.zeros(0, dtype=np.int64)
    return np.arange(phase, np.shape(held)[0], hold, dtype=np.int64)


@njit(cache=True)
def observer_transition(x, k, args):
    """The observer's state at sample ``k + 1`` from the state ``x`` (5,) at ``k``.

    ``args = (theta, eff, vpd, vps, vmd, vms, dp_cmd, dm, p_ret, dt, substeps, a_L, TL_mean,
    a_d, Td_mean)`` (:meth:`ObserverModel.transition_args`): the HST (eqs 3.13–3.15) over ``dt``
    seconds in ``substeps`` substeps of :func:`~hstid.physics.kernels.hst_substep` with the
    torque states held, then each torque's Gauss–Markov decay toward its mean. A state that
    leaves the physical envelope gives NaN (the filter stops there).

    Parameters
    ----------
    x : ndarray (5,)
        State at sample ``k`` (ωp [rad/s], ωm [rad/s], p [Pa], TL [N·m], Td [N·m]).
    k : int
        Sample.
    args : tuple
        The run's known inputs and the model's parameters (above).
    """
    theta, eff, vpd, vps, vmd, vms, dp_cmd, dm, p_ret, dt, n_sub, a_l, m_l, a_d, m_d = args
    s = np.empty(4)
    s[0] = x[0]
    s[1] = x[1]
    s[2] = x[2]
    s[3] = dp_cmd[k]
    h = dt / n_sub
    for _ in range(n_sub):
        hst_substep(s, dp_cmd[k], dm[k], p_ret[k], x[4], x[3], theta, eff, vpd, vps, vmd, vms, h)
    out = np.empty(5)
    if not in_envelope(s):
        out[:] = np.nan
        return out
    out[0] = s[0]
    out[1] = s[1]
    out[2] = s[2]
    out[3] = m_l + a_l * (x[3] - m_l)
    out[4] = m_d + a_d * (x[4] - m_d)
    return out


#: Effects the observer's transition cannot act with, and why.
UNSUPPORTED_EFFECTS = {
    "swashplate_lag": "the lag needs the actual pump displacement as a state, and the observer's states are "
    "omega_p, omega_m, p, T_L, T_d (its displacement follows the command at every sample)",
}


def delayed_command(d_cmd: np.ndarray, delay: float, dt: float) -> np.ndarray:
    """The pump command [m³/rad] read ``delay`` seconds late at each sample ``k·dt``, joined
    linearly between samples (:func:`~hstid.physics.effects.delayed_sample`); ``d_cmd`` itself
    when ``delay`` is 0.

    Parameters
    ----------
    d_cmd : ndarray (n,)
        Pump displacement command [m³/rad].
    delay : float
        Transport delay [s].
    dt : float
        Sample interval [s].
    """
    if delay <= 0.0:
        return d_cmd
    return np.array([delayed_sample(d_cmd, k * dt, delay, dt) for k in range(d_cmd.shape[0])])


# --------------------------------------------------------------------------- helpers


def _measurement_matrix() -> np.ndarray:
    H = np.zeros((3, 5))
    for j, s in enumerate(SENSORS):
        H[j, SENSOR_STATE[s]] = 1.0
    return H


def _window_gramian(
    jac: np.ndarray, mask: np.ndarray, rinv: np.ndarray, k0: int, k1: int
) -> np.ndarray:
    """``Σ_{k0 ≤ k < k1} Ψ_kᵀ Hᵀ R⁻¹ H Ψ_k`` for the readings present (see :func:`observability`)."""
    psi = np.eye(5)
    gram = np.zeros((5, 5))
    idx = [SENSOR_STATE[s] for s in SENSORS]
    for k in range(k0, k1):
        for j in range(3):
            if mask[k, j]:
                row = psi[idx[j]]
                gram += rinv[j] * np.outer(row, row)
        psi = jac[k] @ psi
    return gram


def _crb_std(gram: np.ndarray) -> np.ndarray:
    """``sqrt(diag(O⁻¹))``, inf for the states in a (numerically) singular direction of ``O``."""
    w, v = np.linalg.eigh(0.5 * (gram + gram.T))
    top = max(float(w[-1]), 1e-300)
    good = w > 1e-12 * top
    inv = (v[:, good] / w[good]) @ v[:, good].T
    var = np.diag(inv).copy()
    # A state with any weight in a null direction cannot be pinned.
    null = np.sum(v[:, ~good] ** 2, axis=1) > 1e-6
    var[null] = np.inf
    return np.sqrt(np.maximum(var, 0.0))


def _diag_std(P: np.ndarray) -> np.ndarray:
    return np.sqrt(np.maximum(np.diagonal(P, axis1=1, axis2=2), 0.0))


def _verdict(fraction: float) -> str:
    if fraction >= 0.9:
        return "observable"
    if fraction >= 0.1:
        return "weakly observable"
    return "not observable"


def _finite_or_none(v: float):
    return float(v) if np.isfinite(v) else None
