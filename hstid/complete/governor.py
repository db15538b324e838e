"""A governor-shaped engine-torque model for the complete model's loop (``[greybox] td_model = "governor"``).

The thesis's engine is a torque source on the pump shaft (§3.2) whose own control box holds
the speed Komatsu's box asks for: "a drop in speed will make the engine work harder to regain
the reference speed" (§3.2); that internal control is why the black-box pump models of
§6.3.1 fail. A black-box Td model on (Dp, Δp) never sees that speed error, so in the loop the
large hand-tuned pump friction μp = 10 N·m·s/rad (Appendix C.3) has to stand in for the
governor's proportional action. This model puts the governor itself in the loop:

    T(k+1) = T(k) + a · (sat(kp·e(k) + I(k)) − T(k)),   a = 1 − exp(−dt/τ)
    e(k) = ref(i_p(k)) · (1 − droop·T(k)) − ωp(k),       I(k+1) = I(k) + ki·e(k)·dt  (not while saturated)

with ``ref`` a piecewise-linear map of the pump current through a few knots (the control box's
pedal map is unknown to the model, only its effect; the current is the pedal's image), and
ωp the *simulated* pump speed in the loop (:func:`hstid.physics.closed_loop.governor_step`).

Fit (:func:`fit_governor`): least squares of the governor driven by the **measured** ωp and
i_p against the engine torque the data imply. The data give only the net pump-shaft torque
``Td − μp ωp − Kp = Dp Δp / ηtp + Jpd dωp/dt`` (eq 3.13); the probable Td of eq 6.3 adds the
assumed ``μp_probable ωp + Kp``. With ``friction = "fixed"`` the governor is fitted on the
probable Td itself, so it is the engine torque for the model's own μp (the config's); with
``friction = "fit"`` the viscous friction ``mu_p`` is a parameter of the same least squares
(target ``Td_probable − (μp_probable − μp)·ωp``); in the loop the governor then adds
``(μp_probable − μp)·ωp`` to its engine torque, so the complete model, which keeps the
config's μp, acts with the fitted μp (eq 3.13 only sees ``Td − μp ωp``). ``kp`` and μp both multiply ωp; what
separates them is that kp also multiplies the reference (which the integral pins) and acts
through the torque lag and the limits, so the split is weakly determined: the standard errors
say how weakly.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import least_squares

from ..physics.closed_loop import (
    GOV_DROOP,
    GOV_KI,
    GOV_KP,
    GOV_SHIFT,
    GOV_TAU,
    GOV_TMAX,
    GOV_TMIN,
    N_GOV_PARAMS,
    governor_series,
)
from .loops import GovernorLoopModel

__all__ = [
    "GovernorData",
    "GovernorTdModel",
    "fit_governor",
    "GOVERNOR_INPUTS",
]

#: What the governor reads (for records): the simulated pump speed and the pump current.
GOVERNOR_INPUTS = ("omega_p", "i_p")

#: Default box of each fitted parameter.
_BOUNDS = {
    "kp": (-200.0, 500.0),  # N·m·s/rad; may be negative in probable-Td space with a large μp
    "ki": (0.0, 5000.0),  # N·m/rad
    "tau": (0.0, 2.0),  # s
    "droop": (-2e-3, 2e-3),  # 1/(N·m)
    "mu_p": (0.0, 50.0),  # N·m·s/rad
    "t_max": (1.0, 1e5),  # N·m
}


@dataclass(frozen=True)
class GovernorData:
    """One run for the governor fit: measured pump speed [rad/s], pump current [A], probable Td
    [N·m], sample interval [s]."""

    omega_p: np.ndarray
    i_p: np.ndarray
    T_d: np.ndarray
    dt: float
    name: str = ""

    def __post_init__(self) -> None:
        n = np.asarray(self.omega_p).shape[0]
        for k in ("omega_p", "i_p", "T_d"):
            v = np.ascontiguousarray(getattr(self, k), dtype=float).reshape(-1)
            if v.shape != (n,) or not np.all(np.isfinite(v)):
                raise ValueError(f"GovernorData {self.name!r}: {k} must be finite with {n} samples")
            object.__setattr__(self, k, v)
        if n < 2 or not self.dt > 0:
            raise ValueError(f"GovernorData {self.name!r}: needs two samples and dt > 0")


@dataclass(frozen=True)
class GovernorTdModel:
    """A fitted governor Td model (see the module docstring).

    Attributes
    ----------
    loop : GovernorLoopModel
        Parameters, reference knots and the pump map's inverse (what the kernel runs).
    mu_p : float
        Pump viscous friction [N·m·s/rad] the governor's torque is the engine torque for. The
        loop adds ``(mu_p_probable − mu_p)·ωp`` to it (``GOV_SHIFT``), so the complete model
        runs with the config's μp and acts as if its pump friction were ``mu_p``.
    mu_p_probable : float
        μp of the probable Td it was fitted on (eq 6.3, ``[friction] pump_viscous``).
    info : dict
        Fit record: free names, estimates, standard errors, fit %, cost.
    """

    loop: GovernorLoopModel
    mu_p: float
    mu_p_probable: float
    info: dict[str, Any] = field(default_factory=dict)
    family: str = "governor"
    max_lag: int = 0

    def governor_loop(self) -> GovernorLoopModel:
        """The compiled loop model (:func:`hstid.complete.loops.td_loop_model` calls this)."""
        return self.loop

    @property
    def input_names(self) -> tuple[str, ...]:
        return GOVERNOR_INPUTS

    def engine_torque(self, omega_p, i_p, dt: float, torque0: float) -> np.ndarray:
        """The governor driven by a given speed series (e.g. the measured ωp) [N·m], started at
        ``torque0``.

        Parameters
        ----------
        omega_p : ndarray (n,)
            Pump speed [rad/s].
        i_p : ndarray (n,)
            Pump current [A].
        dt : float
            Sample interval [s].
        torque0 : float
            Starting torque [N·m].
        """
        w = np.ascontiguousarray(omega_p, dtype=float)
        out = np.empty_like(w)
        governor_series(
            w,
            np.ascontiguousarray(i_p, dtype=float),
            float(torque0),
            self.loop.params,
            self.loop.knots_i,
            self.loop.knots_w,
            float(dt),
            out,
        )
        return out

    def probable_td(self, omega_p, i_p, dt: float, td0: float) -> np.ndarray:
        """The model's Td in the probable Td's terms (eq 6.3 with ``mu_p_probable``), started at
        the probable ``td0``.

        Parameters
        ----------
        omega_p : ndarray (n,)
            Pump speed [rad/s].
        i_p : ndarray (n,)
            Pump current [A].
        dt : float
            Sample interval [s].
        td0 : float
            Probable Td at sample 0 [N·m].
        """
        w = np.asarray(omega_p, dtype=float)
        shift = float(self.loop.params[GOV_SHIFT])
        return self.engine_torque(w, i_p, dt, td0 - shift * w[0]) + shift * w

    def fit_percent(self, data: GovernorData) -> float:
        """Fit % of :meth:`probable_td` (driven by the measured ωp and i_p) to the probable Td.

        Parameters
        ----------
        data : GovernorData
            One run's measured ωp, i_p and probable Td.
        """
        y = data.T_d
        yh = self.probable_td(data.omega_p, data.i_p, data.dt, y[0])
        den = np.linalg.norm(y - y.mean())
        return float(100.0 * (1.0 - np.linalg.norm(yh - y) / den)) if den > 0 else float("nan")

    def describe(self) -> dict[str, Any]:
        gp = self.loop.params
        return {
            "family": "governor",
            "input_names": list(GOVERNOR_INPUTS),
            "kp": float(gp[GOV_KP]),
            "ki": float(gp[GOV_KI]),
            "tau": float(gp[GOV_TAU]),
            "droop": float(gp[GOV_DROOP]),
            "t_min": float(gp[GOV_TMIN]),
            "t_max": float(gp[GOV_TMAX]),
            "reference_current_a": self.loop.knots_i.tolist(),
            "reference_rpm": (self.loop.knots_w * 30.0 / np.pi).tolist(),
            "current_map": list(self.loop.current_map),
            "mu_p": float(self.mu_p),
            "mu_p_probable": float(self.mu_p_probable),
            "fit": dict(self.info),
        }

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "governor/params": self.loop.params.copy(),
            "governor/knots_i": self.loop.knots_i.copy(),
            "governor/knots_w": self.loop.knots_w.copy(),
            "governor/current_map": np.asarray(self.loop.current_map, dtype=float),
            "governor/mu_p": np.array([self.mu_p, self.mu_p_probable]),
        }

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], description: Mapping[str, Any] | None = None
    ) -> "GovernorTdModel":
        """The model stored by :meth:`to_arrays`.

        Parameters
        ----------
        arrays : mapping of str -> ndarray
            The stored arrays (optionally prefixed ``governor/``), in their stored units [SI].
        description : mapping, optional
            The stored description; its ``"fit"`` entry becomes the fit record.
        """
        a = {k.removeprefix("governor/"): np.asarray(v) for k, v in arrays.items()}
        loop = GovernorLoopModel(
            a["params"], a["knots_i"], a["knots_w"], tuple(a["current_map"].tolist())
        )
        mu = a["mu_p"].reshape(-1)
        return cls(loop, float(mu[0]), float(mu[1]), dict((description or {}).get("fit", {})))


def fit_governor(
    data: Sequence[GovernorData],
    *,
    current_map: tuple[float, float, float],
    mu_p_probable: float,
    knots: int = 3,
    friction: str = "fixed",
    lag: bool = True,
    droop: bool = True,
    torque_min: float = -1e5,
    torque_max: float = 1e5,
    fit_torque_max: bool = False,
    start: Mapping[str, float] | None = None,
    max_nfev: int = 200,
) -> GovernorTdModel:
    """Least squares of the governor driven by the measured ωp and i_p against the probable Td.

    Parameters
    ----------
    data : sequence of GovernorData
        Training runs.
    current_map : (i0, di_dD, D_max)
        Pump current from the command, stored with the model (:func:`hstid.configure.current_map_from_config`).
    mu_p_probable : float
        μp of the probable Td [N·m·s/rad] (eq 6.3).
    knots : int
        Knots of the speed reference, at the 5–95 % quantiles of the training currents (1: a
        constant reference).
    friction : {"fixed", "fit"}
        ``"fit"``: μp is fitted with the governor (module docstring).
    lag, droop : bool
        Fit the torque time constant / the droop (else 0).
    torque_min, torque_max : float
        Torque limits [N·m] (engine-torque terms).
    fit_torque_max : bool
        Fit the upper torque limit.
    start : mapping, optional
        Start values (``kp``, ``ki``, ``tau``, ``droop``, ``mu_p``, ``t_max``).
    max_nfev : int
        scipy's evaluation limit.

    Returns
    -------
    GovernorTdModel
    """
    data = list(data)
    if not data:
        raise ValueError("fit_governor needs at least one run")
    if friction not in ("fixed", "fit"):
        raise ValueError(f"friction must be 'fixed' or 'fit', got {friction!r}")
    knots = int(knots)
    if knots < 1:
        raise ValueError("knots must be at least 1")
    k_i = _reference_knots(np.concatenate([d.i_p for d in data]), knots)
    names = ["kp", "ki"] + (["tau"] if lag else []) + (["droop"] if droop else [])
    names += (
        [f"ref[{j}]" for j in range(knots)]
        + (["mu_p"] if friction == "fit" else [])
        + (["t_max"] if fit_torque_max else [])
    )
    w0 = float(np.median(np.concatenate([d.omega_p for d in data])))
    vec0, lo, hi, scale = _start_and_box(names, start, w0, mu_p_probable, torque_max)
    ref_cols = [names.index(f"ref[{j}]") for j in range(knots)]
    y_all = np.concatenate([d.T_d for d in data])
    y_scale = float(np.std(y_all)) or 1.0

    def unpack(v):
        p = dict(zip(names, v))
        gp = np.zeros(N_GOV_PARAMS)
        gp[GOV_KP], gp[GOV_KI] = p["kp"], p["ki"]
        gp[GOV_TAU] = p.get("tau", 0.0)
        gp[GOV_DROOP] = p.get("droop", 0.0)
        gp[GOV_TMIN], gp[GOV_TMAX] = float(torque_min), p.get("t_max", float(torque_max))
        mu = p.get("mu_p", float(mu_p_probable))
        gp[GOV_SHIFT] = float(mu_p_probable) - mu
        return gp, np.asarray(v)[ref_cols], mu

    def model_of(v, info=None):
        gp, kw, mu = unpack(v)
        return GovernorTdModel(
            GovernorLoopModel(gp, k_i, kw, current_map), mu, float(mu_p_probable), info or {}
        )

    def residuals(v):
        m = model_of(v)
        out = []
        for d in data:
            out.append(m.probable_td(d.omega_p, d.i_p, d.dt, d.T_d[0]) - d.T_d)
        r = np.concatenate(out) / y_scale
        return np.clip(np.nan_to_num(r, nan=1e6, posinf=1e6, neginf=-1e6), -1e6, 1e6)

    sol = least_squares(
        residuals, vec0, bounds=(lo, hi), x_scale=scale, max_nfev=max_nfev, method="trf"
    )
    r = sol.fun
    J = sol.jac
    # cov = σ² (JᵀJ)⁻¹ on the normalised residuals (white-noise assumption: optimistic).
    sigma2 = float(r @ r) / max(r.size - len(names), 1)
    se = np.sqrt(np.clip(np.diag(np.linalg.pinv(J.T @ J) * sigma2), 0.0, None))
    tmp = model_of(sol.x)
    fits = {d.name or str(i): tmp.fit_percent(d) for i, d in enumerate(data)}
    info = {
        "names": names,
        "estimates": dict(zip(names, map(float, sol.x))),
        "std_errors": dict(zip(names, map(float, se))),
        "fit_percent": fits,
        "cost": float(sol.cost),
        "nfev": int(sol.nfev),
        "success": bool(sol.success),
        "friction": friction,
        "criterion": "least squares of the governor driven by the measured omega_p and i_p against the probable Td",
        "at_bounds": [
            n for n, v, a, b in zip(names, sol.x, lo, hi) if np.isclose(v, a) or np.isclose(v, b)
        ],
    }
    return model_of(sol.x, info)


def _reference_knots(i_all: np.ndarray, knots: int) -> np.ndarray:
    """Pump-current knots of the speed reference [A]: the 5–95 % quantiles of the training
    currents (the median for a single knot)."""
    if knots == 1:
        return np.array([float(np.median(i_all))])
    k_i = np.quantile(i_all, np.linspace(0.05, 0.95, knots))
    if np.any(np.diff(k_i) <= 0.0):
        raise ValueError(f"the training pump currents do not spread over {knots} distinct knots")
    return k_i


def _start_and_box(names, start, w0: float, mu_p_probable: float, torque_max: float):
    """Start vector, bounds and scales of the governor's unknowns ``names``: the defaults
    (``kp`` 5, ``ki`` 20, ``tau`` 0.05 s, no droop, μp of the probable Td, the torque limit,
    every reference knot at the median pump speed ``w0`` [rad/s]) overridden by ``start``,
    kept strictly inside :data:`_BOUNDS`."""
    x0 = {
        "kp": 5.0,
        "ki": 20.0,
        "tau": 0.05,
        "droop": 0.0,
        "mu_p": float(mu_p_probable),
        "t_max": float(torque_max),
    }
    x0.update({k: float(v) for k, v in dict(start or {}).items()})
    vec0 = np.array([x0[n] if n in x0 else w0 for n in names])
    lo = np.array([_BOUNDS[n][0] if n in _BOUNDS else 0.0 for n in names])
    hi = np.array([_BOUNDS[n][1] if n in _BOUNDS else 1000.0 for n in names])
    vec0 = np.clip(vec0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    scale = np.array([max(abs(v), 1e-3 * (b - a)) for v, a, b in zip(vec0, lo, hi)])
    return vec0, lo, hi, scale
