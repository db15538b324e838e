"""Campaign proofs of ``hstid discover``: effects hidden in the virtual forwarder, found through the CLI.

Four short runs (run_09, run_05 low gear; run_11, run_12 high gear, 40 % of their length),
trained on run_09 and run_12, seed fixed. The truth is read here only, never by discovery.
Tolerance of a recovered parameter: ±25 %. Gap shrink: the held-out median
pressure fit's gap to the complete model with the true effects switched on (at its best:
``bench_discover.truth_fit``) must shrink by at least half, signed
(``bench_discover.gap_halved``: where the nominal model already beats the truth model, the
accepted model must widen the lead by half).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
from bench_discover import gap_halved, truth_fit  # noqa: E402  (scripts/, put on the path above)

pytestmark = pytest.mark.slow

RUNS = ("run_09", "run_05", "run_11", "run_12")


def _campaign(tmp_path: Path, effects: list[str], seed: int = 1) -> Path:
    args = [
        "simulate",
        "--campaign",
        "thesis",
        "--seed",
        str(seed),
        "--out",
        str(tmp_path / "c"),
        "--duration-scale",
        "0.4",
    ]
    for e in effects:
        args += ["--effect", e]
    for r in RUNS:
        args += ["--run", r]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return tmp_path / "c"


def _discover(tmp_path: Path, folder: Path) -> dict:
    out = tmp_path / "report.json"
    files = [str(p) for p in sorted(folder.glob("run_*.csv"))]
    r = CliRunner().invoke(
        app,
        [
            "discover",
            *files,
            "--train",
            "run_09,run_12",
            "--workdir",
            str(tmp_path / "w"),
            "--json",
            str(out),
            "--plots",
            str(tmp_path / "plots"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "w" / "run_09+run_12" / "discover.h5").exists()
    assert sorted(p.name for p in (tmp_path / "plots").glob("*.png")) == [
        "discover_run_05.png",
        "discover_run_11.png",
    ]
    return json.loads(out.read_text())


def _param(report: dict, name: str, param: str) -> float:
    return next(c for c in report["candidates"] if c["name"] == name)["params"][param]["value"]


_SAG_EXTRA = pytest.mark.xfail(
    strict=True,
    reason="the sag is named and recovered (-12 %), then a leakage is accepted too: it closes half the held-out "
    "pressure error the sag leaves (docs/results.md)",
)


@pytest.mark.parametrize(
    "spec, param, true",
    [
        ("leakage:coeff=3e-11", "coeff", 3e-11),
        ("relief_valve:p_crack_bar=260", "p_crack_bar", 260.0),
        (
            "pressure_override:p_set_bar=250",
            "p_set_bar",
            250.0,
        ),  # told from a relief valve by the motor speed
        ("swashplate_lag:tau=0.15,rate=1e12", "tau", 0.15),  # told from a delay
        ("delay:time=0.08", "time", 0.08),  # told from a swashplate lag
        pytest.param("displacement_sag:per_bar=5e-4", "per_bar", 5e-4, marks=_SAG_EXTRA),
    ],
)
def test_hidden_effect_is_named_recovered_and_closes_the_gap(tmp_path, spec, param, true):
    folder = _campaign(tmp_path, [spec])
    rep = _discover(tmp_path, folder)
    name = spec.split(":")[0]
    assert _param(rep, name, param) == pytest.approx(true, rel=0.25)
    fit_truth = truth_fit(
        folder,
        tmp_path / "w",
        [spec],
        starts=[rep["final"]["estimates"], rep["nominal"]["estimates"]],
    )
    before, after = rep["fit_before"]["p"], rep["fit_after"]["p"]
    assert gap_halved(before, after, fit_truth), (before, after, fit_truth)
    assert rep["accepted"] == [name]


def test_two_hidden_effects_are_both_found(tmp_path):
    """A relief valve and a swashplate lag hidden at once: both named, both recovered, the gap halved."""
    specs = ["relief_valve:p_crack_bar=260", "swashplate_lag:tau=0.15,rate=1e12"]
    folder = _campaign(tmp_path, specs)
    rep = _discover(tmp_path, folder)
    assert sorted(rep["accepted"]) == ["relief_valve", "swashplate_lag"]
    assert _param(rep, "relief_valve", "p_crack_bar") == pytest.approx(260.0, rel=0.25)
    assert _param(rep, "swashplate_lag", "tau") == pytest.approx(0.15, rel=0.25)
    fit_truth = truth_fit(
        folder,
        tmp_path / "w",
        specs,
        starts=[rep["final"]["estimates"], rep["nominal"]["estimates"]],
    )
    assert gap_halved(rep["fit_before"]["p"], rep["fit_after"]["p"], fit_truth), (
        rep["fit_before"],
        rep["fit_after"],
        fit_truth,
    )


@pytest.mark.xfail(
    strict=True,
    reason="two flow losses at high pressure: the relief valve is found (259 bar), the leakage is not; "
    "with the valve in, its fit shrinks to nothing on this campaign's poor nominal motor speed (docs/results.md)",
)
def test_leakage_and_relief_valve_hidden_at_once_are_both_found(tmp_path):
    rep = _discover(
        tmp_path, _campaign(tmp_path, ["leakage:coeff=3e-11", "relief_valve:p_crack_bar=260"])
    )
    assert sorted(rep["accepted"]) == ["leakage", "relief_valve"]
    assert _param(rep, "relief_valve", "p_crack_bar") == pytest.approx(260.0, rel=0.25)
    assert _param(rep, "leakage", "coeff") == pytest.approx(3e-11, rel=0.25)


def test_nothing_hidden_nothing_accepted(tmp_path):
    rep = _discover(tmp_path, _campaign(tmp_path, []))
    assert rep["accepted"] == []
    assert rep["signature"] and "no candidate explains the residual" in rep["signature"]
    assert rep["fit_after"] == rep["fit_before"]


def test_motor_coulomb_friction_is_reported_not_identifiable(tmp_path):
    rep = _discover(tmp_path, _campaign(tmp_path, ["coulomb_friction:motor=80"]))
    assert rep["accepted"] == []
    cf = next(c for c in rep["candidates"] if c["name"] == "coulomb_friction")
    assert cf["identifiable"] is False and not cf["accepted"] and "6.4.2" in cf["reason"]
    assert any("coulomb_friction" in n and "not identifiable" in n for n in rep["notes"])
