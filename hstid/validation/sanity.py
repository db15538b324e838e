"""Physical sanity step tests (Carlsson 2006, §6.3, Figures 6.4, 6.5, 6.7, 6.8).

A model can fit its estimation data well and still react to an input with the wrong sign —
the thesis's linear pump-speed models slowed down too little for a 200-bar Δp step and sped
*up* for a step in pump displacement Dp (Figure 6.5), which made them useless for simulation.
These checks hold the inputs at an operating point long enough for the model to settle,
step one input, and read the sign and size of the output's change.

The change is measured against the same simulation without the step (same operating point,
same initial state), so drift that has not fully settled cancels; for a linear model it is
exactly the step response. The *initial* change is the first sample after the step whose
change exceeds 1 % of the largest change (it reveals an inverse response); the *settled*
change is the mean over the last 10 % of the samples after the step.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["StepCheck", "step_sign", "check_signs"]


@dataclass(frozen=True)
class StepCheck:
    """One step test.

    Attributes
    ----------
    input_index : int
        Stepped input.
    step : float
        Step size [unit of that input].
    initial_change, settled_change : float
        Output change just after the step and once settled [unit of the output].
    initial_sign, settled_sign : int
        Signs (−1, 0, +1) of ``change / step``: the sign of the gain from input to output.
    expected : int or None
        Expected gain sign (+1/−1), if one was given.
    passed : bool or None
        ``settled_sign == expected`` (None without an expectation).
    inverse_response : bool
        The initial and settled changes have opposite signs.
    response : ndarray (n_after,)
        Output change after the step.
    """

    input_index: int
    step: float
    initial_change: float
    settled_change: float
    initial_sign: int
    settled_sign: int
    expected: int | None
    passed: bool | None
    inverse_response: bool
    response: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        """Scalars only, JSON-able."""
        return {
            "input_index": self.input_index,
            "step": self.step,
            "initial_change": self.initial_change,
            "settled_change": self.settled_change,
            "initial_sign": self.initial_sign,
            "settled_sign": self.settled_sign,
            "expected": self.expected,
            "passed": self.passed,
            "inverse_response": self.inverse_response,
        }


def step_sign(
    model,
    u_operating: np.ndarray,
    input_index: int,
    step: float,
    *,
    n_settle: int = 2000,
    n_after: int = 2000,
    expected: int | None = None,
) -> StepCheck:
    """Step one input from a steady operating point and report the output's change.

    Parameters
    ----------
    model : hstid.estimators._base.Model
        Any fitted model with ``simulate``.
    u_operating : ndarray (n_inputs,)
        Constant inputs of the operating point [input units].
    input_index : int
        Which input to step.
    step : float
        Step size, non-zero [unit of that input].
    n_settle : int
        Samples at the operating point before the step (from a zero initial state).
    n_after : int
        Samples after the step.
    expected : {+1, −1}, optional
        Expected sign of the gain (change per positive step).

    Returns
    -------
    StepCheck
    """
    u_op = np.asarray(u_operating, dtype=np.float64).reshape(-1)
    if not 0 <= input_index < u_op.shape[0]:
        raise ValueError(f"input_index {input_index} out of range for {u_op.shape[0]} inputs")
    if step == 0 or not np.isfinite(step):
        raise ValueError(f"step must be finite and non-zero, got {step}")
    if expected not in (None, 1, -1):
        raise ValueError(f"expected must be +1, -1 or None, got {expected!r}")
    if n_settle < 1 or n_after < 2:
        raise ValueError("n_settle must be >= 1 and n_after >= 2")
    n = n_settle + n_after
    base = np.tile(u_op, (n, 1))
    stepped = base.copy()
    stepped[n_settle:, input_index] += step
    with np.errstate(over="ignore", invalid="ignore"):  # an unstable model is reported below
        y0 = np.asarray(model.simulate(base, None)).reshape(-1)
        y1 = np.asarray(model.simulate(stepped, None)).reshape(-1)
        response = (y1 - y0)[n_settle:]
    if not np.all(np.isfinite(response)):
        raise ValueError("the simulated step response is not finite (unstable model?)")
    peak = np.max(np.abs(response))
    tail = max(1, n_after // 10)
    settled = float(response[-tail:].mean())
    if peak == 0.0:
        initial = 0.0
    else:
        initial = float(response[np.argmax(np.abs(response) > 0.01 * peak)])
    s_init = int(np.sign(initial / step))
    s_settled = int(np.sign(settled / step))
    return StepCheck(
        input_index=int(input_index),
        step=float(step),
        initial_change=initial,
        settled_change=settled,
        initial_sign=s_init,
        settled_sign=s_settled,
        expected=expected,
        passed=None if expected is None else bool(s_settled == expected),
        inverse_response=bool(s_init * s_settled < 0),
        response=response,
    )


def check_signs(
    model,
    operating_point: np.ndarray,
    expectations: Mapping[int, int],
    *,
    steps: Mapping[int, float] | None = None,
    n_settle: int = 2000,
    n_after: int = 2000,
) -> list[StepCheck]:
    """Run :func:`step_sign` for each input in ``expectations`` and judge the gain's sign.

    Parameters
    ----------
    model : hstid.estimators._base.Model
        Fitted model.
    operating_point : ndarray (n_inputs,)
        Constant inputs [input units].
    expectations : dict {input_index: +1 or −1}
        Expected gain sign, e.g. for Td from (Dp, Δp): ``{0: +1, 1: +1}``; for a pump-speed
        model a step in Dp must slow the pump: ``{index_of_Dp: -1}``.
    steps : dict {input_index: step}, optional
        Step sizes; default 10 % of ``|operating value|``, or 1.0 where it is zero.
    n_settle, n_after : int
        As :func:`step_sign`.

    Returns
    -------
    list of StepCheck
        In the order of ``expectations``; ``all(c.passed for c in result)`` is the verdict.
    """
    op = np.asarray(operating_point, dtype=np.float64).reshape(-1)
    out = []
    for idx, sign in expectations.items():
        if steps is not None and idx in steps:
            step = float(steps[idx])
        else:
            step = 0.1 * abs(op[idx]) if op[idx] != 0 else 1.0
        out.append(
            step_sign(
                model, op, int(idx), step, n_settle=n_settle, n_after=n_after, expected=int(sign)
            )
        )
    return out
