"""The general linear multi-input single-output polynomial model.

    A(q) y(t) = Σ_j  B_j(q) / F_j(q) · u_j(t − nk_j)  +  C(q) / D(q) · e(t)        (Ljung 1999, eq. 4.33)

with ``q⁻¹`` the backward shift and

    A(q) = 1 + a1 q⁻¹ + … + a_na q⁻ⁿᵃ,        B_j(q) = b_j1 + b_j2 q⁻¹ + … + b_j,nb q⁻⁽ⁿᵇ⁻¹⁾,
    C, D, F_j monic like A.

The delay is kept apart from ``B_j`` (MATLAB stores it as ``nk`` leading zeros of ``B``).
Special cases: ARX (C = D = F = 1), ARMAX (D = F = 1), OE (A = C = D = 1), BJ (A = 1).

Prediction modes (the data convention of :mod:`hstid.estimators._base`):

* :meth:`PolynomialModel.simulate` — free run, y = Σ B_j/(A F_j) u_j, noise set to zero.
* :meth:`PolynomialModel.predict` — the exact k-step-ahead predictor of the polynomial
  structure (Ljung 1999, eqs. 3.31–3.33): with ``H = C/(A D)`` and ``ε`` the one-step
  prediction error, ``ŷ(t|t−k) = y(t) − Σ_{i<k} h_i ε(t−i)``, where ``h_0..h_{k−1}`` are
  the first ``k`` impulse-response coefficients of ``H``. ``k = 1`` gives the one-step
  predictor ``ŷ = y − ε``; for ``k`` beyond the data length it equals :meth:`simulate` with
  measured initial outputs exactly, and ``k = inf`` is simulation.

Both start from the "measured" initial state: the first ``max_lag`` outputs are the
measurement, prediction errors before ``max_lag`` are zero (the conditional start of
Ljung 1999, §10.3), inputs are known from sample 0 on.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.signal import lfilter, lfiltic

__all__ = ["PolynomialModel"]


class PolynomialModel:
    """A(q) y = Σ_j B_j(q)/F_j(q) u_j(t−nk_j) + C(q)/D(q) e — final, immutable by convention.

    Parameters
    ----------
    a : array_like (na+1,)
        Output polynomial ``[1, a1, ..., a_na]``.
    b : sequence of array_like (nb_j,)
        Per input ``[b_j1, ..., b_j,nb_j]``: coefficient of ``u_j(t − nk_j − i + 1)`` is ``b_ji``.
    nk : sequence of int (n_inputs,)
        Input delay per input [samples], ``>= 0``.
    c, d : array_like (nc+1,), (nd+1,), optional
        Noise numerator / denominator, monic; default ``[1]``.
    f : sequence of array_like (nf_j+1,), optional
        Input denominators, monic; default ``[1]`` for every input.
    family : str, optional
        "arx", "armax", "oe", "bj" or "polynomial"; inferred from the structure if omitted.
    dt : float, optional
        Sample interval [s] (metadata only).
    input_names : sequence of str, optional
        One name per input (metadata only).
    output_name : str, optional
        Name of the output (metadata only).
    """

    def __init__(
        self,
        a: Sequence[float],
        b: Sequence[Sequence[float]],
        nk: Sequence[int],
        c: Sequence[float] | None = None,
        d: Sequence[float] | None = None,
        f: Sequence[Sequence[float]] | None = None,
        *,
        family: str | None = None,
        dt: float | None = None,
        input_names: Sequence[str] | None = None,
        output_name: str | None = None,
    ) -> None:
        self.a = _monic(a, "a")
        self.b = tuple(np.atleast_1d(np.asarray(bj, dtype=np.float64)).copy() for bj in b)
        self.nk = tuple(int(k) for k in nk)
        n_inputs = len(self.b)
        if len(self.nk) != n_inputs:
            raise ValueError(f"nk has {len(self.nk)} entries for {n_inputs} inputs")
        if any(k < 0 for k in self.nk):
            raise ValueError(f"nk must be >= 0, got {self.nk}")
        self.c = _monic([1.0] if c is None else c, "c")
        self.d = _monic([1.0] if d is None else d, "d")
        f = [[1.0]] * n_inputs if f is None else f
        if len(f) != n_inputs:
            raise ValueError(f"f has {len(f)} polynomials for {n_inputs} inputs")
        self.f = tuple(_monic(fj, f"f{j + 1}") for j, fj in enumerate(f))
        self.family = family or _infer_family(self)
        self.dt = None if dt is None else float(dt)
        self.input_names = None if input_names is None else tuple(input_names)
        if self.input_names is not None and len(self.input_names) != n_inputs:
            raise ValueError(f"{len(self.input_names)} input names for {n_inputs} inputs")
        self.output_name = output_name

    # ------------------------------------------------------------------ structure
    @property
    def n_inputs(self) -> int:
        """Number of inputs."""
        return len(self.b)

    @property
    def orders(self) -> dict[str, Any]:
        """``{"na", "nb", "nc", "nd", "nf", "nk"}`` in MATLAB's convention."""
        return {
            "na": len(self.a) - 1,
            "nb": [len(bj) for bj in self.b],
            "nc": len(self.c) - 1,
            "nd": len(self.d) - 1,
            "nf": [len(fj) - 1 for fj in self.f],
            "nk": list(self.nk),
        }

    @property
    def max_lag(self) -> int:
        """Samples needed before simulation/prediction starts (the "measured" initial outputs).

        The free run uses the common-denominator form ``A·ΠF_i y = Σ_j B_j·Π_{i≠j}F_i u_j``,
        whose output order is ``na + Σ nf_j``; the predictor also needs ``nc`` and ``nd``.
        """
        o = self.orders
        nf_total = sum(o["nf"])
        lags = [o["na"] + nf_total, o["nc"], o["nd"]]
        for j in range(self.n_inputs):
            if o["nb"][j]:
                lags.append(self.nk[j] + o["nb"][j] - 1 + nf_total - o["nf"][j])
        return int(max(lags))

    @property
    def params(self) -> np.ndarray:
        """Flat parameter vector in the order of :attr:`param_names`."""
        parts = [self.a[1:], *self.b, self.c[1:], self.d[1:], *(fj[1:] for fj in self.f)]
        return np.concatenate(parts)

    @property
    def param_names(self) -> tuple[str, ...]:
        """``a1..``, ``b1_1..`` (input 1, coefficient 1), ``c1..``, ``d1..``, ``f1_1..``."""
        o = self.orders
        names = [f"a{i}" for i in range(1, o["na"] + 1)]
        for j, nbj in enumerate(o["nb"], start=1):
            names += [f"b{j}_{i}" for i in range(1, nbj + 1)]
        names += [f"c{i}" for i in range(1, o["nc"] + 1)]
        names += [f"d{i}" for i in range(1, o["nd"] + 1)]
        for j, nfj in enumerate(o["nf"], start=1):
            names += [f"f{j}_{i}" for i in range(1, nfj + 1)]
        return tuple(names)

    def with_params(self, theta: np.ndarray) -> PolynomialModel:
        """Same structure and metadata, parameters from the flat vector ``theta``."""
        theta = np.asarray(theta, dtype=np.float64)
        o = self.orders
        if theta.shape != (len(self.param_names),):
            raise ValueError(f"theta has shape {theta.shape}, expected ({len(self.param_names)},)")
        pos = 0

        def take(k: int) -> np.ndarray:
            nonlocal pos
            out = theta[pos : pos + k]
            pos += k
            return out

        a = np.r_[1.0, take(o["na"])]
        b = [take(k).copy() for k in o["nb"]]
        c = np.r_[1.0, take(o["nc"])]
        d = np.r_[1.0, take(o["nd"])]
        f = [np.r_[1.0, take(k)] for k in o["nf"]]
        return PolynomialModel(
            a, b, self.nk, c, d, f,
            family=self.family, dt=self.dt, input_names=self.input_names, output_name=self.output_name,
        )

    def b_poly(self, j: int) -> np.ndarray:
        """Full numerator of input ``j`` in ``q⁻¹`` including the delay: ``[0]*nk_j + b_j``."""
        return np.r_[np.zeros(self.nk[j]), self.b[j]]

    def static_gain(self) -> np.ndarray:
        """Steady-state gain per input, ``B_j(1) / (A(1) F_j(1))`` (n_inputs,) [output unit / input unit]."""
        a1 = self.a.sum()
        return np.array([bj.sum() / (a1 * fj.sum()) for bj, fj in zip(self.b, self.f)])

    # ------------------------------------------------------------------ Model protocol
    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Free-run (noise-free) output for inputs ``u``.

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs, known from sample 0 on.
        y_init : ndarray (>= max_lag,), optional
            Measured initial outputs ("measured" policy): the result repeats
            ``y_init[:max_lag]`` and the recursion continues from them. ``None`` is the
            "zero" policy: zero initial state, inputs before sample 0 taken as zero, and the
            response computed from sample 0 on.

        Returns
        -------
        ndarray (n,)
        """
        u = self._check_u(u)
        n = u.shape[0]
        if y_init is None:
            y = np.zeros(n)
            for j in range(self.n_inputs):
                if len(self.b[j]):
                    y += lfilter(self.b_poly(j), np.convolve(self.a, self.f[j]), u[:, j])
            return y
        m = self.max_lag
        y_init = np.asarray(y_init, dtype=np.float64).reshape(-1)
        if y_init.shape[0] < m:
            raise ValueError(f"y_init has {y_init.shape[0]} samples, the model needs max_lag={m}")
        y = np.empty(n)
        y[: min(m, n)] = y_init[: min(m, n)]
        if n <= m:
            return y
        den, nums = self._common_denominator()
        x = np.zeros(n)
        for j, num in enumerate(nums):
            if num.any():
                x += lfilter(num, [1.0], u[:, j])
        nz = len(den) - 1
        if nz == 0:
            y[m:] = x[m:] / den[0]
        else:
            zi = lfiltic([1.0], den, y_init[:m][::-1][:nz])
            y[m:] = lfilter([1.0], den, x[m:], zi=zi)[0]
        return y

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int | float = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction (Ljung 1999, eq. 3.31; see the module docstring).

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs.
        y : ndarray (n,)
            Measured outputs; ``ŷ(t)`` uses ``y`` up to ``t − horizon`` only.
        horizon : int >= 1 or inf
            Prediction horizon [samples]; ``inf`` (or anything >= n − max_lag) is simulation
            with measured initial outputs.

        Returns
        -------
        ndarray (n,)
            The first ``max_lag`` samples equal the measurement.
        """
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != u.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples but y has {y.shape[0]}")
        if not (horizon >= 1):
            raise ValueError(f"horizon must be >= 1, got {horizon}")
        m, n = self.max_lag, y.shape[0]
        if horizon >= max(n - m, 1):
            return self.simulate(u, y[:m]) if n > m else y.copy()
        k = int(horizon)
        if k != horizon:
            raise ValueError(f"horizon must be an integer or inf, got {horizon}")
        eps = self.prediction_errors(u, y)
        if k == 1:
            return y - eps
        impulse = np.zeros(k)
        impulse[0] = 1.0
        h = lfilter(self.c, np.convolve(self.a, self.d), impulse)
        return y - lfilter(h, [1.0], eps)

    def prediction_errors(self, u: np.ndarray, y: np.ndarray) -> np.ndarray:
        """One-step prediction errors ``ε = (D/C)·(A y − Σ B_j/F_j u_j)`` (n,); zero before max_lag."""
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        m, n = self.max_lag, y.shape[0]
        v = np.zeros(n)
        if n <= m:
            return v
        if all(len(fj) == 1 for fj in self.f):
            # FIR in measured data: exact from max_lag on.
            w = lfilter(self.a, [1.0], y)
            for j in range(self.n_inputs):
                if len(self.b[j]):
                    w -= lfilter(self.b_poly(j), [1.0], u[:, j])
            v[m:] = w[m:]
        else:
            # A·(y − y_sim) equals A y − Σ B_j/F_j u_j for the measured-start realisation.
            v = lfilter(self.a, [1.0], y - self.simulate(u, y[:m]))
        if len(self.c) == 1 and len(self.d) == 1:
            return v
        return lfilter(self.d, self.c, v)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``a, c, d, nk`` and ``b<j>, f<j>`` per input (j from 1)."""
        out = {"a": self.a.copy(), "c": self.c.copy(), "d": self.d.copy(), "nk": np.array(self.nk, dtype=np.int64)}
        for j in range(self.n_inputs):
            out[f"b{j + 1}"] = self.b[j].copy()
            out[f"f{j + 1}"] = self.f[j].copy()
        return out

    def describe(self) -> dict[str, Any]:
        """JSON-able structure: family, orders, number of inputs, names, sample interval."""
        return {
            "class": "PolynomialModel",
            "family": self.family,
            "n_inputs": self.n_inputs,
            **self.orders,
            "dt": self.dt,
            "input_names": None if self.input_names is None else list(self.input_names),
            "output_name": self.output_name,
            "param_names": list(self.param_names),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], description: Mapping[str, Any]) -> PolynomialModel:
        """Rebuild a model from :meth:`to_arrays` and :meth:`describe` output."""
        n_inputs = int(description["n_inputs"])
        model = cls(
            arrays["a"],
            [arrays[f"b{j + 1}"] for j in range(n_inputs)],
            [int(k) for k in np.asarray(arrays["nk"]).reshape(-1)],
            arrays["c"],
            arrays["d"],
            [arrays[f"f{j + 1}"] for j in range(n_inputs)],
            family=description.get("family"),
            dt=description.get("dt"),
            input_names=description.get("input_names"),
            output_name=description.get("output_name"),
        )
        for key in ("na", "nc", "nd"):
            if key in description and description[key] != model.orders[key]:
                raise ValueError(f"arrays give {key}={model.orders[key]}, description says {description[key]}")
        return model

    def __repr__(self) -> str:
        o = self.orders
        return (
            f"PolynomialModel(family={self.family!r}, na={o['na']}, nb={o['nb']}, nc={o['nc']}, "
            f"nd={o['nd']}, nf={o['nf']}, nk={o['nk']})"
        )

    # ------------------------------------------------------------------ helpers
    def _check_u(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_inputs:
            raise ValueError(f"u must have shape (n, {self.n_inputs}), got {u.shape}")
        return u

    def _common_denominator(self) -> tuple[np.ndarray, list[np.ndarray]]:
        """``A·ΠF_i`` and the numerators ``B_j·Π_{i≠j}F_i`` (delay included)."""
        den = self.a.copy()
        for fj in self.f:
            den = np.convolve(den, fj)
        nums = []
        for j in range(self.n_inputs):
            num = self.b_poly(j) if len(self.b[j]) else np.zeros(1)
            for i, fi in enumerate(self.f):
                if i != j:
                    num = np.convolve(num, fi)
            nums.append(num)
        return den, nums


def _monic(p: Sequence[float], name: str) -> np.ndarray:
    p = np.atleast_1d(np.asarray(p, dtype=np.float64)).copy()
    if p.ndim != 1 or p.shape[0] == 0 or p[0] != 1.0:
        raise ValueError(f"polynomial {name} must be 1-D and monic (leading coefficient 1), got {p}")
    return p


def _infer_family(model: PolynomialModel) -> str:
    has_a, has_c, has_d = len(model.a) > 1, len(model.c) > 1, len(model.d) > 1
    has_f = any(len(fj) > 1 for fj in model.f)
    if not has_f and not has_d:
        return "armax" if has_c else "arx"
    if not has_a and not has_c and not has_d:
        return "oe"
    if not has_a:
        return "bj"
    return "polynomial"
