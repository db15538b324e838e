"""Observer stage: per run ``torque.h5`` + ``ingest.h5`` -> ``observe.h5`` (schema ``hstid.observe/1``).

The ground-torque observer (:mod:`hstid.complete.observer`) on one run: its inputs (Dp_cmd,
Dm, p_return) from the torque stage's 100 Hz run, the pressure reading every sample from the
same run, the speed readings at the samples where a new 10 Hz reading arrived, found in the
ingest artifact's raw held values (§5.2.3). The parameters are the grey-box estimate of the
training run(s) (``greybox.h5``, :func:`hstid.stages.greybox.build_complete_model`) or the
config's nominal values; the torques' means are eqs 6.3 and 6.5 (§6.4) with those parameters,
averaged over the training runs (inertia terms left out), so that no pressure of an observed
run reaches its prior.

The artifact holds the filtered and smoothed states with their standard deviations, the
one-step predicted pressure with its standard deviation, the innovations, the observability
summary, and the scores (:func:`score_run`): the pressure against the measured pressure (the
one-step prediction when p is measured, the filtered estimate when it is not), TL against the
true TL of a ``truth.h5`` beside the run files when there is one, else against the probable TL
(eq 6.5).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..complete.observer import (
    SENSORS,
    STATE_UNITS,
    STATES,
    UNSUPPORTED_EFFECTS,
    Observability,
    ObserverModel,
    ObserverNoise,
    ObserverResult,
    observability,
    run_observer,
)
from ..complete.runs import observer_inputs, observer_readings, torque_means
from ..config import Config
from ..complete.model import observer_noise_from_config
from ..configure import hst_params_from_config
from ..data import Run
from ..errors import InputError
from ..io.artifacts import ParentRecord, read_artifact, read_header, write_artifact
from ..physics.effects import EFFECT_PARAM_NAMES, effect_vector
from ..physics.params import SCALAR_NAMES, HstParams
from ..units import PA_PER_BAR
from ..validation.metrics import fit_percent
from .common import read_run, run_artifact_path, speed_reading_rates
from .fit import fit_run_name
from .greybox import build_complete_model
from .pipeline import chain_runs, prepare_runs_on
from .scheduler import SERIAL, Scheduler

__all__ = [
    "ObserveRun",
    "observe_files",
    "truth_beside",
    "observer_model",
    "observe_run",
    "score_run",
    "truth_tl",
    "write_observe_artifact",
    "write_run_artifact",
    "model_record",
    "model_of_record",
    "check_observer_effects",
    "observer_effects_problem",
    "P_MODES",
]

#: How the pressure is scored: the one-step prediction when the filter sees p, else the filtered estimate.
P_MODES = {True: "one-step prediction", False: "filtered"}


@dataclass
class ObserveRun:
    """The observer's result on one run, with its scores."""

    run: str
    t: np.ndarray = field(repr=False)
    result: ObserverResult = field(repr=False)
    observability: Observability = field(repr=False)
    p_measured: np.ndarray = field(repr=False)
    tl_reference: np.ndarray = field(repr=False)
    tl_reference_kind: str
    scores: dict[str, Any]


def observer_model(
    config: Config,
    dt: float,
    train_runs: Sequence[Run],
    complete_model=None,
    *,
    means: tuple[float, float] | None = None,
) -> ObserverModel:
    """The observer's model: the grey-box estimate's parameters, pump-map correction and effect
    vector (or the config's nominal parameters and ``[greybox.effects]`` when ``complete_model``
    is None), ``[observer]``'s noises (a maximum-likelihood estimate's own noise intensities
    instead), the torque means of :func:`~hstid.complete.runs.torque_means` over ``train_runs``
    (``means``, TL and Td [N·m], instead when given: those a saved model recorded)."""
    check_observer_effects(config)
    if complete_model is not None:
        params = complete_model.result.params
        gain = float(complete_model.result.pump.get("pump_gain", 1.0))
        offset = float(complete_model.result.pump.get("pump_offset", 0.0))
        effects = np.asarray(complete_model.result.effect_vector, dtype=float)
    else:
        params, gain, offset = hst_params_from_config(config), 1.0, 0.0
        effects = effect_vector(config.greybox.effect_objects())
    tl_mean, td_mean = (
        means
        if means is not None
        else torque_means(params, train_runs, pump_gain=gain, pump_offset=offset)
    )
    noise = observer_noise_from_config(config)
    if complete_model is not None and complete_model.method == "ml":
        noise = ObserverNoise(**complete_model.result.info["noise"])
    return ObserverModel(
        params,
        noise,
        tl_mean,
        td_mean,
        float(dt),
        config.observer_settings.substeps,
        gain,
        offset,
        effects,
    )


def check_observer_effects(config: Config) -> None:
    """Refuse an effect of ``[greybox.effects]`` the observer's transition cannot act with
    (:func:`observer_effects_problem`)."""
    problem = observer_effects_problem(config)
    if problem is not None:
        raise InputError(problem)


def observer_effects_problem(config: Config) -> str | None:
    """Why the observer's transition cannot act with an effect of ``[greybox.effects]``
    (:data:`~hstid.complete.observer.UNSUPPORTED_EFFECTS`), in one line; None if it can."""
    for name in config.greybox.effects or {}:
        if name in UNSUPPORTED_EFFECTS:
            return (
                f"{config.source}: [greybox.effects] {name}: hstid observe cannot act with it: "
                f"{UNSUPPORTED_EFFECTS[name]}"
            )
    return None


def observe_run(
    model: ObserverModel,
    run: Run,
    ingested: Run,
    config: Config,
    *,
    measure: Sequence[str] = SENSORS,
    tl_truth: np.ndarray | None = None,
) -> ObserveRun:
    """Filter and smooth one run, measure its observability and score it (:func:`score_run`)."""
    readings = observer_readings(run, ingested, speed_reading_rates(config))
    with np.errstate(all="ignore"):
        res = run_observer(model, observer_inputs(run), readings, measure=measure)
    obs = observability(
        res.filtered, readings, model, measure=res.measure, window=config.observer_settings.window
    )
    p_meas = readings.y[:, 0]
    kind = "truth" if tl_truth is not None else "probable"
    tl_ref = tl_truth if tl_truth is not None else np.asarray(run.signals["T_L"], float)
    scores = score_run(res, p_meas, tl_ref, kind)
    return ObserveRun(run.name, run.t, res, obs, p_meas, tl_ref, kind, scores)


def score_run(
    res: ObserverResult, p_measured: np.ndarray, tl_reference: np.ndarray, tl_kind: str
) -> dict[str, Any]:
    """Scores of one run: the JSON contract's ``p``, ``p_rmse_bar``, ``p_coverage_2sigma``,
    ``T_L`` (fit % or None), with ``p_mode`` and ``T_L_reference`` saying what was compared,
    and two diagnostics of TL: ``T_L_variation`` (the fit % with both means removed) and
    ``T_L_bias`` (mean estimate minus reference [N·m]).

    The pressure is the one-step prediction ``x̂_{k|k−1}`` when the filter saw p (its
    filtered value is trivially close to the reading), the filtered estimate otherwise;
    coverage is the fraction of samples where the measured p lies within ±2σ of it. TL is the
    smoothed estimate against the reference.
    """
    seen = "p" in res.measure
    f = res.filtered
    n = f.valid
    if seen:
        p_hat, p_std = f.x_pred[:n, 2], np.sqrt(np.maximum(f.P_pred[:n, 2, 2], 0.0))
    else:
        p_hat, p_std = f.x_filt[:n, 2], np.sqrt(np.maximum(f.P_filt[:n, 2, 2], 0.0))
    y = p_measured[:n]
    ok = np.isfinite(y) & np.isfinite(p_hat)
    stable = n == p_measured.size and ok.any()
    tl_hat = res.x_smooth[:n, 3]
    tl_ok = np.isfinite(tl_reference[:n]) & np.isfinite(tl_hat)
    return {
        "p": round(float(fit_percent(y[ok], p_hat[ok])), 3) if stable else None,
        "p_rmse_bar": round(float(np.sqrt(np.mean((y[ok] - p_hat[ok]) ** 2)) / PA_PER_BAR), 4)
        if stable
        else None,
        "p_coverage_2sigma": round(float(np.mean(np.abs(y[ok] - p_hat[ok]) <= 2.0 * p_std[ok])), 4)
        if stable
        else None,
        "p_std_median_bar": round(float(np.median(p_std[ok])) / PA_PER_BAR, 4) if stable else None,
        "p_mode": P_MODES[seen],
        "T_L": round(float(fit_percent(tl_reference[:n][tl_ok], tl_hat[tl_ok])), 3)
        if stable and tl_ok.any()
        else None,
        # Diagnostic beside the contract's T_L: the fit with each series' own mean removed, i.e. how well
        # the variation of TL is tracked whatever level the motor friction μm ωm puts it at.
        "T_L_variation": round(
            float(
                fit_percent(
                    tl_reference[:n][tl_ok] - np.mean(tl_reference[:n][tl_ok]),
                    tl_hat[tl_ok] - np.mean(tl_hat[tl_ok]),
                )
            ),
            3,
        )
        if stable and tl_ok.any()
        else None,
        "T_L_bias": round(float(np.mean(tl_hat[tl_ok] - tl_reference[:n][tl_ok])), 3)
        if stable and tl_ok.any()
        else None,
        "T_L_estimate": "smoothed",
        "T_L_reference": tl_kind,
        "stable": bool(stable),
        "valid_samples": int(n),
    }


def truth_tl(truth_path: str | Path, run: Run) -> np.ndarray | None:
    """The true TL [N·m] of ``run`` from a simulator's ``truth.h5``, at the run's samples (None
    if the file holds no such run)."""
    art = read_artifact(truth_path, "truth")
    key = f"{run.name}/TL"
    if key not in art.datasets:
        return None
    t = np.asarray(art.datasets[f"{run.name}/t"], float)
    return np.interp(run.t, t, np.asarray(art.datasets[key], float))


def write_observe_artifact(
    ob: ObserveRun,
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    model: ObserverModel,
    train: Sequence[str],
) -> Path:
    """``observe.h5`` of one run: states (filtered, smoothed, with standard deviations), the
    one-step predicted pressure, the innovations, the TL reference, the observability summary,
    the scores, the model's noise and means."""
    r = ob.result
    f = r.filtered
    datasets: dict[str, tuple[np.ndarray, str]] = {"t": (ob.t, "s")}
    for i, s in enumerate(STATES):
        u = STATE_UNITS[s]
        datasets[f"filtered/{s}"] = (f.x_filt[:, i], u)
        datasets[f"filtered/{s}_std"] = (r.std_filt[:, i], u)
        datasets[f"smoothed/{s}"] = (r.x_smooth[:, i], u)
        datasets[f"smoothed/{s}_std"] = (r.std_smooth[:, i], u)
    datasets["predicted/p"] = (f.x_pred[:, 2], "Pa")
    datasets["predicted/p_std"] = (r.std_pred[:, 2], "Pa")
    for j, s in enumerate(SENSORS):
        u = "Pa" if s == "p" else "rad/s"
        datasets[f"innovations/{s}"] = (f.innovations[:, j], u)
        datasets[f"innovations/{s}_var"] = (f.innovation_var[:, j], f"{u}^2")
    datasets["reference/p"] = (ob.p_measured, "Pa")
    datasets["reference/T_L"] = (ob.tl_reference, "N*m")
    datasets["observability/starts"] = (ob.observability.starts, "1")
    datasets["observability/crb_std"] = (
        ob.observability.crb_std,
        "state units (attribute state_units)",
    )
    datasets["observability/singular_values"] = (ob.observability.singular_values, "1")
    attrs = {
        "state_units": dict(STATE_UNITS),
        "scores": ob.scores,
        "observability": ob.observability.summary(),
        "neg_log_likelihood": float(f.neg_log_likelihood)
        if np.isfinite(f.neg_log_likelihood)
        else None,
        "model": model_record(model),
    }
    return write_run_artifact(
        out,
        "observe",
        datasets,
        attrs,
        run=ob.run,
        train=train,
        measure=r.measure,
        config=config,
        parents=parents,
        command=command,
    )


def write_run_artifact(
    out: Path,
    stage: str,
    datasets: dict[str, tuple[np.ndarray, str]],
    attrs: dict[str, Any],
    *,
    run: str,
    train: Sequence[str],
    measure: Sequence[str],
    config: Config,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
) -> Path:
    """Write one run's artifact of the observer's stages (``observe.h5``, ``predict.h5``),
    compressed: ``attrs`` after what each of them records first (the run, the training runs,
    the sensors the filter saw, the state names); ``out``."""
    head = {"run": run, "train": list(train), "measure": list(measure), "states": list(STATES)}
    write_artifact(
        out,
        stage=stage,
        datasets=datasets,
        attrs={**head, **attrs},
        config=config,
        parents=list(parents),
        command=command,
        compress=True,
    )
    return out


def model_record(model: ObserverModel) -> dict[str, Any]:
    """The ``model`` record of an ``observe.h5``: everything :func:`model_of_record` needs to
    rebuild the model the filter ran with (parameters, pump-map correction, torque means,
    sample interval, substeps, effect vector, noise)."""
    n = model.noise
    return {
        "params": model.params.to_dict(),
        "pump_gain": model.pump_gain,
        "pump_offset": model.pump_offset,
        "T_L_mean": model.tl_mean,
        "T_d_mean": model.td_mean,
        "dt": model.dt,
        "substeps": model.substeps,
        "effect_vector": {
            "names": list(EFFECT_PARAM_NAMES),
            "values_si": model.effects_si().tolist(),
        },
        "noise": {k: getattr(n, k) for k in n.__dataclass_fields__},
    }


def model_of_record(record: dict) -> ObserverModel:
    """The observer's model rebuilt from the ``model`` record of an ``observe.h5``
    (:func:`model_record`): the one the filter ran with."""
    p = record["params"]
    tables = ("vp_disp", "vp_speed", "eta_vp", "vm_disp", "vm_speed", "eta_vm")
    params = HstParams(
        **{n: float(p[n]["value"]) for n in SCALAR_NAMES},
        **{n: np.asarray(p[n]["value"], dtype=float) for n in tables},
    )
    return ObserverModel(
        params,
        ObserverNoise(**record["noise"]),
        float(record["T_L_mean"]),
        float(record["T_d_mean"]),
        float(record["dt"]),
        int(record["substeps"]),
        float(record["pump_gain"]),
        float(record["pump_offset"]),
        np.asarray(record["effect_vector"]["values_si"], dtype=float),
    )


def observe_files(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config,
    *,
    train: Sequence[str] | None = None,
    nominal: bool = False,
    measure: Sequence[str] = SENSORS,
    force: bool = False,
    command: str | None = None,
    on_prepared=None,
    on_greybox=None,
    on_run=None,
    method: str = "simulation",
    scheduler: Scheduler = SERIAL,
) -> tuple[list[ObserveRun], list[Path], Path | None]:
    """The stage: prepare the runs (ingest, filter, torque; up-to-date artifacts reused), build
    the complete model on the training runs (``greybox.h5``, reused when up to date) unless
    ``nominal``, observe every run and write ``W/<run>/observe.h5``.

    Parameters
    ----------
    files : sequence of path
        Raw run files; a ``truth.h5`` beside a file supplies that run's true TL.
    workdir : path
    config : Config
    train : sequence of str, optional
        Training runs (default ``[greybox] train``): the grey-box estimate's runs, and the runs
        whose probable torques set the TL and Td means.
    nominal : bool
        Use the config's nominal parameters instead of the grey-box estimate.
    measure : sequence of str
        Sensors the filter sees (:func:`check_measure`).
    force : bool
        Recompute the upstream artifacts and the grey-box estimate even if up to date.
    command : str, optional
        Recorded in the artifacts.
    on_prepared, on_greybox, on_run : callable, optional
        Progress callbacks: after each prepared run (its name), at each grey-box iteration,
        after each observed run (its name).
    method : {"simulation", "ml"}
        How the grey-box estimate is made (:func:`~hstid.stages.greybox.build_complete_model`);
        a ``greybox.h5`` made by the other method is not reused.

    scheduler : Scheduler
        Where each file's ingest, filter and torques run (:mod:`hstid.stages.scheduler`); the
        estimate and the filter run here.

    Returns
    -------
    results : list of ObserveRun
    paths : list of Path
        The ``observe.h5`` written, in the order of ``results``.
    greybox_path : Path or None
        The ``greybox.h5`` whose parameters were used (None with ``nominal``).
    """
    measure = check_measure(measure)
    workdir = Path(workdir)
    chains = prepare_runs_on(
        scheduler,
        files,
        workdir,
        config,
        through="torque",
        force=force,
        command=command,
        on_run=on_prepared,
    )
    runs = chain_runs(chains, "torque")
    train = list(train or config.greybox.train)
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"--train: run '{missing[0]}' is not among the runs given ({', '.join(sorted(runs))})"
        )
    complete, gb_path = None, None
    if not nominal:
        gb_path = workdir / fit_run_name(train) / "greybox.h5"
        ingested = chain_runs(chains, "ingest")  # the ML estimate and the prediction basis
        complete = build_complete_model(
            runs,
            config,
            train=train,
            out_path=gb_path,
            parents=[chains_path(chains, r) for r in train],
            force=force,
            command=command,
            on_iteration=on_greybox,
            method=method,
            ingested=ingested,
        )
    results, paths = [], []
    for chain in chains:
        ingest, _, torque = chain
        run = runs[torque.run]
        model = observer_model(config, 1.0 / run.fs, [runs[r] for r in train], complete)
        truth = truth_beside(ingest.path)
        tl_true = truth_tl(truth, run) if truth is not None else None
        ingested = ingest.data if ingest.data is not None else read_run(ingest.path)
        ob = observe_run(model, run, ingested, config, measure=measure, tl_truth=tl_true)
        parents = (
            [torque.path, ingest.path]
            + ([gb_path] if gb_path is not None else [])
            + ([truth] if tl_true is not None else [])
        )
        out = write_observe_artifact(
            ob,
            config,
            run_artifact_path(workdir, run.name, "observe"),
            parents=parents,
            command=command,
            model=model,
            train=train,
        )
        results.append(ob)
        paths.append(out)
        if on_run:
            on_run(run.name)
    return results, paths, gb_path


def truth_beside(ingest_path: Path) -> Path | None:
    """The simulator's ``truth.h5`` in the folder of the raw file an ingest artifact was made
    from, or None if there is none."""
    for parent in read_header(ingest_path, "ingest").parents:
        candidate = Path(parent.abspath).parent / "truth.h5"
        if candidate.exists():
            return candidate
    return None


def chains_path(chains, run: str) -> Path:
    """The torque artifact of ``run`` among the prepared chains."""
    return next(c[2].path for c in chains if c[2].run == run)


def check_measure(measure: Sequence[str]) -> tuple[str, ...]:
    """The sensors of ``--measure``, checked: a subset of :data:`SENSORS` with both speeds."""
    bad = [m for m in measure if m not in SENSORS]
    if bad:
        raise InputError(f"--measure: unknown sensor '{bad[0]}' (choose from {', '.join(SENSORS)})")
    if not {"n_p", "n_m"} <= set(measure):
        raise InputError("--measure: give both speeds, n_p and n_m (with or without p)")
    return tuple(s for s in SENSORS if s in measure)
