"""Neural NARX: a small multilayer perceptron on normalised lagged outputs and inputs.

    y(k) = g(y(k-1) … y(k-ny), u_j(k-nk_j) … u_j(k-nk_j-nu_j+1)),

with ``g`` an MLP (thesis §4.3.2, eq. 4.16: a sum of scaled and shifted basis functions
``κ``; here ``κ = tanh`` by default and several layers are allowed). Each signal is
normalised by its mean and standard deviation on the estimation data; the network works in
those units and the model converts back.

Training (torch, CPU, float64, seeded and deterministic):

- ``loss="one_step"``: teacher forcing — minibatch Adam on the one-step prediction error
  with the measured outputs as regressors (the NARX / equation-error fit).
- ``loss="simulation"``: the one-step fit first, then free-run over windows of ``window``
  samples started from the measured outputs before each window; the error of the whole
  window is backpropagated through the recursion and the gradient is truncated at the
  window's start (truncated backpropagation through time). This is the output-error fit
  that a simulation model needs when the output is measured with noise.

Early stopping: with a held-out ``validation`` experiment, every epoch ends with a free-run
simulation of it (measured initial outputs) and the weights with the smallest simulation
error are kept; training stops after ``patience`` epochs without improvement. The
simulation phase starts from the best one-step weights and keeps them unless it improves
on them, so on the validation experiment it never does worse than the one-step fit.

Inference is numpy/numba only: :class:`NeuralNarxModel` stores its weights and
normalisation as plain arrays and never needs torch; torch is imported inside
:func:`neural_narx` only.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
from numba import njit

from ._base import EstimationResult, Experiment, as_experiments, information_criteria

# Lag bookkeeping and the k-step chain are shared with the polynomial NARX.
from .narx import (
    _check_finite,
    _check_names,
    _check_orders,
    _initial_outputs,
    _kstep_predict,
    _lagged,
    _max_lag,
    _regressors,
    _shift,
)

__all__ = ["neural_narx", "NeuralNarxModel", "ACTIVATIONS"]

#: Hidden-layer activations (the output layer is linear).
ACTIVATIONS = ("tanh", "relu", "sigmoid")

# A signal whose standard deviation is below this (relative to its mean) is not scaled.
_STD_FLOOR = 1e-12
# |normalised output| beyond which a free run counts as diverged (1e6 x a 10-std range).
_DIVERGED = 1e7
# Kept lengths of the loss history in ``info`` (evenly thinned beyond this).
_HISTORY_MAX = 100


def neural_narx(
    data: Experiment | tuple | Sequence[Experiment | tuple],
    *,
    ny: int,
    nu: int | Sequence[int],
    nk: int | Sequence[int] = 1,
    hidden: Sequence[int] = (16,),
    activation: Literal["tanh", "relu", "sigmoid"] = "tanh",
    loss: Literal["one_step", "simulation"] = "simulation",
    validation: Experiment | tuple | None = None,
    epochs: int = 200,
    lr: float = 1e-2,
    patience: int = 20,
    seed: int = 0,
    window: int = 50,
    batch_size: int = 256,
    window_batch: int = 16,
    sim_epochs: int | None = None,
    sim_lr: float | None = None,
    weight_decay: float = 0.0,
    grad_clip: float | None = 1.0,
    input_names: Sequence[str] | None = None,
    output_name: str = "y",
    threads: int = 1,
) -> EstimationResult:
    """Fit a neural NARX model.

    Parameters
    ----------
    data : Experiment, (u, y) or sequence of them
        Estimation experiments: ``u`` (n, n_inputs), ``y`` (n,), any consistent units.
    ny : int
        Number of output lags (0 gives a neural FIR model).
    nu : int or sequence of int (n_inputs,)
        Number of lags per input; 0 leaves that input out.
    nk : int or sequence of int (n_inputs,)
        Input delay in samples per input.
    hidden : sequence of int
        Width of each hidden layer, e.g. ``(16,)`` or ``(32, 16)``.
    activation : {"tanh", "relu", "sigmoid"}
        Hidden-layer activation.
    loss : {"simulation", "one_step"}
        The one-step fit followed by windowed free-run (simulation) training (default), or
        the teacher-forced one-step error only. On oversampled data the one-step error is
        small for any model that copies the last output, so the one-step fit alone learns
        little more than ``y(k) ≈ y(k-1)`` and runs free poorly.
    validation : Experiment or (u, y), optional
        Held-out experiment for early stopping on its free-run simulation error (measured
        initial outputs). Without it every epoch runs and the last weights are kept.
    epochs : int
        Largest number of epochs of the one-step phase.
    lr : float
        Adam learning rate of the one-step phase [1] (normalised units).
    patience : int
        Epochs without a lower validation simulation error before a phase stops.
    seed : int
        Seed of the weight initialisation, the minibatch order and the window offsets.
    window : int
        Length of the free-run windows of the simulation phase [samples]; it is cut to the
        shortest experiment.
    batch_size : int
        Rows per minibatch of the one-step phase.
    window_batch : int
        Windows per minibatch of the simulation phase.
    sim_epochs : int, optional
        Largest number of epochs of the simulation phase (default ``epochs``).
    sim_lr : float, optional
        Learning rate of the simulation phase [1] (default ``lr / 3``: it fine-tunes).
    weight_decay : float
        Adam weight decay (L2) on all weights [1].
    grad_clip : float or None
        Largest gradient norm in the simulation phase [1] (free-run gradients can explode).
    input_names, output_name :
        Signal names, kept in the model description.
    threads : int
        Torch intra-op threads during training, capped at 2 and restored afterwards. The
        default 1 is deliberate: the tensors are too small to gain from a second thread,
        and OpenMP spin-waiting makes two threads much slower on a busy machine.

    Returns
    -------
    EstimationResult
        ``family="nn"``, ``params`` the weights flattened layer by layer (``W0`` row-major,
        ``b0``, ``W1``, …) in normalised units, ``covariance=None``; ``noise_variance`` the
        variance of the one-step error (``loss="one_step"``) or of the simulation error
        (``loss="simulation"``) on the estimation data, in output units². ``info`` holds
        ``epochs_run``, ``best_epoch`` (counted over both phases, 0 = initial weights),
        ``best_phase``, ``stopped_early``, ``history`` (epoch, phase, train and validation
        loss, thinned to about 100 entries), ``validation_loss`` and ``time`` [s].
    """
    t0 = time.perf_counter()
    exps = _check_finite(as_experiments(data))
    n_inputs = exps[0].u.shape[1]
    input_names, output_name = _check_names(input_names, output_name, n_inputs)
    ny, nu, nk = _check_orders(ny, nu, nk, n_inputs)
    hidden = tuple(int(h) for h in hidden)
    _check_options(
        hidden, activation, loss, epochs, lr, patience, window, batch_size, window_batch, threads
    )
    sim_epochs = epochs if sim_epochs is None else int(sim_epochs)
    sim_lr = lr / 3 if sim_lr is None else float(sim_lr)
    regs = _regressors(ny, nu, nk)
    if not regs:
        raise ValueError("no regressor: ny and every nu are zero")
    max_lag = _max_lag(ny, nu, nk)
    val = _validation_experiment(validation, n_inputs, max_lag)
    norm = _normalisation(exps)
    rows = _one_step_rows(exps, regs, max_lag, norm)
    if rows[0].shape[0] < 2:
        raise ValueError(
            f"too few usable samples after the first max_lag={max_lag} of each experiment"
        )
    spec = _Network(norm, ny, nu, nk, activation, input_names, output_name)
    settings = _Training(
        hidden=hidden,
        activation=activation,
        epochs=int(epochs),
        sim_epochs=sim_epochs if loss == "simulation" else 0,
        lr=float(lr),
        sim_lr=sim_lr,
        patience=int(patience),
        seed=int(seed),
        window=int(window),
        batch_size=int(batch_size),
        window_batch=int(window_batch),
        weight_decay=float(weight_decay),
        grad_clip=grad_clip,
        threads=int(threads),
        early_stopping=val is not None,
    )
    windows = _window_source(exps, regs, ny, max_lag, norm) if loss == "simulation" else None
    weights, biases, info = _train(rows, windows, len(regs), _ValidationLoss(spec, val), settings)
    model = spec.model(weights, biases)
    mse, n = _estimation_error(model, exps, loss)
    info.update(
        focus="prediction" if loss == "one_step" else "simulation",
        loss=loss,
        n_experiments=len(exps),
        time=time.perf_counter() - t0,
    )
    return _neural_result(model, weights, biases, mse, n, info)


class _Network(NamedTuple):
    """What a fitted network's model needs besides its weights."""

    norm: dict[str, Any]
    ny: int
    nu: tuple[int, ...]
    nk: tuple[int, ...]
    activation: str
    input_names: tuple[str, ...]
    output_name: str

    def model(self, weights, biases) -> NeuralNarxModel:
        return NeuralNarxModel(
            weights,
            biases,
            **self.norm,
            ny=self.ny,
            nu=self.nu,
            nk=self.nk,
            activation=self.activation,
            input_names=self.input_names,
            output_name=self.output_name,
        )


class _ValidationLoss:
    """Mean squared free-run error (normalised units) of the weights on the validation
    experiment, measured initial outputs; NaN without one, inf when the run diverges."""

    def __init__(self, spec: _Network, val: Experiment | None) -> None:
        self.spec, self.val = spec, val

    def __call__(self, weights, biases) -> float:
        val = self.val
        if val is None:
            return np.nan
        model = self.spec.model(weights, biases)
        ys = model.simulate(val.u, val.y)
        m = model.max_lag
        with np.errstate(over="ignore", invalid="ignore"):  # a diverging candidate is just bad
            v = float(np.mean(((ys[m:] - val.y[m:]) / self.spec.norm["y_std"]) ** 2))
        return v if np.isfinite(v) else np.inf


def _validation_experiment(validation, n_inputs: int, max_lag: int) -> Experiment | None:
    """The held-out experiment, checked against the estimation data's inputs and lags."""
    if validation is None:
        return None
    (val,) = _check_finite(as_experiments(validation))
    if val.u.shape[1] != n_inputs:
        raise ValueError(f"validation has {val.u.shape[1]} inputs, the estimation data {n_inputs}")
    if val.y.shape[0] <= max_lag:
        raise ValueError(
            f"validation experiment is shorter than max_lag + 1 = {max_lag + 1} samples"
        )
    return val


def _estimation_error(model: NeuralNarxModel, exps, loss: str) -> tuple[float, int]:
    """Mean squared error on the estimation data in the mode the fit was made for (free run
    for ``loss="simulation"``, one-step otherwise; inf when it diverges) and its sample count."""
    max_lag = model.max_lag
    errs = []
    for e in exps:
        if e.y.shape[0] <= max_lag:
            continue
        yh = model.simulate(e.u, e.y) if loss == "simulation" else model.predict(e.u, e.y, 1)
        errs.append(e.y[max_lag:] - yh[max_lag:])
    err = np.concatenate(errs)
    with np.errstate(over="ignore", invalid="ignore"):
        mse = float(np.mean(err**2))
    return (mse if np.isfinite(mse) else np.inf), err.size


def _neural_result(model, weights, biases, mse, n, info) -> EstimationResult:
    """The shared result type of a neural NARX fit."""
    params, names = _flatten(weights, biases)
    return EstimationResult(
        model=model,
        family="nn",
        orders={
            "ny": model.ny,
            "nu": list(model.nu),
            "nk": list(model.nk),
            "hidden": list(model.hidden),
            "activation": model.activation,
        },
        params=params,
        param_names=names,
        covariance=None,
        noise_variance=mse,
        n_samples=n,
        criteria=information_criteria(mse, n, params.size),
        info=info,
    )


class NeuralNarxModel:
    """A fitted neural NARX model, evaluated in numpy (no torch).

    Parameters
    ----------
    weights : sequence of ndarray
        ``W_i`` of shape (n_out_i, n_in_i) per layer; the first takes the ``ny`` output
        lags then the input lags (input by input, lags ascending), the last has one row.
    biases : sequence of ndarray
        ``b_i`` (n_out_i,) per layer.
    u_mean, u_std : ndarray (n_inputs,)
        Input normalisation: the network sees ``(u − u_mean) / u_std``.
    y_mean, y_std : float
        Output normalisation.
    ny, nu, nk :
        Orders, as in :func:`neural_narx`.
    activation : str
        Hidden-layer activation.
    input_names, output_name :
        Signal names.
    """

    family = "nn"

    def __init__(
        self,
        weights: Sequence[np.ndarray],
        biases: Sequence[np.ndarray],
        *,
        u_mean: np.ndarray,
        u_std: np.ndarray,
        y_mean: float,
        y_std: float,
        ny: int,
        nu: Sequence[int],
        nk: Sequence[int],
        activation: str = "tanh",
        input_names: Sequence[str] | None = None,
        output_name: str = "y",
    ) -> None:
        self.weights = [np.ascontiguousarray(w, dtype=np.float64) for w in weights]
        self.biases = [np.ascontiguousarray(b, dtype=np.float64).reshape(-1) for b in biases]
        self.u_mean = np.asarray(u_mean, dtype=np.float64).reshape(-1)
        self.u_std = np.asarray(u_std, dtype=np.float64).reshape(-1)
        self.y_mean, self.y_std = float(y_mean), float(y_std)
        n_inputs = self.u_mean.size
        self.ny, self.nu, self.nk = _check_orders(ny, nu, nk, n_inputs)
        self.input_names, self.output_name = _check_names(input_names, output_name, n_inputs)
        if activation not in ACTIVATIONS:
            raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
        self.activation = activation
        self._regs = _regressors(self.ny, self.nu, self.nk)
        self._check_layers()
        self._flat = np.concatenate(
            [np.concatenate([w.ravel(), b]) for w, b in zip(self.weights, self.biases)]
        )
        self._sizes = np.array(
            [self.weights[0].shape[1]] + [w.shape[0] for w in self.weights], dtype=np.int64
        )

    @property
    def max_lag(self) -> int:
        """Samples needed before the first simulated output: ``max(ny, nk_j + nu_j − 1)``."""
        return _max_lag(self.ny, self.nu, self.nk)

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(w.shape[0] for w in self.weights[:-1])

    def simulate(self, u: np.ndarray, y_init: np.ndarray | None = None) -> np.ndarray:
        """Free-run simulation.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI] (1-D allowed for one input).
        y_init : ndarray (>= max_lag,), optional
            Initial outputs [SI] ("measured" policy); ``None`` starts from zero ("zero" policy).

        Returns
        -------
        ndarray (n,)
            Simulated output; the first ``max_lag`` samples repeat ``y_init``. A run that
            diverges (possible with ``relu``; a tanh/sigmoid network's output is bounded)
            is NaN from its first sample that is not finite or more than ``1e7`` in
            normalised units (a million times a ten-standard-deviation range) on; no
            overflow warning is raised.
        """
        u = self._check_u(u)
        y = _initial_outputs(u.shape[0], self.max_lag, y_init)
        yn = (y - self.y_mean) / self.y_std
        U = self._input_regressors(u)
        act = ACTIVATIONS.index(self.activation)
        yn = _mlp_simulate_kernel(
            U, yn, self.ny, self._flat, self._sizes, act, self.max_lag, _DIVERGED
        )
        out = yn * self.y_std + self.y_mean
        out[: self.max_lag] = y[
            : self.max_lag
        ]  # exact initial state, no round trip through the scaling
        return out

    def predict(self, u: np.ndarray, y: np.ndarray, horizon: int = 1) -> np.ndarray:
        """``horizon``-step-ahead prediction ŷ(k | k − horizon); the first ``max_lag``
        samples are the measurement ``y``.

        Parameters
        ----------
        u : ndarray (n, n_inputs)
            Inputs [SI].
        y : ndarray (n,)
            Measured output [SI].
        horizon : int
            Prediction horizon [samples].
        """
        u = self._check_u(u)
        y = np.asarray(y, dtype=np.float64).reshape(-1)
        if y.shape[0] != u.shape[0]:
            raise ValueError(f"u has {u.shape[0]} samples but y has {y.shape[0]}")
        U = self._input_regressors(u)

        def one_step(rows: np.ndarray, ylags: np.ndarray) -> np.ndarray:
            phi = np.hstack([(ylags - self.y_mean) / self.y_std, U[rows]])
            return self._forward(phi) * self.y_std + self.y_mean

        return _kstep_predict(
            y, self.max_lag, self.ny, horizon, one_step, lambda: self.simulate(u, y)
        )

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``W0, b0, W1, b1, …`` (normalised units), ``u_mean``, ``u_std``, ``y_mean``, ``y_std``."""
        out: dict[str, np.ndarray] = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"W{i}"] = w.copy()
            out[f"b{i}"] = b.copy()
        out.update(
            u_mean=self.u_mean.copy(),
            u_std=self.u_std.copy(),
            y_mean=np.array(self.y_mean),
            y_std=np.array(self.y_std),
        )
        return out

    def describe(self) -> dict[str, Any]:
        """Orders, layer sizes, activation and names (JSON-able)."""
        return {
            "family": self.family,
            "ny": self.ny,
            "nu": list(self.nu),
            "nk": list(self.nk),
            "max_lag": self.max_lag,
            "n_layers": len(self.weights),
            "layer_sizes": [int(s) for s in self._sizes],
            "hidden": list(self.hidden),
            "activation": self.activation,
            "input_names": list(self.input_names),
            "output_name": self.output_name,
        }

    @classmethod
    def from_arrays(
        cls, arrays: dict[str, np.ndarray], description: dict[str, Any]
    ) -> NeuralNarxModel:
        """Rebuild a model from :meth:`to_arrays` and :meth:`describe`.

        Parameters
        ----------
        arrays : dict of str -> ndarray
            The stored arrays [1] (weights in normalised units).
        description : dict
            The stored description.
        """
        if description.get("family", "nn") != "nn":
            raise ValueError(f"not a neural NARX description: family {description.get('family')!r}")
        n_layers = int(description["n_layers"])
        missing = [k for i in range(n_layers) for k in (f"W{i}", f"b{i}") if k not in arrays]
        if missing:
            raise ValueError(f"arrays lack {missing}")
        model = cls(
            [arrays[f"W{i}"] for i in range(n_layers)],
            [arrays[f"b{i}"] for i in range(n_layers)],
            u_mean=arrays["u_mean"],
            u_std=arrays["u_std"],
            y_mean=float(np.asarray(arrays["y_mean"])),
            y_std=float(np.asarray(arrays["y_std"])),
            ny=description["ny"],
            nu=description["nu"],
            nk=description["nk"],
            activation=description["activation"],
            input_names=description["input_names"],
            output_name=description["output_name"],
        )
        if "layer_sizes" in description and list(description["layer_sizes"]) != [
            int(s) for s in model._sizes
        ]:
            raise ValueError("layer sizes in the description do not match the weight arrays")
        return model

    def __repr__(self) -> str:
        return f"NeuralNarxModel(layers={[int(s) for s in self._sizes]}, activation={self.activation!r})"

    # -- private -----------------------------------------------------------------------

    def _check_u(self, u: np.ndarray) -> np.ndarray:
        u = np.asarray(u, dtype=np.float64)
        if u.ndim == 1:
            u = u[:, None]
        if u.ndim != 2 or u.shape[1] != self.u_mean.size:
            raise ValueError(f"u must have shape (n, {self.u_mean.size}), got {u.shape}")
        return u

    def _check_layers(self) -> None:
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("need one bias per weight matrix and at least one layer")
        n_in = len(self._regs)
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            if w.ndim != 2 or w.shape[1] != n_in or b.shape != (w.shape[0],):
                raise ValueError(
                    f"layer {i}: W {w.shape} and b {b.shape} do not chain from {n_in} inputs"
                )
            n_in = w.shape[0]
        if n_in != 1:
            raise ValueError(f"the last layer must have one output, has {n_in}")
        if self.u_std.shape != self.u_mean.shape or np.any(self.u_std <= 0) or self.y_std <= 0:
            raise ValueError("normalisation standard deviations must be positive, one per input")

    def _input_regressors(self, u: np.ndarray) -> np.ndarray:
        """Normalised input regressors (n, n_u_regs); row k holds u_j(k − lag)."""
        un = (u - self.u_mean) / self.u_std
        cols = [_shift(un[:, v - 1], lag) for v, lag in self._regs if v > 0]
        return np.column_stack(cols) if cols else np.zeros((u.shape[0], 0))

    def _forward(self, phi: np.ndarray) -> np.ndarray:
        """Network output (rows,) for normalised regressors ``phi`` (rows, n_regs)."""
        act = _ACT_NUMPY[self.activation]
        h = phi
        with np.errstate(over="ignore", invalid="ignore"):
            for w, b in zip(self.weights[:-1], self.biases[:-1]):
                h = act(h @ w.T + b)
            return (h @ self.weights[-1].T + self.biases[-1])[:, 0]


# ---- private helpers -----------------------------------------------------------------


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))  # overflow-free logistic


_ACT_NUMPY = {"tanh": np.tanh, "relu": lambda x: np.maximum(x, 0.0), "sigmoid": _sigmoid}


def _check_options(
    hidden, activation, loss, epochs, lr, patience, window, batch_size, window_batch, threads
) -> None:
    if any(h < 1 for h in hidden):
        raise ValueError(f"hidden layer widths must be positive, got {hidden}")
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {ACTIVATIONS}, got {activation!r}")
    if loss not in ("one_step", "simulation"):
        raise ValueError(f"loss must be 'one_step' or 'simulation', got {loss!r}")
    for name, v in (
        ("epochs", epochs),
        ("patience", patience),
        ("window", window),
        ("batch_size", batch_size),
        ("window_batch", window_batch),
        ("threads", threads),
    ):
        if not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, got {v!r}")
    if not lr > 0:
        raise ValueError(f"lr must be positive, got {lr!r}")


def _normalisation(exps) -> dict[str, Any]:
    """Mean and standard deviation of each signal over all estimation experiments."""
    u = np.vstack([e.u for e in exps])
    y = np.concatenate([e.y for e in exps])
    u_mean, u_std = u.mean(axis=0), u.std(axis=0)
    u_std = np.where(u_std > _STD_FLOOR * (1 + np.abs(u_mean)), u_std, 1.0)
    y_mean, y_std = float(y.mean()), float(y.std())
    if not y_std > _STD_FLOOR * (1 + abs(y_mean)):
        y_std = 1.0
    return {"u_mean": u_mean, "u_std": u_std, "y_mean": y_mean, "y_std": y_std}


def _one_step_rows(exps, regs, max_lag, norm) -> tuple[np.ndarray, np.ndarray]:
    """Normalised regressors (N, n_regs) and targets (N,) over all experiments."""
    X, T = [], []
    for e in exps:
        if e.y.shape[0] <= max_lag:
            continue
        un = (e.u - norm["u_mean"]) / norm["u_std"]
        yn = (e.y - norm["y_mean"]) / norm["y_std"]
        X.append(_lagged(un, yn, regs, max_lag))
        T.append(yn[max_lag:])
    if not X:
        return np.empty((0, len(regs))), np.empty(0)
    return np.vstack(X), np.concatenate(T)


def _window_source(exps, regs, ny, max_lag, norm) -> dict[str, Any]:
    """Per experiment: normalised input regressors of the target rows (k >= max_lag) and
    the normalised output; with ``ny`` and ``max_lag``."""
    u_regs = [r for r in regs if r[0] > 0]
    out = []
    for e in exps:
        if e.y.shape[0] <= max_lag:
            continue
        un = (e.u - norm["u_mean"]) / norm["u_std"]
        yn = (e.y - norm["y_mean"]) / norm["y_std"]
        out.append((_lagged(un, yn, u_regs, max_lag), yn))
    return {"source": out, "ny": ny, "max_lag": max_lag}


def _windows(source, ny, max_lag, window, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Non-overlapping windows at a random offset per experiment (none straddles two).

    Returns input regressors (n_win, window, n_u_regs), initial outputs (n_win, ny) with
    ``y(k0-1)`` first, and targets (n_win, window).
    """
    U, Y0, T = [], [], []
    for Ureg, yn in source:
        n_rows = Ureg.shape[0]
        offset = int(rng.integers(0, min(window, n_rows - window + 1)))
        for r in range(offset, n_rows - window + 1, window):
            k0 = max_lag + r
            U.append(Ureg[r : r + window])
            Y0.append(yn[k0 - ny : k0][::-1] if ny else np.empty(0))
            T.append(yn[k0 : k0 + window])
    return np.stack(U), np.stack(Y0), np.stack(T)


class _Training(NamedTuple):
    """The training options of :func:`neural_narx`, checked (``sim_epochs`` 0 without the
    simulation phase; ``early_stopping`` whether a validation experiment was given)."""

    hidden: tuple[int, ...]
    activation: str
    epochs: int
    sim_epochs: int
    lr: float
    sim_lr: float
    patience: int
    seed: int
    window: int  # [samples]
    batch_size: int
    window_batch: int
    weight_decay: float
    grad_clip: float | None
    threads: int
    early_stopping: bool


def _train(rows, windows, n_in, val_loss, s: _Training):
    """Both training phases; returns the kept weights, biases and the info dict."""
    import torch  # torch takes ~2 s to import; only the neural family needs it

    prev_threads = torch.get_num_threads()
    prev_det = torch.are_deterministic_algorithms_enabled()
    try:
        torch.set_num_threads(max(1, min(s.threads, 2)))
        torch.use_deterministic_algorithms(True)
        with torch.random.fork_rng(devices=[]):  # leave the caller's global RNG alone
            torch.manual_seed(s.seed)
            return _train_torch(torch, rows, windows, n_in, val_loss, s)
    finally:
        torch.set_num_threads(prev_threads)
        torch.use_deterministic_algorithms(prev_det)


def _train_torch(torch, rows, windows, n_in, val_loss, s: _Training):
    """Build the network, run the one-step phase, then (with ``windows``) the simulation
    phase from the best one-step weights; returns the kept weights, biases and the info."""
    rng = np.random.default_rng(s.seed)
    net, linears = _mlp(torch, n_in, s.hidden, s.activation)
    keeper = _BestWeights(torch, linears, val_loss, s.early_stopping, s.patience)
    stopped_early = _one_step_phase(
        torch, net, keeper, rows, rng, s.epochs, s.lr, s.batch_size, s.weight_decay
    )
    one_step_epochs = keeper.epoch_count
    if s.sim_epochs and windows is not None:
        keeper.restore_best()
        stopped_early = _simulation_phase(torch, net, keeper, windows, rng, s)
    weights, biases = keeper.best["state"]
    return (
        weights,
        biases,
        {
            "epochs_run": keeper.epoch_count,
            "one_step_epochs": one_step_epochs,
            "simulation_epochs": keeper.epoch_count - one_step_epochs,
            "best_epoch": int(keeper.best["epoch"]),
            "best_phase": keeper.best["phase"],
            "stopped_early": stopped_early,
            "early_stopping": s.early_stopping,
            "validation_loss": float(keeper.best["loss"]) if s.early_stopping else None,
            "history": _thin(keeper.history),
            "seed": s.seed,
        },
    )


def _mlp(torch, n_in, hidden, activation):
    """The float64 MLP (hidden layers with ``activation``, a linear output) and its layers."""
    nn = torch.nn
    act = {"tanh": nn.Tanh, "relu": nn.ReLU, "sigmoid": nn.Sigmoid}[activation]
    layers, width = [], n_in
    for h in hidden:
        layers += [nn.Linear(width, h, dtype=torch.float64), act()]
        width = h
    layers.append(nn.Linear(width, 1, dtype=torch.float64))
    net = nn.Sequential(*layers)
    return net, [m for m in net if isinstance(m, nn.Linear)]


class _BestWeights:
    """Epoch bookkeeping across both phases: the history, the weights with the lowest
    validation loss (or the last, without early stopping) and the patience count."""

    def __init__(self, torch, linears, val_loss, early_stopping: bool, patience: int) -> None:
        self.torch, self.linears, self.val_loss = torch, linears, val_loss
        self.early_stopping, self.patience = early_stopping, patience
        self.history: list[tuple[int, str, float, float]] = []
        self.best = {
            "loss": val_loss(*self.export()),
            "state": self.export(),
            "epoch": 0,
            "phase": "init",
        }
        self.epoch_count = 0
        self.since_best = 0  # epochs of the current phase without a lower validation loss

    def export(self):
        """Weights and biases as numpy copies."""
        with self.torch.no_grad():
            weights = [m.weight.detach().numpy().copy() for m in self.linears]
            return weights, [m.bias.detach().numpy().copy() for m in self.linears]

    def end_epoch(self, phase: str, train_loss: float) -> bool:
        """Record the epoch, keep the best weights; True when patience has run out."""
        self.epoch_count += 1
        state = self.export()
        v = self.val_loss(*state)
        self.history.append((self.epoch_count, phase, train_loss, v))
        if not self.early_stopping or v < self.best["loss"]:
            self.best.update(loss=v, state=state, epoch=self.epoch_count, phase=phase)
            self.since_best = 0
            return False
        self.since_best += 1
        return self.since_best >= self.patience

    def restore_best(self) -> None:
        """Load the best weights into the network; patience counts afresh from here."""
        with self.torch.no_grad():
            for m, w, b in zip(self.linears, *self.best["state"]):
                m.weight.copy_(self.torch.from_numpy(w))
                m.bias.copy_(self.torch.from_numpy(b))
        self.since_best = 0


def _one_step_phase(torch, net, keeper, rows, rng, epochs, lr, batch_size, weight_decay) -> bool:
    """Teacher forcing: minibatch Adam on the one-step error; True if it stopped early."""
    X = torch.from_numpy(rows[0])
    T = torch.from_numpy(rows[1])[:, None]
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    n = X.shape[0]
    for _ in range(epochs):
        perm = torch.from_numpy(rng.permutation(n))
        total = 0.0
        for i in range(0, n, batch_size):
            idx = perm[i : i + batch_size]
            opt.zero_grad()
            lossv = torch.mean((net(X[idx]) - T[idx]) ** 2)
            lossv.backward()
            opt.step()
            total += lossv.item() * idx.numel()
        if keeper.end_epoch("one_step", total / n):
            return True
    return False


def _simulation_phase(torch, net, keeper, windows, rng, s: _Training) -> bool:
    """Free run over windows (truncated backpropagation through time); True if it stopped early."""
    sim_epochs, sim_lr, window_batch, grad_clip = (
        s.sim_epochs,
        s.sim_lr,
        s.window_batch,
        s.grad_clip,
    )
    ny, max_lag = windows["ny"], windows["max_lag"]
    w_len = min(s.window, min(Ureg.shape[0] for Ureg, _ in windows["source"]))
    opt = torch.optim.Adam(net.parameters(), lr=sim_lr, weight_decay=s.weight_decay)
    for _ in range(sim_epochs):
        U, Y0, Tw = (
            torch.from_numpy(a) for a in _windows(windows["source"], ny, max_lag, w_len, rng)
        )
        order = torch.from_numpy(rng.permutation(U.shape[0]))
        total = 0.0
        for i in range(0, U.shape[0], window_batch):
            idx = order[i : i + window_batch]
            opt.zero_grad()
            pred = _free_run(torch, net, U[idx], Y0[idx], ny)
            lossv = torch.mean((pred - Tw[idx]) ** 2)
            lossv.backward()
            if grad_clip is not None:
                torch.nn.utils.clip_grad_norm_(net.parameters(), grad_clip)
            opt.step()
            total += lossv.item() * idx.numel()
        if keeper.end_epoch("simulation", total / U.shape[0]):
            return True
    return False


def _free_run(torch, net, U, Y0, ny):
    """Simulated normalised outputs (batch, window) over windows, gradient through the recursion."""
    ybuf = Y0
    outs = []
    for t in range(U.shape[1]):
        yh = net(torch.cat([ybuf, U[:, t]], dim=1))
        outs.append(yh)
        if ny:
            ybuf = torch.cat([yh, ybuf[:, :-1]], dim=1)
    return torch.cat(outs, dim=1)


def _thin(history) -> dict[str, list]:
    """History as columns, evenly thinned to about ``_HISTORY_MAX`` entries; the first,
    the last and the one with the lowest validation loss are always kept."""
    if len(history) > _HISTORY_MAX:
        val = np.array([h[3] for h in history], dtype=float)
        keep = np.linspace(0, len(history) - 1, _HISTORY_MAX).round().astype(int)
        if np.isfinite(val).any():
            keep = np.append(keep, int(np.nanargmin(np.where(np.isfinite(val), val, np.nan))))
        history = [history[i] for i in np.unique(keep)]
    return {
        "epoch": [h[0] for h in history],
        "phase": [h[1] for h in history],
        "train": [float(h[2]) for h in history],
        "validation": [float(h[3]) for h in history],
    }


def _flatten(weights, biases) -> tuple[np.ndarray, tuple[str, ...]]:
    params, names = [], []
    for i, (w, b) in enumerate(zip(weights, biases)):
        params += [w.ravel(), b]
        names += [f"W{i}[{r},{c}]" for r in range(w.shape[0]) for c in range(w.shape[1])]
        names += [f"b{i}[{r}]" for r in range(b.shape[0])]
    return np.concatenate(params), tuple(names)


@njit(cache=True)
def _mlp_simulate_kernel(U, y, ny, flat, sizes, act, start, limit):  # pragma: no cover - compiled
    """Free-run of the MLP in normalised units, in place in ``y`` from sample ``start``.

    ``flat`` holds each layer's W (row-major, (n_out, n_in)) then b; ``act`` indexes
    ACTIVATIONS (0 tanh, 1 relu, 2 sigmoid); the last layer is linear.
    """
    n = y.shape[0]
    n_layers = sizes.shape[0] - 1
    width = 0
    for s in sizes:
        width = max(width, s)
    a = np.empty(width)
    b = np.empty(width)
    for k in range(start, n):
        for lag in range(ny):
            a[lag] = y[k - 1 - lag]
        for j in range(U.shape[1]):
            a[ny + j] = U[k, j]
        off = 0
        for layer in range(n_layers):
            nin = sizes[layer]
            nout = sizes[layer + 1]
            for o in range(nout):
                s = flat[off + nin * nout + o]
                for i in range(nin):
                    s += flat[off + o * nin + i] * a[i]
                if layer < n_layers - 1:
                    if act == 0:
                        s = np.tanh(s)
                    elif act == 1:
                        s = max(s, 0.0)
                    else:
                        s = 0.5 * (1.0 + np.tanh(0.5 * s))
                b[o] = s
            off += nin * nout + nout
            for o in range(nout):
                a[o] = b[o]
        if not (np.isfinite(a[0]) and abs(a[0]) <= limit):
            y[k:] = np.nan
            return y
        y[k] = a[0]
    return y
