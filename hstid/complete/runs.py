"""The complete model's view of a run: a torque-stage :class:`~hstid.data.Run` (SI signals at
100 Hz, with the probable torques of eqs 6.3 and 6.5) read into the inputs of the simulation
(:class:`~hstid.complete.inputs.GreyBoxInputs`), of the governor fit
(:class:`~hstid.complete.governor.GovernorData`) and of the observer
(:class:`~hstid.complete.observer.ObserverInputs`, :class:`~hstid.complete.observer.ObserverReadings`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from ..data import Run
from ..physics.torques import smoothed_derivative
from .governor import GovernorData
from .inputs import GreyBoxInputs
from .loops import current_from_command
from .observer import ObserverInputs, ObserverReadings, reading_rows

__all__ = [
    "greybox_inputs",
    "governor_data",
    "observer_inputs",
    "observer_readings",
    "torque_means",
]


def greybox_inputs(
    run: Run,
    *,
    consistent_T_L: bool = False,
    derivative_window: float = 0.5,
    derivative_polyorder: int = 2,
) -> GreyBoxInputs:
    """The complete model's inputs and measured outputs for one torque-stage run (SI).

    ``i_p`` (the pump current, a governor Td model's input) is passed when the run carries it;
    a torque-stage run does not, and the governor reads it back from ``D_p`` through the
    inverse of the pump map it was fitted with.

    With ``consistent_T_L`` the model recomputes TL from the measurement with its own
    parameters (``[greybox] tl_source = "consistent"``, see :class:`GreyBoxInputs`); the motor
    acceleration it needs is the Savitzky–Golay derivative of the measured ωm over
    ``derivative_window`` seconds with a polynomial of order ``derivative_polyorder``.

    Parameters
    ----------
    run : Run
        Torque-stage run.
    consistent_T_L : bool
        Recompute TL from the measurement with the model's parameters.
    derivative_window : float
        Savitzky–Golay window of the motor acceleration [s].
    derivative_polyorder : int
        Its polynomial order.
    """
    s = run.signals
    alpha_m = (
        smoothed_derivative(s["omega_m"], run.fs, derivative_window, derivative_polyorder)
        if consistent_T_L
        else None
    )
    return GreyBoxInputs(
        run.t - run.t[0],
        s["D_p"],
        s["D_m"],
        s["p_return"],
        s["T_L"],
        omega_p=s["omega_p"],
        omega_m=s["omega_m"],
        p=s["dp"] + s["p_return"],
        T_d=s["T_d"],
        alpha_m=alpha_m,
        consistent_T_L=consistent_T_L,
        name=run.name,
        i_p=s.get("i_p"),
    )


def governor_data(run: Run, current_map: Sequence[float]) -> GovernorData:
    """The governor fit's data of one torque-stage run: measured ωp, the pump current (the run's
    ``i_p``, else read back from ``D_p`` through ``current_map`` = ``(i0 [A], di_dD
    [A/(m³/rad)], D_max [m³/rad])``), the probable Td.

    Parameters
    ----------
    run : Run
        Torque-stage run.
    current_map : (i0, di_dD, D_max)
        Affine pump map [A], [A/(m³/rad)], [m³/rad].
    """
    s = run.signals
    i_p = s["i_p"] if "i_p" in s else current_from_command(s["D_p"], current_map)
    return GovernorData(s["omega_p"], i_p, s["T_d"], 1.0 / run.fs, run.name)


def observer_inputs(run: Run) -> ObserverInputs:
    """The observer's known inputs from a torque-stage run (SI).

    Parameters
    ----------
    run : Run
        Torque-stage run.
    """
    s = run.signals
    return ObserverInputs(
        np.asarray(s["D_p"], float), np.asarray(s["D_m"], float), np.asarray(s["p_return"], float)
    )


def observer_readings(run: Run, ingested: Run, rate_hz: Mapping[str, float]) -> ObserverReadings:
    """Readings at the torque run's samples: p every sample, each speed at the sample nearest
    the instant its new reading arrived in the ingest artifact's held values.

    Parameters
    ----------
    run : Run
        Torque-stage run (100 Hz after decimation): ``dp + p_return`` is the pressure reading.
    ingested : Run
        Ingest-stage run of the same file (raw rate, held speeds in rad/s).
    rate_hz : mapping
        Reading rate of ``omega_p`` and ``omega_m`` [Hz] (``[filter.channels.n_p] hold_rate_hz`` …).
    """
    s = run.signals
    n = run.t.size
    dt = 1.0 / run.fs
    y = np.full((n, 3), np.nan)
    mask = np.zeros((n, 3), dtype=bool)
    y[:, 0] = s["dp"] + s["p_return"]
    mask[:, 0] = np.isfinite(y[:, 0])
    for j, name in ((1, "omega_p"), (2, "omega_m")):
        held = np.asarray(ingested.signals[name], float)
        rate = float(rate_hz[name])
        rows = (
            reading_rows(held, int(round(ingested.fs / rate))) if rate > 0 else np.arange(held.size)
        )
        k = np.rint((ingested.t[rows] - run.t[0]) / dt).astype(np.int64)
        inside = (k >= 0) & (k < n)
        k, rows = k[inside], rows[inside]
        y[k, j] = held[rows]
        mask[k, j] = True
    return ObserverReadings(y, mask)


def torque_means(
    params, runs: Sequence[Run], *, pump_gain: float = 1.0, pump_offset: float = 0.0
) -> tuple[float, float]:
    """Mean TL and Td [N·m] over ``runs``: eqs 6.5 and 6.3 (§6.4) with ``params``, inertia left out.

    ``TL = ηtm Dm Δp − μm ωm − Km sign ωm``, ``Td = μp ωp + Kp sign ωp + Dp Δp / ηtp`` with the
    pump displacement corrected as the model uses it (``pump_gain · Dp + pump_offset · Dp_max``).

    Parameters
    ----------
    params : HstParams
        Transmission parameters (SI).
    runs : sequence of Run
        Torque-stage runs (SI signals ``dp`` [Pa], ``omega_p``, ``omega_m`` [rad/s], ``D_p``,
        ``D_m`` [m³/rad]).
    pump_gain : float
        Gain of the pump-map correction [1].
    pump_offset : float
        Offset of the pump-map correction, a fraction of ``Dp_max`` [1].
    """
    tl, td = [], []
    for r in runs:
        s = r.signals
        dp, wp, wm = s["dp"], s["omega_p"], s["omega_m"]
        d_p = np.clip(pump_gain * s["D_p"] + pump_offset * params.D_p_max, 0.0, params.D_p_max)
        tl.append(params.eta_tm * s["D_m"] * dp - params.mu_m * wm - params.K_m * np.sign(wm))
        td.append(params.mu_p * wp + params.K_p * np.sign(wp) + d_p * dp / params.eta_tp)
    return float(np.mean(np.concatenate(tl))), float(np.mean(np.concatenate(td)))
