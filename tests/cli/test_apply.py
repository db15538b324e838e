"""``hstid apply``: saved fit and grey-box models scored on runs without retraining (fast: two
bundled runs cut to 30 s)."""

from __future__ import annotations

import gzip
import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import default_config_path
from hstid.io.artifacts import file_sha256, read_artifact
from hstid.stages.common import recorded_config
from hstid.stages.greybox import read_complete_model, write_greybox_artifact

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "datasets" / "virtual-840"
runner = CliRunner()

#: Rows kept of each bundled run (1 kHz logger): the first 30 s.
ROWS = 30_000


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """Two short runs, a fit of ARX and one of ARMAX, and a complete model validated on both:
    the workdir, the files, the fits' and validate's JSON."""
    root = tmp_path_factory.mktemp("apply")
    files = []
    for k in (5, 9):
        with gzip.open(DATA / f"run_{k:02d}.csv.gz", "rt") as f:
            lines = [next(f) for _ in range(ROWS + 1)]
        files.append(root / f"run_{k:02d}.csv")
        files[-1].write_text("".join(lines))
    work = root / "w"
    fits = {}
    for family in ("arx", "armax"):
        out = root / f"fit-{family}.json"
        args = ["fit", *map(str, files), "-w", str(work), "--models", family, "--json", str(out)]
        result = runner.invoke(app, args)
        assert result.exit_code == 0, result.output
        fits[family] = json.loads(out.read_text())
    config = root / "small.toml"
    text = default_config_path().read_text()
    assert "max_evaluations = 60" in text
    config.write_text(text.replace("max_evaluations = 60", "max_evaluations = 8"))
    out = root / "validate.json"
    args = ["validate", *map(str, files), "-w", str(work), "-c", str(config), "--json", str(out)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    return {
        "root": root,
        "work": work,
        "files": [str(f) for f in files],
        "fits": fits,
        "validate": json.loads(out.read_text()),
    }


def _apply(model: Path, files: list[str], work: Path, *extra: str):
    return runner.invoke(app, ["apply", str(model), *files, "-w", str(work), *extra])


def test_a_fit_applied_to_a_run_scores_it_as_fit_did(trained, tmp_path):
    model = trained["work"] / "run_09" / "fit-armax.h5"
    out = tmp_path / "apply.json"
    # A new workdir: the run is prepared again and the model scored on it, not retrained.
    result = _apply(model, trained["files"][:1], tmp_path / "new", "--json", str(out))
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    ident = file_sha256(model)[:12]
    assert data["model"]["id"] == ident and data["model"]["kind"] == "fit"
    assert data["model"]["trained_on"] == ["run_09"] and data["model"]["stage"] == "fit"
    assert data["model"]["path"] == str(model)
    assert data["runs"] == {"run_05": trained["fits"]["armax"]["scores"]["run_05"]}
    art = read_artifact(tmp_path / "new" / "run_05" / f"apply-{ident}.h5", "apply")
    assert art.attrs["scores"] == data["runs"]["run_05"]
    assert art.units["T_d/armax"] == "N*m" and art.units["t"] == "s"
    assert [Path(p.path).name for p in art.parents] == ["fit-armax.h5", "torque.h5"]
    assert art.parents[0].sha256 == file_sha256(model)
    assert all(len(line) <= 80 for line in result.stdout.splitlines())


def test_a_complete_model_applied_to_a_run_scores_it_as_validate_did(trained, tmp_path):
    model = trained["work"] / "run_09" / "greybox.h5"
    out = tmp_path / "apply.json"
    plots = tmp_path / "plots"
    result = _apply(
        model, trained["files"][:1], tmp_path / "new", "--json", str(out), "--plots", str(plots)
    )
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    # The free-run and the k-step prediction scores (model, persistence and the black box
    # estimated on the training run, from what greybox.h5 stores of it) as validate gave them.
    expected = dict(trained["validate"]["run_05"])
    expected.pop("greybox_skipped")
    assert set(expected["prediction"]) == {"0.1", "0.5", "1.0"}
    assert expected["prediction"]["0.5"]["blackbox"] is not None
    assert data["model"]["kind"] == "greybox" and data["runs"] == {"run_05": expected}
    assert data["horizons_s"] == trained["validate"]["horizons_s"]
    assert "prediction:" not in result.stderr
    ident = data["model"]["id"]
    assert [p.name for p in plots.iterdir()] == [f"apply-{ident}_run_05.png"]
    art = read_artifact(tmp_path / "new" / "run_05" / f"apply-{ident}.h5", "apply")
    assert art.units["p"] == "Pa" and art.units["omega_m"] == "rad/s"
    assert art.units["prediction/horizon_0.5/blackbox"] == "Pa"
    assert art.attrs["scores"] == data["runs"]["run_05"]
    assert art.attrs["prediction"] == {"run_05": expected["prediction"]}
    assert [Path(p.path).name for p in art.parents] == ["greybox.h5", "torque.h5", "ingest.h5"]
    assert "k-step prediction" in result.stdout
    assert all(len(line) <= 80 for line in result.stdout.splitlines())


def test_a_complete_model_predicts_over_the_horizons_asked_for(trained, tmp_path):
    model = trained["work"] / "run_09" / "greybox.h5"
    result = _apply(model, trained["files"], tmp_path / "w", "--horizon", "0.2", "--json", "-")
    assert result.exit_code == 0, result.output
    runs = json.loads(result.stdout)["runs"]
    assert all(set(runs[r]["prediction"]) == {"0.2"} for r in ("run_05", "run_09"))
    refused = _apply(model, trained["files"], tmp_path / "w2", "--horizon", "0.005")
    assert refused.exit_code == 2 and "--horizon" in refused.stderr
    assert not (tmp_path / "w2").exists()
    # Other horizons are another call: its results go beside the first call's, not over them.
    first = sorted((tmp_path / "w" / "run_05").glob("apply-*.h5"))
    again = _apply(model, trained["files"][:1], tmp_path / "w", "--horizon", "0.5")
    assert again.exit_code == 0, again.output
    both = sorted((tmp_path / "w" / "run_05").glob("apply-*.h5"))
    assert len(first) == 1 and len(both) == 2 and first[0] in both


def test_a_greybox_file_without_its_prediction_basis_applies_without_predictions(trained, tmp_path):
    art = read_artifact(trained["work"] / "run_09" / "greybox.h5", "greybox")
    old = tmp_path / "old" / "greybox.h5"
    old.parent.mkdir()
    model = read_complete_model(art)
    write_greybox_artifact(model, recorded_config(art), old, parents=art.parents, command=None)
    assert "prediction_basis" not in read_artifact(old, "greybox").attrs
    result = _apply(old, trained["files"][:1], tmp_path / "w", "--json", "-")
    assert result.exit_code == 0, result.output
    scores = json.loads(result.stdout)["runs"]["run_05"]
    assert scores["prediction"] is None
    assert scores["p"] == trained["validate"]["run_05"]["p"]  # the free run validate scored
    said = [line for line in result.stderr.splitlines() if line.startswith("prediction:")]
    assert len(said) == 1 and "stores no prediction basis" in said[0]
    applied = read_artifact(tmp_path / "w" / "run_05" / f"apply-{file_sha256(old)[:12]}.h5")
    assert "stores no prediction basis" in applied.attrs["prediction_skipped"]["every run"]


def test_apply_writes_beside_the_models_and_never_over_them(trained):
    work = trained["work"]
    models = [work / "run_09" / n for n in ("fit-arx.h5", "fit-armax.h5", "greybox.h5")]
    theirs = [*models, work / "run_09" / "validate.h5", work / "run_05" / "torque.h5"]
    before = {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in theirs}
    for model in models:
        result = _apply(model, trained["files"], work, "--json", "-")
        assert result.exit_code == 0, result.output
        assert json.loads(result.stdout)["model"]["path"] == str(model)
    assert {p: (p.read_bytes(), p.stat().st_mtime_ns) for p in theirs} == before
    for run in ("run_05", "run_09"):
        written = sorted(p.name for p in (work / run).glob("apply-*.h5"))
        assert written == sorted(f"apply-{file_sha256(m)[:12]}.h5" for m in models)


def test_apply_refuses_what_is_no_model_and_a_call_without_files(trained, tmp_path):
    files, work = trained["files"], tmp_path / "w"
    missing = _apply(tmp_path / "nothing.h5", files, work)
    assert missing.exit_code == 2 and "model not found" in missing.stderr
    torque = _apply(trained["work"] / "run_05" / "torque.h5", files, work)
    assert torque.exit_code == 2
    assert "is a 'torque' artifact, not a model" in torque.stderr and "greybox.h5" in torque.stderr
    text = tmp_path / "model.h5"
    text.write_text("not hdf5")
    foreign = _apply(text, files, work)
    assert foreign.exit_code == 2 and "not a model artifact" in foreign.stderr
    none = _apply(trained["work"] / "run_09" / "fit-arx.h5", [], work)
    assert none.exit_code == 2 and "no FILE given" in none.stderr
    for r in (missing, torque, foreign, none):
        assert len(r.stderr.strip().splitlines()) == 1
    assert not work.exists()  # nothing written


def test_apply_refuses_a_config_that_changes_the_signals_and_warns_on_the_torques(
    trained, tmp_path
):
    model = trained["work"] / "run_09" / "fit-arx.h5"
    text = default_config_path().read_text()
    assert "cutoff_hz = 25.0" in text
    other_filter = tmp_path / "filter.toml"
    other_filter.write_text(text.replace("cutoff_hz = 25.0", "cutoff_hz = 10.0", 1))
    work = tmp_path / "w"
    refused = _apply(model, trained["files"], work, "-c", str(other_filter))
    assert refused.exit_code == 2 and "[filter]" in refused.stderr
    assert "other signals" in refused.stderr and not work.exists()
    other_torque = tmp_path / "torque.toml"
    assert "pump_viscous = 10.0" in text
    other_torque.write_text(text.replace("pump_viscous = 10.0", "pump_viscous = 11.0"))
    warned = _apply(model, trained["files"][:1], work, "-c", str(other_torque))
    assert warned.exit_code == 0, warned.output
    assert "warning" in warned.stderr and "[friction]" in warned.stderr
    assert "[greybox]" not in warned.stderr  # the model carries what it reads of those
