"""The black-box model families by name, each estimated with its orders from the config.

``FAMILIES`` maps ``arx``, ``armax``, ``oe``, ``narx`` and ``nn`` to a function
``(data, orders, inputs, target, validation) -> EstimationResult`` that takes the family's
orders section (``[fit.<family>]`` of the config) and the names of the input and output
signals; :func:`estimate_family` dispatches, :func:`experiment_of` makes the (u, y) pair of a
torque-stage run (thesis §6.3: the Td and TL models).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from ..data import Run
from ..errors import InputError
from ._base import EstimationResult, Experiment
from .armax import armax
from .arx import arx
from .narx import narx
from .neural import neural_narx
from .oe import oe

__all__ = ["FAMILIES", "estimate_family", "experiment_of"]


def _arx(data, o, inputs, target, validation):
    return arx(data, na=o.na, nb=[o.nb] * len(inputs), nk=[o.nk] * len(inputs))


def _armax(data, o, inputs, target, validation):
    return armax(
        data, na=o.na, nb=[o.nb] * len(inputs), nc=o.nc, nk=[o.nk] * len(inputs), focus=o.focus
    )


def _oe(data, o, inputs, target, validation):
    return oe(data, nb=[o.nb] * len(inputs), nf=[o.nf] * len(inputs), nk=[o.nk] * len(inputs))


def _narx(data, o, inputs, target, validation, output_degree=1):
    return narx(
        data,
        input_names=inputs,
        output_name=target,
        ny=o.ny,
        nu=o.nu,
        nk=o.nk,
        degree=o.degree,
        output_degree=output_degree,
        n_terms=o.max_terms,
        criterion="bic",
        focus=o.focus,
        selection=o.selection,
    )


def _nn(data, o, inputs, target, validation):
    return neural_narx(
        data,
        ny=o.ny,
        nu=o.nu,
        nk=o.nk,
        hidden=tuple(o.hidden),
        epochs=o.epochs,
        seed=o.seed,
        validation=validation,
    )


FAMILIES: dict[str, Callable[..., EstimationResult]] = {
    "arx": _arx,
    "armax": _armax,
    "oe": _oe,
    "narx": _narx,
    "nn": _nn,
}


def estimate_family(
    family: str,
    data: list[Experiment],
    orders: Any,
    inputs: list[str],
    target: str,
    *,
    validation: Experiment | None = None,
    output_degree: int = 1,
) -> EstimationResult:
    """Estimate one model family.

    Parameters
    ----------
    family : {"arx", "armax", "oe", "narx", "nn"}
    data : list of Experiment
        Normalised estimation data.
    orders : the family's orders (``config.fit.<family>``: ArxOrders, ArmaxOrders, ...)
    inputs, target : names of the input signals and of the output (term names for NARX)
    validation : Experiment, optional
        Held-out data for the network's early stopping.
    output_degree : int
        NARX only: highest number of output factors in a term (1 keeps the output terms
        linear; the config's orders hold no such key, io-fit chooses it).
    """
    if family == "narx":
        return _narx(data, orders, inputs, target, validation, output_degree)
    return FAMILIES[family](data, orders, inputs, target, validation)


def experiment_of(run: Run, inputs: list[str], target: str) -> Experiment:
    """The (u, y) pair of one torque run: the named input signals and the target torque.

    Parameters
    ----------
    run : Run
        Torque-stage run.
    inputs : list of str
        Names of the input signals.
    target : str
        Name of the target torque (``"T_d"`` or ``"T_L"``).
    """
    try:
        u = np.column_stack([run.signals[i] for i in inputs])
        y = run.signals[target]
    except KeyError as exc:
        raise InputError(
            f"run '{run.name}' has no signal {exc} (torque-stage signals: {', '.join(run.signals)})"
        ) from None
    return Experiment(u, y)
