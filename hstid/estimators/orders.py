"""ARX order selection, MATLAB ``arxstruc`` + ``selstruc`` style.

Every candidate ``(na, nb, nk)`` of a grid is fitted by least squares on the estimation data,
all on the *same* rows (from the largest lag in the grid on), so that losses are comparable.
Each is scored by

* ``aic``, ``bic`` (MATLAB's ``'aic'`` and ``'mdl'`` choices of ``selstruc``) and ``fpe`` from
  the estimation loss (:func:`hstid.estimators._base.information_criteria`), and, when
  validation data are given,
* ``val_loss`` — mean squared error on the held-out experiment(s), either of the one-step
  prediction (``validation_mode="prediction"``, what ``arxstruc`` computes) or of the free-run
  simulation with measured initial outputs (``"simulation"``), both scored after the
  model's ``max_lag`` — and ``val_fit_percent`` (MATLAB ``compare`` fit of the same output).

The choice minimises ``criterion``: ``"val_loss"`` by default when validation data are given,
else ``"bic"`` (consistent order estimate; AIC tends to over-fit for large N).
"""

from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np

from ._base import Experiment, as_experiments, information_criteria
from ._regressors import lag_matrix, lstsq_qr, per_input, scalar_order
from ..validation.metrics import fit_percent
from .arx import _model_from_theta, arx_terms

__all__ = ["select_orders", "OrderSelection"]

_CRITERIA = ("aic", "bic", "fpe", "loss", "val_loss")


@dataclass(frozen=True)
class OrderSelection:
    """Ranked candidates of :func:`select_orders`.

    Attributes
    ----------
    rows : list of dict
        One per candidate, best first: ``na, nb, nk, n_params, loss, aic, bic, fpe`` and with
        validation ``val_loss, val_fit_percent``.
    criterion : str
        The column that ranks them.
    validation_mode : str or None
        "prediction" or "simulation"; None without validation data.
    n_samples : int
        Estimation rows every candidate used.
    """

    rows: list[dict[str, Any]]
    criterion: str
    validation_mode: str | None
    n_samples: int
    info: dict[str, Any] = field(default_factory=dict)

    @property
    def best(self) -> dict[str, Any]:
        """Orders of the chosen structure: ``{"na", "nb", "nk"}``."""
        r = self.rows[0]
        return {"na": r["na"], "nb": list(r["nb"]), "nk": list(r["nk"])}

    def to_pandas(self):
        """The ranked table as a DataFrame (rank 1 = chosen)."""
        import pandas as pd  # pandas takes ~0.5 s to import; only this method needs it

        df = pd.DataFrame(self.rows)
        df.insert(0, "rank", np.arange(1, len(df) + 1))
        return df.set_index("rank")


def select_orders(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    na: Iterable[int],
    nb: Iterable[int | Sequence[int]],
    nk: Iterable[int | Sequence[int]],
    *,
    validation: Experiment | tuple | Sequence[Experiment | tuple] | None = None,
    validation_mode: Literal["prediction", "simulation"] = "prediction",
    criterion: str | None = None,
) -> OrderSelection:
    """Evaluate a grid of ARX structures and rank them (MATLAB ``arxstruc``/``selstruc``).

    Parameters
    ----------
    data : (u, y) or sequence of (u, y)
        Estimation experiments.
    na : iterable of int
        Candidate output orders.
    nb : iterable of int or of sequences (n_inputs,)
        Candidate B orders; an int applies to every input.
    nk : iterable of int or of sequences (n_inputs,)
        Candidate delays [samples]; an int applies to every input.
    validation : (u, y) or sequence of (u, y), optional
        Held-out experiment(s) for ``val_loss``.
    validation_mode : {"prediction", "simulation"}
        One-step prediction or free-run simulation error on the validation data.
    criterion : {"aic", "bic", "fpe", "loss", "val_loss"}, optional
        Ranking column; default ``"val_loss"`` with validation data, else ``"bic"``.

    Returns
    -------
    OrderSelection
    """
    exps = as_experiments(data)
    n_inputs = exps[0].u.shape[1]
    val = as_experiments(validation) if validation is not None else None
    if val is not None and val[0].u.shape[1] != n_inputs:
        raise ValueError("validation data have a different number of inputs")
    if validation_mode not in ("prediction", "simulation"):
        raise ValueError(
            f"validation_mode must be 'prediction' or 'simulation', got {validation_mode!r}"
        )
    criterion = criterion or ("val_loss" if val is not None else "bic")
    if criterion not in _CRITERIA:
        raise ValueError(f"criterion must be one of {_CRITERIA}, got {criterion!r}")
    if criterion == "val_loss" and val is None:
        raise ValueError("criterion 'val_loss' needs validation data")

    grid = []
    for a, b, k in itertools.product(list(na), list(nb), list(nk)):
        a = scalar_order(a, "na")
        b, k = per_input(b, n_inputs, "nb"), per_input(k, n_inputs, "nk")
        if a == 0 and not any(b):
            continue
        grid.append((a, b, k))
    if not grid:
        raise ValueError("empty order grid")

    # One matrix with every column any candidate needs, on common rows.
    start = max(arx_terms(a, b, k)[0] for a, b, k in grid)
    na_max = max(a for a, _, _ in grid)
    lag_max = start
    all_terms = [(0, i) for i in range(1, na_max + 1)]
    all_terms += [(1 + j, lag) for j in range(n_inputs) for lag in range(lag_max + 1)]
    col = {t: i for i, t in enumerate(all_terms)}
    big = lag_matrix([[e.y, *e.u.T] for e in exps], [*all_terms, (0, 0)], start)
    n = big.shape[0]

    rows = []
    for a, b, k in grid:
        _, terms = arx_terms(a, b, k)
        d = len(terms)
        if n <= d:
            continue
        idx = [col[t] for t in terms] + [len(all_terms)]
        sol = lstsq_qr(np.asfortranarray(big[:, idx]))
        loss = sol.rss / n
        row = {"na": a, "nb": b, "nk": k, "n_params": d, **information_criteria(loss, n, d)}
        if val is not None:
            theta = np.r_[-sol.theta[:a], sol.theta[a:]]
            row.update(_validation_scores(_model_from_theta(theta, a, b, k), val, validation_mode))
        rows.append(row)
    if not rows:
        raise ValueError("no candidate has fewer parameters than estimation rows")
    rows.sort(key=lambda r: (r[criterion], r["n_params"]))
    return OrderSelection(
        rows,
        criterion,
        validation_mode if val is not None else None,
        n,
        info={"first_row": start, "n_candidates": len(rows)},
    )


def _validation_scores(model, val: list[Experiment], mode: str) -> dict[str, float]:
    """Mean squared error and fit % of ``model`` on the validation experiments in ``mode``
    (one-step prediction or free run, measured initial outputs); inf and -inf without rows."""
    m = model.max_lag
    err, ys, yh = [], [], []
    # An unstable candidate's simulation may blow up.
    with np.errstate(over="ignore", invalid="ignore"):
        for e in val:
            if e.y.shape[0] <= m:
                continue
            y_hat = model.predict(e.u, e.y, 1) if mode == "prediction" else model.simulate(e.u, e.y)
            err.append(e.y[m:] - y_hat[m:])
            ys.append(e.y[m:])
            yh.append(y_hat[m:])
        if not err:
            return {"val_loss": np.inf, "val_fit_percent": -np.inf}
        r = np.concatenate(err)
        loss = float(r @ r / r.shape[0])
        return {
            "val_loss": loss if np.isfinite(loss) else np.inf,
            "val_fit_percent": fit_percent(np.concatenate(ys), np.concatenate(yh)),
        }
