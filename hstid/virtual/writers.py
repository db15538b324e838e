"""Writers for the virtual campaign in the formats hstid's ingest reads, and the truth file.

- ``csv`` / ``csv.gz``: one file per run (``run_01.csv``…), canonical header
  ``t,p_return,p,i_p,i_m,n_p,n_m`` (s, bar, bar, A, A, rpm, rpm), fixed decimals (t 1 ms,
  pressures 0.01 bar, currents 0.1 mA, speeds the sensor's quantum). gzip with ``mtime=0``
  and no embedded file name: the same numbers give the same bytes.
- ``mat``: one MATLAB v5 file ``campaign.mat`` holding ``run_01``…``run_12`` as N×7 matrices
  in the canonical column order (the thesis's ``umu_all_fix.mat`` layout); the header's
  creation-time text is replaced by a fixed one so the bytes are reproducible.
- ``xlsx``: one workbook per run (``run_01.xlsx``), one sheet, header row, as the MS5050
  export (§5.1): written part by part (the sheet's rows streamed through the compiled
  formatter of :func:`hstid.io.fixed_csv.fixed_decimal_sheet_rows` and deflated in chunks),
  each number the same text as in the CSV, the header as inline strings (no shared-strings
  part), fixed zip entry times.
- ``truth.h5``: the truth artifact (stage ``"truth"``) that no identification stage reads. It
  records only the machine-config sections the simulator reads (:data:`SIMULATED_SECTIONS`),
  so an edit of ``[filter]``, ``[fit]``, ``[greybox]``, ``[torque]``, … leaves its bytes alone.
"""

from __future__ import annotations

import enum
import gzip
import io
import json
import zipfile
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import CHANNELS, Config
from ..errors import InputError
from ..io.fixed_csv import MAX_SHEET_ROW, fixed_decimal_csv, fixed_decimal_sheet_rows
from .campaign import RunResult, column_decimals, map_in_threads

__all__ = [
    "OutputFormat",
    "write_runs",
    "write_runs_and_truth",
    "write_csv",
    "write_mat",
    "write_xlsx",
    "file_names",
    "write_truth",
    "ConfigSections",
    "HEADER",
    "MAT_FILE_NAME",
    "GZIP_LEVEL",
    "XLSX_DEFLATE_LEVEL",
    "TRUTH_FILE_NAME",
    "SIMULATED_SECTIONS",
]

HEADER = ",".join(CHANNELS)
MAT_FILE_NAME = "campaign.mat"
#: gzip level of the ``.csv.gz`` runs: on a run's CSV text level 3 compresses 16 times faster
#: than level 9 into files 20 % larger (level 6: 5 times faster, 2 % larger; level 1: 27 times
#: faster, 34 % larger); the committed campaign uses 9.
GZIP_LEVEL = 3
#: Deflate level of an ``.xlsx`` workbook's parts: on a run's sheet XML level 1 deflates 1.45
#: times faster than level 3 into files 14 % larger (level 2: 6 % slower, 3 % smaller; level 6:
#: 3.3 times slower, 24 % smaller); the deflate is over half the workbook's writing time.
XLSX_DEFLATE_LEVEL = 1
TRUTH_FILE_NAME = "truth.h5"
_MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, written by hstid virtual forwarder"
#: Rows of a sheet formatted and deflated at a time: a few MB of XML, not the whole sheet.
_XLSX_CHUNK_ROWS = 16_384
_SHEET_PART = "xl/worksheets/sheet1.xml"
_XML_DECLARATION = '<?xml version="1.0" encoding="UTF-8" standalone="yes"?>\n'
_MAIN_NS = "http://schemas.openxmlformats.org/spreadsheetml/2006/main"
_REL_NS = "http://schemas.openxmlformats.org/package/2006/relationships"
_DOC_REL = "http://schemas.openxmlformats.org/officeDocument/2006/relationships"
_SHEETML = "application/vnd.openxmlformats-officedocument.spreadsheetml"
#: The workbook's parts other than the sheet (ECMA-376 Part 1 §18.2, §18.8; Part 2 for the
#: package): one sheet named ``data``, and a minimal style sheet (one font, the two fills
#: every style sheet starts with, one border, one cell format).
_XLSX_PARTS = {
    "[Content_Types].xml": (
        '<Types xmlns="http://schemas.openxmlformats.org/package/2006/content-types">'
        '<Default Extension="rels" ContentType="application/vnd.openxmlformats-package.relationships+xml"/>'
        '<Default Extension="xml" ContentType="application/xml"/>'
        f'<Override PartName="/xl/workbook.xml" ContentType="{_SHEETML}.sheet.main+xml"/>'
        f'<Override PartName="/{_SHEET_PART}" ContentType="{_SHEETML}.worksheet+xml"/>'
        f'<Override PartName="/xl/styles.xml" ContentType="{_SHEETML}.styles+xml"/>'
        "</Types>"
    ),
    "_rels/.rels": (
        f'<Relationships xmlns="{_REL_NS}">'
        f'<Relationship Id="rId1" Type="{_DOC_REL}/officeDocument" Target="xl/workbook.xml"/>'
        "</Relationships>"
    ),
    "xl/workbook.xml": (
        f'<workbook xmlns="{_MAIN_NS}" xmlns:r="{_DOC_REL}">'
        '<sheets><sheet name="data" sheetId="1" r:id="rId1"/></sheets></workbook>'
    ),
    "xl/_rels/workbook.xml.rels": (
        f'<Relationships xmlns="{_REL_NS}">'
        f'<Relationship Id="rId1" Type="{_DOC_REL}/worksheet" Target="worksheets/sheet1.xml"/>'
        f'<Relationship Id="rId2" Type="{_DOC_REL}/styles" Target="styles.xml"/>'
        "</Relationships>"
    ),
    "xl/styles.xml": (
        f'<styleSheet xmlns="{_MAIN_NS}">'
        '<fonts count="1"><font><sz val="11"/><name val="Calibri"/></font></fonts>'
        '<fills count="2"><fill><patternFill patternType="none"/></fill>'
        '<fill><patternFill patternType="gray125"/></fill></fills>'
        '<borders count="1"><border><left/><right/><top/><bottom/><diagonal/></border></borders>'
        '<cellStyleXfs count="1"><xf numFmtId="0" fontId="0" fillId="0" borderId="0"/></cellStyleXfs>'
        '<cellXfs count="1"><xf numFmtId="0" fontId="0" fillId="0" borderId="0" xfId="0"/></cellXfs>'
        '<cellStyles count="1"><cellStyle name="Normal" xfId="0" builtinId="0"/></cellStyles>'
        "</styleSheet>"
    ),
}

#: The machine-config sections the simulator reads (everything else of the plant is in the
#: virtual settings): ``[gearbox]`` for the gear ratios (:func:`~hstid.virtual.settings.overall_ratio`,
#: the drive-shaft speed) and ``[motor]`` for the machine table the true motor map is derived
#: from (:func:`~hstid.virtual.settings.true_motor_table`). ``tests/virtual/test_campaign.py``
#: simulates with a config that has only these sections.
SIMULATED_SECTIONS = ("gearbox", "motor")


@dataclass(frozen=True)
class ConfigSections:
    """Some sections of a machine config, recorded by an artifact as its ``config_hash`` and
    ``config_json`` (the interface :func:`~hstid.io.artifacts.write_artifact` uses).

    The hash is :meth:`Config.section_hash <hstid.config.Config.section_hash>` of the sections,
    which is also the SHA-256 of :meth:`to_json`; the JSON is ``{section: table}`` for exactly
    these sections (not a loadable config).
    """

    config: Config
    sections: tuple[str, ...]

    def to_json(self) -> str:
        d = self.config.to_dict()
        return json.dumps(
            {s: d.get(s) for s in self.sections}, sort_keys=True, separators=(",", ":")
        )

    def hash(self) -> str:
        return self.config.section_hash(*self.sections)


class OutputFormat(str, enum.Enum):
    """File format of the logged runs."""

    csv = "csv"
    csv_gz = "csv.gz"
    mat = "mat"
    xlsx = "xlsx"


def file_names(results: Sequence[RunResult], fmt: OutputFormat | str) -> list[str]:
    """Names of the files :func:`write_runs` writes for ``results`` in ``fmt``, in order.

    Parameters
    ----------
    results : sequence of RunResult
    fmt : OutputFormat
    """
    fmt = OutputFormat(fmt)
    if fmt is OutputFormat.mat:
        return [MAT_FILE_NAME]
    return [f"{r.name}.{fmt.value}" for r in results]


def write_runs(
    results: Sequence[RunResult],
    out: str | Path,
    fmt: OutputFormat | str,
    *,
    quantum_rpm: float,
    compress_mat: bool = False,
    gzip_level: int = GZIP_LEVEL,
    jobs: int = 1,
    on_file: Callable[[Path], None] | None = None,
) -> list[Path]:
    """Write every run's logged table to ``out`` in ``fmt``; returns the files written.

    Parameters
    ----------
    results : sequence of RunResult
    out : path
        Output folder (created).
    fmt : OutputFormat
    quantum_rpm : float
        Speed resolution [rpm]: sets the speed columns' decimals.
    compress_mat : bool
        zlib-compress the ``.mat`` file's variables (smaller, several times slower to write).
    gzip_level : int
        gzip level of ``.csv.gz`` files (1–9).
    jobs : int
        Files written at once, in threads (CSV formatting and gzip release the GIL).
    on_file : callable, optional
        Called with each file as it is written.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    fmt = OutputFormat(fmt)
    if fmt is OutputFormat.mat:
        path = write_mat(
            out / MAT_FILE_NAME, {r.name: r.table for r in results}, compress=compress_mat
        )
        if on_file is not None:
            on_file(path)
        return [path]

    def one(item: tuple[RunResult, str]) -> Path:
        if fmt is OutputFormat.xlsx:
            path = write_xlsx(out / item[1], item[0].table, quantum_rpm=quantum_rpm)
        else:
            path = write_csv(
                out / item[1], item[0].table, quantum_rpm=quantum_rpm, gzip_level=gzip_level
            )
        if on_file is not None:
            on_file(path)
        return path

    return map_in_threads(one, list(zip(results, file_names(results, fmt))), jobs)


def write_runs_and_truth(
    results: Sequence[RunResult],
    out: str | Path,
    fmt: OutputFormat | str,
    *,
    truth: Callable[[], Path] | None,
    quantum_rpm: float,
    compress_mat: bool = False,
    gzip_level: int = GZIP_LEVEL,
    jobs: int = 1,
    on_file: Callable[[Path], None] | None = None,
) -> tuple[list[Path], Path | None]:
    """:func:`write_runs`, with ``truth()`` (which writes the truth file) run beside it in a
    thread of its own: its compression runs while the run files are formatted.

    Returns the files written and what ``truth()`` returned (None without it).
    """
    Path(out).mkdir(parents=True, exist_ok=True)
    with ThreadPoolExecutor(max_workers=1) as background:
        pending = background.submit(truth) if truth is not None else None
        files = write_runs(
            results,
            out,
            fmt,
            quantum_rpm=quantum_rpm,
            compress_mat=compress_mat,
            gzip_level=gzip_level,
            jobs=max(1, jobs - 1) if truth is not None else jobs,
            on_file=on_file,
        )
        truth_path = pending.result() if pending is not None else None
    return files, truth_path


def write_csv(
    path: str | Path, table: np.ndarray, *, quantum_rpm: float = 1.0, gzip_level: int = GZIP_LEVEL
) -> Path:
    """Write one run as canonical CSV (gzip-compressed, reproducibly, if the name ends in ``.gz``).

    Parameters
    ----------
    path : path
    table : ndarray (n, 7)
        Columns in file units (s, bar, bar, A, A, rpm, rpm).
    quantum_rpm : float
        Speed resolution [rpm]: sets the speed columns' decimals.
    gzip_level : int
        gzip level (1–9) of a ``.gz`` file.
    """
    path = Path(path)
    data = csv_bytes(table, quantum_rpm=quantum_rpm)
    if path.name.endswith(".gz"):
        buf = io.BytesIO()
        with gzip.GzipFile(
            filename="", mode="wb", fileobj=buf, compresslevel=gzip_level, mtime=0
        ) as gz:
            gz.write(data)
        data = buf.getvalue()
    path.write_bytes(data)
    return path


def csv_bytes(table: np.ndarray, *, quantum_rpm: float = 1.0) -> bytes:
    """The canonical CSV text of a table, as bytes (header line + one line per row), each
    column with its :func:`~hstid.virtual.campaign.column_decimals` (compiled formatting,
    :func:`hstid.io.fixed_csv.fixed_decimal_csv`)."""
    decimals = column_decimals(quantum_rpm)
    return fixed_decimal_csv(_rounded(table, decimals), decimals, HEADER)


def _run_table(table: np.ndarray) -> np.ndarray:
    """A run's table as floats, checked for its columns (one per channel)."""
    table = np.asarray(table, dtype=float)
    if table.ndim != 2 or table.shape[1] != len(CHANNELS):
        raise ValueError(f"table must be (n, {len(CHANNELS)}), got {table.shape}")
    return table


def _rounded(table: np.ndarray, decimals: Sequence[int]) -> np.ndarray:
    """A run's table (checked) with each column rounded to its decimals (as the simulator's
    tables already are), and negative zero, which would print as "-0.00", turned into +0:
    what the compiled formatters take."""
    table = _run_table(table)
    return np.column_stack([np.round(table[:, j], d) for j, d in enumerate(decimals)]) + 0.0


def write_mat(path: str | Path, runs: dict[str, np.ndarray], *, compress: bool = False) -> Path:
    """Write runs as N×7 variables of one MATLAB v5 file, reproducibly.

    Parameters
    ----------
    path : path
    runs : dict of str -> ndarray (n, 7)
        Each run's table in file units (s, bar, bar, A, A, rpm, rpm).
    compress : bool
        zlib-compress the variables.
    """
    from scipy.io import savemat  # here: scipy.io loads in ~0.5 s, for the .mat format only

    path = Path(path)
    savemat(
        path,
        {name: np.asarray(t, dtype=float) for name, t in runs.items()},
        format="5",
        do_compression=compress,
        oned_as="column",
    )
    # The first 116 bytes are free text holding the creation time: make them fixed.
    with open(path, "r+b") as f:
        f.seek(0)
        f.write(_MAT_HEADER_TEXT.ljust(116, b" "))
    return path


def write_xlsx(
    path: str | Path,
    table: np.ndarray,
    *,
    quantum_rpm: float = 1.0,
    level: int = XLSX_DEFLATE_LEVEL,
) -> Path:
    """Write one run as an Excel workbook, reproducibly: one sheet, the header row, then the
    values in file units with the CSV's decimals (the same text as :func:`write_csv`'s).

    The sheet is rounded, formatted and deflated :data:`_XLSX_CHUNK_ROWS` rows at a time
    straight into the file: a few MB of memory beside the table, whatever its length.

    Parameters
    ----------
    path, table, quantum_rpm
        As for :func:`write_csv`.
    level : int
        Deflate level (1–9) of the workbook's parts.

    Raises
    ------
    InputError
        More rows than a sheet holds (:data:`~hstid.io.fixed_csv.MAX_SHEET_ROW`, the header's
        included).
    """
    path = Path(path)
    table = _run_table(table)
    n = table.shape[0]
    if n + 1 > MAX_SHEET_ROW:
        raise InputError(
            f"{path.name}: {n} rows do not fit an Excel sheet ({MAX_SHEET_ROW} rows with the "
            "header); write the run as csv or csv.gz"
        )
    decimals = column_decimals(quantum_rpm)
    # A part opened by name gets the archive's deflate level and ZipInfo's default entry time,
    # the DOS epoch 1980-01-01 00:00: no clock in the file.
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED, compresslevel=level) as book:
        for name, xml in _XLSX_PARTS.items():
            with book.open(name, "w") as part:
                part.write((_XML_DECLARATION + xml).encode("ascii"))
        with book.open(_SHEET_PART, "w") as sheet:
            sheet.write(_sheet_head(n).encode("ascii"))
            for start in range(0, n, _XLSX_CHUNK_ROWS):
                rows = _rounded(table[start : start + _XLSX_CHUNK_ROWS], decimals)
                sheet.write(fixed_decimal_sheet_rows(rows, decimals, first_row=start + 2))
            sheet.write(b"</sheetData></worksheet>")
    return path


def _sheet_head(n_rows: int) -> str:
    """The sheet XML up to its first data row: the used range and the header row of
    :data:`~hstid.config.CHANNELS` as inline strings."""
    last_column = chr(ord("A") + len(CHANNELS) - 1)
    header = "".join(f'<c t="inlineStr"><is><t>{name}</t></is></c>' for name in CHANNELS)
    return (
        f'{_XML_DECLARATION}<worksheet xmlns="{_MAIN_NS}">'
        f'<dimension ref="A1:{last_column}{n_rows + 1}"/>'
        f'<sheetData><row r="1">{header}</row>'
    )


def write_truth(
    path: str | Path,
    results: Sequence[RunResult],
    *,
    params_by_gear: dict[str, Any],
    effects: Sequence[Any],
    seed: int,
    settings_hash: str,
    settings: dict,
    config: Config,
    extra: dict | None = None,
    float32: bool = False,
) -> Path:
    """Write the truth artifact: per run the true series, and the true parameters and effects.

    Parameters
    ----------
    path : path
        Usually ``OUT/truth.h5``.
    results : runs.
    params_by_gear : dict
        ``{"low": HstParams.to_dict(), "high": ...}`` true parameters (SI, with units).
    effects : list of dict
        Each effect's ``to_dict()``.
    seed : int
    settings_hash : str
        SHA-256 of the virtual settings.
    settings : dict
        The virtual settings as plain data.
    config : Config
        Machine config; the artifact records only its :data:`SIMULATED_SECTIONS` (hash and
        JSON, and their names in the ``config_sections`` attribute).
    extra : dict, optional
        More attributes.
    float32 : bool
        Store series (not time) as float32 rounded to 16 mantissa bits (relative precision
        2⁻¹⁷ ≈ 8e-6: 0.001 bar at 100 bar), which compresses well; for a committed dataset.
    """
    from ..io.artifacts import write_artifact  # here: h5py loads in ~0.1 s, for truth.h5 only

    datasets: dict[str, tuple[np.ndarray, str]] = {}
    runs_attrs = {}
    for r in results:
        for name, (arr, units) in r.truth.items():
            a = np.asarray(arr)
            if float32 and name != "t":
                a = _float32_16bit(a)
            datasets[f"{r.name}/{name}"] = (a, units)
        runs_attrs[r.name] = r.attrs
    attrs = {
        "true_params": params_by_gear,
        "effects": list(effects),
        "seed": int(seed),
        "settings_hash": settings_hash,
        "settings": settings,
        "runs": runs_attrs,
        "sign_convention": "TL is the ground torque at the motor shaft, positive resisting motion (eq 3.14)",
        "config_sections": list(SIMULATED_SECTIONS),
        **(extra or {}),
    }
    # No wall-clock time in the file: the same seed must give the same bytes; and no config
    # section the simulation does not read, so that editing one leaves the bytes alone.
    return write_artifact(
        path,
        stage="truth",
        datasets=datasets,
        attrs=attrs,
        config=ConfigSections(config, SIMULATED_SECTIONS),
        compress=True,
        command="hstid simulate",
        created_utc="unrecorded (byte-reproducible file)",
    )


def _float32_16bit(a: np.ndarray) -> np.ndarray:
    """float32 with the 7 lowest mantissa bits rounded away (round half up on the bit pattern)."""
    bits = np.asarray(a, dtype=np.float32).view(np.uint32)
    keep = np.uint32(0xFFFFFF80)
    rounded = (bits + np.uint32(0x40)) & keep
    # Leave non-finite values (exponent all ones) untouched.
    finite = (bits & np.uint32(0x7F800000)) != np.uint32(0x7F800000)
    return np.where(finite, rounded, bits).view(np.float32)
