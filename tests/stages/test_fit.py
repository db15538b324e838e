"""``hstid fit`` and ``hstid io-fit`` through the CLI (fast parts; the campaign-wide checks are slow)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.io.artifacts import file_sha256, read_artifact
from hstid.stages import read_run
from hstid.estimators.families import experiment_of
from hstid.stages.fit import read_fit_report
from hstid.validation.metrics import compare

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"
TANKS = ROOT / "datasets" / "cascaded_tanks" / "dataBenchmark.mat"
runner = CliRunner()


def test_fit_writes_scores_models_plots_and_lineage(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    out = tmp_path / "fit.json"
    result = runner.invoke(
        app, ["fit", *files, "-w", str(tmp_path / "w"), "--models", "arx,armax", "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["train"] == ["run_09"]
    for run in ("run_05", "run_09"):
        for target in ("T_d", "T_L"):
            for family in ("arx", "armax"):
                score = data["scores"][run][target][family]
                assert score["mode"] == "simulation" and score["initial"] == "measured"
                assert (score["fit_percent"] is None) == (not score["stable"])
    armax = data["scores"]["run_05"]["T_d"]["armax"]
    assert armax["stable"] and armax["fit_percent"] > 50
    assert data["models"]["T_d"]["armax"]["orders"]["na"] == 3  # [fit.armax] of the bundled config
    assert {c["input"] for c in data["sanity"]["T_d"]["armax"]} == {"D_p", "dp"}
    assert all(Path(p).exists() for p in data["plots"])
    art = read_artifact(
        tmp_path / "w" / "run_09" / "fit-arx-armax.h5", "fit"
    )  # not [fit] models: named by the set
    assert any(k.startswith("models/T_d/armax/") for k in art.datasets)
    assert (
        art.units["models/T_d/armax/normalisation/u_mean"] == "m^3/rad,Pa"
    )  # one SI unit per input
    assert art.units["models/T_d/armax/normalisation/y_scale"] == "N*m"
    assert sorted(Path(p.path).name for p in art.parents) == ["torque.h5", "torque.h5"]
    assert "Td: free-run fit %" in result.stdout


def _fit(files, work, config, *extra):
    out = work / "fit.json"
    result = runner.invoke(
        app, ["fit", *files, "-w", str(work), "-c", str(config), "--json", str(out), *extra]
    )
    assert result.exit_code == 0, result.output
    return json.loads(out.read_text()), result


def test_fit_is_reused_when_up_to_date_and_a_family_subset_never_replaces_the_default_fit(tmp_path):
    files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    work = tmp_path / "w"
    text = (ROOT / "configs" / "valmet-840.toml").read_text()
    assert (
        'models = ["arx", "armax", "oe", "narx", "nn"]' in text
        and "[fit.arx]\nna = 3\n" in text
        and "epochs = 300" in text
    )
    config = tmp_path / "machine.toml"
    config.write_text(
        text.replace('models = ["arx", "armax", "oe", "narx", "nn"]', 'models = ["arx", "oe"]')
    )

    full, res = _fit(files, work, config)  # the config's families -> fit.h5
    default = work / "run_09" / "fit.h5"
    assert (
        full["skipped"] is False
        and full["artifact"] == str(default)
        and sorted(full["models"]["T_d"]) == ["arx", "oe"]
    )
    again, res = _fit(files, work, config)
    assert (
        again["skipped"] is True
        and "fit: up to date, skipped" in res.stdout
        and "Td: free-run fit %" in res.stdout
    )
    assert {k: v for k, v in again.items() if k != "skipped"} == {
        k: v for k, v in full.items() if k != "skipped"
    }
    assert all(Path(p).exists() for p in again["plots"])
    # The models rebuilt from the stored arrays simulate as the fitted ones did.
    reused = read_fit_report(default)
    e = experiment_of(read_run(work / "run_05" / "torque.h5"), reused.inputs["T_d"], "T_d")
    c = compare(reused.fitted["T_d"]["oe"], e.u, e.y, mode="simulation", initial="measured")
    assert c.fit_percent == pytest.approx(
        full["scores"]["run_05"]["T_d"]["oe"]["fit_percent"], rel=1e-12
    )

    sha = file_sha256(default)
    arx, _ = _fit(files, work, config, "--models", "arx")  # another set: beside it, not over it
    assert (
        arx["skipped"] is False
        and arx["artifact"] == str(work / "run_09" / "fit-arx.h5")
        and list(arx["models"]["T_d"]) == ["arx"]
    )
    assert file_sha256(default) == sha and (work / "run_09" / "plots-arx").is_dir()
    assert {
        k.split("/")[2] for k in read_artifact(default, "fit").datasets if k.startswith("models/")
    } == {"arx", "oe"}
    assert _fit(files, work, config)[0]["skipped"] is True
    assert (
        arx["scores"]["run_05"]["T_d"]["arx"] == full["scores"]["run_05"]["T_d"]["arx"]
    )  # the same model either way

    # An edit of a family not fitted reruns nothing; of one fitted, recomputes; --force always does.
    config.write_text(config.read_text().replace("epochs = 300", "epochs = 299"))
    assert _fit(files, work, config, "--models", "arx")[0]["skipped"] is True
    config.write_text(config.read_text().replace("[fit.arx]\nna = 3\n", "[fit.arx]\nna = 2\n"))
    changed, _ = _fit(files, work, config, "--models", "arx")
    assert changed["skipped"] is False and changed["models"]["T_d"]["arx"]["orders"]["na"] == 2
    assert _fit(files, work, config, "--models", "arx", "--force")[0]["skipped"] is False
    assert _fit(files, work, config, "--models", "arx")[0]["skipped"] is True


def test_a_fit_scoring_other_runs_goes_beside_the_earlier_fit_never_over_it(tmp_path):
    work = tmp_path / "w"
    config = tmp_path / "machine.toml"
    config.write_text((ROOT / "configs" / "valmet-840.toml").read_text())
    first_files = [str(DATA / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    first, _ = _fit(first_files, work, config, "--models", "arx")
    earlier = work / "run_09" / "fit-arx.h5"
    assert first["artifact"] == str(earlier)
    sha = file_sha256(earlier)

    other, res = _fit(
        [str(DATA / f"run_{k:02d}.csv.gz") for k in (7, 9)], work, config, "--models", "arx"
    )
    beside = Path(other["artifact"])
    assert other["skipped"] is False and beside.parent == earlier.parent
    assert beside.name.startswith("fit-arx-") and beside.name != earlier.name
    assert file_sha256(earlier) == sha and str(beside) in res.stderr
    assert sorted(other["scores"]) == ["run_07", "run_09"]
    assert sorted({s.run for s in read_fit_report(earlier).scores}) == ["run_05", "run_09"]
    # The same call as before finds its own artifact again, and so does the other.
    assert _fit(first_files, work, config, "--models", "arx")[0]["artifact"] == str(earlier)
    again, _ = _fit(
        [str(DATA / f"run_{k:02d}.csv.gz") for k in (7, 9)], work, config, "--models", "arx"
    )
    assert again["skipped"] is True and again["artifact"] == str(beside)


def test_fit_help_says_where_a_family_subset_goes_and_when_a_fit_is_reused():
    result = runner.invoke(app, ["fit", "--help"], env={"COLUMNS": "200"})
    assert result.exit_code == 0
    text = " ".join(result.stdout.split())
    assert (
        "W/<train>/fit.h5 for the families of [fit] models" in text and "fit-<families>.h5" in text
    )
    assert "is reused, not recomputed" in text and "--force" in text


def test_fit_refuses_an_unknown_training_run_or_family(tmp_path):
    files = [str(DATA / "run_05.csv.gz")]
    result = runner.invoke(app, ["fit", *files, "-w", str(tmp_path / "w"), "--models", "arx"])
    assert (
        result.exit_code == 2
        and "training run 'run_09' is not among the runs given" in result.stderr
    )
    result = runner.invoke(
        app, ["fit", *files, "-w", str(tmp_path / "v"), "--train", "run_05", "--models", "svm"]
    )
    assert result.exit_code == 2 and "unknown model family 'svm'" in result.stderr
    assert not (tmp_path / "v").exists()  # refused before any stage ran
    result = runner.invoke(
        app, ["fit", *files, "-w", str(tmp_path / "w"), "--train", "run_05", "--models", "arx,arx"]
    )
    assert (
        result.exit_code == 2
        and "'arx' is named twice in 'arx,arx': list each family once" in result.stderr
    )
    assert len(result.stderr.strip().splitlines()) == 1


def test_io_fit_on_the_cascaded_tanks_benchmark(tmp_path):
    assert file_sha256(TANKS) == "cb2f88d4388be4d3f2a24c6402fba804976aac5f2e1f26cda59ea0a38d016eab"
    out = tmp_path / "tanks.json"
    args = [
        "io-fit",
        str(TANKS),
        "--input",
        "uEst",
        "--output",
        "yEst",
        "--test-input",
        "uVal",
        "--test-output",
        "yVal",
    ]
    result = runner.invoke(
        app, [*args, "--models", "arx", "--na", "3", "--nb", "3", "--nk", "1", "--json", str(out)]
    )
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    # The benchmark's README: a least-squares ARX(3,3) simulated from the validation start gives about 0.65 V.
    assert scores["arx"]["sim_rms"] == pytest.approx(0.65, abs=0.03)
    assert 0 < scores["arx"]["fit_percent"] < 100


def test_io_fit_split_and_errors(tmp_path):
    rng = np.random.default_rng(0)
    u = rng.standard_normal(600)
    y = np.zeros(600)
    for k in range(2, 600):
        y[k] = 1.5 * y[k - 1] - 0.7 * y[k - 2] + 0.5 * u[k - 1]
    path = tmp_path / "bench.csv"
    path.write_text("u,y\n" + "\n".join(f"{a},{b}" for a, b in zip(u, y)))
    out = tmp_path / "s.json"
    result = runner.invoke(
        app,
        [
            "io-fit",
            str(path),
            "--input",
            "u",
            "--output",
            "y",
            "--split",
            "400",
            "--models",
            "arx,oe",
            "--json",
            str(out),
        ],
    )
    assert result.exit_code == 0, result.output
    scores = json.loads(out.read_text())
    # Noise-free ARX data: only the detrending by the estimation means (not exactly consistent
    # with the static gain on a finite record) keeps this from 100 %.
    assert scores["arx"]["fit_percent"] > 99.5
    for bad, message in [
        (["--input", "v", "--output", "y", "--split", "400"], "column 'v': no such column"),
        (["--input", "u", "--output", "y"], "say how to split the data"),
        (["--input", "u", "--output", "y", "--split", "9000"], "--split 9000 must lie between"),
        (
            ["--input", "u", "--output", "y", "--estimate", "0:300", "--test", "x"],
            "sample range must look like A:B",
        ),
    ]:
        result = runner.invoke(app, ["io-fit", str(path), *bad])
        assert result.exit_code == 2 and message in result.stderr, result.stderr
