"""Grey-box stage: the training runs' ``torque.h5`` -> ``W/<train>/greybox.h5`` (schema
``hstid.greybox/1``), the complete model of §6.5 with estimated parameters.

:func:`build_complete_model` estimates the complete model (:mod:`hstid.complete.model`, by
simulation error or by maximum likelihood through the observer) and writes ``greybox.h5``. It
records a skip key (:func:`greybox_skip_key`: the training runs' torque artifacts, the config
sections the complete model reads, the hstid version) and reuses an artifact whose key
matches, the model rebuilt from its arrays (:func:`read_complete_model`) so that it simulates
bit for bit like the model that was estimated. Given the training runs' ingest runs, it also
stores the model's :class:`PredictionBasis`, what the observer's k-step predictions take from
the training runs, so that ``hstid apply`` predicts new runs as ``hstid validate`` does.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..complete.estimation import GreyBoxResult
from ..complete.governor import GovernorTdModel
from ..complete.model import (
    INITIAL_STATE_POLICY,
    CompleteModel,
    check_train,
    estimate_complete_model,
    estimate_complete_model_ml,
)
from ..complete.predict import run_blackbox_signals
from ..complete.runs import observer_readings, torque_means
from ..config import Config
from ..data import Run
from ..errors import InputError
from ..estimators import MODEL_CLASSES
from ..estimators.scaling import Normalisation, ScaledModel
from ..io.artifacts import (
    Artifact,
    ParentRecord,
    parent_record,
    read_artifact,
    refuse_newer_schema,
    write_artifact,
)
from ..physics.effects import EFFECT_PARAM_NAMES, effect_vector, effects_from_vector
from ..physics.params import HstParams
from .common import rebuilt_or_none, reusable, skip_key, speed_reading_rates
from .fit import model_array_units

__all__ = [
    "GREYBOX_SECTIONS",
    "ML_SECTIONS",
    "PredictionBasis",
    "build_complete_model",
    "greybox_skip_key",
    "params_record",
    "prediction_basis",
    "read_complete_model",
    "read_prediction_basis",
    "write_greybox_artifact",
]

#: Config sections the complete model reads whole (besides some keys of ``[fit]``): ``[greybox]``
#: (estimate_complete_model; ``[greybox.effects]`` with it), ``[torque]`` (the consistent TL's
#: derivative), and what :func:`~hstid.configure.hst_params_from_config` reads: ``[pump]`` (max
#: displacement), ``[efficiency]``, ``[inertia]``, ``[friction]``, ``[hose]``, ``[valves]``.
#: ``[motor]`` is not read here: the motor map reaches the model through the torque artifacts'
#: Dm, whose SHA-256 are in the skip key.
GREYBOX_SECTIONS = (
    "greybox",
    "torque",
    "pump",
    "efficiency",
    "inertia",
    "friction",
    "hose",
    "valves",
)

#: Config sections the maximum-likelihood estimate reads besides those of the simulation
#: estimate: the observer's noises and substeps, the speed channels' reading rates.
ML_SECTIONS = ("observer", "filter")


def greybox_skip_key(
    parents: Sequence[ParentRecord],
    config: Config,
    *,
    train: Sequence[str],
    method: str = "simulation",
) -> str:
    """Hash of everything :func:`~hstid.complete.model.estimate_complete_model` depends on: the training runs' names
    and their torque artifacts' SHA-256 (``parents``, in the order of ``train``), the config
    sections of :data:`GREYBOX_SECTIONS`, ``[fit] td_inputs`` and the orders of the Td family,
    ``[fit] tl_inputs`` and the TL family's orders when a TL model runs in the loop, the
    estimation ``method`` (with ``"ml"`` also the sections of
    :data:`ML_SECTIONS`), and the hstid version
    (:func:`~hstid.stages.common.skip_key`)."""
    fit, gcfg = config.to_dict()["fit"], config.greybox
    # The governor's settings are in [greybox] (hashed whole); it reads no [fit] key.
    used = (
        {}
        if gcfg.td_model == "governor"
        else {"td_inputs": fit["td_inputs"], gcfg.td_model: fit[gcfg.td_model]}
    )
    if gcfg.tl_source == "model":
        used.update({"tl_inputs": fit["tl_inputs"], gcfg.tl_model: fit[gcfg.tl_model]})
    return skip_key(
        train=list(train),
        parents_sha256=[p.sha256 for p in parents],
        sections=config.section_hash(*GREYBOX_SECTIONS),
        fit=used,
        initial_state=INITIAL_STATE_POLICY,
        method=method,
        **({"ml_sections": config.section_hash(*ML_SECTIONS)} if method == "ml" else {}),
    )


def build_complete_model(
    runs: Mapping[str, Run],
    config: Config,
    *,
    train: Sequence[str] | None = None,
    out_path: str | Path | None = None,
    parents: Sequence[ParentRecord | Path] = (),
    force: bool = False,
    command: str | None = None,
    on_iteration=None,
    method: str = "simulation",
    ingested: Mapping[str, Run] | None = None,
) -> CompleteModel:
    """Estimate the complete model and write ``out_path``, or reuse ``out_path`` if up to date.

    Parameters
    ----------
    runs : mapping of str -> Run
        Torque-stage runs, including the training runs.
    config : Config
    train : sequence of str, optional
        Training runs; default ``[greybox] train``.
    out_path : path, optional
        The ``greybox.h5`` to write (nothing is written if None), usually ``W/<train>/greybox.h5``.
    parents : sequence of path or ParentRecord
        The training runs' torque artifacts, in the order of ``train``. Their SHA-256 enter
        the skip key (:func:`greybox_skip_key`); ``out_path`` is reused only if it is intact,
        trained on ``train`` and its recorded torque artifacts are these, unchanged
        (:func:`~hstid.stages.common.reusable`). Without parents the model is always estimated.
    force : bool
        Estimate even if ``out_path`` is up to date.
    command : str, optional
        Recorded in the artifact.
    on_iteration : callable, optional
        Called at every optimiser iteration (not at all when the artifact is reused).
    method : {"simulation", "ml"}
        Simulation error (:func:`~hstid.complete.model.estimate_complete_model`) or maximum likelihood through the
        observer (:func:`~hstid.complete.model.estimate_complete_model_ml`, which needs
        ``ingested``, the ingest runs of the training runs).
    ingested : mapping of str -> Run, optional
        Ingest-stage runs by name. With the training runs among them, ``out_path`` also holds
        the model's :class:`PredictionBasis` (what ``hstid apply`` predicts with).

    Returns
    -------
    CompleteModel
        With ``skipped`` True when it was read back from ``out_path``.
    """
    train = list(train or config.greybox.train)
    check_train(runs, train)
    key = None
    if out_path is not None:
        out_path = Path(out_path)
        refuse_newer_schema(out_path)
        parents = [
            p if isinstance(p, ParentRecord) else parent_record(p, out_path) for p in parents
        ]
        if parents:
            key = greybox_skip_key(parents, config, train=train, method=method)
            current = {Path(r.abspath or r.resolve(out_path)): r.sha256 for r in parents}
            stored = reusable(out_path, "greybox", key, train=train, parents=current, force=force)
            reused = (
                rebuilt_or_none(stored, read_complete_model, "a complete model")
                if stored is not None
                else None
            )
            if reused is not None:
                return reused
    if method == "ml":
        model = estimate_complete_model_ml(
            runs, ingested or {}, config, train=train, on_iteration=on_iteration
        )
    else:
        model = estimate_complete_model(runs, config, train=train, on_iteration=on_iteration)
    if out_path is not None:
        basis = (
            prediction_basis(model, runs, ingested, config)
            if ingested is not None and all(r in ingested for r in train)
            else None
        )
        model.path = write_greybox_artifact(
            model, config, out_path, parents=parents, command=command, key=key, basis=basis
        )
    return model


def read_complete_model(source: str | Path | Artifact) -> CompleteModel:
    """The complete model stored in a ``greybox.h5`` (a path, or the artifact read): the
    estimated HstParams, the pump-map correction, the effect vector, the Td and (optional) TL
    models rebuilt from their arrays, the TL policy; it simulates bit for bit like the model
    that was written. ``skipped`` is True."""
    art = source if isinstance(source, Artifact) else read_artifact(Path(source), "greybox")
    path = art.path
    a = art.attrs
    if "tl_policy" not in a:
        raise InputError(
            f"{path}: written by an older hstid without the TL policy; "
            "run with --force to re-estimate"
        )
    result = _stored_result(art)
    td, tl, policy = a["td_model"], a.get("tl_model"), a["tl_policy"]
    if td["family"] == "governor":
        arrays = {
            k.removeprefix("td_model/"): v
            for k, v in art.datasets.items()
            if k.startswith("td_model/")
        }
        td_model = GovernorTdModel.from_arrays(arrays, td["description"])
    else:
        td_model = _stored_model(art.datasets, "td_model/", td["family"], td["description"])
    return CompleteModel(
        result,
        td_model,
        td["family"],
        list(td["inputs"]),
        list(a["train"]),
        bool(policy["consistent_T_L"]),
        float(policy["derivative_window"]),
        int(policy["derivative_polyorder"]),
        tl_model=None
        if tl is None
        else _stored_model(art.datasets, "tl_model/", tl["family"], tl["description"]),
        tl_family=None if tl is None else tl["family"],
        tl_inputs=None if tl is None else list(tl["inputs"]),
        skipped=True,
        path=path,
        effects=[e["name"] for e in a.get("effects", [])],
        method=str(a.get("method", "simulation")),
    )


def _stored_result(art: Artifact) -> GreyBoxResult:
    """The estimation record of a ``greybox.h5`` as the :class:`GreyBoxResult` it was written from."""
    est = art.attrs["estimation"]
    params = HstParams(
        **{
            k: (
                np.asarray(v["value"], dtype=float)
                if isinstance(v["value"], list)
                else float(v["value"])
            )
            for k, v in est["params"].items()
        }
    )
    names = tuple(est["names"])
    e = est["estimates"]
    return GreyBoxResult(
        params=params,
        estimates={n: float(e[n]["value"]) for n in names},
        std_errors={n: _num(e[n]["std_error"]) for n in names},
        names=names,
        units=tuple(e[n]["unit"] for n in names),
        initial={n: float(e[n]["initial"]) for n in names},
        bounds={n: (float(e[n]["bounds"][0]), float(e[n]["bounds"][1])) for n in names},
        covariance=np.asarray(art["covariance"]),
        correlation=np.asarray(art["correlation"]),
        pump=dict(est["pump"]),
        effect_vector=_stored_effect_vector(art.attrs, art.path),
        cost_history=[float(c) for c in art["cost_history"]],
        n_evaluations=int(est["n_evaluations"]),
        n_iterations=int(est["n_iterations"]),
        time=float(est["time"]),
        success=bool(est["success"]),
        message=str(est["message"]),
        warnings=list(est["warnings"]),
        noise_variance=_num(est["noise_variance"]),
        n_residuals=int(est["n_residuals"]),
        scales=dict(est["scales"]),
        fit={k: dict(v) for k, v in est["fit"].items()},
        info=dict(est["info"]),
    )


def _stored_effect_vector(attrs: Mapping[str, Any], path: Path) -> np.ndarray:
    """The effect vector (SI) a ``greybox.h5`` recorded; the neutral one (no effect on) for an
    artifact without the record."""
    stored = attrs.get("effect_vector")
    if stored is None:
        return effect_vector()
    if tuple(stored["names"]) != EFFECT_PARAM_NAMES:
        raise InputError(
            f"{path}: its effect vector has other parameters than this hstid's effects; run with --force to re-estimate"
        )
    return np.asarray(stored["values_si"], dtype=float)


def _stored_model(
    datasets: Mapping[str, np.ndarray], prefix: str, family: str, description: Mapping[str, Any]
) -> ScaledModel:
    """A :class:`ScaledModel` from the arrays under ``prefix`` (``model/…``, ``normalisation/…``)."""
    arrays = {k.removeprefix(prefix): v for k, v in datasets.items() if k.startswith(prefix)}
    inner = MODEL_CLASSES[family].from_arrays(
        {k.removeprefix("model/"): v for k, v in arrays.items() if k.startswith("model/")},
        description,
    )
    n = {
        k.removeprefix("normalisation/"): v
        for k, v in arrays.items()
        if k.startswith("normalisation/")
    }
    return ScaledModel(
        inner,
        Normalisation(
            np.asarray(n["u_mean"]),
            np.asarray(n["u_scale"]),
            float(n["y_mean"]),
            float(n["y_scale"]),
        ),
    )


def _num(x) -> float:
    """A stored float; NaN is stored as null (strict JSON)."""
    return float("nan") if x is None else float(x)


def write_greybox_artifact(
    model: CompleteModel,
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    key: str | None = None,
    basis: PredictionBasis | None = None,
) -> Path:
    """``greybox.h5``: estimates with uncertainty, correlations, cost history, the Td model (and
    the TL model), the TL policy, the effects switched on and the effect vector, the skip key
    ``key`` (:func:`greybox_skip_key`) and the prediction basis ``basis`` if given
    (:func:`prediction_basis_record`); gzip-compressed (the basis holds the training runs'
    black-box signals)."""
    r = model.result
    datasets = {
        # Entry (i, j) has the unit of parameter i times that of parameter j (attribute parameter_units).
        "covariance": (np.asarray(r.covariance), "unit_i*unit_j"),
        "correlation": (np.asarray(r.correlation), "1"),
        "cost_history": (np.asarray(r.cost_history, dtype=float), "1"),
    }
    td_units = _GOVERNOR_UNITS if model.td_family == "governor" else None
    datasets.update(
        {
            f"td_model/{k}": (
                np.asarray(v),
                td_units[k] if td_units else model_array_units(k, model.td_inputs, "T_d"),
            )
            for k, v in model.td_model.to_arrays().items()
        }
    )
    if model.tl_model is not None:
        datasets.update(
            {
                f"tl_model/{k}": (np.asarray(v), model_array_units(k, model.tl_inputs, "T_L"))
                for k, v in model.tl_model.to_arrays().items()
            }
        )
    attrs = {
        "train": model.train,
        "estimation": r.to_dict(),
        "td_model": {
            "family": model.td_family,
            "inputs": model.td_inputs,
            "description": model.td_model.describe(),
        },
        "free": list(config.greybox.free),
        "parameter_units": dict(zip(r.names, r.units)),
        "T_L": _tl_description(model),
        "tl_model": None
        if model.tl_model is None
        else {
            "family": model.tl_family,
            "inputs": model.tl_inputs,
            "description": model.tl_model.describe(),
        },
        "tl_policy": {
            "consistent_T_L": model.consistent_T_L,
            "derivative_window": model.derivative_window,
            "derivative_polyorder": model.derivative_polyorder,
        },
        "initial_state": INITIAL_STATE_POLICY,
        **_effects_record(model),
        "method": model.method,
    }
    if key is not None:
        attrs["skip_key"] = key
    if basis is not None:
        record, arrays = prediction_basis_record(basis)
        attrs["prediction_basis"] = record
        datasets.update(arrays)
    write_artifact(
        out,
        stage="greybox",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=list(parents),
        command=command,
        compress=True,
    )
    return out


#: Units of a governor Td model's stored arrays (:meth:`GovernorTdModel.to_arrays`).
_GOVERNOR_UNITS = {
    "governor/params": "N*m*s/rad,N*m/rad,s,1/(N*m),N*m,N*m,N*m*s/rad",
    "governor/knots_i": "A",
    "governor/knots_w": "rad/s",
    "governor/current_map": "A,A/(m^3/rad),m^3/rad",
    "governor/mu_p": "N*m*s/rad",
}


def _effects_record(model: CompleteModel) -> dict[str, Any]:
    """The effects switched on in the model (``[greybox.effects]``, values at the estimate, user
    units and SI) and the whole effect vector (SI, by parameter name) it simulates with."""
    vector = np.asarray(model.result.effect_vector, dtype=float)
    return {
        "effects": [e.to_dict() for e in effects_from_vector(vector, model.effects)],
        "effect_vector": {"names": list(EFFECT_PARAM_NAMES), "values_si": vector.tolist()},
    }


def _tl_description(model: CompleteModel) -> str:
    """Where the model's TL comes from, in words (the TL model itself is the ``tl_model`` attribute)."""
    if model.tl_model is not None:
        return (
            f"a {model.tl_family} TL model in the loop on the simulated states (attribute tl_model)"
        )
    if model.consistent_T_L:
        return "eq 6.5 recomputed with the model's own parameters, inertia term included"
    return "the torque stage's probable TL (eq 6.5 with the config's parameters)"


#: Units of the columns of a training run's black-box signals (``prediction_basis/blackbox/<run>``).
BLACKBOX_SIGNAL_UNITS = "Pa,rad/s,rad/s,m^3/rad,m^3/rad"


@dataclass
class PredictionBasis:
    """What the observer's k-step predictions with a complete model need of its training runs
    (``hstid validate`` computes it from the runs; ``greybox.h5`` stores it for ``hstid
    apply``).

    Attributes
    ----------
    tl_mean, td_mean : float
        Means of the probable TL and Td over the training runs (eqs 6.5, 6.3 with the model's
        parameters, :func:`~hstid.complete.runs.torque_means`) [N·m]: what the observer's
        Gauss–Markov torques revert to.
    dt : float
        Sample interval of the first training run [s]: the black boxes' horizons are counted
        in it.
    train : list of str
        The training runs, in the order of ``blackbox_signals``.
    blackbox_signals : list of ndarray (n, 5)
        Each training run's black-box signals (:func:`~hstid.complete.predict.run_blackbox_signals`:
        p [Pa], held ωp and ωm readings [rad/s], Dp and Dm [m³/rad]): the persistence-beating
        ARX baseline is estimated on them for every horizon asked for.
    """

    tl_mean: float
    td_mean: float
    dt: float
    train: list[str]
    blackbox_signals: list[np.ndarray] = field(repr=False)


def prediction_basis(
    model: CompleteModel, runs: Mapping[str, Run], ingested: Mapping[str, Run], config: Config
) -> PredictionBasis:
    """The :class:`PredictionBasis` of ``model`` from its training runs (torque-stage ``runs``
    and ``ingested`` runs by name, the speed readings at ``[filter.channels]``' rates), as
    ``hstid validate`` computes it."""
    train = [runs[r] for r in model.train]
    r = model.result
    tl_mean, td_mean = torque_means(
        r.params,
        train,
        pump_gain=float(r.pump.get("pump_gain", 1.0)),
        pump_offset=float(r.pump.get("pump_offset", 0.0)),
    )
    rates = speed_reading_rates(config)
    signals = [
        run_blackbox_signals(run, observer_readings(run, ingested[run.name], rates))
        for run in train
    ]
    return PredictionBasis(tl_mean, td_mean, 1.0 / train[0].fs, list(model.train), signals)


def prediction_basis_record(
    basis: PredictionBasis,
) -> tuple[dict[str, Any], dict[str, tuple[np.ndarray, str]]]:
    """The ``prediction_basis`` attribute and the ``prediction_basis/blackbox/<run>`` datasets of
    a ``greybox.h5`` (:func:`read_prediction_basis` reads them back)."""
    record = {
        "T_L_mean": basis.tl_mean,
        "T_d_mean": basis.td_mean,
        "dt": basis.dt,
        "train": list(basis.train),
        "blackbox_signals": ["p", "omega_p (held reading)", "omega_m (held reading)", "D_p", "D_m"],
    }
    arrays = {
        f"prediction_basis/blackbox/{run}": (np.asarray(s, dtype=float), BLACKBOX_SIGNAL_UNITS)
        for run, s in zip(basis.train, basis.blackbox_signals)
    }
    return record, arrays


def read_prediction_basis(art: Artifact) -> PredictionBasis | None:
    """The :class:`PredictionBasis` a ``greybox.h5`` (read with its datasets) stores; None for
    one written without it (by an older hstid, or without the training runs' ingest runs)."""
    record = art.attrs.get("prediction_basis")
    if record is None:
        return None
    train = list(record["train"])
    return PredictionBasis(
        float(record["T_L_mean"]),
        float(record["T_d_mean"]),
        float(record["dt"]),
        train,
        [np.asarray(art.datasets[f"prediction_basis/blackbox/{r}"], dtype=float) for r in train],
    )


def params_record(result) -> dict[str, dict[str, Any]]:
    """``params`` of the JSON: every parameter's ``value`` and ``units`` (SI), with its
    ``std_error`` where estimated (V from V/β with β fixed) and, for a maximum-likelihood
    estimate, ``identifiable`` and the ``reason`` when it is not."""
    out = result.params.to_dict()
    reasons = result.info.get("identifiable", {})
    for name in result.names:
        target, scale = ("V", result.params.beta) if name == "V_over_beta" else (name, 1.0)
        if target not in out:
            continue
        se = result.std_errors[name]
        out[target]["std_error"] = float(se * scale) if np.isfinite(se) else None
        if name in reasons:
            out[target]["identifiable"] = reasons[name] is None
            out[target]["reason"] = reasons[name]
    return out
