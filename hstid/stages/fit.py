"""Fit stage: black-box models of the probable torques Td and TL (thesis §6.3–6.4).

Estimate on the training run(s) (the thesis: run 9, "the most excited"), score on every
run by free-run simulation with the first samples taken from the measurement (MATLAB
``compare``'s default initial-state policy, stated in every score), check each model's
physical sanity with step tests (Figures 6.4, 6.5, 6.7, 6.8), and analyse its residuals
(``resid``). Writes ``WORKDIR/<train>/fit.h5`` (schema ``hstid.fit/1``) with every model's
arrays, and returns a :class:`FitReport`.

The artifact is named by the family set (:func:`fit_artifact_name`): ``fit.h5`` for the
config's ``[fit] models``, ``fit-<families>.h5`` for another set, so a fit of some families
never replaces a fit of others. It records a skip key (:func:`fit_skip_key`: the torque
artifacts' SHA-256, the ``[fit]`` settings the families use, families, targets, training runs,
hstid version); an artifact whose key matches is reused, its models rebuilt from its arrays.
A fit made by another call (another key: other scored runs, settings or torque artifacts) is
never replaced: the new one is written beside it as ``<name>-<key head>.h5``
(:func:`~hstid.stages.common.keyed_path`, the key of the call without its inputs' hashes: a
run re-ingested with new content remakes its fit in place), and :attr:`FitReport.path` says
where.

A family whose ``[fit.<family>]`` table lists structure keys in ``select`` has them chosen on
the training runs alone, by io-fit's rule (:mod:`hstid.estimators.structure`: held-out
free-run RMS on the last 30 % of the last training run, the smallest structure within 1 % of
the best), the table's other keys fixed; ARMAX, OE and the network take their delay, when it
is selected, from the ARX search over its whole grid. The scored runs never enter the choice.
The chosen structure and every candidate's score are in the model's summary (``selection``,
in the config's key names), hence in ``fit.h5`` and the JSON.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ArxOrders, Config
from ..data import UNITS, Run
from ..errors import InputError
from ..estimators import MODEL_CLASSES
from ..estimators._base import EstimationResult, Experiment
from ..estimators.families import FAMILIES, estimate_family, experiment_of
from ..estimators.scaling import Normalisation, ScaledModel
from ..estimators.structure import (
    GRIDS,
    STRUCTURE_KEYS,
    StructureChoice,
    candidate_grid,
    select_structure,
    split_tail,
)
from ..io.artifacts import (
    Artifact,
    ParentRecord,
    parent_record,
    read_artifact,
    refuse_newer_schema,
    write_artifact,
)
from ..validation.metrics import CompareResult, compare
from ..validation.residuals import resid
from ..validation.sanity import check_signs
from .common import keyed_path, rebuilt_or_none, reusable, skip_key

__all__ = [
    "TARGETS",
    "FitReport",
    "ModelScore",
    "fit_torque_models",
    "fit_run_name",
    "fit_artifact_name",
    "fit_skip_key",
    "check_families",
    "split_for_early_stopping",
    "model_array_units",
    "read_fit_report",
    "score_model",
]

#: The two torque targets, their config key of inputs, and the sign a step in each input must
#: give (§6.3.1: more displacement or pressure loads the engine, so Td rises; the motor side
#: likewise gives more torque, so the probable TL rises).
TARGETS = {"T_d": "td_inputs", "T_L": "tl_inputs"}
EXPECTED_SIGN = {"T_d": {"D_p": +1, "dp": +1}, "T_L": {"D_m": +1, "dp": +1}}

# The config's lag names where the structure grids use io-fit's (NARX and network ny/nu).
_CONFIG_NAMES = {"na": "ny", "nb": "nu"}


#: How every score of the fit stage is computed (recorded in the artifact and the JSON).
SCORE_POLICY = (
    "free-run simulation from the inputs; initial state 'measured': models whose state is past outputs "
    "(arx, armax, narx, nn) start from the first max_lag measured samples, output-error models (oe) "
    "estimate their initial state by least squares over an initial window (MATLAB compare 'estimate'); "
    "fit % = 100(1 - |y - yhat| / |y - mean(y)|) over the samples after max_lag"
)


@dataclass(frozen=True)
class ModelScore:
    """One model scored on one run; an unstable free run has ``stable=False`` and NaN scores."""

    run: str
    target: str
    family: str
    fit_percent: float
    rmse: float
    mode: str
    initial: str
    samples: int
    stable: bool = True

    def to_dict(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        if not self.stable:
            d["fit_percent"] = d["rmse"] = None
        return d

    def record(self) -> dict[str, Any]:
        """The score as the JSON's ``scores[run][target][family]`` holds it (no names)."""
        d = self.to_dict()
        return {k: d[k] for k in ("fit_percent", "rmse", "mode", "initial", "samples", "stable")}

    @classmethod
    def of(cls, run: str, target: str, family: str, result) -> "ModelScore":
        """From a :class:`~hstid.validation.metrics.CompareResult` of a free-run simulation."""
        stable = (
            bool(getattr(result, "stable", True))
            and bool(np.isfinite(result.fit_percent))
            and bool(np.isfinite(result.rmse))
        )
        fit = float(result.fit_percent) if stable else float("nan")
        err = float(result.rmse) if stable else float("nan")
        return cls(
            run,
            target,
            family,
            fit,
            err,
            "simulation",
            result.initial,
            int(result.n_scored),
            stable,
        )


@dataclass
class FitReport:
    """Everything ``hstid fit`` prints and writes.

    Attributes
    ----------
    train : list of str
    scores : list of ModelScore
        Every model on every run (free-run simulation, measured initial state).
    models : dict
        ``models[target][family]`` -> EstimationResult (on normalised data).
        Empty when the report was reused from an up-to-date artifact (``skipped``): the
        artifact keeps each model's arrays and summary, not the estimator's whole result.
    summaries : dict
        ``summaries[target][family]`` -> the JSON summary of the model (orders, parameters,
        standard errors, criteria), fresh or as stored.
    fitted : dict
        ``fitted[target][family]`` -> the model in SI (a :class:`ScaledModel`), fresh or
        rebuilt from the artifact's arrays.
    sanity : dict
        ``sanity[target][family]`` -> list of step checks as dicts.
    residuals : dict
        ``residuals[target][family]`` -> resid summary on the first training run (named in it).
    path : Path or None
        The artifact written (or found up to date).
    skipped : bool
        True if ``path`` was up to date and nothing was estimated (timings are then the
        stored ones).
    """

    train: list[str]
    scores: list[ModelScore] = field(default_factory=list)
    models: dict[str, dict[str, Any]] = field(default_factory=dict)
    summaries: dict[str, dict[str, Any]] = field(default_factory=dict)
    sanity: dict[str, dict[str, Any]] = field(default_factory=dict)
    residuals: dict[str, dict[str, Any]] = field(default_factory=dict)
    fitted: dict[str, dict[str, ScaledModel]] = field(default_factory=dict, repr=False)
    inputs: dict[str, list[str]] = field(default_factory=dict)
    timing: dict[str, float] = field(default_factory=dict)
    path: Path | None = None
    skipped: bool = False

    def to_pandas(self):
        """Scores as a DataFrame: one row per (run, target, family)."""
        import pandas as pd  # pandas takes ~0.5 s to import; only this method needs it

        return pd.DataFrame([s.to_dict() for s in self.scores])

    def score(self, run: str, target: str, family: str) -> ModelScore:
        for s in self.scores:
            if (s.run, s.target, s.family) == (run, target, family):
                return s
        raise KeyError((run, target, family))

    def to_dict(self) -> dict[str, Any]:
        """The JSON a CI job compares: ``scores[run][target][family] = {fit_percent, rmse, ...}``."""
        scores: dict[str, Any] = {}
        for s in self.scores:
            scores.setdefault(s.run, {}).setdefault(s.target, {})[s.family] = s.record()
        return {
            "train": self.train,
            "score_policy": SCORE_POLICY,
            "scores": scores,
            "models": self.summaries,
            "sanity": self.sanity,
            "residuals": self.residuals,
            "timing_s": self.timing,
            "artifact": str(self.path) if self.path else None,
            "skipped": self.skipped,
        }


def fit_run_name(train: Sequence[str]) -> str:
    """Folder name of a fit: the training run, or the training runs joined with ``+``."""
    return "+".join(train)


def fit_artifact_name(families: Sequence[str], config: Config) -> str:
    """File name of a fit of ``families``: ``fit.h5`` for the set of ``[fit] models`` (what
    ``hstid fit`` fits without ``--models``), else ``fit-<families>.h5`` with the families in
    the order arx, armax, oe, narx, nn (``fit-arx.h5``, ``fit-armax-narx.h5``), so that fits
    of different sets sit side by side."""
    chosen = set(families)
    if chosen == set(config.fit.models):
        return "fit.h5"
    return "fit-" + "-".join(f for f in FAMILIES if f in chosen) + ".h5"


def check_families(families: Sequence[str]) -> None:
    """Raise :class:`InputError` naming the first family that is not one of :data:`FAMILIES`."""
    unknown = [f for f in families if f not in FAMILIES]
    if unknown:
        raise InputError(f"unknown model family '{unknown[0]}' (known: {', '.join(FAMILIES)})")


def fit_skip_key(
    parents: Sequence[ParentRecord],
    runs: Sequence[str],
    config: Config,
    *,
    train: Sequence[str],
    families: Sequence[str],
) -> str:
    """Hash of everything a fit depends on: the torque artifacts' SHA-256 and the runs they
    hold, the targets and their inputs, the ``[fit]`` orders of the families fitted (an edit
    of another family's orders reruns nothing), families and training runs in order, and the
    hstid version (:func:`~hstid.stages.common.skip_key`)."""
    fit = config.to_dict()["fit"]
    return skip_key(
        parents_sha256=[p.sha256 for p in parents],
        runs=list(runs),
        train=list(train),
        families=list(families),
        targets={t: fit[k] for t, k in TARGETS.items()},
        orders={f: {k: v for k, v in fit[f].items() if v is not None} for f in families},
        score_policy=SCORE_POLICY,
    )


def fit_torque_models(
    runs: Mapping[str, Run],
    config: Config,
    *,
    train: Sequence[str] | None = None,
    families: Sequence[str] | None = None,
    out_path: str | Path | None = None,
    parents: Sequence[ParentRecord | Path] = (),
    force: bool = False,
    command: str | None = None,
    on_model: Callable[[str, str], None] | None = None,
) -> FitReport:
    """Fit Td and TL models on ``train`` and score them on every run of ``runs``, or reuse
    the artifact at ``out_path`` if it is up to date.

    Parameters
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (signals ``T_d``, ``T_L``, ``D_p``, ``D_m``, ``dp``, …, SI, 100 Hz).
    config : Config
        ``[fit]``: inputs per target, orders per family.
    train : sequence of str, optional
        Training runs; default ``[fit] train`` (the thesis: run_09).
    families : sequence of str, optional
        Subset of "arx", "armax", "oe", "narx", "nn"; default ``[fit] models``.
    out_path : path, optional
        Where to write the fit artifact (nothing is written if None); usually
        ``WORKDIR/<train>/`` + :func:`fit_artifact_name`. If it holds a fit of another skip
        key, the artifact goes beside it (:func:`~hstid.stages.common.keyed_path`).
    parents : sequence of path or ParentRecord
        The torque artifacts ``runs`` were read from. With ``out_path``, their SHA-256 enter
        the skip key (:func:`fit_skip_key`): if ``out_path`` holds a fit with the same key,
        it is read back instead of recomputed (``report.skipped``), provided it is intact,
        trained on ``train`` and its recorded torque artifacts are these, unchanged
        (:func:`~hstid.stages.common.reusable`). Without parents nothing identifies the
        inputs, and the fit is always recomputed.
    force : bool
        Recompute even if ``out_path`` is up to date.
    command : str, optional
        Recorded in the artifact.
    on_model : callable (target, family), optional
        Called after each model is estimated and scored (a progress bar).
    """
    fcfg = config.fit
    train = list(train or fcfg.train)
    families = list(families or fcfg.models)
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"training run '{missing[0]}' is not among the runs given "
            f"({', '.join(sorted(runs)) or 'none'})"
        )
    check_families(families)
    key, producer, records = None, None, []
    if out_path is not None:
        out_path = Path(out_path)
        refuse_newer_schema(out_path)
        records = [
            p if isinstance(p, ParentRecord) else parent_record(p, out_path) for p in parents
        ]
        if records:
            key = fit_skip_key(records, list(runs), config, train=train, families=families)
            producer = fit_skip_key([], list(runs), config, train=train, families=families)
            out_path = keyed_path(out_path, "fit", producer)
            reused = _reused_fit(out_path, records, key, train, force)
            if reused is not None:
                return reused
    report = FitReport(train=train)
    for target, inputs_key in TARGETS.items():
        inputs = list(getattr(fcfg, inputs_key))
        report.inputs[target] = inputs
        est = [experiment_of(runs[r], inputs, target) for r in train]
        norm = Normalisation.of(est)
        delays: dict[str, StructureChoice] = {}  # the ARX delay search, once per target
        for family in families:
            orders = getattr(fcfg, family)
            _fit_and_score(report, runs, est, norm, family, orders, target, inputs, delays)
            if on_model:
                on_model(target, family)
    if out_path is not None:
        report.path = _write(
            report, config, out_path, records, command, (key, producer), families, list(runs)
        )
    return report


def _reused_fit(out_path: Path, records, key: str, train: list[str], force: bool):
    """The report of the fit at ``out_path`` if its skip key, training runs and recorded
    torque artifacts match (and it is intact); else None."""
    current = {Path(r.abspath or r.resolve(out_path)): r.sha256 for r in records}
    stored = reusable(out_path, "fit", key, train=train, parents=current, force=force)
    return (
        rebuilt_or_none(stored, read_fit_report, "a complete fit") if stored is not None else None
    )


def _fit_and_score(report, runs, est, norm, family, orders, target, inputs, delays) -> None:
    """Estimate one family on the normalised training data ``est`` (its ``select`` keys
    chosen on them), score its free run on every run, step-test it and analyse its residuals
    on the first training run, all into ``report``."""
    t0 = time.perf_counter()
    data = norm.apply(est)
    if getattr(orders, "select", None):
        result, selection = _selected(family, data, orders, inputs, target, norm.y_scale, delays)
    else:
        result, selection = _estimate(family, orders, inputs, target, data, {}), None
    report.timing[f"{target}/{family}"] = time.perf_counter() - t0
    model = ScaledModel(result.model, norm)
    report.models.setdefault(target, {})[family] = result
    summary = _model_summary(result)
    if selection is not None:
        summary["selection"] = selection
    report.summaries.setdefault(target, {})[family] = summary
    report.fitted.setdefault(target, {})[family] = model
    for name, run in runs.items():
        report.scores.append(score_model(model, run, inputs, name, target, family)[0])
    report.sanity.setdefault(target, {})[family] = _sanity(model, norm, inputs, target)
    train_exp = est[0]
    report.residuals.setdefault(target, {})[family] = {
        "run": report.train[0],
        **resid(model, train_exp.u, train_exp.y).to_dict(),
    }


def _estimate(family, orders, inputs, target, data, structure) -> EstimationResult:
    """``family`` estimated on ``data`` with the table's ``orders``, the keys of ``structure``
    (the grids' names) replacing theirs; the network stops early on the data's last 20 %."""
    values = {_config_name(family, k): v for k, v in structure.items()}
    if "hidden" in values:
        values["hidden"] = list(values["hidden"])
    o = replace(orders, **values)
    fit_data, validation = split_for_early_stopping(data) if family == "nn" else (data, None)
    output_degree = getattr(o, "output_degree", None)
    return estimate_family(
        family,
        fit_data,
        o,
        inputs,
        target,
        validation=validation,
        output_degree=1 if output_degree is None else output_degree,
    )


def _selected(family, data, orders, inputs, target, y_scale, delays):
    """The family with its ``select`` keys chosen on ``data`` (the training runs alone), and
    the choice as the summary stores it (the config's key names)."""
    fixed = {}
    for key in STRUCTURE_KEYS[family]:
        name = _config_name(family, key)
        if name in orders.select:
            continue
        value = getattr(orders, name)
        if key == "output_degree" and value is None:
            value = 1
        fixed[key] = tuple(value) if key == "hidden" else value
    delay_from_arx = "nk" in orders.select and "nk" not in GRIDS[family]
    if delay_from_arx:
        fixed["nk"] = int(_delay_search(data, inputs, target, y_scale, delays).chosen["nk"])
    estimate = partial(_estimate, family, orders, inputs, target)
    grid = candidate_grid(family, fixed)
    choice = select_structure(family, data, grid, estimate, y_scale=y_scale)
    if family == "arx" and not fixed:
        delays["arx"] = choice
    record = _config_named(family, choice.to_dict())
    if delay_from_arx:
        record["nk_from"] = "arx search"
    return choice.result, record


def _delay_search(data, inputs, target, y_scale, delays) -> StructureChoice:
    """The ARX search over its whole grid (the delay ARMAX, OE and the network take)."""
    if "arx" not in delays:
        estimate = partial(_estimate, "arx", ArxOrders(1, 1, 0), inputs, target)
        grid = candidate_grid("arx", {})
        delays["arx"] = select_structure("arx", data, grid, estimate, y_scale=y_scale)
    return delays["arx"]


def _config_name(family: str, key: str) -> str:
    """The config's name of a structure key (the grids' na/nb are the NARX's and network's
    ny/nu)."""
    return _CONFIG_NAMES.get(key, key) if family in ("narx", "nn") else key


def _config_named(family: str, record: dict[str, Any]) -> dict[str, Any]:
    """A structure choice's record with the grids' lag names as the config's."""

    def rename(d):
        return {_config_name(family, k): v for k, v in d.items()}

    return {
        **record,
        "chosen": rename(record["chosen"]),
        "candidates": [rename(c) for c in record["candidates"]],
    }


def score_model(
    model: ScaledModel, run: Run, inputs: Sequence[str], name: str, target: str, family: str
) -> tuple[ModelScore, CompareResult]:
    """A fitted model's score on one run as the fit stage gives it (:data:`SCORE_POLICY`:
    free-run simulation from the run's ``inputs``, initial state from the measurement), and
    the :class:`~hstid.validation.metrics.CompareResult` (its ``y_hat`` the simulated
    ``target``, N·m)."""
    e = experiment_of(run, inputs, target)
    # An unstable model's free run overflows: it is reported, not warned about.
    with np.errstate(all="ignore"):
        c = compare(model, e.u, e.y, mode="simulation", initial="measured")
    return ModelScore.of(name, target, family, c), c


# --------------------------------------------------------------------------- helpers


def split_for_early_stopping(
    experiments: list[Experiment], fraction: float = 0.2
) -> tuple[list[Experiment], Experiment]:
    """The network stops early on the last ``fraction`` of the last *training* record and trains
    on the rest: never on a run that is then scored as held out, whose score would be biased."""
    return split_tail(experiments, fraction)


def _sanity(
    model: ScaledModel, norm: Normalisation, inputs: list[str], target: str
) -> list[dict[str, Any]]:
    """Step tests at the training data's mean operating point: a +1 standard-deviation step
    in each input must move the output in the physically expected direction."""
    expected = {k: s for k, s in enumerate(EXPECTED_SIGN[target].get(i, 0) for i in inputs) if s}
    checks = check_signs(model, norm.u_mean, expected, steps=norm.u_scale)
    return [dict(c.to_dict(), input=inputs[c.input_index]) for c in checks]


def model_array_units(key: str, inputs: Sequence[str], target: str) -> str:
    """Units of a stored model array: the normalisation's offsets and scales are SI (one unit
    per input column, comma-separated); the coefficients act on normalised signals ("1")."""
    name = key.rsplit("/", 1)[-1]
    if key.startswith("normalisation/") and name in ("u_mean", "u_scale"):
        return ",".join(UNITS.get(i, "") for i in inputs)
    if key.startswith("normalisation/") and name in ("y_mean", "y_scale"):
        return UNITS.get(target, "")
    return "1"


def _model_summary(result: EstimationResult) -> dict[str, Any]:
    return {
        "family": result.family,
        "orders": result.orders,
        "param_names": list(result.param_names),
        "params": result.params.tolist(),
        "std_errors": None if result.std_errors is None else result.std_errors.tolist(),
        "noise_variance": result.noise_variance,
        "criteria": result.criteria,
        "info": {k: v for k, v in result.info.items() if isinstance(v, (int, float, str, bool))},
    }


def _write(
    report: FitReport,
    config: Config,
    out: Path,
    parents,
    command,
    keys: tuple[str | None, str | None],
    families: list[str],
    runs: list[str],
) -> Path:
    """Write the fit artifact; ``keys`` are its skip key and producer key (None: not recorded)."""
    datasets: dict[str, tuple[np.ndarray, str]] = {}
    descriptions: dict[str, Any] = {}
    for target, fams in report.fitted.items():
        for family, model in fams.items():
            for k, v in model.to_arrays().items():
                datasets[f"models/{target}/{family}/{k}"] = (
                    np.asarray(v),
                    model_array_units(k, report.inputs[target], target),
                )
            descriptions[f"{target}/{family}"] = model.describe()
    attrs = report.to_dict()
    attrs.pop("artifact")
    attrs.pop("skipped")
    attrs["descriptions"] = descriptions
    attrs["inputs"] = {t: list(getattr(config.fit, k)) for t, k in TARGETS.items()}
    attrs["score_policy"] = SCORE_POLICY
    attrs["families"] = families  # the order of the tables, which the JSON objects do not keep
    attrs["runs"] = runs
    skip, producer = keys
    if skip is not None:
        attrs["skip_key"] = skip
    if producer is not None:
        attrs["producer_key"] = producer
    write_artifact(
        out,
        stage="fit",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=list(parents),
        command=command,
    )
    return out


def read_fit_report(source: Path | Artifact) -> FitReport:
    """The report of a fit artifact (a path, or the artifact read) as it was written, its
    models rebuilt from the stored arrays (``skipped`` True)."""
    art = source if isinstance(source, Artifact) else read_artifact(source, "fit")
    path = art.path
    a = art.attrs
    report = FitReport(
        train=list(a["train"]),
        path=path,
        skipped=True,
        timing=dict(a["timing_s"]),
        inputs={t: list(v) for t, v in a["inputs"].items()},
    )
    for target in TARGETS:
        for family in a["families"]:
            for run in a["runs"]:
                d = a["scores"][run][target][family]
                nan = float("nan")
                fit, err = (
                    (nan, nan)
                    if d["fit_percent"] is None
                    else (float(d["fit_percent"]), float(d["rmse"]))
                )
                report.scores.append(
                    ModelScore(
                        run,
                        target,
                        family,
                        fit,
                        err,
                        d["mode"],
                        d["initial"],
                        int(d["samples"]),
                        bool(d["stable"]),
                    )
                )
            prefix = f"models/{target}/{family}/"
            inner = MODEL_CLASSES[family].from_arrays(
                _group(art.datasets, prefix + "model/"), a["descriptions"][f"{target}/{family}"]
            )
            n = _group(art.datasets, prefix + "normalisation/")
            norm = Normalisation(
                np.asarray(n["u_mean"]),
                np.asarray(n["u_scale"]),
                float(n["y_mean"]),
                float(n["y_scale"]),
            )
            report.fitted.setdefault(target, {})[family] = ScaledModel(inner, norm)
            report.summaries.setdefault(target, {})[family] = a["models"][target][family]
            report.sanity.setdefault(target, {})[family] = a["sanity"][target][family]
            report.residuals.setdefault(target, {})[family] = a["residuals"][target][family]
    return report


def _group(datasets: Mapping[str, np.ndarray], prefix: str) -> dict[str, np.ndarray]:
    """The datasets under ``prefix``, named without it."""
    return {k.removeprefix(prefix): v for k, v in datasets.items() if k.startswith(prefix)}
