"""Hidden effects: the named vocabulary of things the thesis's model leaves out.

Each effect is a small final class with

- ``name`` — its name on the command line and in artifacts,
- ``params`` — its parameters, each with a default (the value ``--effect NAME`` uses), a
  neutral value (the effect is off), a unit and bounds,
- ``slot`` — where its parameters sit in the flat *effect vector* the kernels take,
- ``kernel`` — the ``@njit`` function it contributes to the step in
  :mod:`hstid.physics.kernels`.

The kernels always call every effect's function; an effect that is absent has its neutral
parameters in the vector and its function is then the identity. That keeps the kernel one
compiled loop (no dispatch on types inside numba) while each effect stays a separate,
testable piece that the grey-box model can switch on in the *model* by building
an effect vector with :func:`effect_vector`.

Parameter names follow the config convention: SI unless the name carries its unit
(``p_set_bar``, ``per_bar``). ``from_spec`` converts to SI.

============== ============================ ==================================================
name           parameters (default)         what it does
============== ============================ ==================================================
swashplate_lag tau=0.1 s, rate=4 /s         first-order lag (time constant ``tau``) and rate
                                            limit (``rate`` full strokes per second) between
                                            the commanded and the actual pump displacement
                                            (§2.3, §3.7 neglect it)
pressure_over  p_set_bar=300, band_bar=30   pump displacement falls linearly to zero between
 ride                                       ``p_set`` and ``p_set + band`` (§6.1.1)
relief_valve   p_crack_bar=340,             a second, lower relief valve (the 415 bar safety
               gain=1.5e-9 m³/(s·Pa)        valve is always in the plant, §6.1.2)
coulomb_fric   motor=40 N·m, pump=0 N·m     Coulomb friction ``K sign(ω)`` on the motor
 tion                                       (eq 3.12) and/or the pump shaft (eq 3.5)
leakage        coeff=1e-11 m³/(s·Pa)        laminar leakage ``Ql = coeff·Δp`` from the high
                                            side (eq 3.8, set to zero in §6.1.2)
air_in_oil     fraction=0.05, kappa=1.4     entrained air (volume fraction at 1 bar) makes
                                            the effective bulk modulus pressure dependent
delay          time=0.05 s                  transport delay of the pump command (read
                                            between samples by linear interpolation)
displacement_  per_bar=5e-4 /bar            pump displacement falls by ``per_bar`` of itself
 sag                                        per bar of Δp (swashplate pushed back by load)
============== ============================ ==================================================
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from numba import njit

from ..errors import InputError
from ..units import PA_PER_BAR

__all__ = [
    "EffectParam",
    "Effect",
    "SwashplateLag",
    "PressureOverride",
    "ReliefValve",
    "CoulombFriction",
    "Leakage",
    "AirInOil",
    "Delay",
    "DisplacementSag",
    "EFFECTS",
    "N_EFFECT_PARAMS",
    "EFFECT_PARAM_NAMES",
    "effect_vector",
    "neutral_effect_vector",
    "parse_effects",
    "effects_from_vector",
    "swashplate_lag_step",
    "override_factor",
    "relief_flow_terms",
    "coulomb_torque",
    "leakage_conductance",
    "air_bulk_modulus",
    "delayed_sample",
    "sag_factor",
]

#: Pressure of the entrained air's reference state (1 bar absolute) [Pa].
P_ATM = 1.0e5
#: Effectively "never": the neutral pressure of a valve that is absent [Pa].
P_NEVER = 1.0e12
#: Effectively "instant": the neutral rate limit [1/s].
RATE_NEVER = 1.0e12


@dataclass(frozen=True)
class EffectParam:
    """One effect parameter as the user writes it.

    Attributes
    ----------
    name : str
        Name in a spec (``p_set_bar``).
    default : float
        Value when the effect is named without this parameter, in the user unit.
    neutral : float
        Value meaning "off", in SI.
    unit : str
        User unit (``"bar"``, ``"s"``, ``"N*m"``, ``"m3/(s*Pa)"``, ``"1"``).
    lo, hi : float
        Bounds in the user unit (the grey-box optimiser's box, too).
    to_si : float
        Factor from the user unit to SI.
    """

    name: str
    default: float
    neutral: float
    unit: str
    lo: float
    hi: float
    to_si: float = 1.0


class Effect:
    """An effect with its parameter values (SI). Build with the subclass or :meth:`from_spec`.

    Subclasses are final: they set ``name``, ``params``, ``slot``, ``kernel`` and a docstring.
    """

    name: ClassVar[str] = ""
    params: ClassVar[tuple[EffectParam, ...]] = ()
    slot: ClassVar[int] = 0
    kernel: ClassVar[object] = None

    def __init__(self, **values: float) -> None:
        known = {p.name: p for p in self.params}
        for key in values:
            if key not in known:
                raise InputError(_unknown_param_message(self.name, key, known))
        si = {}
        for p in self.params:
            v = float(values.get(p.name, p.default))
            if not (p.lo <= v <= p.hi) or not math.isfinite(v):
                raise InputError(
                    f"effect '{self.name}': {p.name}={v:g} is out of range [{p.lo:g}, {p.hi:g}] {p.unit}"
                )
            si[p.name] = v * p.to_si
        self._si = si

    @classmethod
    def from_spec(cls, spec: str) -> "Effect":
        """Parse ``"name"`` or ``"name:param=value,param=value"`` into an effect.

        Parameters
        ----------
        spec : str
            The effect's name, then its parameters in their documented units.

        Raises
        ------
        InputError
            Unknown effect, unknown parameter, malformed ``param=value`` or value out of range.
        """
        name, _, rest = spec.strip().partition(":")
        name = name.strip()
        if name not in EFFECTS:
            raise InputError(f"unknown effect '{name}' (known: {', '.join(EFFECTS)})")
        effect_cls = EFFECTS[name]
        if cls is not Effect and effect_cls is not cls:
            raise InputError(f"spec '{spec}' is not a {cls.name} effect")
        values: dict[str, float] = {}
        for item in filter(None, (s.strip() for s in rest.split(","))):
            key, eq, text = item.partition("=")
            key = key.strip()
            if not eq:
                raise InputError(f"effect '{name}': expected param=value, got '{item}'")
            if key not in {p.name for p in effect_cls.params}:
                raise InputError(
                    _unknown_param_message(name, key, {p.name: p for p in effect_cls.params})
                )
            try:
                values[key] = float(text)
            except ValueError:
                raise InputError(
                    f"effect '{name}': {key}='{text.strip()}' is not a number"
                ) from None
        return effect_cls(**values)

    @property
    def values_si(self) -> dict[str, float]:
        """Parameter values in SI, by name."""
        return dict(self._si)

    @property
    def values(self) -> dict[str, float]:
        """Parameter values in the user units, by name."""
        return {p.name: self._si[p.name] / p.to_si for p in self.params}

    def vector(self) -> np.ndarray:
        """This effect's slice of the effect vector (SI)."""
        return np.array([self._si[p.name] for p in self.params])

    def spec(self) -> str:
        """The canonical spec string (``name:param=value,...``) that rebuilds this effect."""
        return self.name + ":" + ",".join(f"{k}={v:.12g}" for k, v in self.values.items())

    def to_dict(self) -> dict:
        """JSON-ready record: name, user-unit values, units, SI values."""
        return {
            "name": self.name,
            "values": self.values,
            "units": {p.name: p.unit for p in self.params},
            "values_si": self.values_si,
        }

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v:g}' for k, v in self.values.items())})"

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and self._si == other._si  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash((self.name, tuple(sorted(self._si.items()))))


# --------------------------------------------------------------------------- kernel pieces


@njit(cache=True)
def swashplate_lag_step(d_state, d_target, dt, tau, rate, d_max):
    """Advance the actual pump displacement one step toward its target.

    Parameters
    ----------
    d_state : float
        Actual displacement now [m³/rad].
    d_target : float
        Target displacement (command after override and sag) [m³/rad].
    dt : float
        Step [s].
    tau : float
        Lag time constant [s]; ``0`` means no lag (returns the target).
    rate : float
        Rate limit [full strokes per s]; huge means none.
    d_max : float
        Full stroke [m³/rad].

    Returns
    -------
    float
        Displacement after the step [m³/rad]. The lag uses the exact discretisation
        ``1 - exp(-dt/tau)`` so it is stable for any ``dt``.
    """
    if tau <= 0.0:
        step = d_target - d_state
    else:
        step = (d_target - d_state) * (1.0 - math.exp(-dt / tau))
    lim = rate * d_max * dt
    if step > lim:
        step = lim
    elif step < -lim:
        step = -lim
    return d_state + step


@njit(cache=True)
def override_factor(p, p_set, band):
    """Pressure override (§6.1.1): displacement factor and its slope in pressure.

    Parameters
    ----------
    p : float
        High-side pressure [Pa].
    p_set : float
        Pressure where the override starts [Pa]; huge means none.
    band : float
        Pressure span over which the displacement falls to zero [Pa].

    Returns
    -------
    (float, float)
        Factor in ``[0, 1]`` [1] and ``d factor / dp`` [1/Pa] (for the linearly implicit step).
    """
    if p <= p_set:
        return 1.0, 0.0
    if p >= p_set + band:
        return 0.0, 0.0
    return 1.0 - (p - p_set) / band, -1.0 / band


@njit(cache=True)
def sag_factor(dp, per_pa):
    """Displacement sag: factor ``1 - per_pa·Δp`` (≥ 0) and its slope in pressure [1/Pa].

    Parameters
    ----------
    dp : float
        Pressure difference Δp [Pa].
    per_pa : float
        Sag per pascal [1/Pa].
    """
    f = 1.0 - per_pa * max(dp, 0.0)
    if f <= 0.0:
        return 0.0, 0.0
    if dp <= 0.0:
        return f, 0.0
    return f, -per_pa


@njit(cache=True)
def relief_flow_terms(p, p_crack, gain):
    """A relief valve linearised for the implicit pressure step.

    The valve passes ``gain·(p - p_crack)`` above ``p_crack``, nothing below.

    Parameters
    ----------
    p : float
        Trial pressure [Pa].
    p_crack : float
        Cracking pressure [Pa].
    gain : float
        Pressure-flow gain [m³/(s·Pa)].

    Returns
    -------
    (float, float)
        Conductance ``G`` [m³/(s·Pa)] and reference pressure [Pa]: outflow ``G·(p - p_ref)``
        (``G = 0`` when closed at the trial pressure).
    """
    if p > p_crack:
        return gain, p_crack
    return 0.0, p_crack


@njit(cache=True)
def coulomb_torque(omega, k, omega_eps):
    """Coulomb friction ``K sign(ω)`` (eqs 3.5, 3.12), regularised linearly in ``|ω| < omega_eps``.

    Parameters
    ----------
    omega : float
        Shaft speed [rad/s].
    k : float
        Coulomb torque [N·m].
    omega_eps : float
        Half-width of the linear zone [rad/s]; keeps the step stable near standstill.

    Returns
    -------
    float
        Friction torque [N·m], same sign as ``omega``.
    """
    s = omega / omega_eps
    if s > 1.0:
        s = 1.0
    elif s < -1.0:
        s = -1.0
    return k * s


@njit(cache=True)
def leakage_conductance(coeff):
    """Laminar leakage from the high side (eq 3.8's Ql): conductance [m³/(s·Pa)] on Δp.

    Parameters
    ----------
    coeff : float
        The effect's leakage coefficient [m³/(s·Pa)].
    """
    return coeff


@njit(cache=True)
def air_bulk_modulus(p, beta, fraction, kappa):
    """Effective bulk modulus with entrained air.

    With ``x`` the air volume fraction at ``p0 = 1 bar`` and polytropic air (exponent
    ``kappa``), the air volume at ``p`` is ``x (p0/p)^(1/κ)`` and

    ``β_eff = [(1 - x) + x (p0/p)^(1/κ)] / [(1 - x)/β + x (p0/p)^(1/κ) / (κ p)]``,

    which tends to ``β`` at high pressure and falls steeply at low pressure. Pressure is
    absolute in the air terms: gauge + 1 bar.

    Parameters
    ----------
    p : float
        High-side pressure, gauge [Pa].
    beta : float
        Bulk modulus of the air-free oil and hose [Pa].
    fraction : float
        Air volume fraction at 1 bar [1]; 0 means no air.
    kappa : float
        Polytropic exponent [1] (1 isothermal, 1.4 adiabatic).

    Returns
    -------
    float
        Effective bulk modulus [Pa].
    """
    if fraction <= 0.0:
        return beta
    pa = max(p, 0.0) + P_ATM
    air = fraction * (P_ATM / pa) ** (1.0 / kappa)
    return ((1.0 - fraction) + air) / ((1.0 - fraction) / beta + air / (kappa * pa))


@njit(cache=True)
def delayed_sample(u, t, delay, dt):
    """Value of a sampled input ``u`` at time ``t - delay``, joined linearly between samples.

    The samples are taken as values of a continuous signal at ``k·dt`` and joined by straight
    lines, so the delayed value is continuous (and piecewise linear) in ``delay``: a delay that
    is not a whole number of samples acts, and its gradient is not zero (a zero-order-hold
    lookup would make it a staircase in ``delay``, with zero slope almost everywhere). Before
    the first sample the first value holds, after the last the last.

    The callers use ``u[k]`` (a zero-order hold over ``[k·dt, (k+1)·dt)``) when ``delay`` is
    0, so the input steps from held to interpolated as ``delay`` leaves 0: a tiny delay reads
    the straight line, which leads the hold by half a sample on average.

    Parameters
    ----------
    u : ndarray (n,)
        Input samples at ``k·dt`` [SI].
    t : float
        Time [s].
    delay : float
        Transport delay [s].
    dt : float
        Input sample interval [s].

    Returns
    -------
    float
        ``u`` interpolated linearly at ``t - delay``.
    """
    n = u.shape[0]
    f = (t - delay) / dt
    if f <= 0.0:
        return u[0]
    k = int(math.floor(f))
    if k >= n - 1:
        return u[n - 1]
    w = f - k
    return u[k] + w * (u[k + 1] - u[k])


# --------------------------------------------------------------------------- the effects


class SwashplateLag(Effect):
    """Swashplate dynamics between pump command and displacement (§2.3, §3.7: neglected there).

    Parameters: ``tau`` [s] first-order time constant; ``rate`` [1/s] rate limit in full
    strokes per second.
    """

    name = "swashplate_lag"
    params = (
        EffectParam("tau", 0.1, 0.0, "s", 0.0, 2.0),
        EffectParam("rate", 4.0, RATE_NEVER, "1/s", 0.05, RATE_NEVER),
    )
    slot = 0
    kernel = swashplate_lag_step


class PressureOverride(Effect):
    """Hydraulic pressure override cutting pump displacement above a set pressure (§6.1.1).

    Parameters: ``p_set_bar`` [bar] where it starts; ``band_bar`` [bar] span to zero displacement.
    """

    name = "pressure_override"
    params = (
        EffectParam("p_set_bar", 300.0, P_NEVER, "bar", 50.0, 600.0, PA_PER_BAR),
        EffectParam("band_bar", 30.0, 1.0e7, "bar", 5.0, 200.0, PA_PER_BAR),
    )
    slot = 2
    kernel = override_factor


class ReliefValve(Effect):
    """A relief valve cracking below the 415 bar safety valve, so its action is visible (§6.1.2).

    Parameters: ``p_crack_bar`` [bar]; ``gain`` [m³/(s·Pa)] flow per pascal above cracking.
    """

    name = "relief_valve"
    params = (
        EffectParam("p_crack_bar", 340.0, P_NEVER, "bar", 50.0, 600.0, PA_PER_BAR),
        EffectParam("gain", 1.5e-9, 0.0, "m3/(s*Pa)", 1e-12, 1e-6),
    )
    slot = 4
    kernel = relief_flow_terms


class CoulombFriction(Effect):
    """Coulomb friction on the motor shaft (eq 3.12) and optionally the pump shaft (eq 3.5).

    Parameters: ``motor`` [N·m], ``pump`` [N·m]; added to the plant's own Coulomb terms.
    """

    name = "coulomb_friction"
    params = (
        EffectParam("motor", 40.0, 0.0, "N*m", 0.0, 2000.0),
        EffectParam("pump", 0.0, 0.0, "N*m", 0.0, 2000.0),
    )
    slot = 6
    kernel = coulomb_torque


class Leakage(Effect):
    """Laminar leakage from the high side, ``Ql = coeff·Δp`` (eq 3.8; §6.1.2 sets it to zero).

    Parameters: ``coeff`` [m³/(s·Pa)] (1e-11 ≈ 0.06 L/min per bar).
    """

    name = "leakage"
    params = (EffectParam("coeff", 1.0e-11, 0.0, "m3/(s*Pa)", 0.0, 1e-9),)
    slot = 8
    kernel = leakage_conductance


class AirInOil(Effect):
    """Entrained air: a pressure-dependent effective bulk modulus (§6.2 discusses β's range).

    Parameters: ``fraction`` [1] air volume fraction at 1 bar; ``kappa`` [1] polytropic exponent.
    """

    name = "air_in_oil"
    params = (
        EffectParam("fraction", 0.05, 0.0, "1", 0.0, 0.5),
        EffectParam("kappa", 1.4, 1.4, "1", 1.0, 1.4),
    )
    slot = 9
    kernel = air_bulk_modulus


class Delay(Effect):
    """Transport delay of the pump command (control box, solenoid, servo) [s].

    Parameters: ``time`` [s].
    """

    name = "delay"
    params = (EffectParam("time", 0.05, 0.0, "s", 0.0, 1.0),)
    slot = 11
    kernel = delayed_sample


class DisplacementSag(Effect):
    """Pump displacement falling with pressure: ``Dp·(1 - per_bar·Δp)`` (swashplate pushed back).

    Parameters: ``per_bar`` [1/bar] fraction of displacement lost per bar of Δp.
    """

    name = "displacement_sag"
    params = (EffectParam("per_bar", 5.0e-4, 0.0, "1/bar", 0.0, 2.0e-3, 1.0 / PA_PER_BAR),)
    slot = 12
    kernel = sag_factor


#: Effect name -> class, in effect-vector order.
EFFECTS: dict[str, type[Effect]] = {
    cls.name: cls
    for cls in (
        SwashplateLag,
        PressureOverride,
        ReliefValve,
        CoulombFriction,
        Leakage,
        AirInOil,
        Delay,
        DisplacementSag,
    )
}

#: Length of the effect vector.
N_EFFECT_PARAMS = sum(len(c.params) for c in EFFECTS.values())

#: ``"effect.param"`` for each slot of the effect vector (SI units).
EFFECT_PARAM_NAMES = tuple(f"{c.name}.{p.name}" for c in EFFECTS.values() for p in c.params)


def neutral_effect_vector() -> np.ndarray:
    """The effect vector with every effect off (SI)."""
    return np.array([p.neutral for c in EFFECTS.values() for p in c.params], dtype=float)


def effect_vector(effects=()) -> np.ndarray:
    """The flat effect vector (SI) for the kernels: neutral except for the given effects.

    Parameters
    ----------
    effects : iterable of Effect or str
        Effects (or their specs); an effect named twice is an error.

    Returns
    -------
    ndarray (N_EFFECT_PARAMS,)
    """
    vec = neutral_effect_vector()
    seen: set[str] = set()
    for e in parse_effects(effects):
        if e.name in seen:
            raise InputError(f"effect '{e.name}' given more than once")
        seen.add(e.name)
        vec[e.slot : e.slot + len(e.params)] = e.vector()
    return vec


def parse_effects(effects) -> list[Effect]:
    """Effects from a mix of :class:`Effect` objects and spec strings.

    Parameters
    ----------
    effects : iterable of Effect or str
        Effects or their specs (:meth:`Effect.from_spec`).
    """
    out = []
    for e in effects:
        out.append(e if isinstance(e, Effect) else Effect.from_spec(e))
    return out


def effects_from_vector(vector: np.ndarray, names) -> list[Effect]:
    """The effects ``names`` with their parameters read from an effect vector, in effect-vector
    order.

    Parameters
    ----------
    vector : ndarray (N_EFFECT_PARAMS,)
        Effect vector [SI].
    names : collection of str
        Effects to read.
    """
    out = []
    for name, cls in EFFECTS.items():
        if name in names:
            out.append(
                cls(
                    **{
                        p.name: float(vector[cls.slot + i]) / p.to_si
                        for i, p in enumerate(cls.params)
                    }
                )
            )
    return out


def _unknown_param_message(name: str, key: str, known: dict) -> str:
    return f"effect '{name}' has no parameter '{key}' (known: {', '.join(known)})"


def _check_layout() -> None:
    """Slots must tile the effect vector in registry order (a programming error otherwise)."""
    pos = 0
    for c in EFFECTS.values():
        assert c.slot == pos, f"{c.name}: slot {c.slot}, expected {pos}"
        pos += len(c.params)


_check_layout()
