"""``hstid catalog`` through the CLI on a workdir of an ARX fit of two bundled runs cut to 20 s:
the default output, the JSON summary, the printed table, a foreign file named on stderr, the
refusals."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from conftest import short_bundled_runs
from hstid.cli import app

runner = CliRunner()


@pytest.fixture(scope="module")
def work(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("catalog-cli")
    files = short_bundled_runs(root / "raw")
    w = root / "w"
    r = runner.invoke(app, ["fit", *files, "-w", str(w), "--models", "arx", "-q"])
    assert r.exit_code == 0, r.output
    return w


def test_the_catalog_goes_to_the_workdir_and_the_json_describes_it(work):
    r = runner.invoke(app, ["catalog", str(work), "--json", "-"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.stdout)
    df = pd.read_parquet(work / "catalog.parquet")
    assert summary["path"] == str(work / "catalog.parquet")
    assert summary["rows"] == len(df) == 2 and summary["columns"] == list(df.columns)
    assert summary["machines"] == [] and summary["runs"] == 2
    assert summary["models"] == ["fit/arx"] and summary["skipped"] == []
    assert "catalog: " in r.stderr and "(2 rows," in r.stderr


def test_the_summary_table_is_printed_unless_quiet(work, tmp_path):
    out = tmp_path / "elsewhere" / "c.parquet"
    r = runner.invoke(app, ["catalog", str(work), "--out", str(out)])
    assert r.exit_code == 0, r.output
    assert "fit/arx" in r.stdout and out.exists()
    quiet = runner.invoke(app, ["catalog", str(work), "--out", str(out), "-q"])
    assert quiet.exit_code == 0 and quiet.output == ""


def test_a_foreign_h5_is_one_line_on_stderr_and_left_out(work, tmp_path):
    w = tmp_path / "w"
    shutil.copytree(work, w)
    (w / "run_05" / "logger.h5").write_text("raw bytes, not HDF5")
    r = runner.invoke(app, ["catalog", str(w), "--json", str(tmp_path / "c.json")])
    assert r.exit_code == 0, r.output
    (line,) = [x for x in r.stderr.splitlines() if "skipped" in x]
    assert line == f"catalog: skipped {w / 'run_05' / 'logger.h5'}: not an HDF5 file"
    assert "Traceback" not in r.output
    summary = json.loads((tmp_path / "c.json").read_text())
    assert summary["rows"] == 2 and summary["skipped"][0]["reason"] == "not an HDF5 file"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["empty"], "no run nor model artifact"),
        (["missing"], "not a folder"),
        (["empty", "--out", "-"], "a Parquet file is binary"),
    ],
)
def test_refusals_are_one_line_exit_2(tmp_path, args, message):
    (tmp_path / "empty").mkdir()
    r = runner.invoke(
        app, ["catalog", *(str(tmp_path / a) if a in ("empty", "missing") else a for a in args)]
    )
    assert r.exit_code == 2, r.output
    assert message in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "empty" / "catalog.parquet").exists()
