"""Writers for the virtual campaign in the formats hstid's ingest reads, and the truth file.

- ``csv`` / ``csv.gz``: one file per run (``run_01.csv``…), canonical header
  ``t,p_return,p,i_p,i_m,n_p,n_m`` (s, bar, bar, A, A, rpm, rpm), fixed decimals (t 1 ms,
  pressures 0.01 bar, currents 0.1 mA, speeds the sensor's quantum). gzip with ``mtime=0``
  and no embedded file name: the same numbers give the same bytes.
- ``mat``: one MATLAB v5 file ``campaign.mat`` holding ``run_01``…``run_12`` as N×7 matrices
  in the canonical column order (the thesis's ``umu_all_fix.mat`` layout); the header's
  creation-time text is replaced by a fixed one so the bytes are reproducible.
- ``xlsx``: one workbook per run (``run_01.xlsx``), first sheet, header row, as the MS5050
  export (§5.1); fixed document times and zip entry times.
- ``truth.h5``: the truth artifact (stage ``"truth"``) that no identification stage reads. It
  records only the machine-config sections the simulator reads (:data:`SIMULATED_SECTIONS`),
  so an edit of ``[filter]``, ``[fit]``, ``[greybox]``, ``[torque]``, … leaves its bytes alone.
"""

from __future__ import annotations

import enum
import gzip
import io
import json
import re
import zipfile
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ..config import CHANNELS, Config
from ..io.fixed_csv import fixed_decimal_csv
from .campaign import RunResult, column_decimals

__all__ = [
    "OutputFormat",
    "write_runs",
    "write_csv",
    "write_mat",
    "write_xlsx",
    "file_names",
    "write_truth",
    "ConfigSections",
    "HEADER",
    "MAT_FILE_NAME",
    "GZIP_LEVEL",
    "TRUTH_FILE_NAME",
    "SIMULATED_SECTIONS",
]

HEADER = ",".join(CHANNELS)
MAT_FILE_NAME = "campaign.mat"
#: gzip level of the ``.csv.gz`` runs: on a run's CSV text level 3 compresses 16 times faster
#: than level 9 into files 20 % larger (level 6: 5 times faster, 2 % larger; level 1: 27 times
#: faster, 34 % larger); the committed campaign uses 9.
GZIP_LEVEL = 3
TRUTH_FILE_NAME = "truth.h5"
_MAT_HEADER_TEXT = b"MATLAB 5.0 MAT-file, written by hstid virtual forwarder"
_FIXED_ZIP_TIME = (1980, 1, 1, 0, 0, 0)
_FIXED_DOC_TIME = "2006-01-01T00:00:00Z"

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

    items = list(zip(results, file_names(results, fmt)))
    if jobs <= 1 or len(items) <= 1:
        return [one(item) for item in items]
    with ThreadPoolExecutor(max_workers=min(jobs, len(items))) as pool:
        return list(pool.map(one, items))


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
    table = np.asarray(table, dtype=float)
    if table.ndim != 2 or table.shape[1] != len(CHANNELS):
        raise ValueError(f"table must be (n, {len(CHANNELS)}), got {table.shape}")
    decimals = column_decimals(quantum_rpm)
    # Each column rounded to its decimals (as the simulator's tables already are), and
    # negative zero, which would print as "-0.00", turned into +0.
    clean = np.column_stack([np.round(table[:, j], d) for j, d in enumerate(decimals)]) + 0.0
    return fixed_decimal_csv(clean, decimals, HEADER)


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


def write_xlsx(path: str | Path, table: np.ndarray, *, quantum_rpm: float = 1.0) -> Path:
    """Write one run as an Excel workbook: first sheet, header row, values in file units."""
    from openpyxl import Workbook  # here: openpyxl loads in ~0.2 s, for the .xlsx format only

    path = Path(path)
    wb = Workbook(write_only=True)
    ws = wb.create_sheet("data")
    ws.append(list(CHANNELS))
    decimals = column_decimals(quantum_rpm)
    for row in np.asarray(table, dtype=float):
        ws.append([round(float(v), d) + 0.0 for v, d in zip(row, decimals)])
    buf = io.BytesIO()
    wb.save(buf)
    path.write_bytes(_reproducible_zip(buf.getvalue()))
    return path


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


def _reproducible_zip(data: bytes) -> bytes:
    """Rewrite a zip (xlsx) with fixed entry times and fixed document times."""
    src = zipfile.ZipFile(io.BytesIO(data))
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as dst:
        for info in src.infolist():
            content = src.read(info.filename)
            if info.filename == "docProps/core.xml":
                content = re.sub(
                    rb"(<dcterms:(created|modified)[^>]*>)[^<]*",
                    rb"\g<1>" + _FIXED_DOC_TIME.encode(),
                    content,
                )
            zi = zipfile.ZipInfo(info.filename, date_time=_FIXED_ZIP_TIME)
            zi.compress_type = zipfile.ZIP_DEFLATED
            zi.external_attr = info.external_attr
            dst.writestr(zi, content)
    return buf.getvalue()
