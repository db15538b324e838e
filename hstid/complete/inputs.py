"""One run's inputs to the complete model (thesis §6.5, Figure 6.18), with its measured states.

:class:`GreyBoxInputs` holds the series the complete model is driven by (the pump and motor
displacements of the currents, the return pressure, the probable TL) and, optionally, what
it is compared with (the measured ωp, ωm, p) and what starts its loop models (the probable
Td, the pump current); time first, one sample per row, SI throughout.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GreyBoxInputs"]

# The per-sample series of GreyBoxInputs.
_SERIES = ("D_p_cmd", "D_m", "p_return", "T_L", "omega_p", "omega_m", "p", "T_d", "alpha_m", "i_p")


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
        (:class:`~hstid.complete.loops.GovernorLoopModel`). Without it the governor reads the current back from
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
        """Samples ``start:stop`` as new inputs (time restarted at 0).

        Parameters
        ----------
        start, stop : int
            First and one-past-last sample.
        """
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
