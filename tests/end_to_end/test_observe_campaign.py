"""End to end through the CLI: ``hstid observe`` on short virtual campaigns with drawn plants.

Three seeds, each its own drawn plant (``--plant-variation 1``): run_09 (training, low gear),
run_05 (low gear), run_10 and run_12 (high gear) held out, 30 % of their length. The settings
of ``[observer]`` were chosen from the physics and looked at on the bundled campaign and on
seeds 21 and 22 only; these seeds are others. The truth (true TL) is read by the stage from
the truth.h5 beside the files, as a user's campaign folder would have it.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytestmark = pytest.mark.slow

SEEDS = (31, 32, 33)
RUNS = ("run_09", "run_05", "run_10", "run_12")
TRAIN = "run_09"
HELD_OUT = ("run_05", "run_10", "run_12")


def _app():
    from hstid.cli import app

    return app


def _campaign(folder: Path, seed: int) -> list[str]:
    args = [
        "simulate",
        "--campaign",
        "thesis",
        "--seed",
        str(seed),
        "--out",
        str(folder),
        "--duration-scale",
        "0.3",
        "--plant-variation",
        "1",
    ]
    for r in RUNS:
        args += ["--run", r]
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output
    return [str(p) for p in sorted(folder.glob("run_*.csv"))]


def _observe(
    files: list[str], workdir: Path, out: Path, measure: str, plots: Path | None = None
) -> dict:
    args = [
        "observe",
        *files,
        "--train",
        TRAIN,
        "--workdir",
        str(workdir),
        "--measure",
        measure,
        "--json",
        str(out),
    ]
    if plots is not None:
        args += ["--plots", str(plots)]
    r = CliRunner().invoke(_app(), args)
    assert r.exit_code == 0, r.output
    return json.loads(out.read_text())


@pytest.fixture(scope="module")
def reports(tmp_path_factory):
    """Per seed: the JSON of ``--measure p,n_p,n_m`` and of ``--measure n_p,n_m``, and the workdir."""
    out = {}
    for seed in SEEDS:
        base = tmp_path_factory.mktemp(f"seed{seed}")
        files = _campaign(base / "c", seed)
        w = base / "w"
        full = _observe(files, w, base / "all.json", "p,n_p,n_m", plots=base / "plots")
        speeds = _observe(files, w, base / "speeds.json", "n_p,n_m")
        out[seed] = (full, speeds, w, base)
    return out


def _held_out(report: dict, key: str) -> list[float]:
    return [report["runs"][r][key] for r in HELD_OUT]


def test_json_contract_artifacts_and_plots(reports):
    from hstid.io.artifacts import read_artifact

    for seed, (full, speeds, w, base) in reports.items():
        assert full["measure"] == ["p", "n_p", "n_m"] and speeds["measure"] == ["n_p", "n_m"]
        for report, mode in ((full, "one-step prediction"), (speeds, "filtered")):
            assert sorted(report["runs"]) == sorted(RUNS)
            for r in report["runs"].values():
                assert {"p", "p_rmse_bar", "p_coverage_2sigma", "T_L"} <= set(r)
                assert r["p_mode"] == mode and r["T_L_reference"] == "truth"
        art = read_artifact(w / "run_05" / "observe.h5", "observe")
        assert art.attrs["measure"] == ["n_p", "n_m"]  # the last call wrote it
        assert {
            "smoothed/T_L",
            "smoothed/T_L_std",
            "filtered/p_std",
            "predicted/p",
            "innovations/n_m",
        } <= set(art.datasets)
        assert np.all(np.isnan(art.datasets["innovations/p"]))  # the virtual sensor never saw p
        parents = {Path(p.path).name for p in art.parents}
        assert {"torque.h5", "ingest.h5", "greybox.h5", "truth.h5"} <= parents
        assert sorted(p.name for p in (base / "plots").glob("*.png")) == [
            f"observe_{r}.png" for r in sorted(RUNS)
        ]


def test_with_all_sensors_the_one_step_pressure_is_good(reports):
    fits = [f for full, *_ in reports.values() for f in _held_out(full, "p")]
    assert np.median(fits) >= 85.0, fits


def test_speeds_alone_report_the_pressure_level_not_observable(reports):
    for full, speeds, *_ in reports.values():
        for r in RUNS:
            assert (
                "not observable: p" in speeds["runs"][r]["observability"]
                or "weakly observable" in speeds["runs"][r]["observability"]
            )
            assert "observable: omega_p, omega_m, p, T_L, T_d" in full["runs"][r]["observability"]


def test_with_speeds_alone_the_pressure_band_covers_the_measured_pressure(reports):
    # pooled over held-out runs and seeds, weighted equally per run
    cover = [
        c for _, speeds, *_ in reports.values() for c in _held_out(speeds, "p_coverage_2sigma")
    ]
    assert np.mean(cover) >= 0.90, cover


@pytest.mark.xfail(
    strict=True,
    reason="measured on seeds 31-33: held-out TL fit against the true TL -825 % to -58 % (median -173 "
    "%); the smoothed TL is "
    "100-260 N·m below the truth, (mu_m estimated - mu_m true)·omega_m: the grey-box estimate with the "
    "consistent TL leaves "
    "the motor friction mu_m (and J_mw) unidentified, and TL and mu_m·omega_m are one torque to the "
    "observer. With the true "
    "plant parameters the same observer reaches 43-86 % (median 64 %; high-gear stumps are the worst)",
)
def test_with_all_sensors_tl_tracks_the_true_ground_torque(reports):
    fits = [f for full, *_ in reports.values() for f in _held_out(full, "T_L")]
    assert np.median(fits) >= 80.0, fits
