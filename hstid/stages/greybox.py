"""Grey-box stage and validation: the complete model of §6.5 with estimated parameters.

``estimate_complete_model`` fits the Td model on the training run(s) (Figure 6.11), runs it in
the loop on the *simulated* Δp (Figures 6.12, 6.18), drives the motor with the probable TL
(Figure 6.16), switches on the effects of ``[greybox.effects]`` (:mod:`hstid.physics.effects`,
fixed at the given values unless ``[greybox] free`` names one of their parameters), and
estimates the free parameters of ``[greybox]`` by the simulation error on p, ωp and ωm
(:func:`hstid.estimators.greybox.estimate_greybox`). ``validate_runs`` then
free-run simulates every run and scores it (Figure 6.19). The artifacts are
``W/<train>/greybox.h5`` (schema ``hstid.greybox/1``) and ``W/<train>/validate.h5``
(``hstid.validate/1``).

``build_complete_model`` is the stage: it records a skip key in ``greybox.h5``
(:func:`greybox_skip_key`: the training runs' torque artifacts, the config sections the
complete model reads, the hstid version) and reuses an artifact whose key matches, the model
rebuilt from its arrays (:func:`read_complete_model`) so that it simulates bit for bit like
the model that was estimated.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..config import Config
from ..data import Run
from ..errors import InputError
from ..estimators.scaling import Normalisation, ScaledModel
from ..io.artifacts import (
    Artifact,
    ParentRecord,
    parent_record,
    read_artifact,
    refuse_newer_schema,
    write_artifact,
)
from ..units import RAD_S_PER_RPM, PA_PER_BAR
from .common import rebuilt_or_none, reusable, skip_key
from .fit import estimate_family, experiment_of, model_array_units

__all__ = [
    "CompleteModel",
    "RunValidation",
    "INITIAL_STATE_POLICY",
    "GREYBOX_SECTIONS",
    "build_complete_model",
    "estimate_complete_model",
    "greybox_inputs",
    "greybox_skip_key",
    "read_complete_model",
    "validate_runs",
    "write_greybox_artifact",
    "write_validate_artifact",
]

#: How every validation simulation starts (stated in every score).
INITIAL_STATE_POLICY = (
    "free-run simulation of the complete model; states (omega_p, omega_m, p) from the measurement at the first "
    "sample; the Td model's first max_lag outputs from the probable Td (eq 6.3), then driven by the simulated dp"
)

#: Config sections the complete model reads whole (besides some keys of ``[fit]``): ``[greybox]``
#: (estimate_complete_model; ``[greybox.effects]`` with it), ``[torque]`` (the consistent TL's
#: derivative), and what ``HstParams.from_config`` reads: ``[pump]`` (max displacement), ``[efficiency]``, ``[inertia]``,
#: ``[friction]``, ``[hose]``, ``[valves]``. ``[motor]`` is not read here: the motor map reaches
#: the model through the torque artifacts' Dm, whose SHA-256 are in the skip key.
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

#: Signal key in scores -> (trajectory attribute, measured signal, display unit, SI per display unit).
SIGNALS = {
    "p": ("p", "p", "bar", PA_PER_BAR),
    "n_p": ("omega_p", "omega_p", "rpm", RAD_S_PER_RPM),
    "n_m": ("omega_m", "omega_m", "rpm", RAD_S_PER_RPM),
}


@dataclass
class CompleteModel:
    """The estimated complete model: HST parameters, the Td model, the estimation record.

    ``skipped`` is True for a model read back from an up-to-date ``greybox.h5`` (``path``)
    instead of estimated (:func:`build_complete_model`). ``effects`` names the effects switched
    on (``[greybox.effects]``); their values are in ``result.effect_vector`` (SI).
    """

    result: Any  # GreyBoxResult
    td_model: Any  # ScaledModel, or a GovernorTdModel (td_family "governor")
    td_family: str
    td_inputs: list[str]
    train: list[str]
    consistent_T_L: bool = False
    derivative_window: float = 0.5
    derivative_polyorder: int = 2
    tl_model: ScaledModel | None = None
    tl_family: str | None = None
    tl_inputs: list[str] | None = None
    skipped: bool = False
    path: Path | None = None
    effects: list[str] = field(default_factory=list)
    method: str = "simulation"

    def inputs(self, run: Run):
        """The model's inputs for one torque-stage run, with this model's TL policy."""
        return greybox_inputs(
            run,
            consistent_T_L=self.consistent_T_L,
            derivative_window=self.derivative_window,
            derivative_polyorder=self.derivative_polyorder,
        )

    def simulate(self, run: Run, **kw):
        """Free-run simulation of one torque-stage run (see :data:`INITIAL_STATE_POLICY`)."""
        from ..physics.closed_loop import simulate_greybox

        return simulate_greybox(
            self.result.params,
            self.inputs(run),
            td_model=self.td_model,
            td_inputs=self.td_inputs,
            tl_model=self.tl_model,
            tl_inputs=self.tl_inputs,
            pump_gain=self.result.pump.get("pump_gain", 1.0),
            pump_offset=self.result.pump.get("pump_offset", 0.0),
            effects=self.result.effect_vector,
            **kw,
        )


@dataclass
class RunValidation:
    """Scores of the complete model on one run, and the simulated signals."""

    run: str
    fit_percent: dict[str, float]
    rmse: dict[str, float]
    stable: bool
    td_fit_percent: float | None
    t: np.ndarray = field(repr=False)
    simulated: dict[str, np.ndarray] = field(repr=False)
    measured: dict[str, np.ndarray] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        """``{"p": fit %, "n_p": ..., "n_m": ..., "rmse": {"p_bar": ...}, ...}`` (None if unstable)."""
        d: dict[str, Any] = {
            k: (round(v, 3) if self.stable and np.isfinite(v) else None)
            for k, v in self.fit_percent.items()
        }
        d["rmse"] = {
            f"{k}_{SIGNALS[k][2]}": (round(v, 3) if self.stable and np.isfinite(v) else None)
            for k, v in self.rmse.items()
        }
        d["T_d_model_fit_percent"] = (
            None if self.td_fit_percent is None else round(self.td_fit_percent, 3)
        )
        d["stable"] = self.stable
        d["initial_state"] = INITIAL_STATE_POLICY
        return d


def greybox_inputs(
    run: Run,
    *,
    consistent_T_L: bool = False,
    derivative_window: float = 0.5,
    derivative_polyorder: int = 2,
):
    """The complete model's inputs and measured outputs for one torque-stage run (SI).

    ``i_p`` (the pump current, a governor Td model's input) is passed when the run carries it;
    a torque-stage run does not, and the governor reads it back from ``D_p`` through the
    inverse of the pump map it was fitted with.

    With ``consistent_T_L`` the model recomputes TL from the measurement with its own
    parameters (``[greybox] tl_source = "consistent"``, see
    :class:`~hstid.physics.closed_loop.GreyBoxInputs`); the motor acceleration it needs is
    the Savitzky–Golay derivative of the measured ωm over ``derivative_window`` seconds.
    """
    from ..physics.closed_loop import GreyBoxInputs
    from ..physics.torques import smoothed_derivative

    s = run.signals
    alpha_m = (
        smoothed_derivative(s["omega_m"], run.fs, derivative_window, derivative_polyorder)
        if consistent_T_L
        else None
    )
    return GreyBoxInputs(
        run.t - run.t[0],
        s["D_p"],
        s["D_m"],
        s["p_return"],
        s["T_L"],
        omega_p=s["omega_p"],
        omega_m=s["omega_m"],
        p=s["dp"] + s["p_return"],
        T_d=s["T_d"],
        alpha_m=alpha_m,
        consistent_T_L=consistent_T_L,
        name=run.name,
        i_p=s.get("i_p"),
    )


def complete_model_without_estimate(
    runs: Mapping[str, Run], config: Config, train: Sequence[str], *, method: str = "simulation"
) -> CompleteModel:
    """The complete model of the training runs before its parameters are estimated: the Td
    model fitted (and the TL model, with ``tl_source = "model"``), the TL policy, ``result`` None."""
    gcfg = config.greybox
    _check_train(runs, train)
    if gcfg.td_model == "governor":
        from ..estimators.governor import GOVERNOR_INPUTS

        inputs = list(GOVERNOR_INPUTS)
        td_model = _governor_model(runs, train, config)
    else:
        inputs = list(config.fit.td_inputs)
        td_model = _torque_model(runs, train, config, gcfg.td_model, inputs, "T_d")
    effects = gcfg.effect_objects()
    model = CompleteModel(
        None,
        td_model,
        gcfg.td_model,
        inputs,
        list(train),
        gcfg.tl_source == "consistent",
        config.torque.derivative_window,
        config.torque.derivative_polyorder,
        effects=[e.name for e in effects],
        method=method,
    )
    if gcfg.tl_source == "model":
        model.tl_inputs = list(config.fit.tl_inputs)
        model.tl_family = gcfg.tl_model
        model.tl_model = _torque_model(runs, train, config, gcfg.tl_model, model.tl_inputs, "T_L")
    return model


def estimate_complete_model(
    runs: Mapping[str, Run],
    config: Config,
    *,
    train: Sequence[str] | None = None,
    on_iteration=None,
) -> CompleteModel:
    """Fit the Td model and estimate the free parameters on the training runs."""
    from ..estimators.greybox import GreyBoxSpec, estimate_greybox
    from ..physics.params import HstParams

    gcfg = config.greybox
    train = list(train or gcfg.train)
    model = complete_model_without_estimate(runs, config, train)
    inputs, td_model = model.td_inputs, model.td_model
    effects = gcfg.effect_objects()
    try:
        spec = GreyBoxSpec(tuple(gcfg.free), lower=gcfg.lower or None, upper=gcfg.upper or None)
    except ValueError as exc:
        raise InputError(f"{config.source}: [greybox] {exc}") from None
    model.result = estimate_greybox(
        [model.inputs(runs[r]) for r in train],
        HstParams.from_config(config),
        spec,
        td_model=td_model,
        td_inputs=inputs,
        tl_model=model.tl_model,
        tl_inputs=model.tl_inputs,
        effects=effects,
        max_nfev=gcfg.max_evaluations,
        substeps=gcfg.substeps,
        on_iteration=on_iteration,
    )
    return model


def greybox_skip_key(
    parents: Sequence[ParentRecord],
    config: Config,
    *,
    train: Sequence[str],
    method: str = "simulation",
) -> str:
    """Hash of everything :func:`estimate_complete_model` depends on: the training runs' names
    and their torque artifacts' SHA-256 (``parents``, in the order of ``train``), the config
    sections of :data:`GREYBOX_SECTIONS`, ``[fit] td_inputs`` and the orders of the Td family,
    ``[fit] tl_inputs`` and the TL family's orders when a TL model runs in the loop, the
    estimation ``method`` (with ``"ml"`` also the sections of
    :data:`~hstid.stages.greybox_ml.ML_SECTIONS`), and the hstid version
    (:func:`~hstid.stages.common.skip_key`)."""
    from .greybox_ml import ML_SECTIONS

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
        Simulation error (:func:`estimate_complete_model`) or maximum likelihood through the
        observer (:func:`~hstid.stages.greybox_ml.estimate_complete_model_ml`, which needs
        ``ingested``, the ingest runs of the training runs).

    Returns
    -------
    CompleteModel
        With ``skipped`` True when it was read back from ``out_path``.
    """
    train = list(train or config.greybox.train)
    _check_train(runs, train)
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
        from .greybox_ml import estimate_complete_model_ml

        model = estimate_complete_model_ml(
            runs, ingested or {}, config, train=train, on_iteration=on_iteration
        )
    else:
        model = estimate_complete_model(runs, config, train=train, on_iteration=on_iteration)
    if out_path is not None:
        model.path = write_greybox_artifact(
            model, config, out_path, parents=parents, command=command, key=key
        )
    return model


def read_complete_model(source: str | Path | Artifact) -> CompleteModel:
    """The complete model stored in a ``greybox.h5`` (a path, or the artifact read): the
    estimated HstParams, the pump-map correction, the effect vector, the Td and (optional) TL
    models rebuilt from their arrays, the TL policy; it simulates bit for bit like the model that was written.
    ``skipped`` is True."""
    from ..estimators.greybox import GreyBoxResult
    from ..physics.params import HstParams

    art = source if isinstance(source, Artifact) else read_artifact(Path(source), "greybox")
    path = art.path
    a, est = art.attrs, art.attrs["estimation"]
    if "tl_policy" not in a:
        raise InputError(
            f"{path}: written by an older hstid without the TL policy; run with --force to re-estimate"
        )

    def num(x) -> float:  # NaN is stored as null (strict JSON)
        return float("nan") if x is None else float(x)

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
    result = GreyBoxResult(
        params=params,
        estimates={n: float(e[n]["value"]) for n in names},
        std_errors={n: num(e[n]["std_error"]) for n in names},
        names=names,
        units=tuple(e[n]["unit"] for n in names),
        initial={n: float(e[n]["initial"]) for n in names},
        bounds={n: (float(e[n]["bounds"][0]), float(e[n]["bounds"][1])) for n in names},
        covariance=np.asarray(art["covariance"]),
        correlation=np.asarray(art["correlation"]),
        pump=dict(est["pump"]),
        effect_vector=_stored_effect_vector(a, path),
        cost_history=[float(c) for c in art["cost_history"]],
        n_evaluations=int(est["n_evaluations"]),
        n_iterations=int(est["n_iterations"]),
        time=float(est["time"]),
        success=bool(est["success"]),
        message=str(est["message"]),
        warnings=list(est["warnings"]),
        noise_variance=num(est["noise_variance"]),
        n_residuals=int(est["n_residuals"]),
        scales=dict(est["scales"]),
        fit={k: dict(v) for k, v in est["fit"].items()},
        info=dict(est["info"]),
    )
    td, tl, policy = a["td_model"], a.get("tl_model"), a["tl_policy"]
    if td["family"] == "governor":
        from ..estimators.governor import GovernorTdModel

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


def _stored_effect_vector(attrs: Mapping[str, Any], path: Path) -> np.ndarray:
    """The effect vector (SI) a ``greybox.h5`` recorded; the neutral one (no effect on) for an
    artifact without the record."""
    from ..physics.effects import EFFECT_PARAM_NAMES, effect_vector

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
    from ..estimators import MODEL_CLASSES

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


def _check_train(runs: Mapping[str, Run], train: Sequence[str]) -> None:
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"training run '{missing[0]}' is not among the runs given ({', '.join(sorted(runs)) or 'none'})"
        )


def _torque_model(
    runs: Mapping[str, Run],
    train: Sequence[str],
    config: Config,
    family: str,
    inputs: list[str],
    target: str,
) -> ScaledModel:
    """A black-box model of ``target`` (``T_d`` or ``T_L``) fitted on the training runs, in SI."""
    est = [experiment_of(runs[r], inputs, target) for r in train]
    norm = Normalisation.of(est)
    result = estimate_family(family, norm.apply(est), getattr(config.fit, family), inputs, target)
    return ScaledModel(result.model, norm)


def _governor_data(run: Run, current_map: Sequence[float]):
    """The governor fit's data of one torque-stage run: measured ωp, the pump current (the run's
    ``i_p``, else read back from ``D_p`` through ``current_map``), the probable Td."""
    from ..estimators.governor import GovernorData
    from ..physics.closed_loop import current_from_command

    s = run.signals
    i_p = s["i_p"] if "i_p" in s else current_from_command(s["D_p"], current_map)
    return GovernorData(s["omega_p"], i_p, s["T_d"], 1.0 / run.fs, run.name)


def _governor_model(runs: Mapping[str, Run], train: Sequence[str], config: Config):
    """The governor Td model (``[greybox.governor]``) fitted on the training runs' probable Td
    (eq 6.3 with ``[friction] pump_viscous``), driven by their measured ωp and pump current."""
    from ..estimators.governor import current_map_from_config, fit_governor

    g = config.greybox.governor_settings
    cmap = current_map_from_config(config)
    try:
        return fit_governor(
            [_governor_data(runs[r], cmap) for r in train],
            current_map=cmap,
            mu_p_probable=config.friction.pump_viscous,
            knots=g.knots,
            friction=g.friction,
            lag=g.lag,
            droop=g.droop,
            torque_min=g.torque_min,
            torque_max=g.torque_max,
        )
    except ValueError as exc:
        raise InputError(f"{config.source}: [greybox.governor] {exc}") from None


def _td_fit_percent(model: CompleteModel, run: Run) -> float | None:
    """The Td model's own free-run fit % on one run (None if its simulation is unbounded): a
    black-box model on its measured inputs, the governor driven by the measured ωp and i_p."""
    from ..validation.metrics import compare

    if model.td_family == "governor":
        f = model.td_model.fit_percent(_governor_data(run, model.td_model.loop.current_map))
        return f if np.isfinite(f) else None
    e = experiment_of(run, model.td_inputs, "T_d")
    td = compare(model.td_model, e.u, e.y, mode="simulation", initial="measured")
    return float(td.fit_percent) if td.stable else None


def validate_runs(model: CompleteModel, runs: Mapping[str, Run]) -> list[RunValidation]:
    """Free-run simulate every run with the complete model and score p, ωp, ωm."""
    from ..validation.metrics import fit_percent, is_bounded, rmse

    out = []
    for name, run in runs.items():
        with np.errstate(all="ignore"):
            traj = model.simulate(run)
        measured = {
            "p": run.signals["dp"] + run.signals["p_return"],
            "n_p": run.signals["omega_p"],
            "n_m": run.signals["omega_m"],
        }
        simulated = {k: np.asarray(getattr(traj, SIGNALS[k][0])) for k in SIGNALS}
        stable = all(is_bounded(simulated[k], measured[k]) for k in SIGNALS)
        fits = {
            k: float(fit_percent(measured[k], simulated[k])) if stable else float("nan")
            for k in SIGNALS
        }
        errors = {
            k: float(rmse(measured[k], simulated[k])) / SIGNALS[k][3] if stable else float("nan")
            for k in SIGNALS
        }
        out.append(
            RunValidation(
                name, fits, errors, stable, _td_fit_percent(model, run), run.t, simulated, measured
            )
        )
    return out


def write_greybox_artifact(
    model: CompleteModel,
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    key: str | None = None,
) -> Path:
    """``greybox.h5``: estimates with uncertainty, correlations, cost history, the Td model (and
    the TL model), the TL policy, the effects switched on and the effect vector, and the skip
    key ``key`` (:func:`greybox_skip_key`) if given."""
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
    write_artifact(
        out,
        stage="greybox",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=list(parents),
        command=command,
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
    from ..physics.effects import EFFECT_PARAM_NAMES, effects_from_vector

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


def write_validate_artifact(
    results: list[RunValidation],
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    greybox_skipped: bool = False,
) -> Path:
    """``validate.h5``: per run the simulated p, ωp, ωm beside the scores; ``greybox_skipped``
    records that the model was read from an up-to-date ``greybox.h5``."""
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
