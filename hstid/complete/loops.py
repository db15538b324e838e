"""The loop models of the complete model (thesis §6.5, Figures 6.12, 6.15, 6.18): Td, TL, governor.

A black-box torque model fitted on measured signals runs *inside* the complete model's time
loop, driven by the simulated Δp (and ωp, ωm, p if the model uses them) and by the measured
inputs (Figure 6.12: "the measured values for Δp will be exchanged to the simulated values").
Its ``D_p`` input is, by default, the simulated displacement *in use* (the command after the
model's delay, override, sag and lag; equal to the clipped command without them): the
engine is loaded by the displacement the pump really has.

:func:`td_loop_model` compiles a fitted model (optionally wrapped in
:class:`~hstid.estimators.scaling.ScaledModel`, whose normalisation is applied inside the
loop) into a :class:`TdLoopModel`: every :class:`~hstid.estimators.polynomial.PolynomialModel`
family (ARX, ARMAX, OE, BJ: the noise part is dropped, the input branches ``B_j/F_j`` are
brought to the common denominator ``A·ΠF_j``) and polynomial NARX
(:class:`~hstid.estimators.narx.NarxModel`) become one representation,
``y(k) = Σ_i θ_i Π_q s_iq(k − l_iq)`` with ``s = 0`` the (normalised) output and ``s = j + 1``
input ``j``. The neural network family is not supported in the loop (``ValueError``).

A third kind carries state: the governor (:class:`GovernorLoopModel`, fitted by
:mod:`hstid.complete.governor`), a PI speed governor on the *simulated* ωp toward a reference
map of the pump current, with droop, limits and a first-order torque lag
(:func:`~hstid.physics.closed_loop.governor_step`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..physics.closed_loop import (
    GOV_TAU,
    GOV_TMAX,
    GOV_TMIN,
    N_GOV_PARAMS,
    SRC_DP,
    SRC_DU,
    SRC_EXT,
    SRC_P,
    SRC_WM,
    SRC_WP,
)
from .inputs import GreyBoxInputs

__all__ = [
    "SIMULATED_SIGNALS",
    "EXTERNAL_SIGNALS",
    "DISPLACEMENT_SOURCES",
    "TdLoopModel",
    "td_loop_model",
    "GovernorLoopModel",
    "current_from_command",
    "loop_arrays",
    "no_governor",
]

#: Td-model input names taken from the *simulated* state: Δp = p − p_return [Pa], p [Pa],
#: ωp [rad/s], ωm [rad/s], and ``D_p_used`` [m³/rad]: the pump displacement in use (after
#: delay, override, sag and lag; :func:`~hstid.physics.kernels.displacement_in_use`) in the
#: command's units, ``(D_used − pump_offset) / pump_gain``, so that a model fitted on the
#: command sees what the pump really does.
SIMULATED_SIGNALS = {
    "dp": SRC_DP,
    "p": SRC_P,
    "omega_p": SRC_WP,
    "omega_m": SRC_WM,
    "D_p_used": SRC_DU,
}
#: Td-model input names taken from the given inputs (``D_p`` is the *uncorrected* command
#: the Td model was fitted on, i.e. ``GreyBoxInputs.D_p_cmd`` before ``pump_gain``/``pump_offset``).
EXTERNAL_SIGNALS = ("D_p", "D_p_cmd", "D_m", "p_return", "T_L")
#: How a loop model's ``D_p`` input is fed: ``"in_use"`` (default) the simulated displacement in
#: use (``D_p_used``), ``"command"`` the given command series.
DISPLACEMENT_SOURCES = ("in_use", "command")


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
            return SRC_DU
        return SIMULATED_SIGNALS.get(name, SRC_EXT)

    @property
    def sources(self) -> np.ndarray:
        """Kernel source code of each input (-1 given series, 0.. simulated signals)."""
        return np.array([self._source(n) for n in self.input_names], dtype=np.int64)

    def external(self, inputs: GreyBoxInputs) -> np.ndarray:
        """The given-series inputs (n, n_inputs) in SI; columns of simulated inputs are 0.

        Parameters
        ----------
        inputs : GreyBoxInputs
        """
        u = np.zeros((inputs.n, len(self.input_names)))
        for j, name in enumerate(self.input_names):
            if self._source(name) != SRC_EXT:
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
        :class:`hstid.complete.governor.GovernorTdModel`) is returned as its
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
    map: ``i0 + di_dD·D`` for ``D > 0``, ``i0`` at ``D <= 0``.

    Parameters
    ----------
    D_p_cmd : array_like (n,)
        Pump displacement command [m³/rad].
    current_map : (i0, di_dD, D_max)
        Current at zero [A], slope [A·rad/m³], largest displacement [m³/rad].
    """
    i0, slope, _ = current_map
    d = np.asarray(D_p_cmd, dtype=float)
    return np.where(d > 0.0, i0 + slope * d, i0)


@dataclass(frozen=True)
class GovernorLoopModel:
    """A governor Td model compiled for the loop: a loop model *with state* (integral, torque).

    The engine torque is a PI speed governor on the **simulated** pump speed (§3.2: the
    engine's control box regulates toward the speed Komatsu's box asks for), with the
    reference a piecewise-linear map of the pump current, droop, torque limits and a
    first-order torque lag (:func:`~hstid.physics.closed_loop.governor_step`). Fitted by
    :func:`hstid.complete.governor.fit_governor`.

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
        """Pump current [A] read back from the displacement command (:attr:`current_map`).

        Parameters
        ----------
        D_p_cmd : array_like (n,)
            Pump displacement command [m³/rad].
        """
        return current_from_command(D_p_cmd, self.current_map)

    def pump_current(self, inputs: GreyBoxInputs) -> np.ndarray:
        """The reference's input [A]: ``inputs.i_p`` when given, else :meth:`current` of the
        command.

        Parameters
        ----------
        inputs : GreyBoxInputs
        """
        return inputs.i_p if inputs.i_p is not None else self.current(inputs.D_p_cmd)

    def arrays(self, inputs: GreyBoxInputs) -> tuple:
        """Kernel tuple ``(1, params, knots_i, knots_w, i_p series)``.

        Parameters
        ----------
        inputs : GreyBoxInputs
        """
        c = np.ascontiguousarray
        return (
            1,
            c(self.params),
            c(self.knots_i),
            c(self.knots_w),
            c(self.pump_current(inputs), dtype=float),
        )


def no_governor(n: int) -> tuple:
    """Kernel tuple of the governor slot when no governor runs: ``(0, …)`` with dummy arrays.

    Parameters
    ----------
    n : int
        Samples of the run.
    """
    return (0, np.zeros(N_GOV_PARAMS), np.zeros(1), np.zeros(1), np.zeros(n))


def loop_arrays(loop: "TdLoopModel | None", inputs: GreyBoxInputs, init, start: int) -> tuple:
    """Kernel tuple of one loop model (:func:`~hstid.physics.closed_loop.greybox_kernel`):
    (start, init, theta, vars, lags, sources, u_ext, u_mean, u_scale, y_mean, y_scale); with no
    model, ``init`` is the series for every sample.

    Parameters
    ----------
    loop : TdLoopModel or None
        The compiled loop model.
    inputs : GreyBoxInputs
    init : ndarray (n,)
        The torque's history [N·m] (the given series with no model).
    start : int
        First sample the model's output is used.
    """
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
