"""The transmission's physical parameters as one named object ↔ a flat vector.

:class:`HstParams` holds every number the HST equations of §3.7 (eqs 3.13–3.16) need, in SI,
including the two volumetric-efficiency tables (Tables 6.1, 6.2) as values on fixed axes.
The grey-box optimiser works on :meth:`HstParams.to_vector` (names :meth:`HstParams.names`,
box :meth:`HstParams.bounds`); :meth:`HstParams.from_vector` rebuilds the object, keeping
the table axes (structure, not parameters) from a template.

The nominal parameters of a machine config come from
:func:`hstid.configure.hst_params_from_config`; the virtual forwarder builds its *true* plant
in :mod:`hstid.virtual.settings`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "HstParams",
    "SCALAR_NAMES",
    "SCALAR_UNITS",
    "SCALAR_BOUNDS",
    "DEFAULT_RELIEF_GAIN",
    "DEFAULT_CHECK_GAIN",
]

#: Pressure-flow gain of the 415 bar safety relief valve [m³/(s·Pa)]: 100 L/min at 5 bar over cracking.
DEFAULT_RELIEF_GAIN = 3.3e-9
#: Gain of the charge (make-up) check valve that holds the high side above p_return [m³/(s·Pa)].
DEFAULT_CHECK_GAIN = 1.0e-8
#: Half-width of the linear zone of the regularised Coulomb friction [rad/s].
DEFAULT_OMEGA_EPS = 0.5

#: The scalar parameters, in vector order.
SCALAR_NAMES = (
    "J_pd",
    "J_mw",
    "mu_p",
    "K_p",
    "mu_m",
    "K_m",
    "eta_tp",
    "eta_tm",
    "V",
    "beta",
    "p_relief",
    "k_relief",
    "k_check",
    "D_p_max",
    "omega_eps",
)

#: SI unit of each scalar parameter.
SCALAR_UNITS = {
    "J_pd": "kg*m^2",
    "J_mw": "kg*m^2",
    "mu_p": "N*m*s/rad",
    "K_p": "N*m",
    "mu_m": "N*m*s/rad",
    "K_m": "N*m",
    "eta_tp": "1",
    "eta_tm": "1",
    "V": "m^3",
    "beta": "Pa",
    "p_relief": "Pa",
    "k_relief": "m^3/(s*Pa)",
    "k_check": "m^3/(s*Pa)",
    "D_p_max": "m^3/rad",
    "omega_eps": "rad/s",
}

#: Physically sensible box of each scalar (the optimiser's default bounds).
SCALAR_BOUNDS = {
    "J_pd": (0.01, 20.0),
    "J_mw": (0.01, 200.0),
    "mu_p": (0.0, 20.0),
    "K_p": (0.0, 500.0),
    "mu_m": (0.0, 20.0),
    "K_m": (0.0, 500.0),
    "eta_tp": (0.5, 1.0),
    "eta_tm": (0.5, 1.0),
    "V": (1e-5, 1e-2),
    "beta": (1e7, 2e9),
    "p_relief": (1e6, 6e7),
    "k_relief": (1e-11, 1e-6),
    "k_check": (1e-11, 1e-5),
    "D_p_max": (1e-6, 1e-3),
    "omega_eps": (1e-3, 10.0),
}

_ETA_BOUNDS = (0.3, 1.0)


@dataclass(frozen=True)
class HstParams:
    """Parameters of the HST model (§3.7, eqs 3.13–3.16), SI.

    Attributes
    ----------
    J_pd : float
        Pump + engine inertia Jp + Jd [kg·m²].
    J_mw : float
        Motor + wheels (+ vehicle) inertia referred to the motor shaft [kg·m²].
    mu_p, mu_m : float
        Viscous friction of pump shaft and motor shaft [N·m·s/rad].
    K_p, K_m : float
        Coulomb friction of pump shaft and motor shaft [N·m].
    eta_tp, eta_tm : float
        Torque efficiencies of pump and motor [1] (§6.1.4).
    V : float
        Hose volume [m³] (eq 6.1).
    beta : float
        Bulk modulus [Pa].
    p_relief : float
        Safety relief valve cracking pressure [Pa] (415 bar, §6.1.2).
    k_relief : float
        Relief valve pressure-flow gain [m³/(s·Pa)].
    k_check : float
        Charge check-valve gain that holds p ≥ p_return [m³/(s·Pa)].
    D_p_max : float
        Full pump displacement [m³/rad].
    omega_eps : float
        Coulomb regularisation half-width [rad/s].
    vp_disp, vp_speed : ndarray
        Axes of the pump volumetric-efficiency table [m³/rad], [rad/s] (structure).
    eta_vp : ndarray (len(vp_disp), len(vp_speed))
        Pump volumetric efficiency table [1] (Table 6.1).
    vm_disp, vm_speed : ndarray
        Axes of the motor table [m³/rad], [rad/s] (structure).
    eta_vm : ndarray
        Motor volumetric efficiency table [1] (Table 6.2).
    """

    J_pd: float
    J_mw: float
    mu_p: float
    K_p: float
    mu_m: float
    K_m: float
    eta_tp: float
    eta_tm: float
    V: float
    beta: float
    p_relief: float
    k_relief: float
    k_check: float
    D_p_max: float
    omega_eps: float
    vp_disp: np.ndarray = field(repr=False)
    vp_speed: np.ndarray = field(repr=False)
    eta_vp: np.ndarray = field(repr=False)
    vm_disp: np.ndarray = field(repr=False)
    vm_speed: np.ndarray = field(repr=False)
    eta_vm: np.ndarray = field(repr=False)

    # ------------------------------------------------------------------ construction

    def replace(self, **changes) -> "HstParams":
        """A copy with some attributes changed.

        Parameters
        ----------
        **changes : float or ndarray
            New values of attributes, by name, in their SI units [SI].
        """
        return dataclasses.replace(self, **changes)

    # ------------------------------------------------------------------ flat vector

    def names(self) -> tuple[str, ...]:
        """Name of each vector element: scalars, then ``eta_vp[i,j]``, ``eta_vm[i,j]``."""
        return (
            SCALAR_NAMES
            + _table_names("eta_vp", self.eta_vp.shape)
            + _table_names("eta_vm", self.eta_vm.shape)
        )

    def units(self) -> tuple[str, ...]:
        """SI unit of each vector element."""
        return tuple(SCALAR_UNITS[n] for n in SCALAR_NAMES) + ("1",) * (
            self.eta_vp.size + self.eta_vm.size
        )

    def to_vector(self) -> np.ndarray:
        """The flat parameter vector the kernels take (see :meth:`names`)."""
        scalars = np.array([getattr(self, n) for n in SCALAR_NAMES], dtype=float)
        return np.concatenate([scalars, np.ravel(self.eta_vp), np.ravel(self.eta_vm)])

    def from_vector(self, vector) -> "HstParams":
        """Rebuild from a flat vector, keeping this object's table axes.

        Parameters
        ----------
        vector : array_like (n_params,)
            Parameters [SI] in the :meth:`to_vector` layout.

        Raises
        ------
        ValueError
            Wrong length.
        """
        v = np.asarray(vector, dtype=float)
        n_s, n_p, n_m = len(SCALAR_NAMES), self.eta_vp.size, self.eta_vm.size
        if v.shape != (n_s + n_p + n_m,):
            raise ValueError(
                f"parameter vector must have {n_s + n_p + n_m} elements, got {v.shape}"
            )
        scalars = {n: float(x) for n, x in zip(SCALAR_NAMES, v[:n_s])}
        return self.replace(
            **scalars,
            eta_vp=v[n_s : n_s + n_p].reshape(self.eta_vp.shape).copy(),
            eta_vm=v[n_s + n_p :].reshape(self.eta_vm.shape).copy(),
        )

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper bound of each vector element."""
        lo = [SCALAR_BOUNDS[n][0] for n in SCALAR_NAMES]
        hi = [SCALAR_BOUNDS[n][1] for n in SCALAR_NAMES]
        n_tab = self.eta_vp.size + self.eta_vm.size
        return np.array(lo + [_ETA_BOUNDS[0]] * n_tab), np.array(hi + [_ETA_BOUNDS[1]] * n_tab)

    def check(self) -> None:
        """Raise ``ValueError`` naming the first parameter outside its bounds."""
        lo, hi = self.bounds()
        for name, x, a, b in zip(self.names(), self.to_vector(), lo, hi):
            if not (a <= x <= b):
                raise ValueError(f"parameter {name} = {x:g} is outside [{a:g}, {b:g}]")

    def grid(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The table axes the kernels take: (vp_disp, vp_speed, vm_disp, vm_speed)."""
        return (
            np.ascontiguousarray(self.vp_disp, dtype=float),
            np.ascontiguousarray(self.vp_speed, dtype=float),
            np.ascontiguousarray(self.vm_disp, dtype=float),
            np.ascontiguousarray(self.vm_speed, dtype=float),
        )

    def to_dict(self) -> dict:
        """JSON-ready record (SI, with units): what the truth file stores."""
        d = {n: {"value": float(getattr(self, n)), "units": SCALAR_UNITS[n]} for n in SCALAR_NAMES}
        for key in ("vp_disp", "vp_speed", "eta_vp", "vm_disp", "vm_speed", "eta_vm"):
            d[key] = {"value": np.asarray(getattr(self, key)).tolist(), "units": _TABLE_UNITS[key]}
        return d

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, HstParams):
            return NotImplemented
        return all(
            np.array_equal(np.asarray(getattr(self, f.name)), np.asarray(getattr(other, f.name)))
            for f in dataclasses.fields(self)
        )

    __hash__ = None  # type: ignore[assignment]


_TABLE_UNITS = {
    "vp_disp": "m^3/rad",
    "vp_speed": "rad/s",
    "eta_vp": "1",
    "vm_disp": "m^3/rad",
    "vm_speed": "rad/s",
    "eta_vm": "1",
}


def _table_names(prefix: str, shape: tuple[int, int]) -> tuple[str, ...]:
    return tuple(f"{prefix}[{i},{j}]" for i in range(shape[0]) for j in range(shape[1]))
