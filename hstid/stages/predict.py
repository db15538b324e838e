"""Prediction stage: per run ``observe.h5`` + ``torque.h5`` + ``ingest.h5`` -> ``predict.h5``
(schema ``hstid.predict/1``).

The observer stage (:func:`hstid.stages.observe.observe_files`: preparation, the grey-box
estimate of the training runs, the filter) runs first and writes ``W/<run>/observe.h5``; its
filtered states and the model it records (parameters, pump-map correction, effect vector,
torque means, noise) are what the complete model is run forward from
(:func:`hstid.complete.predict.observer_predictions`) over each horizon. The baselines of
:mod:`hstid.complete.predict` are scored beside it: persistence, and a direct k-step ARX
predictor of p estimated on the training runs' torque and ingest artifacts.

:func:`predict_complete_model` computes the same in memory for ``hstid validate``, with the
observer of the complete model it validates and every sensor, and writes no artifact.

The artifact holds, per horizon, the predicted states and the two baselines' p at every sample
(NaN where no prediction reaches), the measured p, ωp and ωm, and the scores
(:func:`hstid.complete.predict.score_horizon`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..complete.model import CompleteModel
from ..complete.observer import (
    SENSORS,
    STATE_UNITS,
    STATES,
    ObserverModel,
    ObserverReadings,
)
from ..complete.predict import (
    BlackBoxPredictor,
    fit_blackbox,
    horizon_steps,
    observer_predictions,
    persistence,
    run_blackbox_signals,
    score_horizon,
)
from ..complete.runs import observer_inputs, observer_readings
from ..config import Config
from ..data import Run
from ..errors import InputError
from ..io.artifacts import ParentRecord, read_header
from .common import read_run, run_artifact_path, speed_reading_rates
from .observe import model_of_record, observe_files, observe_run, observer_model, write_run_artifact
from .scheduler import SERIAL, Scheduler

#: The horizons ``hstid validate`` predicts over unless told (``--horizon``) [s].
DEFAULT_HORIZONS = "0.1,0.5,1.0"

__all__ = [
    "DEFAULT_HORIZONS",
    "PredictRun",
    "check_horizons",
    "horizon_samples",
    "run_readings",
    "fit_blackboxes",
    "horizon_blackboxes",
    "available_blackboxes",
    "signal_blackboxes",
    "predict_run",
    "ModelPredictions",
    "predict_complete_model",
    "predict_observed_runs",
    "write_predict_artifact",
    "predict_files",
]


@dataclass
class PredictRun:
    """The predictions of one run over every horizon, with their scores.

    ``predictions[i]`` (n, 5) are the model's states (:data:`~hstid.complete.observer.STATES`)
    predicted ``steps[i]`` samples ahead; ``persistence[i]``, ``blackbox[i]`` (n,) the
    baselines' p [Pa]; ``scores[label]`` the scores of horizon ``labels[i]``.
    """

    run: str
    t: np.ndarray = field(repr=False)
    labels: list[str]
    horizons_s: list[float]
    steps: list[int]
    predictions: np.ndarray = field(repr=False)
    persistence: np.ndarray = field(repr=False)
    blackbox: np.ndarray = field(repr=False)
    p_measured: np.ndarray = field(repr=False)
    omega_measured: np.ndarray = field(repr=False)
    scores: dict[str, dict[str, Any]]


def check_horizons(text: str) -> list[tuple[str, float]]:
    """``--horizon "0.1,0.5,1.0"`` -> ``[("0.1", 0.1), ("0.5", 0.5), ("1.0", 1.0)]``: each
    horizon as written and in seconds; refused: empty, not a number, not positive, twice."""
    parts = [s.strip() for s in text.split(",") if s.strip()]
    if not parts:
        raise InputError(f"--horizon: empty list: {text!r}")
    out: list[tuple[str, float]] = []
    for s in parts:
        try:
            h = float(s)
        except ValueError:
            raise InputError(f"--horizon: '{s}' is not a number of seconds") from None
        if not (np.isfinite(h) and h > 0):
            raise InputError(f"--horizon: '{s}' is not a positive number of seconds")
        same = [label for label, v in out if v == h]
        if same:
            raise InputError(f"--horizon: '{s}' is the horizon '{same[0]}' again")
        out.append((s, h))
    return out


def horizon_samples(horizons: Sequence[tuple[str, float]], dt: float) -> np.ndarray:
    """Each horizon of :func:`check_horizons` in samples of ``dt`` [s]; refused: one that is
    not a whole number of samples."""
    try:
        return horizon_steps([h for _, h in horizons], dt)
    except ValueError as exc:
        raise InputError(f"--horizon: {exc} (the runs' sample interval)") from None


def run_readings(run: Run, ingested: Run, config: Config) -> ObserverReadings:
    """The observer's readings of one run (:func:`~hstid.complete.runs.observer_readings`
    with the speed channels' reading rates of ``[filter.channels]``)."""
    return observer_readings(run, ingested, speed_reading_rates(config))


def fit_blackboxes(train_signals: Sequence[np.ndarray], steps: Sequence[int]) -> list:
    """One direct k-step ARX predictor per horizon, on the training runs' signals."""
    try:
        return [fit_blackbox(train_signals, int(k)) for k in steps]
    except ValueError as exc:
        raise InputError(f"--train: {exc}") from None


def horizon_blackboxes(
    runs: Mapping[str, Run],
    readings: Mapping[str, ObserverReadings],
    train: Sequence[str],
    horizons: Sequence[tuple[str, float]],
) -> list[BlackBoxPredictor]:
    """:func:`fit_blackboxes` on the training runs, each horizon in samples of the first
    training run's sample interval."""
    steps = horizon_samples(horizons, 1.0 / runs[train[0]].fs)
    return fit_blackboxes([run_blackbox_signals(runs[r], readings[r]) for r in train], steps)


def available_blackboxes(
    runs: Mapping[str, Run],
    readings: Mapping[str, ObserverReadings],
    train: Sequence[str],
    horizons: Sequence[tuple[str, float]],
) -> tuple[list[BlackBoxPredictor | None], dict[str, str]]:
    """:func:`horizon_blackboxes` where a horizon's black box cannot be estimated (training runs
    too short for it) is None instead of refused: the black boxes, and by what was skipped
    (``"blackbox at <h> s"``) why, in one line."""
    signals = [run_blackbox_signals(runs[r], readings[r]) for r in train]
    return signal_blackboxes(signals, horizons, 1.0 / runs[train[0]].fs)


def signal_blackboxes(
    signals: Sequence[np.ndarray], horizons: Sequence[tuple[str, float]], dt: float
) -> tuple[list[BlackBoxPredictor | None], dict[str, str]]:
    """What :func:`available_blackboxes` gives, from the training runs' black-box signals
    (:func:`~hstid.complete.predict.run_blackbox_signals`) and their sample interval ``dt``
    [s] (each horizon in its samples): a saved model's record of them."""
    steps = horizon_samples(horizons, dt)
    out: list[BlackBoxPredictor | None] = []
    skipped: dict[str, str] = {}
    for (label, _), k in zip(horizons, steps):
        try:
            out.append(fit_blackbox(signals, int(k)))
        except ValueError as exc:
            out.append(None)
            skipped[f"blackbox at {label} s"] = str(exc)
    return out, skipped


def predict_run(
    model: ObserverModel,
    x_filt: np.ndarray,
    run: Run,
    readings: ObserverReadings,
    horizons: Sequence[tuple[str, float]],
    blackboxes: Sequence[BlackBoxPredictor | None],
) -> PredictRun:
    """The model's predictions from the filtered states ``x_filt`` (n, 5) of one run over each
    horizon, the two baselines on the same run, and the scores; a horizon whose black box is
    None is scored without it (its p NaN, its scores None)."""
    steps = horizon_samples(horizons, model.dt)
    pred = observer_predictions(model, observer_inputs(run), x_filt, steps)
    p = readings.y[:, 0]
    signals = run_blackbox_signals(run, readings)
    omega = np.column_stack([run.signals["omega_p"], run.signals["omega_m"]]).astype(float)
    pers = np.array([persistence(p, int(k)) for k in steps])
    bb = np.array(
        [np.full(p.shape, np.nan) if b is None else b.predict(signals) for b in blackboxes]
    )
    scores = {
        label: score_horizon(
            p, pred[i, :, 2], pers[i], None if b is None else bb[i], omega, pred[i, :, :2]
        )
        for i, ((label, _), b) in enumerate(zip(horizons, blackboxes))
    }
    return PredictRun(
        run.name,
        run.t,
        [label for label, _ in horizons],
        [h for _, h in horizons],
        [int(k) for k in steps],
        pred,
        pers,
        bb,
        p,
        omega,
        scores,
    )


def write_predict_artifact(
    pr: PredictRun,
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    train: Sequence[str],
    measure: Sequence[str],
    blackboxes: Sequence[BlackBoxPredictor],
) -> Path:
    """``predict.h5`` of one run: per horizon ``horizon_<h>/<state>`` (the model's predicted
    states), ``horizon_<h>/persistence`` and ``horizon_<h>/blackbox`` (p [Pa]); the measured
    p, ωp, ωm; the scores and the baselines' structure."""
    datasets: dict[str, tuple[np.ndarray, str]] = {"t": (pr.t, "s")}
    for i, label in enumerate(pr.labels):
        g = f"horizon_{label}"
        for j, s in enumerate(STATES):
            datasets[f"{g}/{s}"] = (pr.predictions[i, :, j], STATE_UNITS[s])
        datasets[f"{g}/persistence"] = (pr.persistence[i], "Pa")
        datasets[f"{g}/blackbox"] = (pr.blackbox[i], "Pa")
    datasets["measured/p"] = (pr.p_measured, "Pa")
    datasets["measured/omega_p"] = (pr.omega_measured[:, 0], "rad/s")
    datasets["measured/omega_m"] = (pr.omega_measured[:, 1], "rad/s")
    attrs = {
        "horizons_s": pr.horizons_s,
        "horizon_labels": pr.labels,
        "horizon_samples": pr.steps,
        "scores": pr.scores,
        "blackbox": {label: b.describe() for label, b in zip(pr.labels, blackboxes)},
        "persistence": "p(t) = p(t - k)",
        "model": "the observer's model of the parent observe.h5, from its filtered state",
    }
    return write_run_artifact(
        out,
        "predict",
        datasets,
        attrs,
        run=pr.run,
        train=train,
        measure=measure,
        config=config,
        parents=parents,
        command=command,
    )


def predict_files(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config,
    *,
    horizons: Sequence[tuple[str, float]],
    train: Sequence[str] | None = None,
    nominal: bool = False,
    measure: Sequence[str] = SENSORS,
    force: bool = False,
    command: str | None = None,
    on_prepared=None,
    on_greybox=None,
    on_observed=None,
    on_run=None,
    method: str = "simulation",
    scheduler: Scheduler = SERIAL,
) -> tuple[list[PredictRun], list[Path], Path | None, list[BlackBoxPredictor]]:
    """The stage: the observer stage on ``files`` (``W/<run>/observe.h5``), the black boxes on
    the training runs, then per run the predictions over ``horizons`` and ``W/<run>/predict.h5``.

    Parameters
    ----------
    files, workdir, config, train, nominal, measure, force, command, method, scheduler
        As :func:`~hstid.stages.observe.observe_files`.
    horizons : sequence of (str, float)
        Each horizon as written and in seconds (:func:`check_horizons`).
    on_prepared, on_greybox, on_observed : callable, optional
        The observer stage's progress callbacks (``on_observed`` is its ``on_run``).
    on_run : callable, optional
        Called with each run's name after its predictions.

    Returns
    -------
    results : list of PredictRun
    paths : list of Path
        The ``predict.h5`` written, in the order of ``results``.
    greybox_path : Path or None
        The ``greybox.h5`` whose parameters the observer used (None with ``nominal``).
    blackboxes : list of BlackBoxPredictor
        One per horizon.
    """
    workdir = Path(workdir)
    observed, observe_paths, gb = observe_files(
        files,
        workdir,
        config,
        train=train,
        nominal=nominal,
        measure=measure,
        force=force,
        command=command,
        on_prepared=on_prepared,
        on_greybox=on_greybox,
        on_run=on_observed,
        method=method,
        scheduler=scheduler,
    )
    train = list(train or config.greybox.train)
    art = {
        ob.run: {s: run_artifact_path(workdir, ob.run, s) for s in ("torque", "ingest")}
        for ob in observed
    }
    data = {r: (read_run(paths["torque"]), read_run(paths["ingest"])) for r, paths in art.items()}
    readings = {r: run_readings(run, ing, config) for r, (run, ing) in data.items()}
    blackboxes = horizon_blackboxes({r: d[0] for r, d in data.items()}, readings, train, horizons)
    train_parents = [art[r][s] for r in train for s in ("torque", "ingest")]
    results, paths = [], []
    for ob, obs_path in zip(observed, observe_paths):
        run = data[ob.run][0]
        model = model_of_record(read_header(obs_path, "observe").attrs["model"])
        pr = predict_run(
            model, ob.result.filtered.x_filt, run, readings[ob.run], horizons, blackboxes
        )
        own = [obs_path, art[ob.run]["torque"], art[ob.run]["ingest"]]
        out = write_predict_artifact(
            pr,
            config,
            run_artifact_path(workdir, ob.run, "predict"),
            parents=own + [p for p in train_parents if p not in own],
            command=command,
            train=train,
            measure=ob.result.measure,
            blackboxes=blackboxes,
        )
        results.append(pr)
        paths.append(out)
        if on_run:
            on_run(ob.run)
    return results, paths, gb, blackboxes


@dataclass
class ModelPredictions:
    """The k-step predictions of one complete model's observer on every run: the horizons
    (as written, in seconds), each predicted run's :class:`PredictRun`, the black boxes (one
    per horizon, None where skipped) scored beside them, and by what was skipped (a horizon's
    black box, a run) why, in one line."""

    horizons: list[tuple[str, float]]
    runs: list[PredictRun]
    blackboxes: list[BlackBoxPredictor | None] = field(repr=False)
    skipped: dict[str, str] = field(default_factory=dict)

    @property
    def horizons_s(self) -> list[float]:
        """The horizons [s]."""
        return [h for _, h in self.horizons]

    def scores(self) -> dict[str, dict[str, dict[str, Any]]]:
        """``{run: {<h>: scores}}``, as ``hstid predict``'s JSON holds them under ``runs``."""
        return {pr.run: pr.scores for pr in self.runs}


def predict_complete_model(
    complete: CompleteModel,
    runs: Mapping[str, Run],
    ingested: Mapping[str, Run],
    config: Config,
    horizons: Sequence[tuple[str, float]],
    *,
    train: Sequence[str],
    on_run=None,
) -> ModelPredictions:
    """What :func:`predict_files` computes with every sensor, in memory and with ``complete``'s
    parameters: the observer (:func:`~hstid.stages.observe.observer_model` of ``complete``) on
    every run, its model run forward from the filtered state over each horizon, beside the black
    boxes estimated on ``train``. No artifact is written, and nothing is refused: a horizon's
    black box the training runs are too short for (:func:`available_blackboxes`), or a run that
    cannot be predicted (a sample interval its horizons are not whole numbers of), is left out
    with its reason in :attr:`ModelPredictions.skipped`.

    Parameters
    ----------
    complete : CompleteModel
        The grey-box estimate the observer's parameters come from.
    runs, ingested : mapping of str -> Run
        Torque-stage and ingest-stage runs by name; ``train`` among them.
    config : Config
    horizons : sequence of (str, float)
        Each horizon as written and in seconds (:func:`check_horizons`).
    train : sequence of str
        The training runs: the torques' means and the black boxes.
    on_run : callable, optional
        Called with each run's name after its predictions.
    """
    readings = {r: run_readings(run, ingested[r], config) for r, run in runs.items()}
    blackboxes, skipped = available_blackboxes(runs, readings, train, horizons)
    return predict_observed_runs(
        complete,
        runs,
        ingested,
        config,
        horizons,
        blackboxes,
        skipped=skipped,
        readings=readings,
        train_runs=[runs[r] for r in train],
        on_run=on_run,
    )


def predict_observed_runs(
    complete: CompleteModel,
    runs: Mapping[str, Run],
    ingested: Mapping[str, Run],
    config: Config,
    horizons: Sequence[tuple[str, float]],
    blackboxes: Sequence[BlackBoxPredictor | None],
    *,
    skipped: Mapping[str, str] | None = None,
    readings: Mapping[str, ObserverReadings] | None = None,
    train_runs: Sequence[Run] = (),
    means: tuple[float, float] | None = None,
    on_run=None,
) -> ModelPredictions:
    """:func:`predict_complete_model` with the black boxes given (one per horizon, None where
    skipped, as ``skipped`` says why): each run observed and predicted, its observer's torque
    means those of ``train_runs`` or ``means`` (TL, Td [N·m], a saved model's record; see
    :func:`~hstid.stages.observe.observer_model`). ``readings`` by run, if already read."""
    skipped = dict(skipped or {})
    out = []
    for name, run in runs.items():
        model = observer_model(config, 1.0 / run.fs, train_runs, complete, means=means)
        problems = _unpredictable(run, horizons)
        skipped.update(problems)
        if name not in problems:
            ob = observe_run(model, run, ingested[name], config)
            x_filt = ob.result.filtered.x_filt
            own = readings[name] if readings else run_readings(run, ingested[name], config)
            out.append(predict_run(model, x_filt, run, own, horizons, blackboxes))
        if on_run:
            on_run(name)
    return ModelPredictions(list(horizons), out, list(blackboxes), skipped)


def _unpredictable(run: Run, horizons: Sequence[tuple[str, float]]) -> dict[str, str]:
    """By what of ``run`` cannot be predicted (``"<run>"``, or ``"<run> at <h> s"`` for a horizon
    not shorter than the run) why; the run itself where no horizon can be."""
    try:
        steps = horizon_samples(horizons, 1.0 / run.fs)
    except InputError as exc:
        return {run.name: str(exc)}
    n = run.n_samples
    out = {
        f"{run.name} at {label} s": f"the run ({n} samples) is not longer than the horizon ({k} samples)"
        for (label, _), k in zip(horizons, steps)
        if k >= n
    }
    if len(out) == len(horizons):
        return {run.name: f"the run ({n} samples) is not longer than any horizon"}
    return out
