"""Validate stage: the complete model free-run simulated on every run ->
``W/<train>/validate.h5`` (schema ``hstid.validate/1``), the scores of Figure 6.19 beside the
simulated signals, and the k-step prediction scores of its observer.

The model comes from the grey-box stage (:func:`hstid.stages.greybox.build_complete_model`);
:func:`validate_complete_model` scores every run with it
(:func:`hstid.complete.model.validate_runs`), predicts every run over the horizons asked for
from the observer with the model's parameters, as ``hstid predict`` does with every sensor
(:func:`hstid.stages.predict.predict_complete_model`), and writes the artifact.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..complete.model import INITIAL_STATE_POLICY, CompleteModel, RunValidation, validate_runs
from ..complete.observer import STATE_UNITS, STATES
from ..config import Config, canonical_hash
from ..data import Run
from ..io.artifacts import ParentRecord, parent_record, write_artifact
from .common import keyed_path, skip_key
from .observe import observer_effects_problem
from .predict import ModelPredictions, PredictRun, predict_complete_model

__all__ = [
    "validate_complete_model",
    "validate_key",
    "write_validate_artifact",
    "prediction_datasets",
    "prediction_attrs",
]


def validate_complete_model(
    model: CompleteModel,
    runs: Mapping[str, Run],
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    ingested: Mapping[str, Run] | None = None,
    horizons: Sequence[tuple[str, float]] | None = None,
    on_prediction=None,
) -> tuple[list[RunValidation], ModelPredictions | None, Path]:
    """Free-run simulate and score every run with ``model``, predict every run over
    ``horizons`` from the observer with its parameters, and write ``out`` (``validate.h5``),
    or beside it if it holds the validation of another call (:func:`validate_key`).

    Parameters
    ----------
    model : CompleteModel
        The complete model (``skipped`` is recorded as ``greybox_skipped``).
    runs : mapping of str -> Run
        Torque-stage runs to score.
    config : Config
        Recorded in the artifact; its ``[observer]`` noises are the observer's.
    out : Path
        The ``validate.h5`` to write; if it holds a validation of another call (other runs,
        model, horizons or config), the artifact goes to ``validate-<key head>.h5``
        beside it (:func:`~hstid.stages.common.keyed_path`).
    parents : sequence of path or ParentRecord
        The ``greybox.h5``, the runs' torque artifacts (and their ingest artifacts, with
        ``horizons``).
    command : str, optional
        Recorded in the artifact.
    ingested : mapping of str -> Run, optional
        The ingest-stage runs (the held speed readings), needed with ``horizons``.
    horizons : sequence of (str, float), optional
        Prediction horizons (:func:`~hstid.stages.predict.check_horizons`); None predicts
        nothing.
    on_prediction : callable, optional
        Called with each run's name after its predictions.

    Returns
    -------
    results : list of RunValidation
    predictions : ModelPredictions or None
        None without ``horizons``, or where the observer cannot act with an effect of
        ``[greybox.effects]`` (:func:`~hstid.stages.observe.observer_effects_problem`). What
        cannot be predicted is skipped, never refused (:attr:`ModelPredictions.skipped
        <hstid.stages.predict.ModelPredictions.skipped>`): the free run is always written.
    path : Path
        Where the artifact was written.
    """
    records = [p if isinstance(p, ParentRecord) else parent_record(p, out) for p in parents]
    key = validate_key(model, runs, config, horizons)
    out = keyed_path(out, "validate", key)
    results = validate_runs(model, runs)
    predictions, problem = None, observer_effects_problem(config)
    if horizons is not None and problem is None:
        if ingested is None:
            raise ValueError("predictions need the ingest-stage runs (ingested)")
        predictions = predict_complete_model(
            model, runs, ingested, config, horizons, train=model.train, on_run=on_prediction
        )
    write_validate_artifact(
        results,
        config,
        out,
        parents=records,
        command=command,
        greybox_skipped=model.skipped,
        predictions=predictions,
        prediction_skipped={"every run": problem} if horizons is not None and problem else None,
        key=key,
    )
    return results, predictions, out


def validate_key(
    model: CompleteModel,
    runs: Mapping[str, Run],
    config: Config,
    horizons: Sequence[tuple[str, float]] | None,
) -> str:
    """The producer key of a validation (:func:`~hstid.stages.common.keyed_path`): the model's
    training runs and estimation method, the scored runs, the horizons as written and the whole
    config, hashed (:func:`~hstid.stages.common.skip_key`). Not the inputs' content: a run
    re-ingested with new data is validated in place; a call with other runs, horizons, method or
    config writes beside."""
    return skip_key(
        stage="validate",
        train=list(model.train),
        method=model.method,
        runs=list(runs),
        horizons=None if horizons is None else [label for label, _ in horizons],
        config=canonical_hash(config.to_dict()),
    )


def write_validate_artifact(
    results: list[RunValidation],
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    greybox_skipped: bool = False,
    predictions: ModelPredictions | None = None,
    prediction_skipped: Mapping[str, str] | None = None,
    key: str | None = None,
) -> Path:
    """``validate.h5``: per run the simulated p, ωp, ωm beside the scores; ``greybox_skipped``
    records that the model was read from an up-to-date ``greybox.h5``. With ``predictions``,
    per run and horizon ``<run>/prediction/horizon_<h>/{p,omega_p,omega_m}`` (the model's),
    ``persistence`` and ``blackbox`` (p [Pa], NaN where its black box was skipped), and their
    scores, horizons and black boxes. ``prediction_skipped`` records by what was not predicted
    why (``predictions.skipped``, or ``prediction_skipped`` given without ``predictions``);
    ``key`` (:func:`validate_key`) is recorded as ``producer_key``."""
    datasets: dict[str, tuple[np.ndarray, str]] = {}
    for v in results:
        datasets[f"{v.run}/t"] = (v.t, "s")
        datasets[f"{v.run}/p"] = (v.simulated["p"], "Pa")
        datasets[f"{v.run}/omega_p"] = (v.simulated["n_p"], "rad/s")
        datasets[f"{v.run}/omega_m"] = (v.simulated["n_m"], "rad/s")
    attrs = {
        "scores": {v.run: v.to_dict() for v in results},
        "initial_state": INITIAL_STATE_POLICY,
        "greybox_skipped": bool(greybox_skipped),
    }
    if key is not None:
        attrs["producer_key"] = key
    if predictions is not None:
        datasets.update(_prediction_datasets(predictions))
        attrs.update(prediction_attrs(predictions))
    elif prediction_skipped:
        attrs["prediction_skipped"] = dict(prediction_skipped)
    write_artifact(
        out,
        stage="validate",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=list(parents),
        command=command,
        compress=True,
    )
    return out


def _prediction_datasets(predictions: ModelPredictions) -> dict[str, tuple[np.ndarray, str]]:
    out: dict[str, tuple[np.ndarray, str]] = {}
    for pr in predictions.runs:
        out.update(prediction_datasets(pr, f"{pr.run}/prediction"))
    return out


def prediction_datasets(pr: PredictRun, group: str) -> dict[str, tuple[np.ndarray, str]]:
    """One run's predictions as datasets under ``group``: per horizon
    ``horizon_<h>/{p,omega_p,omega_m}`` (the model's), ``persistence`` and ``blackbox`` (p [Pa],
    NaN where its black box was skipped)."""
    out: dict[str, tuple[np.ndarray, str]] = {}
    for i, label in enumerate(pr.labels):
        g = f"{group}/horizon_{label}"
        for s in ("p", "omega_p", "omega_m"):
            out[f"{g}/{s}"] = (pr.predictions[i, :, STATES.index(s)], STATE_UNITS[s])
        out[f"{g}/persistence"] = (pr.persistence[i], "Pa")
        out[f"{g}/blackbox"] = (pr.blackbox[i], "Pa")
    return out


def prediction_attrs(predictions: ModelPredictions) -> dict:
    """The attributes of ``predictions`` in an artifact: the horizons (s, as written, in
    samples), the scores by run and horizon, the black boxes, what was skipped and why, and
    what predicted."""
    labels = [label for label, _ in predictions.horizons]
    steps = predictions.runs[0].steps if predictions.runs else []
    return {
        "horizons_s": predictions.horizons_s,
        "horizon_labels": labels,
        "horizon_samples": steps,
        "prediction": predictions.scores(),
        "prediction_blackbox": {
            label: None if b is None else b.describe()
            for label, b in zip(labels, predictions.blackboxes)
        },
        "prediction_skipped": dict(predictions.skipped),
        "prediction_model": "the observer with the complete model's parameters and every sensor, "
        "run forward from its filtered state (as hstid predict)",
    }
