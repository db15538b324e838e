"""End to end through the CLI: ``hstid greybox --method ml`` and ``hstid observe --method ml`` on
short virtual campaigns with drawn plants.

Three seeds, each its own drawn plant (``--plant-variation 1``), runs 9 (training, low gear),
5 (low gear), 11 and 12 (high gear) at 40 % of their length. Nothing in the estimator was
chosen on these seeds. What holds: the observer with the estimated parameters and noises
predicts the held-out pressure one step ahead with a
calibrated band. What does not (strict xfail, the measured numbers in the reason): the
physical parameters against the truth and the held-out TL fit.
"""

from __future__ import annotations

import json
import statistics

import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.io.artifacts import read_artifact

pytestmark = pytest.mark.slow

SEEDS = (41, 42, 43)
RUNS = ("run_09", "run_05", "run_11", "run_12")
TRAIN = "run_09"
HELD_OUT = ("run_05", "run_11", "run_12")


def _app():
    return app


def _invoke(args: list[str]) -> None:
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """Per seed: the greybox JSON, the observe JSON, the true parameters of run 9's gear."""
    out = {}
    for seed in SEEDS:
        base = tmp_path_factory.mktemp(f"seed{seed}")
        args = [
            "simulate",
            "--seed",
            str(seed),
            "--out",
            str(base / "c"),
            "--duration-scale",
            "0.4",
            "--plant-variation",
            "1",
        ]
        _invoke(args + [a for r in RUNS for a in ("--run", r)])
        files = [str(base / "c" / f"{r}.csv") for r in RUNS]
        w = base / "w"
        _invoke(
            [
                "greybox",
                *files,
                "--train",
                TRAIN,
                "--method",
                "ml",
                "-w",
                str(w),
                "--json",
                str(base / "g.json"),
            ]
        )
        _invoke(
            [
                "observe",
                *files,
                "--train",
                TRAIN,
                "--method",
                "ml",
                "-w",
                str(w),
                "--json",
                str(base / "o.json"),
            ]
        )
        truth = read_artifact(base / "c" / "truth.h5", "truth")
        gear = truth.attrs["runs"][TRAIN]["gear"]
        out[seed] = (
            json.loads((base / "g.json").read_text()),
            json.loads((base / "o.json").read_text()),
            truth.attrs["true_params"][gear],
        )
    return out


def test_the_observer_reuses_the_ml_estimate(reports):
    for g, o, _ in reports.values():
        assert g["method"] == "ml"  # its time: scripts/bench_observe.py
        assert o["parameters"].endswith("greybox.h5")


def test_the_observer_predicts_the_held_out_pressure_with_a_calibrated_band(reports):
    # Measured: one-step p fit 85.8-98.8 %, 2σ coverage 0.81-1.00 (median per seed 0.994-1.000).
    for _, o, _ in reports.values():
        runs = [o["runs"][r] for r in HELD_OUT]
        assert all(s["p"] >= 80.0 for s in runs), runs
        assert statistics.median(s["p_coverage_2sigma"] for s in runs) >= 0.95, runs


def _capacitance(p: dict) -> tuple[float, float | None]:
    """V/β [m³/Pa] and its standard error from the greybox JSON's V (β fixed)."""
    beta = p["beta"]["value"]
    se = p["V"]["std_error"]
    return p["V"]["value"] / beta, None if se is None else se / beta


def test_every_physical_estimate_covers_the_truth_or_says_it_is_not_identifiable(reports):
    # The robust (sandwich) standard errors: on these plants the stochastic model is an
    # approximation, and the Fisher information alone puts V/beta 10 sigma from the truth.
    for g, _, true in reports.values():
        p = g["params"]
        checked = {"V_over_beta": (*_capacitance(p), true["V"]["value"] / true["beta"]["value"])}
        checked |= {
            n: (p[n]["value"], p[n]["std_error"], true[n]["value"])
            for n in ("J_mw", "mu_m", "mu_p")
        }
        for name, (value, se, truth) in checked.items():
            key = "V" if name == "V_over_beta" else name
            if not p[key].get("identifiable", True):
                continue
            assert se is not None and abs(value - truth) <= 2.0 * se, (name, value, se, truth)


def _ratios(g: dict, true: dict) -> dict[str, float]:
    p = g["params"]
    ratio = {n: p[n]["value"] / true[n]["value"] for n in ("J_mw", "mu_m")}
    ratio["V"] = _capacitance(p)[0] / (true["V"]["value"] / true["beta"]["value"])
    return ratio


@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured (estimate / truth, seeds 41 / 42 / 43): V/beta 1.19 / 1.17 / 1.24, "
        "J_mw 1.53 / 7.55 / 13.1, mu_m 4.67 / 21.7 / 5.52: with TL and Td unknown inputs, J_mw "
        "and mu_m trade with them (reported not identifiable but on seed 41's J_mw) "
        "(docs/observer.md, 'Parameters by maximum likelihood')"
    ),
)
def test_physical_parameters_within_the_targets(reports):
    for g, _, true in reports.values():
        ratio = _ratios(g, true)
        assert (
            abs(ratio["V"] - 1.0) <= 0.2
            and abs(ratio["J_mw"] - 1.0) <= 0.2
            and abs(ratio["mu_m"] - 1.0) <= 0.3
        ), ratio


@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured held-out TL fit against the true TL, median per seed 41 / 42 / 43: "
        "-42 % / -1026 % / -221 %: TL's level follows the estimated friction (docs/observer.md)"
    ),
)
def test_observer_tl_median_held_out_fit_reaches_80_percent(reports):
    for _, o, _ in reports.values():
        assert statistics.median(o["runs"][r]["T_L"] for r in HELD_OUT) >= 80.0
