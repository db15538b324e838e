"""The catalog stage on a workdir made by the real stages: two bundled runs cut to 20 s, an ARX
fit, a grey-box estimate of 4 evaluations validated without prediction, the fit applied to a
run, and a discovery record written by the discover stage's writer (a real search takes
minutes); a fleet of two machines tracked, one of them with a fit of its own. Each value in
the table is checked against the artifact it came from, read back with pandas."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pyarrow.parquet as pq
import pytest
from typer.testing import CliRunner

from conftest import short_bundled_runs, short_greybox_config
from hstid.cli import app
from hstid.complete.discovery.report import DiscoveryReport
from hstid.config import load_config
from hstid.errors import InputError
from hstid.io.artifacts import file_sha256, read_artifact, read_header, write_artifact
from hstid.stages.catalog import COLUMNS, _run_date, build_catalog, write_catalog
from hstid.stages.common import read_run, recorded_config
from hstid.stages.discover import write_discover_artifact
from hstid.stages.fit import read_fit_report
from hstid.stages.greybox import read_complete_model
from hstid.stages.validate import validate_complete_model

runner = CliRunner()


def _ok(args: list[str]) -> None:
    result = runner.invoke(app, [*args, "-q"])
    assert result.exit_code == 0, result.output


def _discovery(w: Path) -> Path:
    """A discovery of run_09 scored on run_05, written as ``hstid discover`` writes one."""
    report = DiscoveryReport(
        accepted=["relief_valve"],
        effects=["relief_valve:p_crack_bar=260"],
        candidates=[],
        rounds=[],
        fit_before={"run_05": {"p": 70.0, "n_p": 80.0, "n_m": 85.0}},
        fit_after={"run_05": {"p": 90.5, "n_p": 81.0, "n_m": 86.0}},
        train=["run_09"],
        held_out=["run_05"],
        localisation={},
        localisation_after={},
        signature=None,
        notes=[],
        time=0.0,
        effect_values={"relief_valve": {"p_crack_bar": 260.0}},
    )
    path = w / "run_09" / "discover.h5"
    torque = w / "run_09" / "torque.h5"
    write_discover_artifact(report, load_config(), path, parents=[torque], command="test")
    return path


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("catalog")
    files = short_bundled_runs(root / "raw")
    w = root / "w"
    _ok(["fit", *files, "-w", str(w), "--models", "arx"])
    _ok(["greybox", *files, "-w", str(w), "-c", short_greybox_config(root)])
    greybox = w / "run_09" / "greybox.h5"
    model = read_complete_model(greybox)
    torques = {r: w / r / "torque.h5" for r in ("run_05", "run_09")}
    runs = {r: read_run(p) for r, p in torques.items()}
    config = recorded_config(read_header(greybox))
    validate_complete_model(
        model,
        runs,
        config,
        w / "run_09" / "validate.h5",
        parents=[greybox, *torques.values()],
        command="test",
    )
    _ok(["apply", str(w / "run_09" / "fit-arx.h5"), files[0], "-w", str(w)])
    _discovery(w)
    return {"w": w, "raw": Path(files[0]).parent}


@pytest.fixture(scope="module")
def fleet(tmp_path_factory) -> Path:
    """A fleet workdir of ``hstid track`` (``W/<machine>/<date>_<run>/``), m001 also fitted."""
    root = tmp_path_factory.mktemp("fleet")
    data = root / "data"
    args = ["simulate", "--campaign", "fleet", "--machines", "2", "--weeks", "2"]
    _ok(
        [
            *args,
            "--runs-per-week",
            "1",
            "--duration-scale",
            "0.1",
            "--seed",
            "5",
            "--out",
            str(data),
        ]
    )
    w = root / "w"
    _ok(["track", *map(str, sorted(data.glob("m*/*.csv"))), "-w", str(w)])
    m001 = sorted(data.glob("m001/*.csv"))
    _ok(["fit", *map(str, m001), "-w", str(w / "m001"), "--models", "arx", "--train", m001[0].stem])
    return w


def _table(w: Path, tmp_path: Path) -> pd.DataFrame:
    return pd.read_parquet(write_catalog(build_catalog(w), tmp_path / "c.parquet"))


def _row(df: pd.DataFrame, **where) -> pd.Series:
    mask = pd.Series(True, index=df.index)
    for k, v in where.items():
        mask &= df[k] == v
    (i,) = df.index[mask]
    return df.loc[i]


def test_one_row_per_run_and_scoring_model_with_the_artifacts_values(work, tmp_path):
    w = work["w"]
    df = _table(w, tmp_path)
    assert list(df.columns[: len(COLUMNS)]) == [name for name, _, _ in COLUMNS]
    by = df.groupby(["run", "scored_by"]).size().to_dict()
    assert by == {
        ("run_05", "fit"): 1,
        ("run_05", "validate"): 1,
        ("run_05", "apply"): 1,
        ("run_05", "discover"): 1,
        ("run_09", "fit"): 1,
        ("run_09", "validate"): 1,
    }
    fit = read_fit_report(w / "run_09" / "fit-arx.h5")
    for s in fit.scores:
        row = _row(df, run=s.run, scored_by="fit")
        assert row[f"{s.target}_fit_percent"] == s.fit_percent
        assert row[f"{s.target}_rmse_N_m"] == s.rmse
        assert row["family"] == "arx" and row["is_train"] == (s.run == "run_09")
    applied = _row(df, run="run_05", scored_by="apply")
    fitted = _row(df, run="run_05", scored_by="fit")
    assert (
        applied["model_id"] == fitted["model_id"] == file_sha256(w / "run_09" / "fit-arx.h5")[:12]
    )
    assert applied["T_d_fit_percent"] == pytest.approx(fitted["T_d_fit_percent"])
    assert applied["scores_path"].startswith("run_05/apply-")


def test_complete_model_rows_hold_its_scores_estimates_and_effects(work, tmp_path):
    w = work["w"]
    df = _table(w, tmp_path)
    scores = read_header(w / "run_09" / "validate.h5").attrs["scores"]
    result = read_complete_model(w / "run_09" / "greybox.h5").result
    for run in ("run_05", "run_09"):
        row = _row(df, run=run, scored_by="validate")
        s = scores[run]
        assert row["model_kind"] == "greybox" and row["family"] == "complete"
        assert (row["p_fit_percent"], row["n_m_fit_percent"]) == (s["p"], s["n_m"])
        assert row["p_rmse_bar"] == s["rmse"]["p_bar"]
        assert row["n_p_rmse_rpm"] == s["rmse"]["n_p_rpm"]
        assert row["T_d_model_fit_percent"] == s["T_d_model_fit_percent"]
        for name in result.names:
            assert row[f"est_{name}"] == result.estimates[name]
            assert row[f"est_{name}_std_error"] == result.std_errors[name]
        assert row["effects"] == "" and row["model_path"] == "run_09/greybox.h5"
    found = _row(df, scored_by="discover")
    assert found["run"] == "run_05" and found["effects"] == "relief_valve"
    assert found["p_fit_percent"] == 90.5 and pd.isna(found["p_rmse_bar"])
    assert json.loads(found["effect_values_json"]) == {"relief_valve": {"p_crack_bar": 260.0}}


def test_run_metadata_and_provenance_come_from_the_artifacts(work, tmp_path):
    w = work["w"]
    df = _table(w, tmp_path)
    for run, rows in df.groupby("run"):
        head = read_header(w / run / "ingest.h5")
        assert rows["duration_s"].eq(20.0).all() and rows["fs_hz"].eq(1000.0).all()
        assert rows["gear"].eq(head.attrs["gear"]).all()
        assert rows["source_sha256"].eq(file_sha256(work["raw"] / f"{run}.csv.gz")).all()
        assert rows["ingest_config_hash"].eq(head.header["config_hash"]).all()
        assert rows["machine"].isna().all() and rows["date"].isna().all()
    validated = _row(df, run="run_05", scored_by="validate")
    head = read_header(w / "run_09" / "validate.h5")
    assert validated["scores_schema"] == "hstid.validate/1"
    assert validated["scores_hstid_version"] == head.header["hstid_version"]
    assert validated["scores_config_hash"] == head.header["config_hash"]
    assert validated["model_schema"] == "hstid.greybox/1"


def test_units_are_in_the_field_metadata(work, tmp_path):
    path = write_catalog(build_catalog(work["w"]), tmp_path / "c.parquet")
    schema = pq.read_schema(path)
    unit = {f.name: (f.metadata or {}).get(b"unit", b"").decode() for f in schema}
    assert unit["duration_s"] == "s" and unit["p_rmse_bar"] == "bar"
    assert unit["est_J_mw"] == unit["est_J_mw_std_error"] == "kg*m^2"
    assert json.loads(schema.metadata[b"hstid"])["schema"] == "hstid.catalog/1"


def test_a_fleet_workdir_gives_machine_date_and_track_estimates(fleet, tmp_path):
    df = _table(fleet, tmp_path)
    assert sorted(df["machine"].unique()) == ["m001", "m002"]
    assert (df["date"].astype(str) == df["run"].str[:10]).all()
    for _, row in df[df["machine"] == "m002"].iterrows():
        a = read_header(fleet / "m002" / row["run"] / "track.h5").attrs
        assert pd.isna(row["model_kind"]) and row["track_path"].startswith("m002/")
        for name, value in a["values"].items():
            got = row[f"track_{name}"]
            assert (pd.isna(got) and value is None) or got == value
    fitted = df[df["scored_by"] == "fit"]
    assert set(fitted["machine"]) == {"m001"} and fitted["is_train"].sum() == 1
    assert len(df[df["machine"] == "m002"]) == 2


def test_an_unreadable_or_foreign_h5_is_skipped_with_its_reason(work, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(work["w"], w)
    (w / "run_05" / "notes.h5").write_text("not HDF5")
    fit = (w / "run_09" / "fit-arx.h5").read_bytes()
    (w / "run_09" / "fit-cut.h5").write_bytes(fit[: len(fit) // 3])
    # An apply record without its scores (not what hstid writes): nothing of it is kept.
    model = {"kind": "fit", "sha256": "0" * 64, "trained_on": ["run_09"]}
    attrs = {"run": "run_05", "model": model}
    write_artifact(w / "run_05" / "apply-0.h5", stage="apply", datasets={}, attrs=attrs)
    found = build_catalog(w)
    reasons = {s.path.name: s.reason for s in found.skipped}
    assert reasons.keys() == {"notes.h5", "fit-cut.h5", "apply-0.h5"}
    assert reasons["notes.h5"] == "not an HDF5 file"
    assert "damaged or unreadable" in reasons["fit-cut.h5"]
    assert reasons["apply-0.h5"] == "malformed apply record (KeyError: 'scores')"
    assert found.table.num_rows == build_catalog(work["w"]).table.num_rows


def test_a_score_whose_model_is_gone_keeps_the_models_record(work, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(work["w"], w)
    model = read_artifact(w / "run_09" / "fit-arx.h5")
    (w / "run_09" / "fit-arx.h5").unlink()
    df = build_catalog(w).table.to_pandas()
    applied = _row(df, scored_by="apply")
    assert applied["model_kind"] == "fit" and applied["train"] == "+".join(model.attrs["train"])
    assert "fit" not in set(df["scored_by"].dropna())


def test_writing_is_atomic(work, tmp_path, monkeypatch):
    found = build_catalog(work["w"])
    target = write_catalog(found, tmp_path / "c.parquet")
    before = target.read_bytes()

    def half_then_fail(table, where):
        where.write(b"PAR1 half a file")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(pq, "write_table", half_then_fail)
    with pytest.raises(OSError):
        write_catalog(found, target)
    with pytest.raises(OSError):
        write_catalog(found, tmp_path / "new.parquet")
    assert target.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["c.parquet"]


def test_an_empty_workdir_or_no_folder_is_refused(tmp_path):
    (tmp_path / "run_01").mkdir()
    with pytest.raises(InputError, match="no run nor model artifact"):
        build_catalog(tmp_path)
    with pytest.raises(InputError, match="not a folder"):
        build_catalog(tmp_path / "missing")


def test_a_run_name_with_a_date_that_does_not_exist_has_no_date():
    assert _run_date("2026-01-05_run_01").isoformat() == "2026-01-05"
    assert _run_date("2024-13-01_run_01") is None and _run_date("run_01") is None
