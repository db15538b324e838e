"""Polynomial NARX with term selection by the error-reduction ratio (FROLS).

The model is a sum of named polynomial terms in lagged outputs and inputs,

    y(k) = Σ_i θ_i · Π_{(s, l) ∈ term_i} s(k − l),

e.g. ``0.5·Td(k-1) + 0.8·Dp(k-1) − 0.3·Dp(k-1)*Td(k-1) + 0.1·Dp(k-2)^2``. The candidate set
holds a constant (``const``), the lagged outputs ``y(k-1) … y(k-ny)``, the lagged inputs
``u_j(k-nk_j) … u_j(k-nk_j-nu_j+1)`` and every product of them up to ``degree`` factors.
Terms are picked one at a time by forward regression with orthogonal least squares
(modified Gram–Schmidt): at each step the candidate whose orthogonalised column explains
the largest share of ``yᵀy`` — its error-reduction ratio (ERR) — enters (Billings 2013,
*Nonlinear System Identification*, §3.2–3.4), in the compiled steps of
:mod:`hstid.estimators._frols`. Selection stops at ``n_terms``, when the
error-to-signal ratio ``1 − Σ ERR`` falls to ``err_tol``, or when the next term would not
lower the information criterion; the parameters are then re-estimated by ordinary least
squares on the chosen terms over all experiments (``focus="prediction"``).

With ``focus="simulation"`` the parameters minimise the free-run simulation error instead
(trust-region least squares, Jacobian from the sensitivity recursion; the criterion and its
kernel are :class:`hstid.estimators.simulation_error.NarxSimulationError`), and by default the
terms are chosen on it too: a forward search whose score is the Gauss–Newton reduction of
the simulation error a candidate would bring (a simulation-error ERR, after Piroddi &
Spinelli 2003), optionally followed by backward pruning. ``selection="frols"`` keeps the
one-step FROLS terms and re-estimates only their parameters. On oversampled data (100 Hz
torque) the one-step fit puts the output-lag coefficients on the stability edge and its
free run diverges; the simulation fit does not. Candidates carry at most ``output_degree``
(default 1) output factors. A diverging free run is NaN from its first runaway sample on.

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
from typing import Any, Literal, NamedTuple

import numpy as np

from ._base import EstimationResult, Experiment, as_experiments, information_criteria
from ._frols import DEPENDENCE_TOL, candidate_matrix, frols
from .simulation_error import NarxSimulationError, narx_free_run

__all__ = ["narx", "NarxModel", "CONSTANT"]

#: Name of the constant term.
CONSTANT = "const"

# A free run more than this many output ranges outside the estimation output's range has
# diverged (NarxModel.simulate returns NaN from there on).
_DIVERGENCE_FACTOR = 1e6


def narx(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    *,
    input_names: Sequence[str] | None = None,
    output_name: str = "y",
    ny: int,
    nu: int | Sequence[int],
    nk: int | Sequence[int] = 1,
    degree: int = 2,
    output_degree: int = 1,
    n_terms: int | None = None,
    err_tol: float | None = None,
    criterion: Literal["aic", "bic"] | None = "bic",
    candidates: Sequence[str] | None = None,
    constant: bool = True,
    focus: Literal["prediction", "simulation"] = "prediction",
    selection: Literal["frols", "simulation"] | None = None,
    prune: bool = False,
    max_nfev: int = 200,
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
    output_degree : int
        Highest number of *output* factors in a term (0 … ``degree``). The default 1 keeps
        ``y(k-1)`` and ``y(k-1)*u(k-1)`` but drops ``y(k-1)^2`` and ``y(k-1)*y(k-2)``:
        products of lagged outputs make free runs explode and are rarely physical. Pass
        ``output_degree=degree`` for the full polynomial set.
    n_terms : int, optional
        Largest number of terms to select (default: all independent candidates).
    err_tol : float, optional
        Stop once the error-to-signal ratio ``1 − Σ ERR`` is at most this [1] (e.g. 1e-3).
    criterion : {"bic", "aic"} or None
        Stop when the next term would not lower this criterion (computed from the
        orthogonal residual). Pass ``None`` to select exactly ``n_terms`` terms. BIC is the
        default because a greedy search over many candidates makes AIC's penalty (2 per
        term) too weak to keep spurious terms out. With ``focus="simulation"`` it also drives
        the pruning.
    candidates : sequence of str, optional
        Restrict the candidate set to these term names (order and factor order do not
        matter, ``x*x`` equals ``x^2``); each must lie inside
        ``ny``/``nu``/``nk``/``degree``/``output_degree``.
    constant : bool
        Include the constant term among the candidates (ignored when ``candidates`` is given).
    focus : {"prediction", "simulation"}
        What the parameters are estimated for. ``"prediction"``: ordinary least squares of
        the one-step error on the FROLS terms (the classical NARX fit). ``"simulation"``:
        the FROLS terms, then their parameters re-estimated by minimising the free-run
        simulation error over all experiments (measured initial outputs) with
        :func:`scipy.optimize.least_squares` (trust-region reflective, analytic Jacobian
        from the sensitivity recursion ∂ŷ(k)/∂θ). It starts from the one-step estimate;
        when its free run diverges (usual on oversampled data, where the one-step output
        coefficients sit on the stability edge) or is worse, from the one-step estimate
        with every output term ``θ_i`` scaled by ``ρ^(sum of its output lags)`` — the
        poles of the linear part scaled by ``ρ`` — for the ``ρ`` in 0.95 … 0 whose free
        run has the smallest error. Use it when the model is meant to run free (the
        one-step fit is biased by output noise and says little about the free run).
    prune : bool
        With ``focus="simulation"`` and a ``criterion``: after the re-estimation, remove
        terms one at a time (backward elimination, each candidate removal re-estimated by
        simulation error from the current parameters) while that lowers the criterion
        computed from the simulation-error mean square. The FROLS ranking proposes the
        terms, the simulation error decides which stay. Ignored otherwise.
    selection : {"frols", "simulation"}, optional
        How the terms are chosen with ``focus="simulation"`` (module docstring): the one-step
        FROLS terms, or a forward search on the simulation error (the default there);
        ``"frols"`` for ``focus="prediction"``.
    max_nfev : int
        Largest number of residual evaluations of each simulation-error optimisation.

    Returns
    -------
    EstimationResult
        ``params`` and ``param_names`` in selection order (largest ERR first).
        ``focus="prediction"``: covariance ``σ²(XᵀX)⁻¹`` of the final least-squares fit with
        ``σ²`` the unbiased residual variance, which is also ``noise_variance``;
        ``criteria`` from the mean squared one-step residual. ``focus="simulation"``:
        covariance ``σ²(JᵀJ)⁻¹`` with ``J`` the Jacobian of the simulation error and ``σ²``
        its unbiased variance (``noise_variance``); ``criteria`` from the mean squared
        simulation error (the errors of a free run are correlated, so read the standard
        errors as optimistic). ``info`` holds ``err`` (ERR per FROLS term, selection
        order), ``esr`` (``1 − Σ ERR``), ``stopped_by`` (``"n_terms"``, ``"err_tol"``,
        ``"aic"``, ``"bic"`` or ``"candidates_exhausted"``), ``criterion_path``
        (criterion after 0, 1, … terms), ``n_candidates``, ``focus``,
        ``simulation_bounded`` (whether the returned model's free run on every estimation
        experiment stayed bounded — see :meth:`NarxModel.simulate`), ``simulation_loss``
        (mean squared free-run error on the estimation data; inf when it diverges) and
        ``time`` [s]. With ``focus="simulation"`` also ``one_step_bounded``,
        ``one_step_simulation_loss``, ``start`` (``"one_step"`` or ``"shrunk rho=…"``),
        ``nfev``, ``converged``, ``optimizer_message``, ``frols_terms`` (the terms before
        pruning), ``pruned`` (removed terms, in order) and ``selection``
        (``"frols"`` or ``"frols+simulation_pruning"``).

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
    selection = _check_options(
        degree, output_degree, criterion, n_terms, err_tol, focus, selection, max_nfev
    )
    structure = _candidate_structure(
        ny, nu, nk, degree, output_degree, constant, candidates, input_names, output_name
    )
    X, y = _estimation_rows(exps, structure)
    structure = structure._replace(output_range=_output_range(exps))
    n_max = _largest_term_count(n_terms, len(structure.terms), y.shape[0])
    chosen, errs, stopped_by, ic_path = frols(X, y, n_max, err_tol, criterion)
    del X  # orthogonalised in place; the chosen columns are built anew
    if stopped_by == "n_terms" and n_terms is None:
        stopped_by = "candidates_exhausted"
    picked = [structure.terms[i] for i in chosen]
    Xs, _ = candidate_matrix(exps, structure.regs, picked, structure.max_lag)
    theta, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    info: dict[str, Any] = {
        "selection": selection,
        "focus": focus,
        "output_degree": int(output_degree),
        "err": tuple(float(e) for e in errs),
        "esr": float(1.0 - sum(errs)),
        "stopped_by": stopped_by,
        "criterion": criterion,
        "criterion_path": tuple(float(v) for v in ic_path),
        "n_candidates": len(structure.terms),
        "n_experiments": len(exps),
    }
    if focus == "prediction":
        fit = _one_step_fit(structure, exps, Xs, y, chosen, theta, info)
    else:
        search = _SearchRule(n_max, err_tol, criterion, prune, max_nfev)
        fit = _simulation_fit(structure, exps, chosen, errs, theta, selection, search, info)
    info["time"] = time.perf_counter() - t0
    return _narx_result(fit, structure, info)


class _Structure(NamedTuple):
    """The candidate set of a NARX fit: orders, signal names, lagged regressors and terms."""

    ny: int
    nu: tuple[int, ...]
    nk: tuple[int, ...]
    degree: int
    output_degree: int
    input_names: tuple[str, ...]
    output_name: str
    regs: list[tuple[int, int]]  # (signal, lag) of every lagged regressor
    terms: list[tuple[int, ...]]  # candidate terms as sorted regressor indices
    output_range: tuple[float, float] | None = None  # smallest and largest estimation output

    @property
    def max_lag(self) -> int:
        return _max_lag(self.ny, self.nu, self.nk)

    def model(self, idx: Sequence[int], theta: np.ndarray) -> NarxModel:
        """The model of the candidate terms at positions ``idx`` with coefficients ``theta``."""
        tv, tl = _term_arrays([self.terms[i] for i in idx], self.regs, self.degree)
        return NarxModel(
            theta,
            tv,
            tl,
            ny=self.ny,
            nu=self.nu,
            nk=self.nk,
            degree=self.degree,
            input_names=self.input_names,
            output_name=self.output_name,
            output_range=self.output_range,
        )


class _SearchRule(NamedTuple):
    """How the simulation-error term search stops and how long each refit may run."""

    n_max: int  # largest number of terms
    err_tol: float | None  # error-to-signal ratio at which the search stops
    criterion: str | None  # "aic", "bic" or None
    prune: bool  # backward elimination after the search
    max_nfev: int  # residual evaluations per optimisation


class _NarxFit(NamedTuple):
    """The estimate of one NARX fit, whichever criterion made it."""

    model: NarxModel
    theta: np.ndarray
    covariance: np.ndarray
    sigma2: float
    loss: float  # mean squared error of the criterion the parameters minimise
    n_samples: int


def _check_options(degree, output_degree, criterion, n_terms, err_tol, focus, selection, max_nfev):
    """Refuse bad structure, stopping and focus options; returns ``selection`` resolved
    (its default follows ``focus``)."""
    if not isinstance(degree, (int, np.integer)) or degree < 1:
        raise ValueError(f"degree must be an integer >= 1, got {degree!r}")
    if not isinstance(output_degree, (int, np.integer)) or not 0 <= output_degree <= degree:
        raise ValueError(
            f"output_degree must be an integer in [0, degree={degree}], got {output_degree!r}"
        )
    if criterion not in ("aic", "bic", None):
        raise ValueError(f"criterion must be 'aic', 'bic' or None, got {criterion!r}")
    if n_terms is not None and (not isinstance(n_terms, (int, np.integer)) or n_terms < 1):
        raise ValueError(f"n_terms must be a positive integer, got {n_terms!r}")
    if err_tol is not None and not 0.0 <= err_tol < 1.0:
        raise ValueError(f"err_tol must lie in [0, 1), got {err_tol!r}")
    if n_terms is None and err_tol is None and criterion is None:
        raise ValueError("give a stopping rule: n_terms, err_tol or criterion")
    if focus not in ("prediction", "simulation"):
        raise ValueError(f"focus must be 'prediction' or 'simulation', got {focus!r}")
    if selection is None:
        selection = "simulation" if focus == "simulation" else "frols"
    if selection not in ("frols", "simulation"):
        raise ValueError(f"selection must be 'frols' or 'simulation', got {selection!r}")
    if selection == "simulation" and focus != "simulation":
        raise ValueError("selection='simulation' needs focus='simulation'")
    if not isinstance(max_nfev, (int, np.integer)) or max_nfev < 1:
        raise ValueError(f"max_nfev must be a positive integer, got {max_nfev!r}")
    return selection


def _candidate_structure(
    ny, nu, nk, degree, output_degree, constant, candidates, input_names, output_name
) -> _Structure:
    """Regressors and candidate terms of the orders (or the given ``candidates``)."""
    regs = _regressors(ny, nu, nk)
    if not regs:
        raise ValueError("no regressor: ny and every nu are zero")
    names = _regressor_names(regs, input_names, output_name)
    terms = _candidate_terms(len(regs), degree, constant, ny, output_degree)
    if candidates is not None:
        terms = _select_candidates(
            candidates, _candidate_terms(len(regs), degree, True, ny, degree), regs, names
        )
        bad = [
            _term_name([regs[r] for r in t], input_names, output_name)
            for t in terms
            if sum(r < ny for r in t) > output_degree
        ]
        if bad:
            raise ValueError(
                f"candidates {bad} have more than output_degree={output_degree} output factors"
            )
    if not terms:
        raise ValueError("no candidate term (output_degree=0 with ny only?)")
    return _Structure(ny, nu, nk, degree, output_degree, input_names, output_name, regs, terms)


def _output_range(exps) -> tuple[float, float]:
    """Smallest and largest output over all estimation experiments."""
    y_all = np.concatenate([e.y for e in exps])
    return float(y_all.min()), float(y_all.max())


def _estimation_rows(exps, structure: _Structure) -> tuple[np.ndarray, np.ndarray]:
    """Candidate matrix and target over all experiments; refuse too few or all-zero rows."""
    max_lag = structure.max_lag
    X, y = candidate_matrix(exps, structure.regs, structure.terms, max_lag)
    n = y.shape[0]
    if n < 2:
        raise ValueError(
            f"only {n} usable samples after the first max_lag={max_lag} of each experiment"
        )
    if not np.any(y):
        raise ValueError("the output is identically zero on the estimation rows")
    return X, y


def _largest_term_count(n_terms: int | None, n_candidates: int, n_rows: int) -> int:
    """At most ``n_terms`` (default every candidate) and fewer terms than rows."""
    if n_terms is None:
        return min(n_candidates, n_rows - 1)
    return min(n_terms, n_candidates, n_rows - 1)


def _one_step_fit(structure, exps, Xs, y, chosen, theta, info) -> _NarxFit:
    """``focus="prediction"``: the least-squares estimate on the FROLS terms (their columns
    ``Xs``), its covariance ``σ²(XᵀX)⁺`` and one-step loss; the free run's loss on the
    estimation data into ``info``."""
    model = structure.model(chosen, theta)
    sim_loss = model.simulation_error(exps).loss(theta)
    n = y.shape[0]
    resid = y - Xs @ theta
    rss = float(resid @ resid)
    d = len(chosen)
    sigma2 = rss / (n - d) if n > d else np.nan
    covariance = sigma2 * np.linalg.pinv(Xs.T @ Xs)
    info.update(simulation_bounded=bool(np.isfinite(sim_loss)), simulation_loss=sim_loss)
    return _NarxFit(model, theta, covariance, sigma2, rss / n, n)


def _simulation_fit(structure, exps, chosen, errs, theta, selection, search, info) -> _NarxFit:
    """``focus="simulation"``: terms chosen by FROLS or by the simulation-error search, then
    optionally pruned; parameters and covariance from the simulation error."""
    sim = structure.model(chosen, theta).simulation_error(exps, chosen)
    one_step_loss = sim.loss(theta)
    info.update(
        one_step_bounded=bool(np.isfinite(one_step_loss)),
        one_step_simulation_loss=one_step_loss,
    )
    if selection == "frols":
        start, sol = sim.start_and_fit(theta, one_step_loss, search.max_nfev)
        x, nfev, step_err = sol.x, int(sol.nfev), dict(zip(chosen, errs))
        info.update(start=start, converged=bool(sol.status > 0), optimizer_message=str(sol.message))
    else:
        n_candidates = len(structure.terms)
        every = structure.model(range(n_candidates), np.zeros(n_candidates))
        sim, x, nfev, fwd = _forward_simulation(
            every.simulation_error(exps),
            search.n_max,
            search.err_tol,
            search.criterion,
            search.max_nfev,
        )
        step_err = dict(zip(sim.cols.tolist(), fwd["err"]))
        info.update(
            start="zero",
            stopped_by=fwd["stopped_by"],
            criterion_path=fwd["criterion_path"],
            esr=fwd["esr"],
            converged=fwd["converged"],
            optimizer_message=fwd["message"],
        )
    info["selected_terms"] = tuple(structure.model(sim.cols, x).term_names)
    pruned: list[str] = []
    if search.prune and search.criterion is not None:
        sim, x, n_prune, removed, path = _prune(sim, x, search.criterion, search.max_nfev)
        nfev += n_prune
        if removed:
            pruned = list(structure.model(removed, np.zeros(len(removed))).term_names)
        info["pruning_path"] = tuple(float(v) for v in path)
    chosen = sim.cols.tolist()
    theta = np.asarray(x, dtype=np.float64)
    stats = sim.summary(theta, nfev, bool(info["converged"]))
    loss = stats.cost
    info.update(
        err=tuple(float(step_err[i]) for i in chosen),
        pruned=tuple(pruned),
        nfev=nfev,
        simulation_bounded=bool(np.all(np.isfinite(sim.residuals(theta)))),
        simulation_loss=float(loss) if np.isfinite(loss) else np.inf,
    )
    model = structure.model(chosen, theta)
    return _NarxFit(model, theta, stats.covariance, stats.sigma2, loss, sim.residuals(theta).size)


def _narx_result(fit: _NarxFit, structure: _Structure, info: dict[str, Any]) -> EstimationResult:
    """The shared result type of a NARX fit."""
    d = fit.theta.size
    return EstimationResult(
        model=fit.model,
        family="narx",
        orders={
            "ny": structure.ny,
            "nu": list(structure.nu),
            "nk": list(structure.nk),
            "degree": structure.degree,
            "output_degree": int(structure.output_degree),
            "n_terms": d,
        },
        params=fit.theta,
        param_names=tuple(fit.model.term_names),
        covariance=fit.covariance,
        noise_variance=float(fit.sigma2),
        n_samples=fit.n_samples,
        criteria=information_criteria(fit.loss, fit.n_samples, d),
        info=info,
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
    output_range : (float, float), optional
        Smallest and largest output of the estimation data, in the model's output units.
        A free run that leaves this range by more than ``1e6`` times its width counts as
        diverged (see :meth:`simulate`). ``None``: only non-finite outputs count.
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
        output_range: tuple[float, float] | None = None,
    ) -> None:
        self.theta = np.asarray(theta, dtype=np.float64).reshape(-1)
        self.term_vars = np.asarray(term_vars, dtype=np.int64).reshape(len(self.theta), -1)
        self.term_lags = np.asarray(term_lags, dtype=np.int64).reshape(len(self.theta), -1)
        self.ny, self.nu, self.nk = _check_orders(ny, nu, nk, len(input_names))
        self.degree = int(degree)
        self.input_names, self.output_name = _check_names(
            input_names, output_name, len(input_names)
        )
        self._check_terms()
        self.output_range = (
            None if output_range is None else (float(output_range[0]), float(output_range[1]))
        )
        self._bounds = _divergence_bounds(self.output_range)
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
                [(int(v), int(lag)) for v, lag in zip(tv, tl) if v >= 0],
                self.input_names,
                self.output_name,
            )
            for tv, tl in zip(self.term_vars, self.term_lags)
        ]

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Free-run simulation.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI] (1-D allowed for one input).
        y_init : ndarray (>= max_lag,), optional
            Initial outputs [SI] (the "measured" policy); only the first ``max_lag`` are used.
            ``None`` starts from zeros (the "zero" policy).

        Returns
        -------
        ndarray (n,)
            Simulated output; the first ``max_lag`` samples repeat ``y_init``. A free run
            that diverges is cut: from the first sample that is not finite or lies more
            than ``1e6`` times the width of ``output_range`` outside it (in normalised
            units: a million times the training output's range) every sample is NaN. No
            overflow warning is raised and no inf is returned.
        """
        u = self._check_u(u)
        y = _initial_outputs(u.shape[0], self.max_lag, y_init)
        P = self._input_part(u)
        narx_free_run(P, self._out_lags, self.theta, y, self.max_lag, self._bounds)
        return y

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction ŷ(k | k − horizon).

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y : ndarray (n,)
            Measured output [SI].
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

        return _kstep_predict(
            y, self.max_lag, self.ny, horizon, one_step, lambda: self.simulate(u, y)
        )

    def simulation_error(
        self, exps: Sequence[Experiment], cols: Sequence[int] | None = None
    ) -> NarxSimulationError:
        """The free-run simulation error of this term set on ``exps`` (measured initial
        outputs) as a function of the coefficients; experiments of at most ``max_lag``
        samples are left out.

        Parameters
        ----------
        exps : sequence of Experiment
        cols : sequence of int, optional
            Labels of the terms (:class:`NarxSimulationError`).
        """
        long = [e for e in exps if e.y.shape[0] > self.max_lag]
        return NarxSimulationError(
            [self._input_part(e.u) for e in long],
            [e.y for e in long],
            self._out_lags,
            self._bounds,
            self.max_lag,
            cols,
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``theta`` (n_terms,), ``term_vars`` and ``term_lags`` (n_terms, degree), and
        ``output_range`` (2,) when known."""
        out = {
            "theta": self.theta.copy(),
            "term_vars": self.term_vars.copy(),
            "term_lags": self.term_lags.copy(),
        }
        if self.output_range is not None:
            out["output_range"] = np.array(self.output_range)
        return out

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
        """Rebuild a model from :meth:`to_arrays` and :meth:`describe`.

        Parameters
        ----------
        arrays : dict of str -> ndarray
            The stored arrays [SI] (coefficients in the model's units).
        description : dict
            The stored description.
        """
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
            output_range=tuple(arrays["output_range"]) if "output_range" in arrays else None,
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
            raise ValueError(
                f"terms have up to {self.term_vars.shape[1]} factors but degree is {self.degree}"
            )
        allowed = set(_regressors(self.ny, self.nu, self.nk))
        for tv, tl in zip(self.term_vars, self.term_lags):
            for v, lag in zip(tv, tl):
                if v < 0:
                    continue
                if (int(v), int(lag)) not in allowed:
                    raise ValueError(f"factor (signal {v}, lag {lag}) lies outside ny/nu/nk")


# ---- private helpers -----------------------------------------------------------------

_FACTOR = re.compile(
    r"^\s*(?P<name>[^()*^\s]+)\(k(?:-(?P<lag>\d+))?\)\s*(?:\^\s*(?P<pow>\d+))?\s*$"
)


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
            raise ValueError(
                f"signal name {s!r} is empty, reserved or contains one of '()*^' or a space"
            )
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


def _candidate_terms(
    n_regs: int, degree: int, constant: bool, ny: int, output_degree: int
) -> list[tuple[int, ...]]:
    """Every monomial with at most ``output_degree`` output factors (regressors ``< ny``) as a
    sorted tuple of regressor indices; () is the constant."""
    terms: list[tuple[int, ...]] = [()] if constant else []
    for d in range(1, degree + 1):
        terms += [
            t
            for t in combinations_with_replacement(range(n_regs), d)
            if sum(r < ny for r in t) <= output_degree
        ]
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
            raise ValueError(
                f"cannot parse term {text!r}: factor {part!r} is not like 'name(k-1)' or 'name(k-1)^2'"
            )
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
            raise ValueError(
                f"y_init needs at least max_lag={max_lag} samples, got {y_init.shape[0]}"
            )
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
                    ylags[:, lag - 1] = np.where(
                        idx < max_lag, y[np.maximum(idx, 0)], preds[s - lag]
                    )
            inside = rows >= max_lag
            p = y[np.maximum(rows, 0)].copy()  # rows in the initial state stay measured
            p[inside] = one_step(rows[inside], ylags[inside])
            preds[s] = p
            preds.pop(s - ny - 1, None)  # only the last ny steps are ever needed
    out[max_lag:] = preds[horizon]
    return out


def _forward_simulation(full: NarxSimulationError, n_max, err_tol, criterion, max_nfev):
    """Forward selection on the simulation error (a simulation-error ERR, after Piroddi &
    Spinelli 2003, with the score of a candidate computed from sensitivities).

    From the empty model (ŷ = 0 after the initial outputs), each step scores every
    candidate by the Gauss–Newton reduction of the simulation error it would bring if its
    coefficient were freed jointly with the current ones: ``(q_cᵀ r)² / q_cᵀ q_c``, with
    ``r`` the current simulation error and ``q_c`` the candidate's sensitivity ∂ŷ/∂θ_c
    (at θ_c = 0, through the current model's recursion) orthogonalised against the
    current terms' sensitivities (a score test). The best candidate enters and all
    coefficients are re-estimated by simulation error from the current ones. Stops at
    ``n_max`` terms, when the simulation error-to-signal ratio ``‖r‖²/‖y‖²`` reaches
    ``err_tol``, or when the re-estimated model does not lower the criterion (that last
    term is then dropped).
    """
    M = full.out_lags.shape[0]
    keep: list[int] = []
    x = np.zeros(0)
    r0 = full.residuals(np.zeros(M))  # -y: the empty model
    n = r0.size
    yy = float(r0 @ r0) / n
    cur_loss = yy

    def ic(loss, d):
        return information_criteria(loss, n, d)[criterion] if criterion else np.nan

    path = [ic(cur_loss, 0)] if criterion else []
    errs: list[float] = []
    stopped_by, nfev, converged, message = "n_terms", 0, True, ""
    while len(keep) < n_max:
        th = np.zeros(M)
        th[keep] = x
        r, S = full.residuals(th), full.jacobian(th)
        if keep:
            Q, _ = np.linalg.qr(S[:, keep])
            R = S - Q @ (Q.T @ S)
        else:
            R = S
        norms0 = np.einsum("ij,ij->j", S, S)
        qq = np.einsum("ij,ij->j", R, R)
        valid = (qq > DEPENDENCE_TOL * norms0) & (norms0 > 0)
        valid[keep] = False
        if not valid.any():
            stopped_by = "candidates_exhausted"
            break
        score = np.where(valid, (R.T @ r) ** 2 / np.where(valid, qq, 1.0), -1.0)
        best = int(np.argmax(score))
        trial = full.subset(keep + [best])
        sol = trial.fit(np.append(x, 0.0), max_nfev)
        if sol is None:  # cannot happen from a bounded model and θ_c = 0; kept defensive
            stopped_by = "diverged"
            break
        nfev += int(sol.nfev)
        new_loss = trial.loss(sol.x)
        if criterion:
            v = ic(new_loss, len(keep) + 1) if np.isfinite(new_loss) else np.inf
            if not v < path[-1]:
                stopped_by = criterion
                break
            path.append(v)
        elif not new_loss < cur_loss:
            stopped_by = "no_improvement"
            break
        keep.append(best)
        x, converged, message = sol.x, bool(sol.status > 0), str(sol.message)
        errs.append((cur_loss - new_loss) / yy)
        cur_loss = new_loss
        if err_tol is not None and cur_loss / yy <= err_tol:
            stopped_by = "err_tol"
            break
    if not keep:
        raise ValueError("no candidate term lowers the simulation error of the empty model")
    return (
        full.subset(keep),
        x,
        nfev,
        {
            "err": errs,
            "esr": cur_loss / yy,
            "stopped_by": stopped_by,
            "criterion_path": tuple(float(v) for v in path),
            "converged": converged,
            "message": message,
        },
    )


def _prune(sim: NarxSimulationError, x: np.ndarray, criterion: str, max_nfev: int):
    """Backward elimination on the simulation error: remove the term whose removal (the
    rest re-estimated from the current parameters) lowers the criterion most, while one
    does. Returns the pruned error object, parameters, evaluations, removed term indices
    (``cols``) in order and the criterion path."""
    n = sim.residuals(x).size

    def ic(s, th):
        loss = s.loss(th)
        return information_criteria(loss, n, th.size)[criterion] if np.isfinite(loss) else np.inf

    path = [ic(sim, x)]
    removed: list[int] = []
    nfev = 0
    while sim.cols.size > 1:
        best = None
        for j in range(sim.cols.size):
            rest = [i for i in range(sim.cols.size) if i != j]
            trial = sim.subset(rest)
            sol = trial.fit(x[rest], max_nfev)
            if sol is None:
                continue
            nfev += int(sol.nfev)
            v = ic(trial, sol.x)
            if best is None or v < best[0]:
                best = (v, j, trial, sol.x)
        if best is None:
            break
        v, j, trial, xt = best
        if not v < path[-1]:
            break
        removed.append(int(sim.cols[j]))
        sim, x = trial, xt
        path.append(v)
    return sim, x, nfev, removed, path


def _divergence_bounds(output_range: tuple[float, float] | None) -> tuple[float, float]:
    """Interval outside which a simulated output counts as diverged."""
    if output_range is None:
        return -np.inf, np.inf
    lo, hi = output_range
    width = hi - lo
    if not width > 0:
        width = max(abs(hi), 1.0)
    return lo - _DIVERGENCE_FACTOR * width, hi + _DIVERGENCE_FACTOR * width
