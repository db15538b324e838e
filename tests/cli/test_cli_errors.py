"""Every user mistake: one line on stderr naming file/column/row, exit code 2, nothing written."""

from __future__ import annotations

import gzip
from pathlib import Path

import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from conftest import synthetic_run, write_csv
from hstid.cli import app

runner = CliRunner()


def _frame():
    return synthetic_run(2000)


def _csv(tmp_path: Path, frame=None, name="run_01.csv") -> Path:
    return write_csv(_frame() if frame is None else frame, tmp_path / name)


def _with(column: str, row: int, value):
    frame = _frame()
    frame[column] = frame[column].astype(object)
    frame.loc[row, column] = value
    return frame


def _text(tmp_path: Path, text: str, name="run_01.csv") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def _bad_inputs():
    """(id, make(tmp_path) -> path, expected fragment of the message)."""
    header = "t,p_return,p,i_p,i_m,n_p,n_m\n"
    return [
        (
            "missing-column",
            lambda d: _csv(d, _frame().drop(columns="i_m")),
            "column 'i_m': missing column",
        ),
        (
            "extra-column",
            lambda d: _csv(d, _frame().assign(temp=1.0)),
            "column 'temp': unexpected column",
        ),
        (
            "non-numeric",
            lambda d: _csv(d, _with("p", 41, "12,5 bar")),
            "column 'p', row 43: not a number: '12,5 bar'",
        ),
        (
            "nan",
            lambda d: _csv(d, _with("i_p", 99, np.nan)),
            "column 'i_p', row 101: value is empty or NaN",
        ),
        (
            "inf",
            lambda d: _csv(d, _with("n_p", 5, "inf")),
            "column 'n_p', row 7: value is infinite",
        ),
        (
            "time-backwards",
            lambda d: _csv(d, _with("t", 500, 0.2)),
            "column 't', row 502: time not strictly increasing",
        ),
        (
            "irregular",
            lambda d: _csv(d, _frame().drop(index=[700]).reset_index(drop=True)),
            "column 't', row 702: irregular sample interval",
        ),
        (
            "pressure-range",
            lambda d: _csv(d, _with("p", 10, 9000.0)),
            "column 'p', row 12: 9000 bar is outside the physical range",
        ),
        (
            "current-range",
            lambda d: _csv(d, _with("i_m", 3, 80.0)),
            "column 'i_m', row 5: 80 A is outside",
        ),
        (
            "speed-range",
            lambda d: _csv(d, _with("n_m", 0, -90000.0)),
            "column 'n_m', row 2: -90000 rpm is outside",
        ),
        ("empty", lambda d: _text(d, ""), "file is empty"),
        ("header-only", lambda d: _text(d, header), "no data rows after the header"),
        (
            "too-short",
            lambda d: _text(d, header + "0,26,100,0.6,0.4,1400,1000\n"),
            "only 1 data rows",
        ),
        (
            "truncated-row",
            lambda d: _text(d, _frame().to_csv(index=False)[:-9]),
            "value is empty or NaN (truncated file?)",
        ),
        (
            "too-many-cells",
            lambda d: _text(d, header + "".join(f"{k},1,2,3,4,5,6,7\n" for k in range(200))),
            "more cells than the header",
        ),
        (
            "one-row-too-long",
            lambda d: _text(d, _frame().to_csv(index=False).replace("\n0.005,", "\n0.005,1,", 1)),
            "Expected 7 fields in line 7, saw 8",
        ),
        ("truncated-gz", lambda d: _truncated_gz(d), "compressed file is truncated or corrupt"),
        ("binary", lambda d: _bytes(d, b"\xff\xfe\x00\x81" * 100), "not a text file"),
        ("mat-without-matrix", lambda d: _mat(d, {"x": np.ones((3, 3))}), "no N×7 numeric matrix"),
        (
            "bad-mat",
            lambda d: _bytes(d, b"MATLAB 5.0 garbage" * 20, "umu.mat"),
            "cannot read as a MATLAB file",
        ),
        (
            "bad-xlsx",
            lambda d: _bytes(d, b"PK\x03\x04 not a zip", "run_01.xlsx"),
            "cannot read as an Excel workbook",
        ),
        ("unsupported", lambda d: _text(d, "x", "run_01.txt"), "unsupported file type"),
        ("not-found", lambda d: d / "nope.csv", "file not found"),
        (
            "separator-in-doubt",
            lambda d: _text(d, "time;p,bar\n" + "0;1,5\n" * 200),
            "cannot tell the separator: the header (line 1) holds ',' once and ';' once",
        ),
        (
            "time-in-ms",
            lambda d: _csv(d, _frame().assign(t=_frame().t * 1000)),
            'sample rate 1 Hz, expected 1000 Hz (is time in ms? set [ingest.column_units] t = "ms")',
        ),
    ]


def _truncated_gz(d: Path) -> Path:
    p = d / "run_01.csv.gz"
    blob = gzip.compress(_frame().to_csv(index=False).encode())
    p.write_bytes(blob[: len(blob) // 2])
    return p


def _bytes(d: Path, blob: bytes, name="run_01.csv") -> Path:
    p = d / name
    p.write_bytes(blob)
    return p


def _mat(d: Path, variables) -> Path:
    p = d / "umu.mat"
    scipy.io.savemat(p, variables)
    return p


@pytest.mark.parametrize(
    ("make", "fragment"), [b[1:] for b in _bad_inputs()], ids=[b[0] for b in _bad_inputs()]
)
def test_bad_input_gives_one_line_exit_2_and_writes_nothing(tmp_path, make, fragment):
    data = tmp_path / "data"
    data.mkdir()
    path = make(data)
    work = tmp_path / "work"
    result = runner.invoke(app, ["ingest", str(path), "--workdir", str(work)])
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hstid: error: ")
    assert fragment in lines[0]
    assert str(path) in lines[0]
    assert "Traceback" not in result.output
    assert not work.exists() or not any(work.rglob("*.h5"))


def test_bad_config_is_one_line(tmp_path):
    from hstid.config import default_config_path

    cfg = tmp_path / "c.toml"
    cfg.write_text(default_config_path().read_text().replace("length = 1.22", 'length = "long"'))
    result = runner.invoke(
        app, ["ingest", str(_csv(tmp_path)), "-w", str(tmp_path / "w"), "--config", str(cfg)]
    )
    assert result.exit_code == 2
    assert (
        result.stderr.strip()
        == f"hstid: error: {cfg}: key 'hose.length' must be a number, got the string 'long'"
    )


def test_filter_of_an_unknown_run_and_inspect_of_a_non_artifact(tmp_path):
    result = runner.invoke(app, ["filter", "run_77", "--workdir", str(tmp_path)])
    assert result.exit_code == 2
    assert "no ingest artifact for run 'run_77'" in result.stderr
    p = _text(tmp_path, "hello", "x.h5")
    result = runner.invoke(app, ["inspect", str(p)])
    assert result.exit_code == 2 and "not an HDF5 file" in result.stderr


def test_bad_option_exits_2(tmp_path):
    result = runner.invoke(
        app, ["ingest", str(_csv(tmp_path)), "-w", str(tmp_path), "--gear", "reverse"]
    )
    assert result.exit_code == 2


def test_internal_fault_exits_1_with_one_line(tmp_path, monkeypatch):
    import hstid.cli.ingest as mod

    def broken(*a, **k):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(mod, "ingest_files", broken)
    monkeypatch.delenv("HSTID_DEBUG", raising=False)
    result = runner.invoke(app, ["ingest", str(_csv(tmp_path)), "-w", str(tmp_path / "w")])
    assert result.exit_code == 1
    assert result.stderr.strip().splitlines() == [
        "hstid: internal error: ZeroDivisionError: boom (set HSTID_DEBUG=1 for the traceback, and please report it)"
    ]


ROOT = Path(__file__).resolve().parents[2]
RUN_09 = str(ROOT / "datasets" / "virtual-840" / "run_09.csv.gz")


def _config_with(tmp_path: Path, *changes: tuple[str, str]) -> str:
    from hstid.config import default_config_path

    text = default_config_path().read_text()
    for old, new in changes:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / "c.toml"
    path.write_text(text)
    return str(path)


@pytest.mark.parametrize(
    ("args", "fragment"),
    [
        (
            lambda d: ["ingest", str(_csv(d)), "--workdir", str(_csv(d, name="w.csv"))],
            "exists and is not a folder",
        ),
        (
            lambda d: ["fit", RUN_09, "-w", str(d / "w"), "--json", str(d)],
            "is a folder; give a file name",
        ),
        (
            lambda d: ["fit", RUN_09, "-w", str(d / "w"), "--plots", str(_csv(d))],
            "exists and is not a folder",
        ),
        (
            lambda d: ["fit", RUN_09, "-w", str(d / "w"), "--train", "run_09,run_09"],
            "'run_09' is named twice",
        ),
        (
            lambda d: ["validate", RUN_09, "-w", str(d / "w"), "--train", "run_09, run_09"],
            "'run_09' is named twice",
        ),
        (
            lambda d: [
                "fit",
                RUN_09,
                "-w",
                str(d / "w"),
                "-c",
                _config_with(d, ('train = ["run_09"]\nmodels', "train = []\nmodels")),
            ],
            "fit.train must not be empty",
        ),
        (
            lambda d: [
                "validate",
                RUN_09,
                "-w",
                str(d / "w"),
                "-c",
                _config_with(
                    d,
                    ("lower = []", "lower = [1e-13, 0.5, -0.1, 0.5, 10.0, 0.01]"),
                    ("upper = []", "upper = [1e-11, 1.5, 0.1, 1.5, 1.0, 10.0]"),
                ),
            ],
            "bounds of 'J_mw' must have lower < upper",
        ),
        (
            lambda d: ["simulate", "--seed", "-1", "--out", str(d / "s")],
            "greater than or equal to 0",
        ),
        (lambda d: ["simulate", "--out", str(_csv(d))], "exists and is not a folder"),
        (
            lambda d: ["ingest", str(_csv(d, name="..csv")), "-w", str(d / "w")],
            "cannot name a folder of the workdir",
        ),
    ],
    ids=[
        "workdir-is-file",
        "json-is-folder",
        "plots-is-file",
        "train-twice",
        "train-twice-validate",
        "empty-train",
        "bad-bounds",
        "negative-seed",
        "out-is-file",
        "dot-dot-run",
    ],
)
def test_bad_options_are_user_mistakes_and_write_nothing(tmp_path, args, fragment):
    result = runner.invoke(app, args(tmp_path))
    assert result.exit_code == 2, result.output
    assert fragment in result.output
    assert "internal error" not in result.output
    assert not list(tmp_path.rglob("*.h5"))


def test_artifacts_are_readable_like_any_file(tmp_path):
    import os
    import stat

    result = runner.invoke(app, ["ingest", str(_csv(tmp_path)), "-w", str(tmp_path / "w")])
    assert result.exit_code == 0
    mode = stat.S_IMODE(os.stat(tmp_path / "w" / "run_01" / "ingest.h5").st_mode)
    umask = os.umask(0)
    os.umask(umask)
    assert mode == 0o666 & ~umask


def _with_blank_lines(d: Path, bad_row: int, bad_cell: str, name="run_01.csv") -> tuple[Path, int]:
    """A CSV with blank lines (before the header, empty, spaces, CRLF) ahead of a bad cell in
    column p of data row ``bad_row`` (0-based); returns the file and the bad cell's line."""
    lines = ["", "t,p_return,p,i_p,i_m,n_p,n_m"]
    for k in range(600):
        lines.append(f"{k / 1000:.3f},26,{bad_cell if k == bad_row else 100},0.6,0.4,1400,1000")
        if k in (3, 40, 41):
            lines.append("   " if k == 40 else "")
    text = "\n".join(lines) + "\n"
    text = text.replace("\n\n   \n", "\r\n\r\n   \r\n", 1)
    line = 1 + next(
        i for i, s in enumerate(text.replace("\r\n", "\n").split("\n")) if f",{bad_cell}," in s
    )
    p = d / name
    p.write_bytes(gzip.compress(text.encode()) if name.endswith(".gz") else text.encode())
    return p, line


@pytest.mark.parametrize(
    ("cell", "message", "name"),
    [
        ("12,5", "wrong number of cells", "run_01.csv"),
        ("abc", "not a number: 'abc'", "run_01.csv"),
        ("9000", "9000 bar is outside", "run_01.csv"),
        ("abc", "not a number", "run_01.csv.gz"),
        ("nan", "value is empty or NaN", "run_01.csv.gz"),
    ],
    ids=["cells", "non-numeric", "range", "gz-non-numeric", "gz-nan"],
)
def test_rows_in_messages_are_file_lines_despite_blank_lines(tmp_path, cell, message, name):
    # pandas skips blank lines, so its row index alone would name an earlier line.
    path, line = _with_blank_lines(tmp_path, 200, cell, name)
    result = runner.invoke(app, ["ingest", str(path), "--workdir", str(tmp_path / "w")])
    assert result.exit_code == 2, result.output
    assert message in result.stderr
    assert f"row {line}:" in result.stderr or f"line {line}," in result.stderr, result.stderr
    assert (
        line == 200 + 2 + 4
    )  # header on line 2 after one blank line; four blank lines before the row
