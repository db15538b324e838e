"""The file variants engineers have: each, written here, ingests to the same SI signals as the
canonical CSV of the same data; a file whose layout is in doubt is refused naming what it holds
and the option that reads it."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import openpyxl
import pytest
import scipy.io
from typer.testing import CliRunner

from conftest import COLUMNS, synthetic_run, write_csv
from hstid.cli import app
from hstid.config import default_config
from hstid.errors import InputError
from hstid.io.checks import check_and_convert
from hstid.io.layout import FileLayout
from hstid.io.readers import read_runs
from hstid.stages import ingest_files

runner = CliRunner()

#: Headers of a logger that names its channels otherwise (mapped by [ingest.columns]).
NAMES = dict(
    t="Time", p_return="P_low", p="P_high", i_p="I_pump", i_m="I_motor", n_p="N_pump", n_m="N_motor"
)


@pytest.fixture(scope="module")
def frame():
    return synthetic_run(2000)


def _si(path: Path, config=None, **kw):
    """The runs of ``path`` checked and in SI, with the reader's notices."""
    cfg = config or default_config()
    layout = FileLayout.of(cfg.ingest)
    raws = read_runs(path, cfg.ingest.columns, layout=layout, **kw)
    return [check_and_convert(raw, cfg) for raw in raws], [n for r in raws for n in r.notes]


def _assert_same(run, ref) -> None:
    np.testing.assert_array_equal(run.t, ref.t)
    assert run.signals.keys() == ref.signals.keys()
    for k in ref.signals:
        np.testing.assert_array_equal(run.signals[k], ref.signals[k], err_msg=k)


@pytest.fixture(scope="module")
def canonical(frame, tmp_path_factory):
    path = write_csv(frame, tmp_path_factory.mktemp("canonical") / "run_01.csv")
    return _si(path)[0][0]


def _renamed():
    return default_config().replace(ingest={"columns": NAMES})


@pytest.mark.parametrize("compiled", [False, True])
def test_semicolons_and_decimal_commas_are_found(tmp_path, frame, canonical, compiled):
    path = tmp_path / "run_01.csv"
    frame.to_csv(path, sep=";", decimal=",", index=False)
    (run,), notes = _si(path, compiled=compiled)
    _assert_same(run, canonical)
    assert notes == []
    tab = tmp_path / "tab.csv"
    frame.to_csv(tab, sep="\t", index=False)
    _assert_same(_si(tab)[0][0], canonical)


def test_set_separator_and_decimal_read_the_european_export(tmp_path, frame, canonical):
    path = tmp_path / "run_01.csv"
    frame.to_csv(path, sep=";", decimal=",", index=False)
    cfg = default_config().replace(ingest={"separator": ";", "decimal": ","})
    _assert_same(_si(path, cfg)[0][0], canonical)


def test_a_unit_row_is_found_and_skipped_with_a_notice(tmp_path, frame, canonical, capsys):
    body = frame.to_csv(index=False).split("\n", 1)[1]
    path = tmp_path / "run_01.csv"
    path.write_text(",".join(COLUMNS) + "\ns,bar,bar,A,A,rpm,rpm\n" + body)
    (run,), notes = _si(path)
    _assert_same(run, canonical)
    assert notes == [
        f"{path}: line 2 (s,bar,bar,A,A,rpm,rpm) read as a unit row and skipped ([ingest] unit_rows = 1)"
    ]
    two = tmp_path / "two.csv"
    two.write_text(",".join(COLUMNS) + "\n[s],[bar],[bar],[A],[A],[rpm],[rpm]\nunits\n" + body)
    cfg = default_config().replace(ingest={"unit_rows": 2})
    _assert_same(_si(two, cfg)[0][0], canonical)
    ingest_files([path], tmp_path / "w")
    assert "read as a unit row and skipped" in capsys.readouterr().err


def test_metadata_lines_above_the_header(tmp_path, frame, canonical):
    meta = "MS5050 export;2006-03-01 10:22\nOperator;P. Carlsson\n\n"
    path = tmp_path / "run_01.csv"
    path.write_text(meta + frame.to_csv(index=False))
    (run,), notes = _si(path)
    _assert_same(run, canonical)
    assert (
        "the header is on line 4; the 3 lines above it skipped ([ingest] header_row = 3)"
        in notes[0]
    )
    cfg = default_config().replace(ingest={"header_row": 3})
    _assert_same(_si(path, cfg)[0][0], canonical)


def test_rows_in_messages_count_the_skipped_lines(tmp_path, frame):
    bad = frame.astype(object)
    bad.loc[10, "p"] = "x"
    path = tmp_path / "run_01.csv"
    path.write_text("logger 7\n" + ";".join(COLUMNS) + "\ns;bar;bar;A;A;rpm;rpm\n")
    with path.open("a") as f:
        bad.to_csv(f, sep=";", decimal=",", index=False, header=False)
    with pytest.raises(InputError, match=r"column 'p', row 14: not a number: 'x'"):
        _si(path)


def _workbook(path: Path, frame, *above: list) -> Path:
    wb = openpyxl.Workbook()
    ws = wb.active
    for row in [*above[:1], COLUMNS, *above[1:]]:
        ws.append(row)
    for row in frame.itertuples(index=False):
        ws.append([float(v) for v in row])
    wb.save(path)
    return path


def test_xlsx_with_a_metadata_row_above_the_header(tmp_path, frame):
    # A workbook holds the doubles themselves: compared with the canonical workbook, not the CSV.
    canonical = _si(_workbook(tmp_path / "plain.xlsx", frame))[0][0]
    units = ["s", "bar", "bar", "A", "A", "rpm", "rpm"]
    path = _workbook(tmp_path / "run_01.xlsx", frame, ["Hydrotechnik MS5050", "2006-03-01"], units)
    (run,), notes = _si(path)
    _assert_same(run, canonical)
    assert "the header is in row 2; the 1 row above it skipped" in notes[0]
    assert "row 3 (s\tbar" in notes[1]
    cfg = default_config().replace(ingest={"header_row": 1, "unit_rows": 1})
    _assert_same(_si(path, cfg)[0][0], canonical)


def test_time_in_milliseconds(tmp_path, frame, canonical):
    path = tmp_path / "run_01.csv"
    frame.assign(t=np.arange(len(frame), dtype=float)).to_csv(path, index=False)
    cfg = default_config().replace(ingest={"column_units": {"t": "ms"}})
    _assert_same(_si(path, cfg)[0][0], canonical)
    with pytest.raises(InputError, match=r'is time in ms\? set \[ingest.column_units\] t = "ms"'):
        _si(path)


def _write_mat73(path: Path, variables: dict) -> None:
    """A MATLAB v7.3 file as MATLAB writes it: column-major datasets, structs as groups."""
    with h5py.File(path, "w", userblock_size=512) as f:
        for name, value in variables.items():
            if isinstance(value, dict):
                group = f.create_group(name)
                group.attrs["MATLAB_class"] = np.bytes_("struct")
                for field, v in value.items():
                    group.create_dataset(field, data=np.asarray(v)[None, :])
            else:
                f.create_dataset(name, data=np.asarray(value).T)


def test_mat_struct_of_channels_mapped_by_name(tmp_path, frame, canonical):
    fields = {NAMES[c]: frame[c].to_numpy() for c in COLUMNS}
    mat5 = tmp_path / "runs.mat"
    scipy.io.savemat(mat5, {"run_01": fields, "info": {"operator": "PC"}})
    mat73 = tmp_path / "runs73.mat"
    _write_mat73(mat73, {"run_01": fields})
    for path in (mat5, mat73):
        (run,), _ = _si(path, _renamed())
        assert run.name == "run_01" and run.meta["source_variable"] == "run_01"
        _assert_same(run, canonical)
    with pytest.raises(InputError, match=r"struct 'run_01' has the fields .* but not Time"):
        scipy.io.savemat(mat5, {"run_01": {k: v for k, v in fields.items() if k != "Time"}})
        _si(mat5, _renamed())


def test_mat_one_vector_per_channel(tmp_path, frame, canonical):
    path = tmp_path / "run_01.mat"
    scipy.io.savemat(path, {NAMES[c]: frame[c].to_numpy()[:, None] for c in COLUMNS})
    (run,), _ = _si(path, _renamed())
    assert run.name == "run_01"
    _assert_same(run, canonical)
    result = runner.invoke(app, ["ingest", str(path), "-w", str(tmp_path / "w")])
    assert result.exit_code == 2
    assert "no N×7 numeric matrix" in result.stderr and "P_high [2000×1]" in result.stderr


def test_mat_transposed_matrix(tmp_path, frame, canonical):
    path = tmp_path / "umu.mat"
    scipy.io.savemat(path, {"run_01": frame.to_numpy().T})
    (run,), _ = _si(path)
    assert run.name == "run_01"
    _assert_same(run, canonical)


def test_an_ambiguous_separator_is_refused_naming_what_was_found(tmp_path):
    path = tmp_path / "run_01.csv"
    path.write_text("time;pressure,bar;current,A\n" + "0;1,5;2,5\n" * 200)
    result = runner.invoke(app, ["ingest", str(path), "-w", str(tmp_path / "w")])
    assert result.exit_code == 2
    (line,) = result.stderr.strip().splitlines()
    assert (
        f"{path}: cannot tell the separator: the header (line 1) holds ',' 2 times and ';' 2 times"
        in line
    )
    assert 'set [ingest] separator = "," or separator = ";", or pass --separator \',\'' in line
    assert not (tmp_path / "w").exists() or not any((tmp_path / "w").rglob("*.h5"))


def test_a_separator_set_against_the_file_names_the_one_it_has(tmp_path, frame):
    path = tmp_path / "run_01.csv"
    frame.to_csv(path, sep=";", decimal=",", index=False)
    work = tmp_path / "w"
    result = runner.invoke(app, ["ingest", str(path), "-w", str(work), "--separator", ","])
    assert result.exit_code == 2
    assert result.stderr.strip() == (
        f"hstid: error: {path}: the header is separated by ';' and the numbers use decimal commas; "
        "set [ingest] separator = \";\" and decimal = \",\" or pass --separator ';' --decimal ','"
    )
    assert not any(work.rglob("*.h5")) if work.exists() else True
    result = runner.invoke(
        app, ["ingest", str(path), "-w", str(work), "--separator", ";", "--decimal", "."]
    )
    assert result.exit_code == 2
    assert "numbers use decimal commas ('0,0'); set [ingest] separator" in result.stderr
    result = runner.invoke(app, ["ingest", str(path), "-w", str(work), "--separator", "tab"])
    assert result.exit_code == 2 and "separated by ';'" in result.stderr
    result = runner.invoke(app, ["ingest", str(path), "-w", str(work), "--separator", ";"])
    assert result.exit_code == 0, result.output
    assert (work / "run_01" / "ingest.h5").is_file()


def test_an_unknown_mat_layout_lists_the_variables_and_the_options(tmp_path):
    path = tmp_path / "umu.mat"
    scipy.io.savemat(path, {"x": np.ones((3, 3)), "note": {"operator": "PC"}})
    with pytest.raises(InputError) as err:
        _si(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: no N×7 numeric matrix (t,p_return,p,i_p,i_m,n_p,n_m; or 7×N)")
    assert "named by [ingest.columns] (t,p_return,p,i_p,i_m,n_p,n_m)" in msg
    assert msg.endswith("variables: note (struct: operator), x [3×3]")


def test_a_unit_row_that_contradicts_the_config_is_refused(tmp_path, frame, canonical):
    body = frame.assign(t=np.arange(len(frame), dtype=float)).to_csv(index=False).split("\n", 1)[1]
    path = tmp_path / "run_01.csv"
    path.write_text(",".join(COLUMNS) + "\nms,bar,bar,A,A,rpm,rpm\n" + body)
    with pytest.raises(InputError) as err:
        _si(path)
    assert str(err.value) == (
        f"{path}: the unit row (line 2) gives column 't' in 'ms', [ingest.column_units] in 's'; "
        'set [ingest.column_units] t = "ms"'
    )
    cfg = default_config().replace(ingest={"column_units": {"t": "ms"}})
    _assert_same(_si(path, cfg)[0][0], canonical)


@pytest.mark.parametrize(
    "command", ["ingest", "fit", "apply", "greybox", "validate", "discover", "observe", "predict"]
)
def test_every_command_reading_raw_files_takes_the_layout_options(command):
    result = runner.invoke(app, [command, "--help"], terminal_width=200)
    assert result.exit_code == 0
    for flag in ("--separator", "--decimal", "--header-row", "--unit-rows"):
        assert flag in result.output, (command, flag)
