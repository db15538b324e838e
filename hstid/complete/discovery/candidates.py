"""The candidate effects of discovery: for each effect of :data:`hstid.physics.effects.EFFECTS`,
the parameters a fit frees, the probe values of the screen, the hand-made regressor reported
beside the screen, and whether the effect can be identified at all from these signals."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

from ...physics.effects import EFFECTS, RATE_NEVER

__all__ = [
    "Candidate",
    "CANDIDATES",
    "NOT_IDENTIFIABLE",
    "REGRESSORS",
    "regressor",
    "configured_effects",
    "effect_defaults",
    "at_estimates",
]

_NOT_ID_REASON = (
    "not identifiable from these signals: {where}, so the back-calculated {torque} (eq {eq}) "
    "already contains whatever this friction does; an extra friction in the model only "
    "contradicts the torque it is driven by (thesis §6.4.2 notes this for Tfm)"
)

#: Effect name -> why it cannot be identified here.
NOT_IDENTIFIABLE = {
    "coulomb_friction": _NOT_ID_REASON.format(
        where="Coulomb friction on the motor shaft acts inside the motor torque balance "
        "(eq 3.12) and on the pump shaft inside the pump torque balance (eq 3.5)",
        torque="load torque TL and engine torque Td",
        eq="6.5 and 6.3",
    ),
}


@dataclass(frozen=True)
class Candidate:
    """One candidate effect as discovery uses it.

    Attributes
    ----------
    name : str
        Effect name in :data:`hstid.physics.effects.EFFECTS`.
    free : tuple of str
        Its parameters estimated in a fit (user units, as in the effect's spec); the others
        stay at the effect's defaults.
    probes : callable
        ``probes(p_bar) -> list of dict``: probe values of the free parameters for the screen,
        given the training pressures [bar] (thresholds are placed by data).
    regressor : str
        Description of the hand-made regressor (:func:`regressor`).
    identifiable : bool
        False for an effect whose action lies inside a back-calculated torque
        (:data:`NOT_IDENTIFIABLE`): screened and reported, never fitted or accepted.
    reason : str
        Why it is not identifiable (empty when it is).
    """

    name: str
    free: tuple[str, ...]
    probes: Callable[[np.ndarray], list[dict[str, float]]]
    regressor: str
    identifiable: bool = True
    reason: str = ""


def _quantiles_bar(p_bar: np.ndarray, qs: tuple[float, ...]) -> list[float]:
    """Percentiles ``qs`` of the pressures ``p_bar`` [bar], inside 60–590 bar."""
    return [float(np.clip(np.percentile(p_bar, q), 60.0, 590.0)) for q in qs]


#: The vocabulary, in :data:`~hstid.physics.effects.EFFECTS` order.
CANDIDATES: dict[str, Candidate] = {
    c.name: c
    for c in (
        Candidate(
            "swashplate_lag",
            ("tau",),
            lambda p: [{"tau": v, "rate": RATE_NEVER} for v in (0.03, 0.1, 0.3)],
            "dDp/dt",
        ),
        Candidate(
            "pressure_override",
            ("p_set_bar", "band_bar"),
            lambda p: [{"p_set_bar": v, "band_bar": 30.0} for v in _quantiles_bar(p, (80, 93, 99))],
            "(p - p99)+",
        ),
        Candidate(
            "relief_valve",
            ("p_crack_bar", "gain"),
            lambda p: [
                {"p_crack_bar": v, "gain": 1.5e-9} for v in _quantiles_bar(p, (85, 95, 99.5))
            ],
            "(p - p99)+",
        ),
        Candidate(
            "coulomb_friction",
            ("motor",),
            lambda p: [{"motor": v} for v in (20.0, 40.0, 80.0)],
            "sign(omega_m)",
            identifiable=False,
            reason=NOT_IDENTIFIABLE["coulomb_friction"],
        ),
        Candidate(
            "leakage", ("coeff",), lambda p: [{"coeff": v} for v in (3e-12, 1e-11, 3e-11)], "dp"
        ),
        Candidate(
            "air_in_oil",
            ("fraction",),
            lambda p: [{"fraction": v} for v in (0.01, 0.05, 0.15)],
            "1/p * dp/dt",
        ),
        Candidate(
            "delay",
            ("time",),
            lambda p: [{"time": v} for v in (*np.arange(0.01, 0.205, 0.01), 0.25, 0.3)],
            "dDp/dt",
        ),
        Candidate(
            "displacement_sag",
            ("per_bar",),
            lambda p: [{"per_bar": v} for v in (2e-4, 5e-4, 1e-3)],
            "Dp*dp",
        ),
    )
}

#: Effect name -> description of its hand-made regressor (correlated with the p residual).
REGRESSORS = {c.name: c.regressor for c in CANDIDATES.values()}


def regressor(name: str, s: Mapping[str, np.ndarray], dt: float) -> np.ndarray:
    """Hand-made regressor of effect ``name`` from the measured signals ``s`` (SI), sample
    interval ``dt`` [s]; what each one is: :data:`REGRESSORS`.

    Parameters
    ----------
    name : str
        Effect name.
    s : mapping of str -> ndarray (n,)
        Measured signals by name [SI].
    dt : float
        Sample interval [s].
    """
    p = s["dp"] + s["p_return"]
    if name in ("swashplate_lag", "delay"):
        return np.gradient(s["D_p"], dt)
    if name in ("pressure_override", "relief_valve"):
        return np.maximum(p - np.percentile(p, 99 if name == "relief_valve" else 90), 0.0)
    if name == "coulomb_friction":
        return np.sign(s["omega_m"])
    if name == "leakage":
        return s["dp"]
    if name == "air_in_oil":
        return np.gradient(p, dt) / np.maximum(p, 1e5)
    if name == "displacement_sag":
        return s["D_p"] * s["dp"]
    raise KeyError(name)


def configured_effects(config, estimates: Mapping[str, float]) -> dict[str, dict[str, float]]:
    """The effects of ``[greybox.effects]`` of ``config``: name -> every parameter's value (user
    units), the effect's default where the table gives none, the estimate (``name.param`` in
    ``estimates``) where ``[greybox] free`` names it.

    Parameters
    ----------
    config : Config
    estimates : mapping of str -> float
        Estimated parameters by name [user units of each parameter].
    """
    table = config.greybox.effects or {}
    from_config = {n: {**effect_defaults(n), **table[n]} for n in CANDIDATES if n in table}
    return at_estimates(from_config, estimates)


def at_estimates(
    effects: Mapping[str, Mapping[str, float]], estimates: Mapping[str, float]
) -> dict[str, dict[str, float]]:
    """``effects`` (name -> parameter -> value, user units) with each parameter estimated
    (``name.param`` in ``estimates``) set to its estimate, clipped to the parameter's bounds.

    Parameters
    ----------
    effects : mapping of str -> mapping of str -> float
        Effect name -> parameter -> value [user units of each parameter].
    estimates : mapping of str -> float
        Estimated parameters by ``name.param`` [user units of each parameter].
    """
    return {
        n: {
            p: (
                float(np.clip(estimates[f"{n}.{p}"], *_bounds(n, p)))
                if f"{n}.{p}" in estimates
                else v
            )
            for p, v in vals.items()
        }
        for n, vals in effects.items()
    }


def effect_defaults(name: str) -> dict[str, float]:
    """Every parameter of effect ``name`` at its default (user units).

    Parameters
    ----------
    name : str
        Effect name.
    """
    return {p.name: p.default for p in EFFECTS[name].params}


def _bounds(name: str, param: str) -> tuple[float, float]:
    p = next(x for x in EFFECTS[name].params if x.name == param)
    return p.lo, p.hi
