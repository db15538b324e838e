"""Validation: how well a model does, stated honestly.

- :mod:`~hstid.validation.metrics`: fit % exactly as MATLAB ``compare``, RMSE, and
  :func:`compare` with the prediction mode and initial-state policy always explicit;
- :mod:`~hstid.validation.residuals`: :func:`resid` (autocorrelation and input
  cross-correlation with 99 % bounds);
- :mod:`~hstid.validation.sanity`: physical step tests (does a step in Dp move Td up?).
"""

from .metrics import CompareResult, compare, fit_percent, rmse
from .residuals import ResidualAnalysis, resid
from .sanity import StepCheck, check_signs, step_sign

__all__ = [
    "fit_percent",
    "rmse",
    "compare",
    "CompareResult",
    "resid",
    "ResidualAnalysis",
    "step_sign",
    "check_signs",
    "StepCheck",
]
