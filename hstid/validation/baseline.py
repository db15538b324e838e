"""Comparing fit scores against a baseline: what ``hstid compare`` and the CI job run.

A score file is any JSON hstid writes (``hstid fit --json``, ``hstid validate --json``,
``hstid discover --json``). Its *scores* are the numeric leaves named ``fit_percent`` or
named after a measured signal (``p``, ``n_p``, ``n_m``) outside an ``rmse`` table; each is
identified by its path,
e.g. ``run_05/p`` or ``scores/run_05/T_d/armax/fit_percent``. Higher is better. A score
that drops by more than the allowed margin (percentage points), becomes unstable (null) or
disappears is a regression.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

__all__ = ["SCORE_KEYS", "ScoreChange", "collect_scores", "compare_scores"]

#: Leaf names that hold a fit % (higher is better).
SCORE_KEYS = ("fit_percent", "p", "n_p", "n_m")


@dataclass(frozen=True)
class ScoreChange:
    """One score in the baseline and in the new file (None: missing or unstable)."""

    path: str
    baseline: float | None
    new: float | None
    regression: bool

    @property
    def change(self) -> float | None:
        if self.baseline is None or self.new is None:
            return None
        return self.new - self.baseline

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "baseline": self.baseline,
            "new": self.new,
            "change": self.change,
            "regression": self.regression,
        }


def collect_scores(data: Any, prefix: str = "") -> dict[str, float | None]:
    """Every score leaf of a JSON document, by path (None for an unstable, null score).

    Parameters
    ----------
    data : object
        The parsed JSON document (dicts, lists, numbers).
    prefix : str
        Path of ``data`` inside the whole document.
    """
    out: dict[str, float | None] = {}
    if isinstance(data, dict):
        for key, value in data.items():
            path = f"{prefix}/{key}" if prefix else str(key)
            if "rmse" in str(key):  # errors, not scores: lower is better, compared as fit % instead
                continue
            if (
                key in SCORE_KEYS
                and (value is None or isinstance(value, (int, float)))
                and not isinstance(value, bool)
            ):
                out[path] = None if value is None else float(value)
            else:
                out.update(collect_scores(value, path))
    elif isinstance(data, list):
        for i, value in enumerate(data):
            out.update(collect_scores(value, f"{prefix}[{i}]"))
    return out


def compare_scores(baseline: Any, new: Any, *, max_drop: float = 1.0) -> list[ScoreChange]:
    """Every baseline score beside its new value; a drop of more than ``max_drop``
    percentage points, a new null or a missing score is a regression. Scores only in the new
    file are listed as improvements (never regressions).

    Parameters
    ----------
    baseline, new : object
        The parsed JSON documents (baseline and new scores).
    max_drop : float
        Largest drop that is not a regression [percentage points].
    """
    if not math.isfinite(max_drop) or max_drop < 0:
        raise ValueError(f"the allowed drop must be a finite number >= 0, got {max_drop}")
    base, fresh = collect_scores(baseline), collect_scores(new)
    if not base:
        raise ValueError("the baseline holds no score (fit_percent, p, n_p or n_m)")
    if not base.keys() & fresh.keys():
        raise ValueError(
            "the two files share no score: they are not of the same kind (fit, validate, discover)"
        )
    changes = []
    for path, b in base.items():
        n = fresh.get(path)
        if b is None or not math.isfinite(b):
            regression = False
        elif n is None or not math.isfinite(n):
            regression = True  # unstable, NaN or missing where the baseline had a score
        else:
            regression = n < b - max_drop
        changes.append(ScoreChange(path, b, n, regression))
    for path in fresh.keys() - base.keys():
        changes.append(ScoreChange(path, None, fresh[path], False))
    return changes
