"""The virtual forwarder's ``.xlsx`` runs: the CSV's numbers and header as Excel readers see
them, the CSV's text in the sheet, the same ingest as the CSV, reproducible bytes."""

from __future__ import annotations

import re
import zipfile

import numpy as np
import pandas as pd
import pytest
from openpyxl import load_workbook
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import CHANNELS, default_config
from hstid.errors import InputError
from hstid.io.fixed_csv import MAX_SHEET_ROW
from hstid.stages import read_run
from hstid.virtual import default_settings, make_campaign, writers
from hstid.virtual.writers import write_xlsx

#: Rows per chunk in these tests: the runs below then span several chunks.
CHUNK_ROWS = 700


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One short run written as .csv and as .xlsx from the same seed, the workbook's sheet
    written in chunks of :data:`CHUNK_ROWS` rows."""
    out = tmp_path_factory.mktemp("runs")
    kw = dict(seed=4, duration_scale=0.03, runs=["run_09"], truth=False)
    cfg, settings = default_config(), default_settings()
    (csv,) = make_campaign(cfg, settings, out / "csv", fmt="csv", **kw).files
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(writers, "_XLSX_CHUNK_ROWS", CHUNK_ROWS)
        (xlsx,) = make_campaign(cfg, settings, out / "xlsx", fmt="xlsx", **kw).files
    return csv, xlsx


def test_excel_readers_see_the_csv_s_header_and_numbers(runs):
    csv, xlsx = runs
    table = pd.read_csv(csv)
    assert len(table) > 3 * CHUNK_ROWS
    rows = list(load_workbook(xlsx, read_only=True).worksheets[0].iter_rows(values_only=True))
    assert rows[0] == tuple(table.columns) == tuple(CHANNELS)
    np.testing.assert_array_equal(np.array(rows[1:], dtype=float), table.to_numpy(float))
    frame = pd.read_excel(xlsx, engine="openpyxl")
    assert list(frame.columns) == list(table.columns)
    np.testing.assert_array_equal(frame.to_numpy(float), table.to_numpy(float))


def test_each_cell_holds_the_text_of_the_csv_s_field(runs):
    csv, xlsx = runs
    sheet = zipfile.ZipFile(xlsx).read("xl/worksheets/sheet1.xml").decode("ascii")
    fields = [line.split(",") for line in csv.read_text().splitlines()[1:]]
    assert re.findall(r"<v>([^<]*)</v>", sheet) == [f for row in fields for f in row]
    assert re.findall(r'<row r="(\d+)">', sheet) == [str(k) for k in range(1, len(fields) + 2)]
    assert f'<dimension ref="A1:G{len(fields) + 1}"/>' in sheet


def test_ingest_of_the_workbook_is_ingest_of_the_csv(runs, tmp_path):
    runner = CliRunner()
    ingested = []
    for path in runs:
        work = tmp_path / path.suffix[1:]
        result = runner.invoke(app, ["ingest", str(path), "--workdir", str(work)])
        assert result.exit_code == 0, result.output
        ingested.append(read_run(work / "run_09" / "ingest.h5"))
    from_csv, from_xlsx = ingested
    np.testing.assert_array_equal(from_xlsx.t, from_csv.t)
    assert from_xlsx.signals.keys() == from_csv.signals.keys()
    for name, values in from_csv.signals.items():
        np.testing.assert_array_equal(from_xlsx.signals[name], values, err_msg=name)
    # All else the artifact records is the same: rate, gear, shaft, repairs, samples.
    own = {"source", "source_format", "skip_key"}
    assert {k: v for k, v in from_xlsx.meta.items() if k not in own} == {
        k: v for k, v in from_csv.meta.items() if k not in own
    }
    assert (from_csv.meta["source_format"], from_xlsx.meta["source_format"]) == ("csv", "xlsx")


def test_the_workbook_has_fixed_entry_times_and_the_same_bytes_again(runs, tmp_path):
    _, xlsx = runs
    table = pd.read_csv(runs[0]).to_numpy(float)
    again = write_xlsx(tmp_path / "again.xlsx", table, quantum_rpm=1.0)
    # The campaign's speeds have 0 decimals (quantum 1 rpm), as here; chunks change no byte.
    assert again.read_bytes() == xlsx.read_bytes()
    book = zipfile.ZipFile(xlsx)
    assert book.namelist() == [
        "[Content_Types].xml",
        "_rels/.rels",
        "xl/workbook.xml",
        "xl/_rels/workbook.xml.rels",
        "xl/styles.xml",
        "xl/worksheets/sheet1.xml",
    ]
    assert {info.date_time for info in book.infolist()} == {(1980, 1, 1, 0, 0, 0)}


def test_an_empty_run_is_the_header_alone(tmp_path):
    path = write_xlsx(tmp_path / "empty.xlsx", np.empty((0, len(CHANNELS))))
    rows = list(load_workbook(path, read_only=True).worksheets[0].iter_rows(values_only=True))
    assert rows == [tuple(CHANNELS)]


def test_a_run_longer_than_a_sheet_is_refused(tmp_path):
    table = np.broadcast_to(np.zeros(len(CHANNELS)), (MAX_SHEET_ROW, len(CHANNELS)))
    with pytest.raises(InputError, match="do not fit an Excel sheet"):
        write_xlsx(tmp_path / "long.xlsx", table)
    assert not (tmp_path / "long.xlsx").exists()
