"""Apply stage: a saved model scored on new runs without retraining ->
``W/<run>/apply-<model-id>.h5`` (schema ``hstid.apply/1``).

A model artifact is a fit (``fit.h5`` or ``fit-<families>.h5`` of ``hstid fit``: black-box Td
and TL models, thesis §6.3–6.4) or a complete model (``greybox.h5`` of ``hstid greybox`` and
``hstid validate``, §6.5). :func:`read_model` reads one back, its models rebuilt from the
stored arrays; :func:`apply_to_run` scores it on a torque-stage run exactly as the command
that made it scores its own runs (a fit: :func:`~hstid.stages.fit.score_model`, the scores of
``hstid fit``; a complete model: :func:`~hstid.complete.model.validate_runs`, the free-run
scores of ``hstid validate``, and with horizons its k-step prediction scores,
:func:`predict_saved_model`). :func:`apply_model` writes one artifact per run, named by the
model's id (:func:`apply_artifact_name`), so that the results of different models sit side by
side and never replace a model's own artifacts.

The k-step predictions need what ``hstid validate`` takes from the training runs: the torque
means the observer reverts to and the black-box baseline's training signals. ``greybox.h5``
stores them (:class:`~hstid.stages.greybox.PredictionBasis`); a model file without them is
applied without predictions, the reason said (:func:`prediction_problem`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..complete.model import INITIAL_STATE_POLICY, CompleteModel, validate_runs
from ..complete.observer import UNSUPPORTED_EFFECTS
from ..config import Config, canonical_hash
from ..data import Run
from ..errors import HstidError, InputError
from ..io.artifacts import file_sha256, parent_record, read_artifact, read_header, write_artifact
from ..validation.metrics import CompareResult
from .common import keyed_path, skip_key
from .fit import SCORE_POLICY, FitReport, ModelScore, read_fit_report, score_model
from .greybox import PredictionBasis, read_complete_model, read_prediction_basis
from .observe import observer_effects_problem
from .predict import ModelPredictions, horizon_samples, predict_observed_runs, signal_blackboxes
from .validate import prediction_attrs, prediction_datasets

__all__ = [
    "MODEL_STAGES",
    "SIGNAL_SECTIONS",
    "TORQUE_SECTIONS",
    "SavedModel",
    "AppliedRun",
    "read_model",
    "model_config_notes",
    "prediction_problem",
    "check_model_horizons",
    "predict_saved_model",
    "apply_key",
    "apply_artifact_name",
    "apply_to_run",
    "apply_model",
]

#: The artifact stages that hold a model, and the model's kind.
MODEL_STAGES = ("fit", "greybox")

#: What ``apply`` takes, in words (the error messages).
ACCEPTED = (
    "apply takes a model artifact: fit.h5 or fit-<families>.h5 (hstid fit), "
    "or greybox.h5 (hstid greybox, validate)"
)

#: Config sections the ingest and filter stages read: a model applied with other values here
#: would see other signals than it was trained on.
SIGNAL_SECTIONS = ("ingest", "gearbox", "campaign", "sensors", "filter")

#: Config sections the torque stage reads: the probable torques Td, TL (eqs 6.3, 6.5), targets
#: of the fit models and the TL input of the complete model.
TORQUE_SECTIONS = ("pump", "motor", "torque", "efficiency", "inertia", "friction")

#: Config sections the observer of a complete model's k-step predictions reads (its noises
#: and substeps): the predictions are made with the config in use's.
OBSERVER_SECTIONS = ("observer",)

#: Length of a model's id: the first hex digits of its artifact's SHA-256.
ID_LENGTH = 12


@dataclass
class SavedModel:
    """A model read back from its artifact.

    Attributes
    ----------
    path : Path
    sha256 : str
        SHA-256 of the artifact's bytes (as a parent records it); the id is its head.
    kind : {"fit", "greybox"}
    schema : str
        e.g. ``"hstid.fit/1"``.
    trained_on : list of str
    config : dict
        The config the model was made with (empty if the artifact records none).
    fit : FitReport or None
        For a fit: its models (``fitted[target][family]``, in SI) and inputs.
    complete : CompleteModel or None
        For a complete model.
    basis : PredictionBasis or None
        For a complete model whose file stores it: what its k-step predictions need of the
        training runs.
    """

    path: Path
    sha256: str
    kind: str
    schema: str
    trained_on: list[str]
    config: dict[str, Any] = field(default_factory=dict, repr=False)
    fit: FitReport | None = field(default=None, repr=False)
    complete: CompleteModel | None = field(default=None, repr=False)
    basis: PredictionBasis | None = field(default=None, repr=False)

    @property
    def id(self) -> str:
        """A short stable id: the first :data:`ID_LENGTH` hex digits of the artifact's SHA-256."""
        return self.sha256[:ID_LENGTH]

    def record(self) -> dict[str, Any]:
        """The model as the JSON and the apply artifact name it."""
        d: dict[str, Any] = {
            "path": str(self.path),
            "id": self.id,
            "sha256": self.sha256,
            "kind": self.kind,
            "stage": self.kind,
            "schema": self.schema,
            "trained_on": list(self.trained_on),
        }
        if self.fit is not None:
            d["families"] = list(next(iter(self.fit.fitted.values()), {}))
            d["score_policy"] = SCORE_POLICY
        if self.complete is not None:
            d["td_model"] = self.complete.td_family
            d["method"] = self.complete.method
            d["initial_state"] = INITIAL_STATE_POLICY
        return d


@dataclass
class AppliedRun:
    """A saved model scored on one run.

    ``scores`` are the JSON's: for a fit ``{target: {family: {fit_percent, rmse, mode,
    initial, samples, stable}}}`` as ``hstid fit``'s ``scores[run]``; for a complete model
    ``{p, n_p, n_m, rmse, T_d_model_fit_percent, stable, initial_state}`` as ``hstid
    validate``'s per run, with horizons also its ``prediction`` (``{<h>: scores}``, None
    where the run was not predicted). ``compared[target][family]`` (a fit) holds each model's
    score and free run; ``validation`` (a complete model) the simulated and measured signals;
    ``predictions`` (a complete model, with horizons) the run's k-step predictions and by what
    was skipped why.
    """

    run: str
    t: np.ndarray = field(repr=False)
    scores: dict[str, Any]
    compared: dict[str, dict[str, tuple[ModelScore, CompareResult]]] = field(
        default_factory=dict, repr=False
    )
    validation: Any = field(default=None, repr=False)
    predictions: ModelPredictions | None = field(default=None, repr=False)
    path: Path | None = None

    def datasets(self) -> dict[str, tuple[np.ndarray, str]]:
        """The arrays of the apply artifact: ``t`` [s] and the simulated signals (a fit:
        ``<target>/<family>`` [N·m]; a complete model: ``p`` [Pa], ``omega_p``, ``omega_m``
        [rad/s], and the k-step predictions under ``prediction/``, as ``validate.h5`` holds
        them per run)."""
        out: dict[str, tuple[np.ndarray, str]] = {"t": (np.asarray(self.t), "s")}
        for target, fams in self.compared.items():
            for family, (_, c) in fams.items():
                out[f"{target}/{family}"] = (np.asarray(c.y_hat), "N*m")
        if self.validation is not None:
            sim = self.validation.simulated
            out["p"] = (sim["p"], "Pa")
            out["omega_p"] = (sim["n_p"], "rad/s")
            out["omega_m"] = (sim["n_m"], "rad/s")
        for pr in self.predictions.runs if self.predictions is not None else []:
            out.update(prediction_datasets(pr, "prediction"))
        return out

    def attrs(self, model: SavedModel) -> dict[str, Any]:
        """The attributes of the apply artifact: the run, the model, the scores and, with
        predictions, their horizons, black boxes and skips (as ``validate.h5``'s)."""
        out: dict[str, Any] = {"run": self.run, "model": model.record(), "scores": self.scores}
        if self.predictions is None:
            return out
        if self.predictions.runs or not _every_run(self.predictions):
            out.update(prediction_attrs(self.predictions))
        else:
            out["prediction_skipped"] = dict(self.predictions.skipped)
        return out


def read_model(path: str | Path) -> SavedModel:
    """The model stored at ``path`` (a fit or greybox artifact), its content digest checked.

    Raises
    ------
    InputError
        ``path`` is missing, not an hstid artifact, or an artifact of another stage (the
        message names the stages accepted).
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: model not found; {ACCEPTED}")
    try:
        head = read_header(path)
    except HstidError as exc:
        reason = str(exc).removeprefix(f"{path}: ")
        raise InputError(f"{path}: not a model artifact ({reason}); {ACCEPTED}") from None
    if head.stage not in MODEL_STAGES:
        raise InputError(f"{path}: is a '{head.stage}' artifact, not a model; {ACCEPTED}")
    art = read_artifact(path, head.stage)
    model = SavedModel(
        path=path,
        sha256=file_sha256(path),
        kind=head.stage,
        schema=art.schema,
        trained_on=list(art.attrs.get("train", [])),
        config=json.loads(art.config_json) if art.config_json else {},
    )
    if head.stage == "fit":
        model.fit = read_fit_report(art)
    else:
        model.complete = read_complete_model(art)
        model.basis = read_prediction_basis(art)
    return model


def model_config_notes(model: SavedModel, config: Config) -> list[str]:
    """Warnings on the config in use against the model's: the torque sections that differ
    (:data:`TORQUE_SECTIONS`: the probable torques are back-calculated otherwise than in
    training). Sections the model carries itself (``[fit]``, ``[greybox]`` …) are not named:
    the model does not read them.

    Raises
    ------
    InputError
        A section of :data:`SIGNAL_SECTIONS` differs: the model would see other signals.
    """
    if not model.config:
        return [f"{model.path} records no config: the signals cannot be checked against it"]
    current = config.to_dict()
    differ = [
        s for s in dict.fromkeys([*current, *model.config]) if current.get(s) != model.config.get(s)
    ]
    signals = [s for s in differ if s in SIGNAL_SECTIONS]
    if signals:
        raise InputError(
            f"{model.path}: the model was made with other {_sections(signals)} than the config in "
            f"use ({config.source}), so it would see other signals; give its config with --config"
        )
    notes = []
    torque = [s for s in differ if s in TORQUE_SECTIONS]
    if torque:
        notes.append(
            f"the config in use differs from the model's in {_sections(torque)}: the probable "
            "torques Td, TL are back-calculated with the config in use, not as in training"
        )
    observer = [s for s in differ if s in OBSERVER_SECTIONS]
    if observer and model.complete is not None:
        notes.append(
            f"the config in use differs from the model's in {_sections(observer)}: the k-step "
            "predictions' observer runs with the config in use's settings"
        )
    return notes


def _sections(names: list[str]) -> str:
    return ", ".join(f"[{s}]" for s in names)


#: Key of a skip that concerns every run (as ``validate.h5`` records it).
EVERY_RUN = "every run"


def prediction_problem(model: SavedModel, config: Config) -> str | None:
    """Why a complete model's k-step predictions cannot be made on any run, in one line: its
    file stores no :class:`~hstid.stages.greybox.PredictionBasis`, or the observer cannot act
    with one of its effects or of ``config``'s ``[greybox.effects]``
    (:data:`~hstid.complete.observer.UNSUPPORTED_EFFECTS`); None if they can."""
    if model.basis is None:
        return (
            f"{model.path} stores no prediction basis (the training runs' torque means and "
            "black-box signals): written by an older hstid or without the runs' ingest "
            "artifacts; `hstid greybox --force` on the training runs stores it"
        )
    for name in model.complete.effects:
        if name in UNSUPPORTED_EFFECTS:
            return f"{model.path}: effect {name}: the observer cannot act with it: {UNSUPPORTED_EFFECTS[name]}"
    return observer_effects_problem(config)


def check_model_horizons(model: SavedModel, horizons: Sequence[tuple[str, float]]) -> None:
    """Refuse horizons that are not whole numbers of the training runs' sample interval (as
    ``hstid validate`` does before its estimate); nothing to check for a model without
    predictions."""
    if model.basis is not None:
        horizon_samples(horizons, model.basis.dt)


def predict_saved_model(
    model: SavedModel,
    runs: Mapping[str, Run],
    ingested: Mapping[str, Run],
    config: Config,
    horizons: Sequence[tuple[str, float]],
    blackboxes: tuple[list, dict[str, str]] | None = None,
) -> ModelPredictions:
    """The k-step predictions of a complete model on ``runs`` (torque-stage) with ``ingested``
    (their ingest-stage runs) over ``horizons``, as ``hstid validate`` makes them
    (:func:`~hstid.stages.predict.predict_complete_model`), from the model's stored
    :class:`~hstid.stages.greybox.PredictionBasis`: the observer's torque means, the black
    boxes estimated on the training runs' signals (``blackboxes``: those of
    :func:`~hstid.stages.predict.signal_blackboxes` if already estimated). Where
    :func:`prediction_problem` says why nothing can be predicted, no run is, the reason under
    :data:`EVERY_RUN`."""
    problem = prediction_problem(model, config)
    if problem is not None:
        return ModelPredictions(list(horizons), [], [], {EVERY_RUN: problem})
    basis = model.basis
    boxes, skipped = blackboxes or signal_blackboxes(basis.blackbox_signals, horizons, basis.dt)
    return predict_observed_runs(
        model.complete,
        runs,
        ingested,
        config,
        horizons,
        boxes,
        skipped=skipped,
        means=(basis.tl_mean, basis.td_mean),
    )


def _every_run(predictions: ModelPredictions) -> bool:
    return EVERY_RUN in predictions.skipped


def apply_key(
    model: SavedModel, config: Config, horizons: Sequence[tuple[str, float]] | None
) -> str:
    """The producer key of one run's apply artifact (:func:`~hstid.stages.common.keyed_path`):
    the model's id, the horizons as written and the whole config, hashed. A call with other
    horizons or another config writes ``apply-<model-id>-<key>.h5`` beside the first."""
    return skip_key(
        stage="apply",
        model=model.id,
        horizons=None if horizons is None else [label for label, _ in horizons],
        config=canonical_hash(config.to_dict()),
    )


def apply_artifact_name(model: SavedModel) -> str:
    """``apply-<model id>.h5``: one file per model and run, beside the run's other artifacts."""
    return f"apply-{model.id}.h5"


def apply_to_run(
    model: SavedModel, name: str, run: Run, predictions: ModelPredictions | None = None
) -> AppliedRun:
    """Score ``model`` on the torque-stage run ``run`` (named ``name``) as the command that
    made the model scores its own runs; a complete model's ``predictions`` of the run
    (:func:`predict_saved_model`) give its ``prediction`` scores (None where it was not
    predicted)."""
    if model.fit is not None:
        applied = AppliedRun(name, run.t, {})
        for target, fams in model.fit.fitted.items():
            inputs = model.fit.inputs[target]
            for family, m in fams.items():
                score, c = score_model(m, run, inputs, name, target, family)
                applied.compared.setdefault(target, {})[family] = (score, c)
                applied.scores.setdefault(target, {})[family] = score.record()
        return applied
    (v,) = validate_runs(model.complete, {name: run})
    applied = AppliedRun(name, run.t, v.to_dict(), validation=v, predictions=predictions)
    if predictions is not None:
        applied.scores["prediction"] = predictions.scores().get(name)
    return applied


def apply_model(
    model: SavedModel,
    runs: Mapping[str, Run],
    config: Config,
    workdir: str | Path,
    *,
    parents: Mapping[str, Path],
    command: str | None = None,
    on_run: Callable[[str], None] | None = None,
    horizons: Sequence[tuple[str, float]] | None = None,
    ingested: Mapping[str, tuple[Run, Path]] | None = None,
) -> list[AppliedRun]:
    """Score ``model`` on every run and write ``W/<run>/`` + :func:`apply_artifact_name` for each;
    a complete model with ``horizons`` also k-step predicts each run (:func:`predict_saved_model`).

    Parameters
    ----------
    model : SavedModel
    runs : mapping of str -> Run
        Torque-stage runs by name.
    config : Config
        The config the runs were prepared with (recorded in the artifacts).
    workdir : path
    parents : mapping of str -> Path
        Each run's torque artifact; recorded as a parent beside the model's artifact.
    command : str, optional
        Recorded in the artifacts.
    on_run : callable (run name), optional
        Called after each run is written (a progress bar).
    horizons : sequence of (str, float), optional
        Prediction horizons (:func:`~hstid.stages.predict.check_horizons`) of a complete model;
        None predicts nothing (ignored for a fit).
    ingested : mapping of str -> (Run, Path), optional
        Each run's ingest-stage run and artifact (the observer's speed readings), needed with
        ``horizons``; the artifact is recorded as a parent of a predicted run.
    """
    predicts = horizons is not None and model.complete is not None
    if predicts and ingested is None:
        raise ValueError("predictions need the ingest-stage runs (ingested)")
    problem = prediction_problem(model, config) if predicts else None
    boxes = (
        signal_blackboxes(model.basis.blackbox_signals, horizons, model.basis.dt)
        if predicts and problem is None
        else None
    )
    out = []
    for name, run in runs.items():
        predictions = (
            predict_saved_model(
                model, {name: run}, {name: ingested[name][0]}, config, horizons, boxes
            )
            if predicts
            else None
        )
        applied = apply_to_run(model, name, run, predictions)
        key = apply_key(model, config, horizons if predicts else None)
        path = keyed_path(Path(workdir) / name / apply_artifact_name(model), "apply", key)
        model_parent = parent_record(model.path, path, sha256=model.sha256, schema=model.schema)
        own = [ingested[name][1]] if predictions is not None and predictions.runs else []
        write_artifact(
            path,
            stage="apply",
            datasets=applied.datasets(),
            attrs={**applied.attrs(model), "producer_key": key},
            config=config,
            parents=[model_parent, parents[name], *own],
            command=command,
            compress=True,
        )
        applied.path = path
        out.append(applied)
        if on_run:
            on_run(name)
    return out
