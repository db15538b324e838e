"""Polynomial NARX with term selection by the error-reduction ratio (FROLS).

The model is a sum of named polynomial terms in lagged outputs and inputs,

    y(k) = Σ_i θ_i · Π_{(s, l) ∈ term_i} s(k − l),

e.g. ``0.5·Td(k-1) + 0.8·Dp(k-1) − 0.3·Dp(k-1)*Td(k-1) + 0.1·Dp(k-2)^2``. The candidate set
holds a constant (``const``), the lagged outputs ``y(k-1) … y(k-ny)``, the lagged inputs
``u_j(k-nk_j) … u_j(k-nk_j-nu_j+1)`` and every product of them up to ``degree`` factors.
Terms are picked one at a time by forward regression with orthogonal least squares
(modified Gram–Schmidt): at each step the candidate whose orthogonalised column explains
the largest share of ``yᵀy`` — its error-reduction ratio (ERR) — enters (Billings 2013,
*Nonlinear System Identification*, §3.2–3.4). Selection stops at ``n_terms``, when the
error-to-signal ratio ``1 − Σ ERR`` falls to ``err_tol``, or when the next term would not
lower the information criterion; the parameters are then re-estimated by ordinary least
squares on the chosen terms over all experiments.

Term names: a factor is ``name(k-l)`` (``name(k)`` for lag 0); factors are written in
regressor order (output first, then the inputs in order, lags ascending) and joined with
``*``; a repeated factor is written once with a power, ``u(k-2)^2``.

Data follow :mod:`hstid.estimators._base`: one or several experiments, rows never
straddle two of them; ``max_lag`` is set by the orders (``max(ny, nk_j + nu_j − 1)``),
not by the chosen terms, so estimation and simulation start at the same sample.
"""

from __future__ import annotations

import re
import time
from collections.abc import Callable, Sequence
from itertools import combinations_with_replacement
from typing import Any, Literal

import numpy as np
from numba import njit

from ._base import EstimationResult, Experiment, as_experiments, information_criteria

__all__ = ["narx", "NarxModel", "CONSTANT"]

#: Name of the constant term.
CONSTANT = "const"

# Relative squared norm below which an orthogonalised candidate counts as linearly
# dependent on the terms already chosen (e.g. u² of a ±1 binary signal is the constant).
_DEPENDENCE_TOL = 1e-10


def narx(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    *,
    input_names: Sequence[str] | None = None,
    output_name: str = "y",
    ny: int,
    nu: int | Sequence[int],
    nk: int | Sequence[int] = 1,
    degree: int = 2,
    n_terms: int | None = None,
    err_tol: float | None = None,
    criterion: Literal["aic", "bic"] | None = "bic",
    candidates: Sequence[str] | None = None,
    constant: bool = True,
) -> EstimationResult:
    """Estimate a polynomial NARX model, terms chosen by FROLS.

    Parameters
    ----------
    data : Experiment, (u, y) or sequence of them
        Experiments: ``u`` (n, n_inputs) inputs, ``y`` (n,) output, any consistent units
        (the coefficients carry them). Several experiments are stacked row-wise without
        rows that straddle two of them.
    input_names : sequence of str, optional
        One name per input, used in term names (default ``u1``, ``u2``, …).
    output_name : str
        Name of the output in term names (default ``y``).
    ny : int
        Number of output lags, ``y(k-1) … y(k-ny)``; 0 gives a NFIR model.
    nu : int or sequence of int (n_inputs,)
        Number of lags per input (MATLAB ``nb``); 0 leaves that input out.
    nk : int or sequence of int (n_inputs,)
        Input delay in samples per input: input ``j`` enters as
        ``u_j(k-nk_j) … u_j(k-nk_j-nu_j+1)``.
    degree : int
        Highest number of factors in a term (1 = linear ARX terms only).
    n_terms : int, optional
        Largest number of terms to select (default: all independent candidates).
    err_tol : float, optional
        Stop once the error-to-signal ratio ``1 − Σ ERR`` is at most this (e.g. 1e-3).
    criterion : {"bic", "aic"} or None
        Stop when the next term would not lower this criterion (computed from the
        orthogonal residual). Pass ``None`` to select exactly ``n_terms`` terms. BIC is the
        default because a greedy search over many candidates makes AIC's penalty (2 per
        term) too weak: on 10⁴ samples with 165 degree-3 candidates and 5 true terms, AIC
        kept 23 terms and BIC 6.
    candidates : sequence of str, optional
        Restrict the candidate set to these term names (order and factor order do not
        matter, ``x*x`` equals ``x^2``); each must lie inside ``ny``/``nu``/``nk``/``degree``.
    constant : bool
        Include the constant term among the candidates (ignored when ``candidates`` is given).

    Returns
    -------
    EstimationResult
        ``params`` and ``param_names`` in selection order (largest ERR first); covariance
        ``σ²(XᵀX)⁻¹`` of the final least-squares fit with ``σ²`` the unbiased residual
        variance, which is also ``noise_variance``; ``criteria`` from the mean squared
        one-step residual. ``info`` holds ``err`` (ERR per term, selection order), ``esr``
        (``1 − Σ ERR``), ``stopped_by`` (``"n_terms"``, ``"err_tol"``, ``"aic"``, ``"bic"``
        or ``"candidates_exhausted"``), ``criterion_path`` (criterion after 0, 1, … terms),
        ``n_candidates`` and ``time`` [s].

    Raises
    ------
    ValueError
        Bad orders, names, candidates or stopping rule, or too few samples.
    """
    t0 = time.perf_counter()
    exps = _check_finite(as_experiments(data))
    n_inputs = exps[0].u.shape[1]
    input_names, output_name = _check_names(input_names, output_name, n_inputs)
    ny, nu, nk = _check_orders(ny, nu, nk, n_inputs)
    if not isinstance(degree, (int, np.integer)) or degree < 1:
        raise ValueError(f"degree must be an integer >= 1, got {degree!r}")
    if criterion not in ("aic", "bic", None):
        raise ValueError(f"criterion must be 'aic', 'bic' or None, got {criterion!r}")
    if n_terms is not None and (not isinstance(n_terms, (int, np.integer)) or n_terms < 1):
        raise ValueError(f"n_terms must be a positive integer, got {n_terms!r}")
    if err_tol is not None and not 0.0 <= err_tol < 1.0:
        raise ValueError(f"err_tol must lie in [0, 1), got {err_tol!r}")
    if n_terms is None and err_tol is None and criterion is None:
        raise ValueError("give a stopping rule: n_terms, err_tol or criterion")

    regs = _regressors(ny, nu, nk)
    if not regs:
        raise ValueError("no regressor: ny and every nu are zero")
    max_lag = _max_lag(ny, nu, nk)
    names = _regressor_names(regs, input_names, output_name)
    terms = _candidate_terms(len(regs), degree, constant)
    if candidates is not None:
        terms = _select_candidates(candidates, terms, regs, names)

    X, y = _stack(exps, regs, terms, max_lag)
    n = y.shape[0]
    if n < 2:
        raise ValueError(f"only {n} usable samples after the first max_lag={max_lag} of each experiment")
    if not np.any(y):
        raise ValueError("the output is identically zero on the estimation rows")

    n_max = min(len(terms), n - 1) if n_terms is None else min(n_terms, len(terms), n - 1)
    chosen, errs, stopped_by, ic_path = _frols(X, y, n_max, err_tol, criterion)
    if stopped_by == "n_terms" and n_terms is None:
        stopped_by = "candidates_exhausted"

    Xs = X[:, chosen]
    theta, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    resid = y - Xs @ theta
    rss = float(resid @ resid)
    d = len(chosen)
    sigma2 = rss / (n - d) if n > d else np.nan
    covariance = sigma2 * np.linalg.pinv(Xs.T @ Xs)

    chosen_terms = [terms[i] for i in chosen]
    term_vars, term_lags = _term_arrays(chosen_terms, regs, degree)
    model = NarxModel(
        theta,
        term_vars,
        term_lags,
        ny=ny,
        nu=nu,
        nk=nk,
        degree=degree,
        input_names=input_names,
        output_name=output_name,
    )
    return EstimationResult(
        model=model,
        family="narx",
        orders={"ny": ny, "nu": list(nu), "nk": list(nk), "degree": degree, "n_terms": d},
        params=theta,
        param_names=tuple(model.term_names),
        covariance=covariance,
        noise_variance=float(sigma2),
        n_samples=n,
        criteria=information_criteria(rss / n, n, d),
        info={
            "selection": "frols",
            "focus": "prediction",
            "err": tuple(float(e) for e in errs),
            "esr": float(1.0 - sum(errs)),
            "stopped_by": stopped_by,
            "criterion": criterion,
            "criterion_path": tuple(float(v) for v in ic_path),
            "n_candidates": len(terms),
            "n_experiments": len(exps),
            "time": time.perf_counter() - t0,
        },
    )


class NarxModel:
    """A polynomial NARX model: coefficients and the (signal, lag) factors of each term.

    Parameters
    ----------
    theta : ndarray (n_terms,)
        Term coefficients.
    term_vars : int ndarray (n_terms, degree)
        Signal of each factor: 0 the output, ``j + 1`` input ``j``, -1 no factor (padding;
        a row of -1 is the constant).
    term_lags : int ndarray (n_terms, degree)
        Lag of each factor in samples (output lags >= 1, input lags >= 0); -1 for padding.
    ny, nu, nk, degree :
        The structure the terms were chosen from; ``max_lag`` follows from it.
    input_names, output_name :
        Signal names used in term names.
    """

    family = "narx"

    def __init__(
        self,
        theta: np.ndarray,
        term_vars: np.ndarray,
        term_lags: np.ndarray,
        *,
        ny: int,
        nu: Sequence[int],
        nk: Sequence[int],
        degree: int,
        input_names: Sequence[str],
        output_name: str,
    ) -> None:
        self.theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        self.term_vars = np.asarray(term_vars, dtype=np.int64).reshape(len(self.theta), -1)
        self.term_lags = np.asarray(term_lags, dtype=np.int64).reshape(len(self.theta), -1)
        self.ny, self.nu, self.nk = _check_orders(ny, nu, nk, len(input_names))
        self.degree = int(degree)
        self.input_names, self.output_name = _check_names(input_names, output_name, len(input_names))
        self._check_terms()
        # Output factors as a lag matrix (0 = no factor) for the simulation kernel.
        self._out_lags = np.where(self.term_vars == 0, self.term_lags, 0).astype(np.int64)

    @property
    def max_lag(self) -> int:
        """Samples needed before the first simulated output: ``max(ny, nk_j + nu_j − 1)``."""
        return _max_lag(self.ny, self.nu, self.nk)

    @property
    def n_inputs(self) -> int:
        return len(self.input_names)

    @property
    def term_names(self) -> list[str]:
        """Term names in coefficient order, e.g. ``["Td(k-1)", "dp(k-1)*Dp(k-1)"]``."""
        return [
            _term_name(
                [(int(v), int(l)) for v, l in zip(tv, tl) if v >= 0], self.input_names, self.output_name
            )
            for tv, tl in zip(self.term_vars, self.term_lags)
        ]

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Free-run simulation.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs (1-D allowed for one input).
        y_init : ndarray (>= max_lag,), optional
            Initial outputs (the "measured" policy); only the first ``max_lag`` are used.
            ``None`` starts from zeros (the "zero" policy).

        Returns
        -------
        ndarray (n,)
            Simulated output; the first ``max_lag`` samples repeat ``y_init``.
        """
        u = self._check_u(u)
        y = _initial_outputs(u.shape[0], self.max_lag, y_init)
        P = self._input_part(u)
        return _simulate_kernel(P, self._out_lags, self.theta, y, self.max_lag)

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction ŷ(k | k − horizon).

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs.
        y : ndarray (n,)
            Measured output.
        horizon : int
            Prediction horizon in samples (>= 1); a horizon that reaches back before
            ``max_lag`` everywhere equals :meth:`simulate` with the measured initial outputs.

        Returns
        -------
        ndarray (n,)
            Prediction; the first ``max_lag`` samples are the measurement.
        """
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != u.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples but y has {y.shape[0]}")
        P = self._input_part(u)

        def one_step(rows: np.ndarray, ylags: np.ndarray) -> np.ndarray:
            prod = P[rows] * self.theta
            for j in range(self._out_lags.shape[1]):
                lag = self._out_lags[:, j]
                has = lag > 0
                if has.any():
                    prod[:, has] *= ylags[:, lag[has] - 1]
            return prod.sum(axis=1)

        return _kstep_predict(y, self.max_lag, self.ny, horizon, one_step, lambda: self.simulate(u, y))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``theta`` (n_terms,), ``term_vars`` and ``term_lags`` (n_terms, degree)."""
        return {"theta": self.theta.copy(), "term_vars": self.term_vars.copy(), "term_lags": self.term_lags.copy()}

    def describe(self) -> dict[str, Any]:
        """Orders, names and term names (JSON-able)."""
        return {
            "family": self.family,
            "ny": self.ny,
            "nu": list(self.nu),
            "nk": list(self.nk),
            "degree": self.degree,
            "max_lag": self.max_lag,
            "input_names": list(self.input_names),
            "output_name": self.output_name,
            "terms": self.term_names,
        }

    @classmethod
    def from_arrays(cls, arrays: dict[str, np.ndarray], description: dict[str, Any]) -> NarxModel:
        """Rebuild a model from :meth:`to_arrays` and :meth:`describe`."""
        if description.get("family", "narx") != "narx":
            raise ValueError(f"not a NARX model description: family {description.get('family')!r}")
        model = cls(
            arrays["theta"],
            arrays["term_vars"],
            arrays["term_lags"],
            ny=description["ny"],
            nu=description["nu"],
            nk=description["nk"],
            degree=description["degree"],
            input_names=description["input_names"],
            output_name=description["output_name"],
        )
        if "terms" in description and list(description["terms"]) != model.term_names:
            raise ValueError("term names in the description do not match the term arrays")
        return model

    def __repr__(self) -> str:
        body = " + ".join(f"{c:.4g}*{n}" for c, n in zip(self.theta, self.term_names))
        return f"NarxModel({self.output_name}(k) = {body})"

    # -- private -----------------------------------------------------------------------

    def _check_u(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.n_inputs:
            raise ValueError(f"u must have shape (n, {self.n_inputs}), got {u.shape}")
        return u

    def _input_part(self, u: np.ndarray) -> np.ndarray:
        """Product of the input factors of every term, (n, n_terms); 1 for none."""
        n = u.shape[0]
        P = np.ones((n, len(self.theta)))
        for i, (tv, tl) in enumerate(zip(self.term_vars, self.term_lags)):
            for v, lag in zip(tv, tl):
                if v >= 1:
                    P[:, i] *= _shift(u[:, v - 1], lag)
        return P

    def _check_terms(self) -> None:
        if self.term_vars.shape != self.term_lags.shape:
            raise ValueError("term_vars and term_lags must have the same shape")
        if self.term_vars.shape[1] > self.degree:
            raise ValueError(f"terms have up to {self.term_vars.shape[1]} factors but degree is {self.degree}")
        allowed = set(_regressors(self.ny, self.nu, self.nk))
        for tv, tl in zip(self.term_vars, self.term_lags):
            for v, lag in zip(tv, tl):
                if v < 0:
                    continue
                if (int(v), int(lag)) not in allowed:
                    raise ValueError(f"factor (signal {v}, lag {lag}) lies outside ny/nu/nk")


# ---- private helpers -----------------------------------------------------------------

_FACTOR = re.compile(r"^\s*(?P<name>[^()*^\s]+)\(k(?:-(?P<lag>\d+))?\)\s*(?:\^\s*(?P<pow>\d+))?\s*$")


def _check_names(
    input_names: Sequence[str] | None, output_name: str, n_inputs: int
) -> tuple[tuple[str, ...], str]:
    if input_names is None:
        input_names = [f"u{j + 1}" for j in range(n_inputs)]
    input_names = tuple(str(s) for s in input_names)
    if len(input_names) != n_inputs:
        raise ValueError(f"{len(input_names)} input names for {n_inputs} inputs")
    all_names = (str(output_name), *input_names)
    if len(set(all_names)) != len(all_names):
        raise ValueError(f"signal names must be distinct, got {all_names}")
    for s in all_names:
        if not s or re.search(r"[()*^\s]", s) or s == CONSTANT:
            raise ValueError(f"signal name {s!r} is empty, reserved or contains one of '()*^' or a space")
    return input_names, str(output_name)


def _check_finite(exps: list[Experiment]) -> list[Experiment]:
    for i, e in enumerate(exps):
        if not (np.all(np.isfinite(e.u)) and np.all(np.isfinite(e.y))):
            raise ValueError(f"experiment {i} contains NaN or infinite samples")
    return exps


def _check_orders(
    ny: int, nu: int | Sequence[int], nk: int | Sequence[int], n_inputs: int
) -> tuple[int, tuple[int, ...], tuple[int, ...]]:
    """Validate orders; broadcast an int ``nu``/``nk`` to every input."""

    def per_input(x, what):
        xs = [x] * n_inputs if np.isscalar(x) else list(x)
        if len(xs) != n_inputs:
            raise ValueError(f"{what} has {len(xs)} entries for {n_inputs} inputs")
        for v in xs:
            if not isinstance(v, (int, np.integer)) or v < 0:
                raise ValueError(f"{what} must be non-negative integers, got {xs}")
        return tuple(int(v) for v in xs)

    if not isinstance(ny, (int, np.integer)) or ny < 0:
        raise ValueError(f"ny must be a non-negative integer, got {ny!r}")
    return int(ny), per_input(nu, "nu"), per_input(nk, "nk")


def _max_lag(ny: int, nu: Sequence[int], nk: Sequence[int]) -> int:
    return max([ny] + [k + n - 1 for n, k in zip(nu, nk) if n > 0])


def _regressors(ny: int, nu: Sequence[int], nk: Sequence[int]) -> list[tuple[int, int]]:
    """(signal, lag) of every lagged regressor: outputs first, then inputs, lags ascending."""
    regs = [(0, lag) for lag in range(1, ny + 1)]
    for j, (n, k) in enumerate(zip(nu, nk)):
        regs += [(j + 1, k + i) for i in range(n)]
    return regs


def _regressor_names(regs, input_names, output_name) -> list[str]:
    return [_factor_name(v, lag, input_names, output_name) for v, lag in regs]


def _factor_name(v: int, lag: int, input_names, output_name) -> str:
    name = output_name if v == 0 else input_names[v - 1]
    return f"{name}(k)" if lag == 0 else f"{name}(k-{lag})"


def _term_name(factors: list[tuple[int, int]], input_names, output_name) -> str:
    """Name of a term from its (signal, lag) factors, in canonical (regressor) order."""
    if not factors:
        return CONSTANT
    # Canonical order: output before inputs, inputs in order, lags ascending.
    factors = sorted(factors)
    parts, i = [], 0
    while i < len(factors):
        j = i
        while j < len(factors) and factors[j] == factors[i]:
            j += 1
        name = _factor_name(*factors[i], input_names, output_name)
        parts.append(name if j - i == 1 else f"{name}^{j - i}")
        i = j
    return "*".join(parts)


def _candidate_terms(n_regs: int, degree: int, constant: bool) -> list[tuple[int, ...]]:
    """Every monomial as a sorted tuple of regressor indices; () is the constant."""
    terms: list[tuple[int, ...]] = [()] if constant else []
    for d in range(1, degree + 1):
        terms += list(combinations_with_replacement(range(n_regs), d))
    return terms


def _select_candidates(candidates, terms, regs, names) -> list[tuple[int, ...]]:
    """Parse candidate names to terms of the structural set (order-insensitive)."""
    index = {name: i for i, name in enumerate(names)}
    allowed = set(terms)
    out: list[tuple[int, ...]] = []
    for cand in candidates:
        key = _parse_term(str(cand), index)
        if key not in allowed:
            raise ValueError(f"candidate {cand!r} lies outside ny/nu/nk/degree")
        if key not in out:
            out.append(key)
    if not out:
        raise ValueError("empty candidate list")
    return out


def _parse_term(text: str, index: dict[str, int]) -> tuple[int, ...]:
    if text.strip() in (CONSTANT, "1"):
        return ()
    factors: list[int] = []
    for part in text.split("*"):
        m = _FACTOR.match(part)
        if m is None:
            raise ValueError(f"cannot parse term {text!r}: factor {part!r} is not like 'name(k-1)' or 'name(k-1)^2'")
        lag = int(m["lag"] or 0)
        fname = f"{m['name']}(k)" if lag == 0 else f"{m['name']}(k-{lag})"
        if fname not in index:
            raise ValueError(f"candidate {text!r}: unknown regressor {fname!r}")
        factors += [index[fname]] * int(m["pow"] or 1)
    return tuple(sorted(factors))


def _shift(x: np.ndarray, lag: int) -> np.ndarray:
    """``x(k − lag)`` with zeros before the start (those rows are never used)."""
    if lag == 0:
        return x.copy()
    out = np.zeros_like(x)
    out[lag:] = x[:-lag]
    return out


def _lagged(u: np.ndarray, y: np.ndarray, regs, max_lag: int) -> np.ndarray:
    """Regressor matrix (n − max_lag, n_regs) of one experiment, rows k = max_lag … n−1."""
    n = y.shape[0]
    cols = [(y if v == 0 else u[:, v - 1])[max_lag - lag : n - lag] for v, lag in regs]
    return np.column_stack(cols) if cols else np.empty((n - max_lag, 0))


def _stack(exps, regs, terms, max_lag) -> tuple[np.ndarray, np.ndarray]:
    """Candidate matrix and target over all experiments (no straddling rows)."""
    Xs, ys = [], []
    for e in exps:
        if e.y.shape[0] <= max_lag:
            continue  # too short to give a single row
        R = _lagged(e.u, e.y, regs, max_lag)
        X = np.empty((R.shape[0], len(terms)))
        for i, t in enumerate(terms):
            X[:, i] = np.prod(R[:, list(t)], axis=1) if t else 1.0
        Xs.append(X)
        ys.append(e.y[max_lag:])
    if not Xs:
        raise ValueError(f"every experiment is shorter than max_lag + 1 = {max_lag + 1} samples")
    return np.vstack(Xs), np.concatenate(ys)


def _frols(
    X: np.ndarray, y: np.ndarray, n_max: int, err_tol: float | None, criterion: str | None
) -> tuple[list[int], list[float], str, list[float]]:
    """Forward orthogonal least squares (Billings 2013, Algorithm 3.1, MGS form).

    Returns the chosen column indices, their ERR (selection order), the rule that
    stopped the selection and the criterion after 0, 1, … terms.
    """
    n = y.shape[0]
    sigma = float(y @ y)
    Q = X.astype(np.float64, copy=True)
    norms0 = np.einsum("ij,ij->j", X, X)
    remaining = norms0 > 0
    chosen: list[int] = []
    errs: list[float] = []

    def ic(esr: float, d: int) -> float:
        return information_criteria(max(esr, 0.0) * sigma / n, n, d)[criterion] if criterion else np.nan

    ic_path = [ic(1.0, 0)] if criterion else []
    stopped_by = "n_terms"
    while len(chosen) < n_max:
        qq = np.einsum("ij,ij->j", Q, Q)
        valid = remaining & (qq > _DEPENDENCE_TOL * norms0)
        if not valid.any():
            stopped_by = "candidates_exhausted"
            break
        qy = Q.T @ y
        err = np.where(valid, qy**2 / np.where(valid, qq, 1.0) / sigma, -1.0)
        best = int(np.argmax(err))
        if criterion:
            new_ic = ic(1.0 - sum(errs) - err[best], len(chosen) + 1)
            if new_ic >= ic_path[-1]:
                stopped_by = criterion
                break
            ic_path.append(new_ic)
        chosen.append(best)
        errs.append(float(err[best]))
        remaining[best] = False
        # Modified Gram–Schmidt: remove the new direction from every remaining candidate.
        w = Q[:, best].copy()
        rest = np.flatnonzero(remaining)
        if rest.size:
            Q[:, rest] -= np.outer(w, (w @ Q[:, rest]) / (w @ w))
        if err_tol is not None and 1.0 - sum(errs) <= err_tol:
            stopped_by = "err_tol"
            break
    return chosen, errs, stopped_by, ic_path


def _term_arrays(terms, regs, degree) -> tuple[np.ndarray, np.ndarray]:
    tv = -np.ones((len(terms), degree), dtype=np.int64)
    tl = -np.ones((len(terms), degree), dtype=np.int64)
    for i, t in enumerate(terms):
        for j, r in enumerate(t):
            tv[i, j], tl[i, j] = regs[r]
    return tv, tl


def _initial_outputs(n: int, max_lag: int, y_init: np.ndarray | None) -> np.ndarray:
    """Output buffer (n,) with the initial state in its first ``max_lag`` samples."""
    y = np.zeros(n)
    if y_init is not None:
        y_init = np.asarray(y_init, dtype=np.float64).reshape(-1)
        if y_init.shape[0] < min(max_lag, n):
            raise ValueError(f"y_init needs at least max_lag={max_lag} samples, got {y_init.shape[0]}")
        m = min(max_lag, n)
        y[:m] = y_init[:m]
    return y


def _kstep_predict(
    y: np.ndarray,
    max_lag: int,
    ny: int,
    horizon: int,
    one_step: Callable[[np.ndarray, np.ndarray], np.ndarray],
    simulate: Callable[[], np.ndarray],
) -> np.ndarray:
    """ŷ(k | k − horizon) for every k >= max_lag, vectorised over k.

    ``one_step(rows, ylags)`` returns the model output at sample indices ``rows`` given
    the outputs ``ylags[:, l-1] = y(row − l)``, l = 1 … ny. For the target k the outputs at
    or before ``k − horizon`` and before ``max_lag`` are measured, the others are the
    chain's own earlier predictions; ``simulate()`` is used when no measured output after
    the initial state is ever reached (horizon >= n − max_lag).
    """
    if not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"horizon must be a positive integer, got {horizon!r}")
    n = y.shape[0]
    out = y.copy()
    if n <= max_lag:
        return out
    if horizon >= n - max_lag:
        return simulate()
    targets = np.arange(max_lag, n)
    origins = targets - horizon
    preds: dict[int, np.ndarray] = {}
    with np.errstate(over="ignore", invalid="ignore"):
        for s in range(1, horizon + 1):
            rows = origins + s
            ylags = np.empty((rows.size, ny))
            for lag in range(1, ny + 1):
                idx = rows - lag
                if lag >= s:  # at or before the origin: measured
                    ylags[:, lag - 1] = y[np.maximum(idx, 0)]
                else:
                    ylags[:, lag - 1] = np.where(idx < max_lag, y[np.maximum(idx, 0)], preds[s - lag])
            inside = rows >= max_lag
            p = y[np.maximum(rows, 0)].copy()  # rows in the initial state stay measured
            p[inside] = one_step(rows[inside], ylags[inside])
            preds[s] = p
            preds.pop(s - ny - 1, None)  # only the last ny steps are ever needed
    out[max_lag:] = preds[horizon]
    return out


@njit(cache=True)
def _simulate_kernel(P, out_lags, theta, y, start):  # pragma: no cover - compiled
    """y(k) = Σ_i θ_i P[k, i] Π_j y(k − out_lags[i, j]) for k >= start (in place)."""
    n, m = P.shape
    d = out_lags.shape[1]
    for k in range(start, n):
        acc = 0.0
        for i in range(m):
            v = theta[i] * P[k, i]
            for j in range(d):
                lag = out_lags[i, j]
                if lag > 0:
                    v *= y[k - lag]
            acc += v
        y[k] = acc
    return y
