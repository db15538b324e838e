"""Export stage: a saved model (``fit*.h5`` or ``greybox.h5``) in plain SI terms for use
outside hstid, as JSON, a MATLAB ``.mat`` file or a CSV table.

:func:`export_model` gathers what the model is: for a fit (thesis §6.3–6.4) every black-box
model with its coefficients folded to the raw SI signals (:mod:`hstid.estimators.si`: the
polynomial forms as ``idpoly`` takes them, the NARX terms as monomials, the network with its
scaling); for a complete model (§6.5) the physical parameters with units, standard errors and
whether each was estimated or fixed, the volumetric-efficiency tables (Tables 6.1, 6.2), the
pump-map correction, the effects switched on, and its Td (and TL) model in the loop.
:func:`export_bytes` writes it in one of :data:`FORMATS`.
"""

from __future__ import annotations

import csv
import io
import json
import re
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io

from .._json import jsonable
from ..data import UNITS
from ..errors import InputError
from ..estimators.scaling import ScaledModel
from ..estimators.si import in_si
from ..io.artifacts import read_header
from .apply import ACCEPTED, SavedModel, read_model
from .greybox import params_record

__all__ = [
    "FORMATS",
    "EXPORT_SCHEMA",
    "read_model_to_export",
    "export_model",
    "export_bytes",
    "model_sample_time",
]

#: The export formats, by name.
FORMATS = ("json", "mat", "csv")

#: Schema of every export (the key ``format`` of the JSON, ``hstid.Format`` in a ``.mat``).
EXPORT_SCHEMA = "hstid.export/1"

#: The volumetric-efficiency tables of the complete model: name -> (axes, the derived
#: parameter that scales the whole table).
_TABLES = {
    "eta_vp": (("vp_disp", "vp_speed"), "eta_vp_scale", "pump, Table 6.1"),
    "eta_vm": (("vm_disp", "vm_speed"), "eta_vm_scale", "motor, Table 6.2"),
}


def read_model_to_export(path: str | Path) -> SavedModel:
    """The model stored at ``path`` (:func:`~hstid.stages.apply.read_model`), a refusal
    naming what export takes."""
    try:
        return read_model(path)
    except InputError as exc:
        accepted = ACCEPTED.replace("apply takes", "export takes")
        raise InputError(str(exc).replace(ACCEPTED, accepted)) from None


def model_sample_time(model: SavedModel) -> float | None:
    """The sample interval [s] of the signals the model was made on: that of its first
    torque artifact (recorded as a parent) still found; None if none is."""
    for parent in read_header(model.path).parents:
        path = parent.resolve(model.path)
        if path.exists():
            fs = read_header(path).attrs.get("fs_hz")
            if fs:
                return 1.0 / float(fs)
    return None


def export_model(model: SavedModel, sample_time: float | None = None) -> dict[str, Any]:
    """The model in SI terms, JSON-ready (module docstring).

    Parameters
    ----------
    model : SavedModel
        A fit or a complete model read back (:func:`~hstid.stages.apply.read_model`).
    sample_time : float, optional
        Sample interval of the model's signals [s] (:func:`model_sample_time`).
    """
    head = {
        "format": EXPORT_SCHEMA,
        "model": model.record(),
        "sample_time_s": sample_time,
        "units": "SI; lags in samples of sample_time_s",
    }
    if model.fit is not None:
        return jsonable({**head, **_fit_export(model)})
    return jsonable({**head, **_complete_export(model)})


def export_bytes(data: Mapping[str, Any], fmt: str) -> bytes:
    """``data`` (of :func:`export_model`) as a file of format ``fmt`` (:data:`FORMATS`)."""
    if fmt == "json":
        return (json.dumps(data, indent=2, sort_keys=True) + "\n").encode()
    if fmt == "csv":
        return _csv_text(data).encode()
    if fmt == "mat":
        buffer = io.BytesIO()
        scipy.io.savemat(buffer, _mat_variables(data), long_field_names=True, oned_as="row")
        return buffer.getvalue()
    raise InputError(f"unknown export format '{fmt}' (choose from {', '.join(FORMATS)})")


# ---- the content ------------------------------------------------------------------------


def _fit_export(model: SavedModel) -> dict[str, Any]:
    """Every black-box model of a fit in SI, and its scores."""
    fit = model.fit
    models: dict[str, dict[str, Any]] = {}
    for target, fams in fit.fitted.items():
        inputs = fit.inputs[target]
        for family, m in fams.items():
            summary = fit.summaries.get(target, {}).get(family, {})
            models.setdefault(target, {})[family] = in_si(
                m,
                UNITS,
                inputs=inputs,
                output=target,
                std_errors=dict(
                    zip(summary.get("param_names", []), summary.get("std_errors") or [])
                ),
                noise_variance=summary.get("noise_variance"),
            )
    scores: dict[str, Any] = {}
    for s in fit.scores:
        scores.setdefault(s.run, {}).setdefault(s.target, {})[s.family] = s.record()
    return {"kind": "fit", "inputs": fit.inputs, "models": models, "scores": scores}


def _complete_export(model: SavedModel) -> dict[str, Any]:
    """The complete model's parameters, tables, correction, effects and loop models."""
    m = model.complete
    r = m.result
    params = params_record(r)
    estimated = set(r.names)
    tables = {name: params.pop(name) for name in list(params) if name in _TABLES}
    axes = {a: params.pop(a) for name in _TABLES for a in _TABLES[name][0]}
    for rec in [*params.values(), *tables.values(), *axes.values()]:
        rec["unit"] = rec.pop("units")
    for name, rec in params.items():
        rec["status"] = _status(name, estimated)
    reasons = r.info.get("identifiable", {})
    estimates = {
        n: {
            "value": r.estimates[n],
            "std_error": r.std_errors[n],
            "unit": u,
            "initial": r.initial[n],
            "bounds": list(r.bounds[n]),
            "identifiable": reasons.get(n) is None,
            "reason": reasons.get(n),
        }
        for n, u in zip(r.names, r.units)
    }
    return {
        "kind": "greybox",
        "method": m.method,
        "trained_on": list(m.train),
        "equations": "thesis §3.7, eqs 3.13-3.16 (hstid's docs/hst-model.md)",
        "parameters": params,
        "estimates": estimates,
        "correlation": {"names": list(r.names), "matrix": np.asarray(r.correlation).tolist()},
        "efficiency": {
            name: _table(name, tables[name], axes, estimated) for name in _TABLES if name in tables
        },
        "pump_map_correction": {
            **r.pump,
            "equation": "D_p = pump_gain * D_p_cmd + pump_offset * D_p_max (clipped to [0, D_p_max])",
        },
        "effects": _effects(model),
        "td_model": _loop_model(m.td_model, m.td_family, m.td_inputs, "T_d"),
        "tl_model": None
        if m.tl_model is None
        else _loop_model(m.tl_model, m.tl_family, m.tl_inputs, "T_L"),
        "tl_policy": {
            "consistent_T_L": m.consistent_T_L,
            "derivative_window_s": m.derivative_window,
            "derivative_polyorder": m.derivative_polyorder,
        },
        "warnings": list(r.warnings),
    }


def _effects(model: SavedModel) -> list[dict[str, Any]]:
    """The effects the complete model simulates with, as its artifact records them."""
    return list(read_header(model.path).attrs.get("effects", []))


def _status(name: str, estimated: set[str]) -> str:
    """Whether a scalar parameter was estimated, set through a derived one, or fixed."""
    if name in estimated:
        return "estimated"
    if name == "V" and "V_over_beta" in estimated:
        return "estimated as V_over_beta * beta (beta fixed)"
    return "fixed"


def _table(name: str, table: dict, axes: dict, estimated: set[str]) -> dict[str, Any]:
    """One volumetric-efficiency table with its axes and what of it was estimated."""
    (disp, speed), scale, what = _TABLES[name]
    entries = sorted(n for n in estimated if n.startswith(f"{name}["))
    if scale in estimated:
        status = f"estimated: the whole table times {scale}"
    elif entries:
        status = f"estimated entries: {', '.join(entries)}"
    else:
        status = "fixed"
    return {
        "what": f"volumetric efficiency of the {what}",
        "value": table["value"],
        "unit": "1",
        "rows": {"name": disp, **axes[disp]},
        "columns": {"name": speed, **axes[speed]},
        "status": status,
    }


def _loop_model(model: Any, family: str, inputs: list[str], output: str) -> dict[str, Any]:
    """A model in the complete model's loop: a black box in SI, or the governor's record."""
    if isinstance(model, ScaledModel):
        return {
            "role": f"{output} model in the loop",
            **in_si(model, UNITS, inputs=inputs, output=output),
        }
    return {"role": f"{output} model in the loop", "family": family, **model.describe()}


# ---- CSV ----------------------------------------------------------------------------------

#: Columns of the CSV export: one number per row.
CSV_COLUMNS = ("section", "model", "name", "value", "unit", "std_error", "status")


def _csv_text(data: Mapping[str, Any]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(CSV_COLUMNS)
    writer.writerow(
        ["model", data["model"]["id"], "sample_time", data["sample_time_s"], "s", "", ""]
    )
    for row in _csv_rows(data):
        writer.writerow(["" if v is None else v for v in row])
    return out.getvalue()


def _csv_rows(data: Mapping[str, Any]) -> Iterator[tuple]:
    if data["kind"] == "fit":
        for target, fams in data["models"].items():
            for family, d in fams.items():
                yield from _model_rows(f"{target}/{family}", d)
        return
    for name, p in data["parameters"].items():
        yield ("parameter", "", name, p["value"], p["unit"], p.get("std_error"), p["status"])
    for name, e in data["estimates"].items():
        status = "estimated" if e["identifiable"] else f"not identifiable: {e['reason']}"
        yield ("estimate", "", name, e["value"], e["unit"], e["std_error"], status)
    for name, t in data["efficiency"].items():
        for i, row in enumerate(t["value"]):
            for j, v in enumerate(row):
                yield ("efficiency", name, f"{name}[{i},{j}]", v, "1", "", t["status"])
        for axis in ("rows", "columns"):
            a = t[axis]
            for i, v in enumerate(a["value"]):
                yield ("efficiency", name, f"{a['name']}[{i}]", v, a["unit"], "", "")
    for key in ("pump_gain", "pump_offset"):
        if key in data["pump_map_correction"]:
            yield ("pump_map", "", key, data["pump_map_correction"][key], "1", "", "")
    for e in data["effects"]:
        for k, v in e["values"].items():
            yield ("effect", e["name"], k, v, e["units"].get(k, ""), "", "")
    for key in ("td_model", "tl_model"):
        if data.get(key) is not None:
            yield from _model_rows(key, data[key])


def _model_rows(label: str, d: Mapping[str, Any]) -> Iterator[tuple]:
    """One black-box model's numbers as CSV rows."""
    y_unit = d["output"]["unit"]
    for c in d.get("coefficients", []):
        yield ("coefficient", label, c["name"], c["value"], c["unit"], c["std_error"], "")
    if "coefficients" in d:
        yield ("constant", label, "k", d["k"], y_unit, "", d["equation"])
        yield ("offset", label, "y0", d["y0"], y_unit, "", d["deviation_equation"])
        for inp, u0, nk in zip(d["inputs"], d["u0"], d["nk"]):
            yield ("offset", label, f"u0[{inp['name']}]", u0, inp["unit"], "", "")
            yield ("delay", label, f"nk[{inp['name']}]", nk, "samples", "", "")
    for t in d.get("terms", []):
        yield ("term", label, t["term"], t["value"], t["unit"], "", d["equation"])
    for r in d.get("regressors", []):
        yield ("regressor_offset", label, r["name"], r["offset"], r["unit"], "", "")
        yield ("regressor_scale", label, r["name"], r["scale"], r["unit"], "", "")
    for i, layer in enumerate(d.get("layers", [])):
        for o, row in enumerate(layer["W"]):
            for k, w in enumerate(row):
                yield ("weight", label, f"W{i}[{o},{k}]", w, "1", "", layer["activation"])
        for o, b in enumerate(layer["b"]):
            yield ("bias", label, f"b{i}[{o}]", b, "1", "", layer["activation"])
    if "output_offset" in d:
        yield ("output_offset", label, d["output"]["name"], d["output_offset"], y_unit, "", "")
        yield ("output_scale", label, d["output"]["name"], d["output_scale"], y_unit, "", "")
    if d.get("family") == "governor":
        for k, v in d.items():
            if isinstance(v, (int, float)) and not isinstance(v, bool):
                yield ("governor", label, k, v, "", "", "")


# ---- MATLAB -------------------------------------------------------------------------------


def _mat_variables(data: Mapping[str, Any]) -> dict[str, Any]:
    """The ``.mat`` file's variables: ``hstid`` (what the file is), then per black-box model
    one struct named ``<target>_<family>`` (a fit), or ``greybox`` and ``Td_model``
    (``TL_model``) for a complete model."""
    info = {
        "Format": EXPORT_SCHEMA,
        "Kind": data["kind"],
        "ModelId": data["model"]["id"],
        "ModelPath": data["model"]["path"],
        "TrainedOn": _cell(data["model"]["trained_on"]),
        "Ts": _number(data["sample_time_s"]),
        "Units": data["units"],
    }
    out: dict[str, Any] = {"hstid": info}
    if data["kind"] == "fit":
        for target, fams in data["models"].items():
            for family, d in fams.items():
                out[_field(f"{target}_{family}")] = _mat_model(d, data["sample_time_s"])
        return out
    out["greybox"] = _mat_greybox(data)
    out["Td_model"] = _mat_model(data["td_model"], data["sample_time_s"])
    if data.get("tl_model") is not None:
        out["TL_model"] = _mat_model(data["tl_model"], data["sample_time_s"])
    return out


def _mat_model(d: Mapping[str, Any], ts: float | None) -> dict[str, Any]:
    """One black-box model as a MATLAB struct (``idpoly``'s arguments for the polynomial
    forms, term tables for NARX, weights and scaling for the network)."""
    if d.get("family") == "governor":
        return {_field(k): _mat_value(v) for k, v in d.items()}
    common = {
        "Family": d["family"],
        "Ts": _number(ts),
        "InputName": _cell([i["name"] for i in d["inputs"]]),
        "InputUnit": _cell([i["unit"] for i in d["inputs"]]),
        "OutputName": d["output"]["name"],
        "OutputUnit": d["output"]["unit"],
        "Equation": d["equation"],
    }
    if "coefficients" in d:
        return {**common, **_mat_polynomial(d)}
    if "terms" in d:
        return {
            **common,
            "Terms": _cell([t["term"] for t in d["terms"]]),
            "Coefficients": np.array([t["value"] for t in d["terms"]], dtype=float)[:, None],
            "CoefficientUnits": _cell([t["unit"] for t in d["terms"]]),
            "TermSignal": np.array(d["term_signal"], dtype=float),
            "TermLag": np.array(d["term_lag"], dtype=float),
            "MaxLag": float(d["max_lag"]),
            "NoiseVariance": _number(d["noise_variance"]),
            "Usage": "y(k) = sum over rows m of Coefficients(m) * prod over columns c with "
            "TermSignal(m,c) >= 0 of s(k - TermLag(m,c)), s the output for TermSignal 0, "
            "input j for TermSignal j; the first MaxLag outputs from the measurement",
        }
    return {
        **common,
        "Weights": _cell([np.array(layer["W"], dtype=float) for layer in d["layers"]]),
        "Biases": _cell([np.array(layer["b"], dtype=float)[:, None] for layer in d["layers"]]),
        "Activation": _cell([layer["activation"] for layer in d["layers"]]),
        "RegressorName": _cell([r["name"] for r in d["regressors"]]),
        "RegressorLag": np.array([r["lag"] for r in d["regressors"]], dtype=float),
        "RegressorOffset": np.array([r["offset"] for r in d["regressors"]], dtype=float),
        "RegressorScale": np.array([r["scale"] for r in d["regressors"]], dtype=float),
        "OutputOffset": d["output_offset"],
        "OutputScale": d["output_scale"],
        "MaxLag": float(d["max_lag"]),
        "Usage": "h = (r - RegressorOffset') ./ RegressorScale'; for each layer i, h = "
        "Weights{i} * h + Biases{i}, then its Activation; y = OutputOffset + OutputScale * h",
    }


def _mat_polynomial(d: Mapping[str, Any]) -> dict[str, Any]:
    """The polynomial model as ``idpoly(A, B, C, D, F, NoiseVariance, Ts)`` takes it: B and F
    one row per input, padded with trailing zeros (no change to a polynomial in q^-1)."""
    return {
        "A": np.array(d["A"], dtype=float),
        "B": _rows(d["B"]),
        "C": np.array(d["C"], dtype=float),
        "D": np.array(d["D"], dtype=float),
        "F": _rows(d["F"]),
        "nk": np.array(d["nk"], dtype=float),
        "NoiseVariance": _number(d["noise_variance"]),
        "k": _number(d["k"]),
        "InputOffset": np.array(d["u0"], dtype=float),
        "OutputOffset": float(d["y0"]),
        "DeviationEquation": d["deviation_equation"],
        "CoefficientName": _cell([c["name"] for c in d["coefficients"]]),
        "CoefficientValue": np.array([c["value"] for c in d["coefficients"]], dtype=float),
        "CoefficientUnit": _cell([c["unit"] for c in d["coefficients"]]),
        "CoefficientStdError": np.array(
            [_number(c["std_error"]) for c in d["coefficients"]], dtype=float
        ),
        "Usage": "m = idpoly(A, B, C, D, F, NoiseVariance, Ts, 'InputName', InputName, "
        "'OutputName', OutputName); y = OutputOffset + sim(m, u - InputOffset)",
    }


def _mat_greybox(data: Mapping[str, Any]) -> dict[str, Any]:
    """The complete model's parameters, estimates, tables, correction and effects as nested
    structs (field names from the parameter names, non-word characters as ``_``)."""
    return {
        "Method": data["method"],
        "TrainedOn": _cell(data["trained_on"]),
        "Parameters": {
            _field(n): {
                "Value": _number(p["value"]),
                "Unit": p["unit"],
                "StdError": _number(p.get("std_error")),
                "Status": p["status"],
            }
            for n, p in data["parameters"].items()
        },
        "Estimates": {
            _field(n): {
                "Name": n,
                "Value": _number(e["value"]),
                "Unit": e["unit"],
                "StdError": _number(e["std_error"]),
                "Initial": _number(e["initial"]),
                "Bounds": np.array([_number(b) for b in e["bounds"]], dtype=float),
                "Identifiable": bool(e["identifiable"]),
            }
            for n, e in data["estimates"].items()
        },
        "Efficiency": {
            n: {
                "Table": np.array(t["value"], dtype=float),
                "RowName": t["rows"]["name"],
                "Rows": np.array(t["rows"]["value"], dtype=float),
                "RowUnit": t["rows"]["unit"],
                "ColumnName": t["columns"]["name"],
                "Columns": np.array(t["columns"]["value"], dtype=float),
                "ColumnUnit": t["columns"]["unit"],
                "Status": t["status"],
            }
            for n, t in data["efficiency"].items()
        },
        "PumpMapCorrection": {
            _field(k): _mat_value(v) for k, v in data["pump_map_correction"].items()
        },
        "Effects": {
            _field(e["name"]): {_field(k): _number(v) for k, v in e["values_si"].items()}
            for e in data["effects"]
        },
        "Warnings": _cell(data["warnings"]),
    }


def _mat_value(v: Any) -> Any:
    """A JSON value as savemat takes it: None as NaN, lists of text as cells."""
    if v is None:
        return float("nan")
    if isinstance(v, list):
        if v and all(isinstance(x, str) for x in v):
            return _cell(v)
        return np.array([_mat_value(x) for x in v], dtype=float) if v else np.zeros((0, 0))
    if isinstance(v, dict):
        return {_field(k): _mat_value(x) for k, x in v.items()}
    return v


def _cell(items: list) -> np.ndarray:
    """A MATLAB cell array (1, n)."""
    out = np.empty((1, len(items)), dtype=object)
    for i, x in enumerate(items):
        out[0, i] = x
    return out


def _rows(polys: list[list[float]]) -> np.ndarray:
    """Polynomials in q^-1 as the rows of one matrix, padded with trailing zeros."""
    width = max(len(p) for p in polys)
    return np.array([list(p) + [0.0] * (width - len(p)) for p in polys], dtype=float)


def _number(v: Any) -> float:
    return float("nan") if v is None else float(v)


def _field(name: str) -> str:
    """A MATLAB field name: non-word characters as ``_``, a leading letter."""
    text = re.sub(r"\W", "_", str(name)).strip("_") or "x"
    return text if text[0].isalpha() else f"x{text}"
