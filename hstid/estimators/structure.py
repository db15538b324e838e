"""Model structure chosen on the estimation data alone: held-out free-run simulation error.

Every family (ARX, ARMAX, OE, NARX, the network) is chosen by one rule. The last
``HOLDOUT_FRACTION`` of the estimation data (of its last experiment) is held out; each
candidate structure of a small grid is estimated on the rest and free-run simulated on the
held-out tail from its inputs (the first ``max_lag`` outputs measured), and scored by the RMS
of that simulation error. Among the candidates within ``PARSIMONY`` (relative) of the best
score, the one with the fewest parameters is chosen (differences that small are within the
sampling spread of a tail of some hundred samples); it is then re-estimated on the whole
estimation data.

Why simulation error on a held-out tail rather than an information criterion on the
one-step prediction error: the models are meant to run free (io-fit scores free runs), and on
oversampled data the one-step error is dominated by ``y(k-1)`` and ranks structures by how
well they predict one sample ahead, not by how well they simulate; AIC/BIC also need the
number of parameters to mean the same thing across families, which it does not for a greedy
NARX term search or a network. Free-run error on data the candidate was not fitted on is
what the nonlinear benchmarks (Schoukens and Noël 2017) and MATLAB's ``selstruc`` with
validation data rank by. The test data are never an argument here.

The input delay ``nk`` is searched by the ARX grid (cheap, linear least squares) and handed
to ARMAX, OE and the network, as MATLAB's ``delayest`` does with ARX models. The NARX
searches its own among 1–3 samples: on a nonlinear plant the best linear model's delay can
be far from the one its polynomial needs.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._base import EstimationResult, Experiment

__all__ = [
    "HOLDOUT_FRACTION",
    "PARSIMONY",
    "GRIDS",
    "STRUCTURE_KEYS",
    "StructureChoice",
    "candidate_grid",
    "select_structure",
    "split_tail",
]

#: Share of the estimation data held out for scoring the candidates [1].
HOLDOUT_FRACTION = 0.3

#: Relative margin of the held-out RMS inside which the smallest candidate wins [1].
PARSIMONY = 0.01

#: Candidate values per family and structure key (io-fit's option names: na/nb are the
#: network's and NARX's ny/nu; ``output_degree`` "full" means equal to ``degree``).
GRIDS: dict[str, dict[str, tuple]] = {
    "arx": {"na": (1, 2, 3, 4), "nb": (1, 2, 3, 4), "nk": (0, 1, 2, 3, 4, 5)},
    "armax": {"na": (1, 2, 3), "nb": (1, 2, 3), "nc": (1, 2)},
    "oe": {"nb": (1, 2, 3), "nf": (1, 2, 3)},
    "narx": {
        "nk": (1, 2, 3),
        "na": (1, 2, 3),
        "nb": (1, 2, 3),
        "degree": (1, 2, 3),
        "output_degree": (1, "full"),
        "max_terms": (5, 10, 15),
    },
    "nn": {"na": (1, 2, 3), "hidden": ((8,), (16,), (32,))},
}

#: Every structure key of each family (the grids' names): its grid's, and the delay ``nk``
#: that ARMAX, OE and the network take from the ARX search.
STRUCTURE_KEYS: dict[str, tuple[str, ...]] = {
    "arx": ("na", "nb", "nk"),
    "armax": ("na", "nb", "nc", "nk"),
    "oe": ("nb", "nf", "nk"),
    "narx": ("na", "nb", "nk", "degree", "output_degree", "max_terms"),
    "nn": ("na", "nb", "nk", "hidden"),
}


@dataclass(frozen=True)
class StructureChoice:
    """The candidates of one family, scored, and the chosen structure re-estimated.

    Attributes
    ----------
    family : str
    chosen : dict
        The chosen structure (the grid's keys and the fixed ones).
    rows : list of dict
        One per candidate, best score first: its structure, ``n_params`` and ``holdout_rms``
        (RMS free-run error on the held-out tail, output units; inf when it diverged).
    result : EstimationResult or None
        The chosen structure estimated on the whole estimation data (None when rebuilt from
        a stored record, :meth:`from_dict`).
    holdout_samples : int
        Length of the held-out tail [samples].
    """

    family: str
    chosen: dict[str, Any]
    rows: list[dict[str, Any]]
    result: EstimationResult | None
    holdout_samples: int
    rule: str = field(
        default=f"held-out free-run RMS, last {HOLDOUT_FRACTION:.0%} of the estimation data"
    )

    def to_dict(self) -> dict[str, Any]:
        """JSON-able: the rule, the chosen structure and every candidate's score."""
        return {
            "rule": self.rule,
            "holdout_fraction": HOLDOUT_FRACTION,
            "holdout_samples": self.holdout_samples,
            "parsimony": PARSIMONY,
            "chosen": _jsonable(self.chosen),
            "candidates": [_jsonable(r) for r in self.rows],
        }

    @classmethod
    def from_dict(cls, family: str, record: Mapping[str, Any]) -> StructureChoice:
        """The choice of a :meth:`to_dict` record (no estimate; a diverged score as inf).

        Parameters
        ----------
        family : str
        record : mapping
            What :meth:`to_dict` gave.
        """
        rows = [
            {**r, "holdout_rms": np.inf if r["holdout_rms"] is None else r["holdout_rms"]}
            for r in record["candidates"]
        ]
        return cls(
            family,
            dict(record["chosen"]),
            rows,
            None,
            int(record["holdout_samples"]),
            str(record["rule"]),
        )


def candidate_grid(family: str, fixed: Mapping[str, Any]) -> list[dict[str, Any]]:
    """Every candidate structure of ``family``: its grid, with the ``fixed`` keys set.

    The network's and NARX's input lags ``nb`` follow ``na`` for the network (a small grid).

    Parameters
    ----------
    family : {"arx", "armax", "oe", "narx", "nn"}
    fixed : mapping
        Structure keys given by the user (or handed on, as the delay ``nk``).
    """
    grid = {k: ((fixed[k],) if k in fixed else v) for k, v in GRIDS[family].items()}
    keys = list(grid)
    out, seen = [], set()
    for values in itertools.product(*(grid[k] for k in keys)):
        s = dict(fixed)
        s.update(zip(keys, values))
        if s.get("output_degree") == "full":
            s["output_degree"] = s["degree"]
        if family == "nn" and "nb" not in fixed:
            s["nb"] = s["na"]
        key = tuple(sorted((k, str(v)) for k, v in s.items()))
        if key not in seen:
            seen.add(key)
            out.append(s)
    return out


def split_tail(
    experiments: Sequence[Experiment], fraction: float
) -> tuple[list[Experiment], Experiment]:
    """The experiments without the last ``fraction`` of the last one, and that tail.

    Parameters
    ----------
    experiments : sequence of Experiment
    fraction : float
        Share of the last experiment in the tail [1].
    """
    *head, last = experiments
    cut = int(round(len(last.y) * (1 - fraction)))
    return [*head, Experiment(last.u[:cut], last.y[:cut])], Experiment(last.u[cut:], last.y[cut:])


def select_structure(
    family: str,
    data: Sequence[Experiment],
    candidates: Sequence[dict[str, Any]],
    estimate: Callable[[list[Experiment], dict[str, Any]], EstimationResult],
    *,
    y_scale: float = 1.0,
) -> StructureChoice:
    """Score each candidate on the held-out tail of ``data`` and re-estimate the chosen one.

    Parameters
    ----------
    family : str
        Name of the family (recorded).
    data : sequence of Experiment
        The estimation data, nothing else.
    candidates : sequence of dict
        Structures (:func:`candidate_grid`).
    estimate : callable ``(experiments, structure) -> EstimationResult``
        The family's estimator.
    y_scale : float
        Factor [1] from the output's units in ``data`` to those of ``holdout_rms`` (the output's
        normalisation scale, so that the scores read in the measured output's units).
    """
    head, tail = split_tail(list(data), HOLDOUT_FRACTION)
    rows = []
    for s in candidates:
        try:
            r = estimate(head, s)
        except ValueError:  # too few rows for this structure on the shortened data
            continue
        rows.append(
            {
                **s,
                "n_params": int(np.size(r.params)),
                "holdout_rms": _holdout_rms(r, tail) * y_scale,
            }
        )
    if not rows:
        raise ValueError(f"{family}: no candidate structure can be estimated on the data")
    rows.sort(key=lambda r: (r["holdout_rms"], r["n_params"]))
    chosen = _parsimonious(rows)
    structure = {k: v for k, v in chosen.items() if k not in ("n_params", "holdout_rms")}
    return StructureChoice(family, structure, rows, estimate(list(data), structure), len(tail.y))


def _parsimonious(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """The fewest-parameter row within ``PARSIMONY`` of the best (first) row's score."""
    best = rows[0]["holdout_rms"]
    if not np.isfinite(best):
        return rows[0]
    near = [r for r in rows if r["holdout_rms"] <= best * (1 + PARSIMONY)]
    return min(near, key=lambda r: (r["n_params"], r["holdout_rms"]))


def _holdout_rms(result: EstimationResult, tail: Experiment) -> float:
    """RMS free-run error on ``tail`` after the model's ``max_lag`` measured outputs; inf
    when the run diverges or the tail is too short."""
    model = result.model
    m = model.max_lag
    if tail.y.shape[0] <= m + 1:
        return np.inf
    with np.errstate(over="ignore", invalid="ignore"):
        r = model.simulate(tail.u, tail.y)[m:] - tail.y[m:]
        rms = float(np.sqrt(np.mean(r * r)))
    return rms if np.isfinite(rms) else np.inf


def _jsonable(d: Mapping[str, Any]) -> dict[str, Any]:
    """Tuples as lists and inf as None, for JSON."""
    out = {}
    for k, v in d.items():
        if isinstance(v, tuple):
            v = list(v)
        elif isinstance(v, float) and not np.isfinite(v):
            v = None
        out[k] = v
    return out
