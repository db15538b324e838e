"""``hstid export``: saved models in plain SI terms. The exported coefficients, simulated with
plain numpy on a run's SI inputs, give hstid's own free run (fast: two bundled runs cut to
20 s, a grey-box estimate of 4 evaluations)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from scipy.signal import lfilter
from typer.testing import CliRunner

from hstid.cli import app
from hstid.estimators.families import experiment_of
from hstid.estimators.narx import NarxModel
from hstid.estimators.neural import NeuralNarxModel
from hstid.estimators.scaling import Normalisation, ScaledModel
from hstid.estimators.si import in_si
from hstid.stages.apply import read_model
from hstid.stages.common import read_run

from conftest import short_bundled_runs, short_greybox_config

runner = CliRunner()

#: The fit of the families below (not the config's set, hence not fit.h5).
FIT = "fit-arx-armax-oe-narx.h5"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """A workdir with a fit of ARX, ARMAX, OE and NARX on run_09 and a complete model."""
    root = tmp_path_factory.mktemp("export")
    files = short_bundled_runs(root / "raw")
    w = root / "w"
    args = ["fit", *files, "-w", str(w), "--models", "arx,armax,oe,narx", "-q"]
    assert (r := runner.invoke(app, args)).exit_code == 0, r.output
    config = short_greybox_config(root)
    args = ["greybox", files[1], "-w", str(w), "-c", config, "-q"]
    assert (r := runner.invoke(app, args)).exit_code == 0, r.output
    return w


def _export(model: Path, *extra: str) -> dict:
    result = runner.invoke(app, ["export", str(model), "--out", "-", *extra])
    assert result.exit_code == 0, result.output
    return json.loads(result.stdout)


def _polynomial_free_run(d: dict, u: np.ndarray, y: np.ndarray, start: int) -> np.ndarray:
    """A(q) y = sum_j B_j(q) u_j + k from the exported A, B, k (F = 1), the first ``start``
    outputs from the measurement."""
    a, b = np.array(d["A"]), [np.array(bj) for bj in d["B"]]
    out = y.astype(float).copy()
    for k in range(start, len(y)):
        acc = d["k"] - sum(a[i] * out[k - i] for i in range(1, len(a)))
        for j, bj in enumerate(b):
            acc += sum(c * u[k - i, j] for i, c in enumerate(bj))
        out[k] = acc
    return out


def _narx_free_run(d: dict, u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """y(k) = sum_m c_m prod s(k - l) from the exported monomials."""
    names = [d["output"]["name"], *(i["name"] for i in d["inputs"])]
    out = y.astype(float).copy()
    for k in range(d["max_lag"], len(y)):
        total = 0.0
        for t in d["terms"]:
            term = t["value"]
            for name, lag in t["factors"]:
                j = names.index(name)
                term *= out[k - lag] if j == 0 else u[k - lag, j - 1]
            total += term
        out[k] = total
    return out


@pytest.mark.parametrize("family", ["arx", "armax", "narx"])
@pytest.mark.parametrize("target", ["T_d", "T_L"])
def test_the_exported_si_coefficients_simulate_as_hstid_does(work, family, target):
    data = _export(work / "run_09" / FIT)
    d = data["models"][target][family]
    assert data["sample_time_s"] == pytest.approx(0.01)
    saved = read_model(work / "run_09" / FIT)
    inputs = [i["name"] for i in d["inputs"]]
    assert inputs == saved.fit.inputs[target]
    e = experiment_of(read_run(work / "run_05" / "torque.h5"), inputs, target)
    model = saved.fit.fitted[target][family]
    ours = model.simulate(e.u, e.y)
    if family == "narx":
        theirs = _narx_free_run(d, e.u, e.y)
    else:
        assert d["equation"].startswith("A(q) y(t) = sum_j B_j(q)/F_j(q) u_j(t) + k")
        theirs = _polynomial_free_run(d, e.u, e.y, model.max_lag)
    # Rounding only: the recursion runs on SI numbers instead of normalised ones.
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-9 * np.ptp(ours))


def test_a_narx_export_reads_as_monomials_with_si_units(work):
    d = _export(work / "run_09" / FIT)["models"]["T_d"]["narx"]
    terms = {t["term"]: t for t in d["terms"]}
    assert "const" in terms and terms["const"]["unit"] == "N*m"
    assert all("(k" in name for name in terms if name != "const")
    units = {t["unit"] for t in d["terms"]}
    assert "N*m/Pa" in units or "N*m/(N*m*Pa)" in units or "N*m/(m^3/rad)" in units


def test_a_polynomial_export_gives_idpoly_arguments_in_a_mat_file(work, tmp_path):
    out = tmp_path / "fit.mat"
    result = runner.invoke(app, ["export", str(work / "run_09" / FIT), "--out", str(out)])
    assert result.exit_code == 0, result.output
    mat = scipy.io.loadmat(out, simplify_cells=True)
    assert mat["hstid"]["Format"] == "hstid.export/1" and mat["hstid"]["Ts"] == pytest.approx(0.01)
    m = mat["T_d_armax"]
    assert {"A", "B", "C", "D", "F", "nk", "Ts", "NoiseVariance", "InputOffset", "k"} <= set(m)
    assert m["B"].shape[0] == 2 and m["F"].shape[0] == 2 and m["C"][0] == 1.0
    assert list(m["InputName"]) == ["D_p", "dp"] and m["OutputUnit"] == "N*m"
    assert "idpoly(A, B, C, D, F, NoiseVariance, Ts" in m["Usage"]
    assert list(mat["T_L_narx"]["Terms"])[0] == "const"


def test_a_complete_model_export_has_parameters_with_units_sigma_and_status(work, tmp_path):
    data = _export(work / "run_09" / "greybox.h5")
    p = data["parameters"]
    assert p["J_mw"]["status"] == "estimated" and p["J_mw"]["unit"] == "kg*m^2"
    assert p["J_mw"]["std_error"] > 0 and p["beta"]["status"] == "fixed"
    assert p["V"]["status"].startswith("estimated as V_over_beta")
    assert {"eta_vp", "eta_vm"} <= set(data["efficiency"])
    assert data["efficiency"]["eta_vm"]["status"].startswith("estimated: the whole table")
    assert data["td_model"]["family"] == "narx" and data["td_model"]["terms"]
    out = tmp_path / "greybox.csv"
    result = runner.invoke(app, ["export", str(work / "run_09" / "greybox.h5"), "-o", str(out)])
    assert result.exit_code == 0, result.output
    rows = list(csv.DictReader(out.open()))
    j = next(r for r in rows if r["section"] == "parameter" and r["name"] == "J_mw")
    assert float(j["value"]) == pytest.approx(p["J_mw"]["value"]) and j["status"] == "estimated"
    mat = tmp_path / "greybox.mat"
    assert (
        runner.invoke(
            app, ["export", str(work / "run_09" / "greybox.h5"), "-o", str(mat)]
        ).exit_code
        == 0
    )
    g = scipy.io.loadmat(mat, simplify_cells=True)["greybox"]
    assert (
        g["Parameters"]["J_mw"]["Unit"] == "kg*m^2" and g["Efficiency"]["eta_vp"]["Table"].ndim == 2
    )


def test_export_refuses_what_is_not_a_model_in_one_line(work):
    result = runner.invoke(app, ["export", str(work / "run_09" / "torque.h5")])
    assert result.exit_code == 2
    assert "not a model; export takes a model artifact" in result.output
    result = runner.invoke(app, ["export", str(work / "run_09" / FIT), "--format", "xls"])
    assert result.exit_code == 2 and "unknown format 'xls'" in result.output


def test_a_network_export_evaluates_as_the_network_does():
    rng = np.random.default_rng(1)
    net = NeuralNarxModel(
        [rng.normal(size=(4, 5)), rng.normal(size=(1, 4))],
        [rng.normal(size=4), rng.normal(size=1)],
        u_mean=np.array([0.1, -0.2]),
        u_std=np.array([1.5, 0.7]),
        y_mean=0.3,
        y_std=2.0,
        ny=1,
        nu=[2, 2],
        nk=[0, 1],
        input_names=["D_p", "dp"],
        output_name="T_d",
    )
    norm = Normalisation(np.array([2e-5, 7e6]), np.array([3e-6, 2e6]), 1500.0, 80.0)
    model = ScaledModel(net, norm)
    u = np.column_stack([2e-5 + 3e-6 * rng.normal(size=300), 7e6 + 2e6 * rng.normal(size=300)])
    y = 1500 + 80 * rng.normal(size=300)
    d = in_si(
        model, {"D_p": "m^3/rad", "dp": "Pa", "T_d": "N*m"}, inputs=["D_p", "dp"], output="T_d"
    )
    out = y.copy()
    for k in range(d["max_lag"], len(y)):
        r = np.array(
            [
                out[k - g["lag"]]
                if g["signal"] == "T_d"
                else u[k - g["lag"], ["D_p", "dp"].index(g["signal"])]
                for g in d["regressors"]
            ]
        )
        h = (r - [g["offset"] for g in d["regressors"]]) / [g["scale"] for g in d["regressors"]]
        for layer in d["layers"]:
            h = np.array(layer["W"]) @ h + layer["b"]
            h = np.tanh(h) if layer["activation"] == "tanh" else h
        out[k] = d["output_offset"] + d["output_scale"] * h[0]
    np.testing.assert_allclose(out, model.simulate(u, y), rtol=1e-12, atol=1e-9)


def test_a_narx_with_products_expands_into_the_same_function():
    m = NarxModel(
        np.array([0.5, 0.2, -0.1, 0.05]),
        np.array([[0, -1], [1, -1], [0, 1], [1, 1]]),
        np.array([[1, -1], [0, -1], [1, 0], [1, 1]]),
        ny=1,
        nu=[2],
        nk=[0],
        degree=2,
        input_names=["dp"],
        output_name="T_d",
    )
    model = ScaledModel(m, Normalisation(np.array([7e6]), np.array([2e6]), 1500.0, 80.0))
    rng = np.random.default_rng(2)
    u = (7e6 + 2e6 * rng.normal(size=200))[:, None]
    y = 1500 + 80 * rng.normal(size=200)
    d = in_si(model, {"dp": "Pa", "T_d": "N*m"}, inputs=["dp"], output="T_d")
    assert {t["term"] for t in d["terms"]} >= {"const", "T_d(k-1)", "dp(k-1)^2", "T_d(k-1)*dp(k)"}
    ours = model.simulate(u, y)
    np.testing.assert_allclose(_narx_free_run(d, u, y), ours, rtol=0, atol=1e-9 * np.ptp(ours))


@pytest.mark.parametrize("target", ["T_d", "T_L"])
def test_an_output_error_export_in_deviation_form_simulates_as_hstid_does(work, target):
    d = _export(work / "run_09" / FIT)["models"][target]["oe"]
    assert d["deviation_equation"].startswith("A(q) (y(t) - y0)")
    saved = read_model(work / "run_09" / FIT)
    e = experiment_of(read_run(work / "run_05" / "torque.h5"), saved.fit.inputs[target], target)
    # From rest at the operating point (u0, y0): hstid's "zero" initial state.
    theirs = d["y0"] + sum(
        lfilter(bj, np.convolve(d["A"], fj), e.u[:, j] - d["u0"][j])
        for j, (bj, fj) in enumerate(zip(d["B"], d["F"]))
    )
    ours = saved.fit.fitted[target]["oe"].simulate(e.u)
    np.testing.assert_allclose(theirs, ours, rtol=0, atol=1e-9 * np.ptp(ours))
