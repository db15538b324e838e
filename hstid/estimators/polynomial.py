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
  predictor ``ŷ = y − ε``; for ``k`` beyond the data length it equals ``simulate(u, y)``
  (the same initial-state policy) exactly, and ``k = inf`` is simulation.

Both start from the "measured" initial state: the first ``max_lag`` outputs are the
measurement, prediction errors before ``max_lag`` are zero (the conditional start of
Ljung 1999, §10.3), inputs are known from sample 0 on. How the measured outputs set the
state depends on the structure:

* ``F = 1`` (ARX, ARMAX): the difference equation ``A y = Σ B_j u_j`` is seeded with the
  first ``max_lag`` measured outputs — exact, the state *is* the past outputs.
* ``F ≠ 1`` (OE, BJ, general): the past outputs do not determine the internal state of the
  input branches ``B_j/F_j``; seeding a common-denominator form ``A·ΠF_j`` with them is
  numerically catastrophic when the ``F_j`` have roots near 1 (it amplifies the mismatch
  between the measured outputs and the branches' unknown states). Instead the initial state
  of every branch and of ``1/A`` is *estimated* (MATLAB ``compare(..., InitialCondition=
  'estimate')``, ``findstates``): the free response is linear in the state, so one small
  ridge-regularised least-squares problem makes the simulated output match the measurement
  over an initial window of :attr:`PolynomialModel.initial_window` samples
  (``max(10·max_lag, 50, 5·τ_slowest)``, or all of ``y_init`` when shorter: the window must
  see the slowest mode decay, else near-integrator states are not observable). Each branch
  is then simulated separately (its own ``lfilter`` and initial conditions) and the branches
  summed — never over a common denominator, which is also better conditioned.

Because the estimate uses the measured outputs of the whole window, the output at samples
inside the window depends on measurements up to the window's end (as in MATLAB), and so do
the k-step predictions of an ``F ≠ 1`` model (their one-step errors are taken against that
simulation); the score of :func:`hstid.validation.compare` still starts at ``max_lag``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from scipy.signal import lfilter, lfiltic

__all__ = ["PolynomialModel"]

#: Relative Tikhonov weight of the initial-state estimate: ``λ = RIDGE · σ_max²`` with
#: ``σ_max`` the largest singular value of the free-response matrix. It only damps state
#: directions with singular values below ~1e-7·σ_max (a rank-deficient or non-minimal
#: realisation, e.g. the window shorter than the state), keeping them near zero instead of
#: letting noise blow them up; a well-posed estimate is biased by ~``RIDGE·cond(Φ)²``
#: (2e-7 relative at cond 5e3, the forwarder-like near-integrator test).
INITIAL_STATE_RIDGE = 1e-14

#: Upper bound of :attr:`PolynomialModel.initial_window` [samples] (memory: the free-response
#: matrix is window × n_states).
INITIAL_WINDOW_MAX = 200_000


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
        """Samples copied from the measurement before simulation/prediction starts.

        The order of the model's input-output difference equation: ``A·ΠF_i y =
        Σ_j B_j·Π_{i≠j}F_i u_j`` has output order ``na + Σ nf_j`` and input orders
        ``nk_j + nb_j − 1 + Σ_{i≠j} nf_i``; the predictor also needs ``nc`` and ``nd``.

        For ``F = 1`` (ARX, ARMAX) these samples *are* the initial state of the simulation.
        For ``F ≠ 1`` the state is estimated from the first :attr:`initial_window` measured
        outputs instead (see :meth:`simulate`); ``max_lag`` keeps its meaning as the number
        of leading samples that are the measurement and are not scored.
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
        """Same structure and metadata, parameters from the flat vector ``theta``.

        Parameters
        ----------
        theta : ndarray (d,)
            Coefficients (a, c, d, f [1]; b [unit of y / unit of u]) in :attr:`param_names`
            order.
        """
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
            a,
            b,
            self.nk,
            c,
            d,
            f,
            family=self.family,
            dt=self.dt,
            input_names=self.input_names,
            output_name=self.output_name,
        )

    def b_poly(self, j: int) -> np.ndarray:
        """Full numerator of input ``j`` in ``q⁻¹`` including the delay: ``[0]*nk_j + b_j``.

        Parameters
        ----------
        j : int
            Input index.
        """
        return np.r_[np.zeros(self.nk[j]), self.b[j]]

    @property
    def initial_window(self) -> int:
        """Samples of measured output used to estimate the initial state when ``F ≠ 1``.

        ``max(10·max_lag, 50, 5·τ)`` with ``τ = −1/ln|p|`` the time constant [samples] of the
        slowest pole ``p`` (a pole on or outside the unit circle makes it unbounded), at most
        ``INITIAL_WINDOW_MAX``; :meth:`simulate` caps it further at the length of the data.
        The window must see the slowest mode decay: with F roots near 1 (0.9996, 0.99997 on
        the forwarder's engine torque, τ ≈ 33 000 samples) a 50-sample window cannot tell the
        near-integrator states of two branches apart, and the estimate extrapolates badly.
        """
        base = max(10 * self.max_lag, 50)
        mag = np.abs(self.poles())
        if mag.size == 0 or mag.max() == 0.0:
            return base
        r = float(mag.max())
        if not np.isfinite(r) or r >= 1.0:
            return INITIAL_WINDOW_MAX
        return int(min(INITIAL_WINDOW_MAX, max(base, np.ceil(-5.0 / np.log(r)))))

    @property
    def n_states(self) -> int:
        """Dimension of the per-branch realisation the simulation uses when ``F ≠ 1``:
        ``na + Σ_j max(nf_j, nk_j + nb_j − 1)`` (branches with ``nb_j = 0`` count nothing)."""
        return sum(self._state_sizes())

    def poles(self) -> np.ndarray:
        """Poles of the simulation, the roots of ``A`` and of every ``F_j`` whose ``B_j`` is
        not empty (complex ndarray, in ``z``)."""
        polys = [self.a] + [fj for fj, bj in zip(self.f, self.b) if len(bj)]
        roots = [np.roots(p) for p in polys if len(p) > 1]
        return np.concatenate(roots) if roots else np.zeros(0, dtype=complex)

    def is_stable(self) -> bool:
        """True if every pole of the simulation (roots of ``A·F_j``) lies strictly inside
        the unit circle; an unstable model's free run grows without bound."""
        poles = self.poles()
        return bool(np.all(np.isfinite(poles)) and np.all(np.abs(poles) < 1.0))

    def static_gain(self) -> np.ndarray:
        """Steady-state gain per input, ``B_j(1) / (A(1) F_j(1))`` (n_inputs,) [output unit / input unit]."""
        a1 = self.a.sum()
        return np.array([bj.sum() / (a1 * fj.sum()) for bj, fj in zip(self.b, self.f)])

    # ------------------------------------------------------------------ Model protocol
    def simulate(
        self, u: np.ndarray, y_init: np.ndarray | None = None, *, window: int | None = None
    ) -> np.ndarray:
        """Free-run (noise-free) output for inputs ``u``.

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs [SI], known from sample 0 on.
        y_init : ndarray (>= max_lag,), optional
            Measured outputs [SI] from sample 0 on ("measured" policy); the result repeats
            ``y_init[:max_lag]``. With ``F = 1`` (ARX, ARMAX) the recursion continues exactly
            from those ``max_lag`` outputs. With ``F ≠ 1`` the initial state of every branch
            ``B_j/F_j`` and of ``1/A`` is estimated by least squares so that the simulated
            output matches ``y_init`` over the first ``window`` samples — pass the whole
            measured record (only the window is read). ``None`` is the "zero" policy: zero
            initial state, inputs before sample 0 taken as zero, the response computed from
            sample 0 on.
        window : int, optional
            Samples of ``y_init`` the state estimate uses (``F ≠ 1`` only); default
            :attr:`initial_window`, always capped at ``len(y_init)`` and ``n``.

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
        if self._has_f:
            z = self.initial_state(u, y_init, window=window)
            y = self._branches(u, z)
            y[: min(m, n)] = y_init[: min(m, n)]
            return y
        y = np.empty(n)
        y[: min(m, n)] = y_init[: min(m, n)]
        if n <= m:
            return y
        x = np.zeros(n)
        for j in range(self.n_inputs):
            if len(self.b[j]):
                x += lfilter(self.b_poly(j), [1.0], u[:, j])
        if m == 0 or len(self.a) == 1:
            y[m:] = x[m:]
        else:
            # A y = x, seeded with the measured outputs: exact (the state is the past outputs).
            zi = lfiltic([1.0], self.a, y_init[:m][::-1][: len(self.a) - 1])
            y[m:] = lfilter([1.0], self.a, x[m:], zi=zi)[0]
        return y

    def initial_state(
        self, u: np.ndarray, y: np.ndarray, *, window: int | None = None
    ) -> np.ndarray:
        """Least-squares initial state of the per-branch realisation (``F ≠ 1``), (n_states,).

        The simulated output is ``ŷ = ŷ_forced + Φ z`` — forced response from zero state plus
        the free response, linear in the state ``z`` (the ``lfilter`` initial conditions of
        each branch ``B_j/F_j``, then of ``1/A``). ``z`` minimises
        ``‖y − ŷ‖² + λ‖z‖²`` over the first ``window`` samples (MATLAB ``findstates``), with
        the tiny ridge ``λ = INITIAL_STATE_RIDGE · σ_max(Φ)²`` against near-singular ``Φ``.

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs [SI] from sample 0 on.
        y : ndarray (>= 1,)
            Measured outputs [SI] from sample 0 on.
        window : int, optional
            Samples fitted; default :attr:`initial_window`, capped at ``len(y)`` and ``n``.
        """
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        w = self.initial_window if window is None else int(window)
        if w < 1:
            raise ValueError(f"window must be >= 1, got {window}")
        w = min(w, y.shape[0], u.shape[0])
        p = self.n_states
        if p == 0 or w == 0:
            return np.zeros(p)
        forced = self._branches(u[:w], np.zeros(p))
        phi = np.empty((w, p))
        zero_u = np.zeros((w, self.n_inputs))
        for k in range(p):
            e = np.zeros(p)
            e[k] = 1.0
            phi[:, k] = self._branches(zero_u, e)
        if not (
            np.all(np.isfinite(phi)) and np.all(np.isfinite(forced)) and np.all(np.isfinite(y[:w]))
        ):
            return np.zeros(p)  # an unstable model overflowing inside the window: no estimate
        r = y[:w] - forced
        scale = np.linalg.norm(phi, 2)
        if scale == 0.0:
            return np.zeros(p)
        lam = np.sqrt(INITIAL_STATE_RIDGE) * scale
        z, *_ = np.linalg.lstsq(
            np.vstack([phi, lam * np.eye(p)]), np.r_[r, np.zeros(p)], rcond=None
        )
        return z

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int | float = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction (Ljung 1999, eq. 3.31; see the module docstring).

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs [SI].
        y : ndarray (n,)
            Measured outputs [SI]; ``ŷ(t)`` uses ``y`` up to ``t − horizon`` only — and, for
            ``F ≠ 1``, the initial-state window of :meth:`simulate`.
        horizon : int >= 1 or inf
            Prediction horizon [samples]; ``inf`` (or anything >= n − max_lag) is
            ``simulate(u, y)``, the simulation with the "measured" initial-state policy.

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
            return self.simulate(u, y) if n > m else y.copy()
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
        """One-step prediction errors ``ε = (D/C)·(A y − Σ B_j/F_j u_j)`` (n,); zero before
        max_lag.

        Parameters
        ----------
        u : ndarray (n, n_inputs) or (n,)
            Inputs [SI].
        y : ndarray (n,)
            Measured outputs [SI].
        """
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        m, n = self.max_lag, y.shape[0]
        v = np.zeros(n)
        if n <= m:
            return v
        if not self._has_f:
            # FIR in measured data: exact from max_lag on.
            w = lfilter(self.a, [1.0], y)
            for j in range(self.n_inputs):
                if len(self.b[j]):
                    w -= lfilter(self.b_poly(j), [1.0], u[:, j])
            v[m:] = w[m:]
        else:
            # A·(y − y_sim) equals A y − Σ B_j/F_j u_j for the simulation with the estimated
            # initial state (same policy as simulate(u, y)); zero before max_lag.
            v = lfilter(self.a, [1.0], y - self.simulate(u, y))
        if len(self.c) == 1 and len(self.d) == 1:
            return v
        return lfilter(self.d, self.c, v)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``a, c, d, nk`` and ``b<j>, f<j>`` per input (j from 1)."""
        out = {
            "a": self.a.copy(),
            "c": self.c.copy(),
            "d": self.d.copy(),
            "nk": np.array(self.nk, dtype=np.int64),
        }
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
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], description: Mapping[str, Any]
    ) -> PolynomialModel:
        """Rebuild a model from :meth:`to_arrays` and :meth:`describe` output.

        Parameters
        ----------
        arrays : mapping of str -> ndarray
            The stored coefficients [SI] (a, c, d, f [1]; b [unit of y / unit of u]).
        description : mapping
            The stored description (orders, names).
        """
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
                raise ValueError(
                    f"arrays give {key}={model.orders[key]}, description says {description[key]}"
                )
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

    @property
    def _has_f(self) -> bool:
        return any(len(fj) > 1 for fj, bj in zip(self.f, self.b) if len(bj))

    def _state_sizes(self) -> list[int]:
        """Initial-condition length of each branch ``B_j/F_j`` (lfilter's ``zi``), then of ``1/A``."""
        sizes = [
            max(len(self.b_poly(j)), len(self.f[j])) - 1 if len(self.b[j]) else 0
            for j in range(self.n_inputs)
        ]
        return [*sizes, len(self.a) - 1]

    def _branches(self, u: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``y = (1/A) Σ_j (B_j/F_j) u_j`` from the initial conditions ``z`` (n,): each branch
        filtered separately with its own state, the sum through ``1/A`` with its own."""
        sizes = self._state_sizes()
        n = u.shape[0]
        x = np.zeros(n)
        pos = 0
        for j in range(self.n_inputs):
            k = sizes[j]
            if len(self.b[j]):
                if k:
                    x += lfilter(self.b_poly(j), self.f[j], u[:, j], zi=z[pos : pos + k])[0]
                else:
                    x += self.b_poly(j)[0] * u[:, j]
            pos += k
        if len(self.a) == 1:
            return x
        return lfilter([1.0], self.a, x, zi=z[pos : pos + sizes[-1]])[0]


def _monic(p: Sequence[float], name: str) -> np.ndarray:
    p = np.atleast_1d(np.asarray(p, dtype=np.float64)).copy()
    if p.ndim != 1 or p.shape[0] == 0 or p[0] != 1.0:
        raise ValueError(
            f"polynomial {name} must be 1-D and monic (leading coefficient 1), got {p}"
        )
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
