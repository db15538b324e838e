"""Apply stage: a saved model scored on new runs without retraining ->
``W/<run>/apply-<model-id>.h5`` (schema ``hstid.apply/1``).

A model artifact is a fit (``fit.h5`` or ``fit-<families>.h5`` of ``hstid fit``: black-box Td
and TL models, thesis §6.3–6.4) or a complete model (``greybox.h5`` of ``hstid greybox`` and
``hstid validate``, §6.5). :func:`read_model` reads one back, its models rebuilt from the
stored arrays; :func:`apply_to_run` scores it on a torque-stage run exactly as the command
that made it scores its own runs (a fit: :func:`~hstid.stages.fit.score_model`, the scores of
``hstid fit``; a complete model: :func:`~hstid.complete.model.validate_runs`, the free-run
scores of ``hstid validate``). :func:`apply_model` writes one artifact per run, named by the
model's id (:func:`apply_artifact_name`), so that the results of different models sit side by
side and never replace a model's own artifacts.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..complete.model import INITIAL_STATE_POLICY, CompleteModel, validate_runs
from ..config import Config
from ..data import Run
from ..errors import HstidError, InputError
from ..io.artifacts import file_sha256, parent_record, read_artifact, read_header, write_artifact
from ..validation.metrics import CompareResult
from .fit import SCORE_POLICY, FitReport, ModelScore, read_fit_report, score_model
from .greybox import read_complete_model

__all__ = [
    "MODEL_STAGES",
    "SIGNAL_SECTIONS",
    "TORQUE_SECTIONS",
    "SavedModel",
    "AppliedRun",
    "read_model",
    "model_config_notes",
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
    """

    path: Path
    sha256: str
    kind: str
    schema: str
    trained_on: list[str]
    config: dict[str, Any] = field(default_factory=dict, repr=False)
    fit: FitReport | None = field(default=None, repr=False)
    complete: CompleteModel | None = field(default=None, repr=False)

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
    validate``'s per run. ``compared[target][family]`` (a fit) holds each model's
    score and free run; ``validation`` (a complete model) the simulated and measured signals.
    """

    run: str
    t: np.ndarray = field(repr=False)
    scores: dict[str, Any]
    compared: dict[str, dict[str, tuple[ModelScore, CompareResult]]] = field(
        default_factory=dict, repr=False
    )
    validation: Any = field(default=None, repr=False)
    path: Path | None = None

    def datasets(self) -> dict[str, tuple[np.ndarray, str]]:
        """The arrays of the apply artifact: ``t`` [s] and the simulated signals (a fit:
        ``<target>/<family>`` [N·m]; a complete model: ``p`` [Pa], ``omega_p``, ``omega_m``
        [rad/s])."""
        out: dict[str, tuple[np.ndarray, str]] = {"t": (np.asarray(self.t), "s")}
        for target, fams in self.compared.items():
            for family, (_, c) in fams.items():
                out[f"{target}/{family}"] = (np.asarray(c.y_hat), "N*m")
        if self.validation is not None:
            sim = self.validation.simulated
            out["p"] = (sim["p"], "Pa")
            out["omega_p"] = (sim["n_p"], "rad/s")
            out["omega_m"] = (sim["n_m"], "rad/s")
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
    torque = [s for s in differ if s in TORQUE_SECTIONS]
    if not torque:
        return []
    return [
        f"the config in use differs from the model's in {_sections(torque)}: the probable "
        "torques Td, TL are back-calculated with the config in use, not as in training"
    ]


def _sections(names: list[str]) -> str:
    return ", ".join(f"[{s}]" for s in names)


def apply_artifact_name(model: SavedModel) -> str:
    """``apply-<model id>.h5``: one file per model and run, beside the run's other artifacts."""
    return f"apply-{model.id}.h5"


def apply_to_run(model: SavedModel, name: str, run: Run) -> AppliedRun:
    """Score ``model`` on the torque-stage run ``run`` (named ``name``) as the command that
    made the model scores its own runs."""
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
    return AppliedRun(name, run.t, v.to_dict(), validation=v)


def apply_model(
    model: SavedModel,
    runs: Mapping[str, Run],
    config: Config,
    workdir: str | Path,
    *,
    parents: Mapping[str, Path],
    command: str | None = None,
    on_run: Callable[[str], None] | None = None,
) -> list[AppliedRun]:
    """Score ``model`` on every run and write ``W/<run>/`` + :func:`apply_artifact_name` for each.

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
    """
    out = []
    for name, run in runs.items():
        applied = apply_to_run(model, name, run)
        path = Path(workdir) / name / apply_artifact_name(model)
        model_parent = parent_record(model.path, path, sha256=model.sha256, schema=model.schema)
        write_artifact(
            path,
            stage="apply",
            datasets=applied.datasets(),
            attrs={"run": name, "model": model.record(), "scores": applied.scores},
            config=config,
            parents=[model_parent, parents[name]],
            command=command,
            compress=True,
        )
        applied.path = path
        out.append(applied)
        if on_run:
            on_run(name)
    return out
