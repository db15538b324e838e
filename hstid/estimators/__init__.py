"""Estimators: pure functions from experiments ``(u, y)`` to one shared :class:`EstimationResult`.

==========  ===============================================  =========================
family      function                                         model
==========  ===============================================  =========================
arx         :func:`arx` (QR least squares)                   :class:`PolynomialModel`
armax       :func:`armax` (PEM: Hannan-Rissanen, then GN/LM) :class:`PolynomialModel`
oe          :func:`oe` (Steiglitz-McBride, then GN/LM)       :class:`PolynomialModel`
narx        :func:`narx` (FROLS term selection)              :class:`NarxModel`
nn          :func:`neural_narx` (torch MLP, numpy inference) :class:`NeuralNarxModel`
==========  ===============================================  =========================

The simulation-error criterion that OE, ARMAX (``focus="simulation"``) and NARX
(``focus="simulation"``) minimise lives in :mod:`~hstid.estimators.simulation_error`.
Order selection: :func:`select_orders` (AIC, BIC, validation loss; like ``arxstruc``).
Stored models are rebuilt with ``MODEL_CLASSES[family].from_arrays(arrays, description)``.
"""

from ._base import EstimationResult, Experiment, Model, as_experiments, information_criteria
from .armax import armax
from .arx import arx
from .narx import NarxModel, narx
from .neural import NeuralNarxModel, neural_narx
from .oe import oe
from .orders import OrderSelection, select_orders
from .polynomial import PolynomialModel
from .scaling import Normalisation, ScaledModel

#: Model class of each family, to rebuild a stored model with ``from_arrays``.
MODEL_CLASSES = {
    "arx": PolynomialModel,
    "armax": PolynomialModel,
    "oe": PolynomialModel,
    "narx": NarxModel,
    "nn": NeuralNarxModel,
}

__all__ = [
    "EstimationResult",
    "Experiment",
    "Model",
    "as_experiments",
    "information_criteria",
    "arx",
    "armax",
    "oe",
    "narx",
    "neural_narx",
    "select_orders",
    "OrderSelection",
    "PolynomialModel",
    "NarxModel",
    "NeuralNarxModel",
    "Normalisation",
    "ScaledModel",
    "MODEL_CLASSES",
]
