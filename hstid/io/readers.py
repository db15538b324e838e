"""Readers for the logger files a user of the thesis's workflow has.

- CSV (``.csv``, ``.csv.gz``) with the canonical header ``t,p_return,p,i_p,i_m,n_p,n_m``
  (s, bar, A, A, rpm, rpm), or other headers through ``[ingest.columns]`` of the config;
- MATLAB ``.mat``, v4/v5 through :func:`scipy.io.loadmat` and v7.3 (HDF5) through h5py,
  holding N×7 matrices in the canonical column order, one run per variable (the thesis's
  ``umu_all_fix.mat`` with ``umu_01`` … ``umu_12``);
- Excel ``.xlsx`` as exported from the Hydrotechnik MS5050 logger (§5.1): first sheet,
  header row.

A reader returns :class:`RawTable` objects (columns in the *file's* units, canonical
names) and raises :class:`~hstid.errors.InputError` with one line naming the file, and
where it applies the column and row, for anything it cannot read. Checking values
(NaN, time, ranges) is :mod:`hstid.io.checks`'s job.

Row numbers in messages are those a person sees when opening the file: for CSV and
XLSX the header is row 1 and the first data row is row 2; for ``.mat`` the matrix row
(1-based).

Every input is checked by :func:`check_input_file` before it is opened: a regular file
(a symbolic link is followed to one) of at most :data:`MAX_FILE_BYTES`. A ``.gz`` is
inflated in a stream, refused past :data:`MAX_INFLATED_BYTES` or past
:data:`MAX_INFLATE_RATIO` times the compressed bytes read so far (beyond its first
:data:`RATIO_FREE_BYTES`). A v7.3 ``.mat`` is read only from inside the file: an HDF5
external link, a link leading out of the file, external storage or a virtual dataset is
refused, so the file recorded as the run's parent is all the run depends on.
"""

from __future__ import annotations

import gzip
import io
import os
import posixpath
import re
import stat
import unicodedata
import warnings
import zipfile
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import numpy as np

from ..config import CHANNELS, ColumnMap
from ..errors import InputError, where

__all__ = [
    "RawTable",
    "read_runs",
    "run_name_for",
    "mat_run_names",
    "check_run_name",
    "check_input_file",
    "read_input_bytes",
    "SUPPORTED_SUFFIXES",
    "MAX_FILE_BYTES",
    "MAX_INFLATED_BYTES",
    "MAX_INFLATE_RATIO",
    "RATIO_FREE_BYTES",
    "MAX_RUN_NAME_BYTES",
]

SUPPORTED_SUFFIXES = (".csv", ".csv.gz", ".mat", ".xlsx")

#: Largest input file read [bytes] (a 120 s, 1 kHz logger run is some 6 MB of CSV).
MAX_FILE_BYTES = 4 << 30
#: Largest inflated size of a ``.gz`` input, or of the data in an ``.xlsx`` or a v7.3
#: ``.mat`` [bytes].
MAX_INFLATED_BYTES = 2 << 30
#: Largest ratio of inflated to compressed bytes of a ``.gz`` input beyond its first
#: :data:`RATIO_FREE_BYTES` (a logger CSV inflates some 4 to 20 times).
MAX_INFLATE_RATIO = 200
#: Inflated bytes of a ``.gz`` read before :data:`MAX_INFLATE_RATIO` applies [bytes].
RATIO_FREE_BYTES = 16 << 20
#: Longest run name [bytes of UTF-8]: it names a folder of the workdir.
MAX_RUN_NAME_BYTES = 100

#: Bytes inflated per step when streaming a ``.gz``.
_INFLATE_CHUNK = 4 << 20


@dataclass
class RawTable:
    """One run as read from a file, before checks and unit conversion.

    Attributes
    ----------
    name : str
        Run name: the file stem (CSV, XLSX) or the variable name (``.mat``).
    source : Path
    columns : dict of str -> ndarray (n,)
        Canonical column name -> values in the file's units.
    row_offset : int
        Add to a 0-based data index to get the row number a person sees when the file has
        no blank lines (see :meth:`row`, which counts them).
    variable : str
        ``.mat`` variable name ("" otherwise).
    file_format : str
        "csv", "mat-v5", "mat-v7.3" or "xlsx".
    """

    name: str
    source: Path
    columns: dict[str, np.ndarray]
    row_offset: int
    variable: str = ""
    file_format: str = "csv"
    _lines: np.ndarray | None = field(default=None, init=False, repr=False, compare=False)

    @property
    def n_rows(self) -> int:
        return len(self.columns["t"])

    def row(self, index: int, *, n_rows: int | None = None) -> int:
        """The row a person sees for the 0-based data index ``index``: for a CSV its line in
        the file, counting the blank lines the parser skipped (found by reading the file
        again, so only when a message needs it). ``n_rows``: the parsed row count, while
        the columns are still being filled."""
        if self.file_format == "csv":
            if self._lines is None:
                lines = _csv_data_lines(self.source, self.n_rows if n_rows is None else n_rows)
                self._lines = np.empty(0, dtype=np.int64) if lines is None else lines
            if 0 <= index < self._lines.size:
                return int(self._lines[index])
        return index + self.row_offset


def run_name_for(path: Path) -> str:
    """Run name of a CSV/XLSX file: its stem without ``.csv``/``.gz``/``.xlsx``."""
    name = path.name
    for suffix in (".csv.gz", ".csv", ".xlsx"):
        if name.lower().endswith(suffix):
            return check_run_name(name[: -len(suffix)], path)
    return check_run_name(path.stem, path)


_MAT_NUMERIC = {
    "double",
    "single",
    "int8",
    "uint8",
    "int16",
    "uint16",
    "int32",
    "uint32",
    "int64",
    "uint64",
    "logical",
}


def mat_run_names(path: Path) -> list[str] | None:
    """Run names of a ``.mat`` file (v4/v5 or v7.3) read from its headers alone: its N×7
    numeric variables, each checked by :func:`check_run_name`; None if the file cannot be
    listed (reading it then says why)."""

    def n_by_7(shape) -> bool:
        return len(shape) == 2 and shape[1] == len(CHANNELS) and shape[0] > len(CHANNELS)

    import h5py  # 0.2 s to import: paid only where a .mat is read

    try:
        if not path.is_file():
            return None
        if h5py.is_hdf5(path):
            with h5py.File(path, "r") as f:
                names = [
                    n
                    for n in sorted(f.keys())
                    if not n.startswith("#")
                    and isinstance(f[n], h5py.Dataset)
                    and f[n].dtype.kind in "fiu"
                    and n_by_7(f[n].shape[::-1])
                ]
        else:
            import scipy.io  # 0.45 s to import: paid only where a v4/v5 .mat is read

            names = [
                n
                for n, shape, cls in sorted(scipy.io.whosmat(path))
                if not n.startswith("__") and cls in _MAT_NUMERIC and n_by_7(shape)
            ]
    except Exception:  # an unreadable file: reading it says why
        return None
    return [check_run_name(n, path) for n in names]


def check_run_name(name: str, source: object) -> str:
    """A run name becomes a folder of the workdir (and ``+`` joins training runs): refuse the
    names that would escape it or collide, that hold a control character or bytes that are
    not UTF-8, or that are longer than :data:`MAX_RUN_NAME_BYTES`."""
    if name in ("", ".", "..") or any(c in name for c in "/\\+") or name.startswith("."):
        raise InputError(
            f"{source}: run name {name!r} cannot name a folder of the workdir (no '/', '\\', '+', leading '.')"
        )
    shown = repr(name[:40] + ("..." if len(name) > 40 else ""))
    bad = next((c for c in name if unicodedata.category(c) in ("Cc", "Cs")), None)
    if bad is not None:
        raise InputError(
            f"{source}: run name {shown} holds {_char_label(bad)}; it cannot name a folder of the workdir"
        )
    size = len(name.encode("utf-8"))
    if size > MAX_RUN_NAME_BYTES:
        raise InputError(
            f"{source}: run name {shown} is {size} bytes long; a run name names a folder of the workdir "
            f"and may be at most {MAX_RUN_NAME_BYTES}"
        )
    return name


def _char_label(c: str) -> str:
    """A control character or an undecodable byte, as a message names it."""
    if 0xDC80 <= ord(c) <= 0xDCFF:  # a byte the file system's name has that UTF-8 does not decode
        return f"the byte 0x{ord(c) - 0xDC00:02x}, which is not UTF-8"
    kind = "the unpaired surrogate" if unicodedata.category(c) == "Cs" else "the control character"
    return f"{kind} U+{ord(c):04X}"


# --------------------------------------------------------------------------- bounded reads


def check_input_file(path: str | Path) -> os.stat_result:
    """The status of the input file ``path`` (a symbolic link followed to its target), which
    must be a regular file of at most :data:`MAX_FILE_BYTES`: one ``stat`` call, the file is
    not opened. Raises :class:`~hstid.errors.InputError` for a missing path, a folder, a
    device, a FIFO or a socket, and for a larger file."""
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a folder, not a data file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(
            f"{path}: is {_file_kind(st.st_mode)}{_link_note(path)}, not a regular data file"
        )
    if st.st_size > MAX_FILE_BYTES:
        raise InputError(
            f"{path}: {_size(st.st_size)} is larger than {_size(MAX_FILE_BYTES)} (the cap for an input file)"
        )
    return st


def read_input_bytes(path: str | Path, data: bytes | None = None) -> bytes:
    """The bytes a reader parses from ``path``: a ``.gz`` inflated (in a stream, within
    :data:`MAX_INFLATED_BYTES` and :data:`MAX_INFLATE_RATIO`), any other file as it is
    (within :data:`MAX_FILE_BYTES`). ``data``: the file's bytes if already read.

    Raises :class:`~hstid.errors.InputError` for a file that is not a regular file or is
    over a cap; ``EOFError``, ``zlib.error`` or ``gzip.BadGzipFile`` for a damaged ``.gz``.
    """
    path = Path(path)
    gz = path.name.lower().endswith(".gz")
    if data is not None:
        return _inflate(path, io.BytesIO(data)) if gz else data
    with _open_regular(path) as f:
        if gz:
            return _inflate(path, f)
        blob = f.read(MAX_FILE_BYTES + 1)
    if len(blob) > MAX_FILE_BYTES:
        raise InputError(f"{path}: larger than {_size(MAX_FILE_BYTES)} (the cap for an input file)")
    return blob


def _open_regular(path: Path) -> BinaryIO:
    """``path`` opened for reading, refused unless it is a regular file: opened without
    blocking (a FIFO does not wait for a writer), then checked on the open descriptor."""
    flags = (
        os.O_RDONLY
        | getattr(os, "O_NONBLOCK", 0)
        | getattr(os, "O_NOCTTY", 0)
        | getattr(os, "O_BINARY", 0)
    )
    try:
        fd = os.open(path, flags)
    except (FileNotFoundError, NotADirectoryError):
        raise InputError(f"{path}: file not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror or exc})") from None
    mode = os.fstat(fd).st_mode
    if not stat.S_ISREG(mode):
        os.close(fd)
        what = "a folder" if stat.S_ISDIR(mode) else _file_kind(mode)
        raise InputError(f"{path}: is {what}{_link_note(path)}, not a regular data file")
    return os.fdopen(fd, "rb")


def _inflate(path: Path, raw: BinaryIO) -> bytes:
    """The inflated content of the gzip stream ``raw``, refused past the caps."""
    chunks, total = [], 0
    with gzip.GzipFile(fileobj=raw, mode="rb") as gz:
        while chunk := gz.read(_INFLATE_CHUNK):
            total += len(chunk)
            if total > MAX_INFLATED_BYTES:
                raise InputError(
                    f"{path}: inflates beyond {_size(MAX_INFLATED_BYTES)} (the cap for a .gz input); "
                    "unpack it yourself if it is really that large"
                )
            if total > RATIO_FREE_BYTES and total > MAX_INFLATE_RATIO * max(raw.tell(), 1):
                raise InputError(
                    f"{path}: inflates more than {MAX_INFLATE_RATIO} times its compressed size (the cap for a .gz "
                    f"input beyond its first {_size(RATIO_FREE_BYTES)}); "
                    "unpack it yourself if it is really that compressible"
                )
            chunks.append(chunk)
    return b"".join(chunks)


def _file_kind(mode: int) -> str:
    """What a file that is not a regular file is, as a message names it."""
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def _link_note(path: str | Path) -> str:
    """`` (a link to TARGET)`` for a symbolic link, else ""."""
    return f" (a link to {os.path.realpath(path)})" if os.path.islink(path) else ""


def _size(n: int) -> str:
    """``n`` bytes as a message gives a size: in GiB or MiB with one decimal, or in bytes."""
    if n >= 1 << 30:
        return f"{n / (1 << 30):.1f} GiB"
    if n >= 1 << 20:
        return f"{n / (1 << 20):.1f} MiB"
    return f"{n} bytes"


def read_runs(
    path: str | Path,
    columns: ColumnMap | None = None,
    *,
    data: bytes | None = None,
    compiled: bool = False,
) -> list[RawTable]:
    """Read every run in ``path`` (one for CSV/XLSX, one per N×7 variable for ``.mat``).

    ``data``: the file's bytes if the caller has already read them (to hash them), so a CSV
    is not read again. ``compiled``: try the compiled parser of :mod:`hstid.io._fast_csv`
    on a CSV first (5 ms for a 120 s, 1 kHz logger file where pandas takes 16-20 ms on two
    threads; 18 ms for a bundled ``.csv.gz`` run where pandas takes 35 ms; but the first use
    in a process imports and starts numba, some 0.4-0.7 s); a file it does not accept is
    read by pandas as without it, so the values and every message are the same either way.
    """
    path = Path(path)
    check_input_file(path)
    lower = path.name.lower()
    if lower.endswith((".csv", ".csv.gz")):
        return [_read_any_csv(path, columns, data, compiled)]
    if lower.endswith(".xlsx"):
        return [_read_xlsx(path, columns)]
    if lower.endswith(".mat"):
        return _read_mat(path)
    raise InputError(f"{path}: unsupported file type (hstid reads {', '.join(SUPPORTED_SUFFIXES)})")


# --------------------------------------------------------------------------- CSV


def _read_any_csv(
    path: Path, columns: ColumnMap | None, data: bytes | None, compiled: bool
) -> RawTable:
    """The run of a CSV or CSV.gz: by the compiled parser if ``compiled`` and it accepts the
    file, else by pandas. A ``.gz`` is inflated here, within the caps, for either."""
    text = None
    if compiled or path.name.lower().endswith(".gz"):
        try:
            text = read_input_bytes(path, data)
        except (EOFError, zlib.error, OSError) as exc:
            raise _csv_error(path, exc) from None
    table = _read_plain_csv(path, columns, text) if compiled else None
    return table or _read_csv(path, columns, text if path.name.lower().endswith(".gz") else None)


def _read_csv(path: Path, columns: ColumnMap | None, text: bytes | None = None) -> RawTable:
    """The run of a CSV parsed by pandas from ``text`` (the inflated bytes of a ``.gz``) or,
    if None, from the file."""
    import pandas as pd  # 0.6 s to import: the compiled parser's plain CSVs never pay it

    def source():
        return path if text is None else io.BytesIO(text)

    header_to_name = _header_map(columns)
    try:
        # Fast path: every cell numeric. A non-numeric cell makes the C parser raise
        # ValueError without saying where; we then reread as text to locate it.
        frame = _pandas_csv(source(), dtype=np.float64)
    except ValueError as exc:
        if isinstance(exc, (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError)):
            raise _csv_error(path, exc) from None
        try:
            frame = _pandas_csv(source(), dtype=str, keep_default_na=False)
        except _CSV_FAILURES as exc2:
            raise _csv_error(path, exc2) from None
    except _CSV_FAILURES as exc:
        raise _csv_error(path, exc) from None
    return _table_from_frame(path, frame, header_to_name, row_offset=2, file_format="csv")


def _read_plain_csv(path: Path, columns: ColumnMap | None, data: bytes) -> RawTable | None:
    """The run of a CSV in the plain canonical form, parsed by the compiled parser from
    ``data`` (the file's bytes, inflated for a ``.gz``); None for any other file (pandas
    then reads it, and reports what is wrong)."""
    from ._fast_csv import parse_numeric_csv  # numba, 0.6-1.3 s to import: paid only when asked

    header_to_name = _header_map(columns)
    parsed = parse_numeric_csv(data, list(header_to_name))
    if parsed is None:
        return None
    table = RawTable(
        run_name_for(path),
        path,
        {name: parsed[h] for h, name in header_to_name.items()},
        row_offset=2,
    )
    table._lines = np.empty(0, dtype=np.int64)  # no blank line: a row's line is its index + 2
    return table


#: What pandas and gzip raise for a file that is not a readable CSV.
_CSV_FAILURES = (ValueError, Warning, EOFError, OSError, zlib.error, OverflowError, MemoryError)


def _pandas_csv(source, **kwargs):
    import pandas as pd  # 0.6 s to import: the compiled parser's plain CSVs never pay it

    with warnings.catch_warnings():
        # index_col=False: a row with more cells than the header must not silently turn the
        # first column into an index; pandas then warns, and we make that an error.
        warnings.simplefilter("error", pd.errors.ParserWarning)
        return pd.read_csv(source, engine="c", index_col=False, **kwargs)


def _csv_error(path: Path, exc: BaseException) -> InputError:
    import pandas as pd  # 0.6 s to import: paid only for a CSV pandas reads

    if isinstance(exc, pd.errors.EmptyDataError):
        return InputError(f"{path}: file is empty (no header row)")
    if isinstance(exc, UnicodeDecodeError):
        return InputError(f"{path}: not a text file (cannot decode byte {exc.start} as UTF-8)")
    if isinstance(exc, (EOFError, zlib.error, gzip.BadGzipFile)):
        return InputError(f"{path}: compressed file is truncated or corrupt ({exc})")
    if isinstance(exc, pd.errors.ParserWarning):
        return InputError(f"{path}: rows have more cells than the header has columns")
    msg = " ".join(str(exc).split())
    # pandas: "Error tokenizing data. C error: Expected 7 fields in line 5, saw 8"
    if "Expected" in msg and "fields in line" in msg:
        detail = msg.split("C error:")[-1].strip()
        return InputError(f"{path}: wrong number of cells ({detail})")
    return InputError(f"{path}: cannot parse as CSV ({msg[:160]})")


def _csv_data_lines(path: Path, n_rows: int) -> np.ndarray | None:
    """Line number in the file (1-based) of each of the ``n_rows`` data rows pandas parsed.

    pandas skips blank lines (empty, or only spaces and tabs) before and after the header,
    so its row index undercounts the lines after each one. None if the file cannot be
    re-read or does not split into exactly a header and ``n_rows`` rows (quoted cells
    spanning lines); the caller then counts as if there were no blank lines.
    """
    try:
        text = read_input_bytes(path)
    except (InputError, OSError, EOFError, zlib.error):
        return None
    lines = re.split(rb"\r\n|\r|\n", text)
    if lines and lines[-1] == b"":
        lines.pop()
    numbers = [k + 1 for k, line in enumerate(lines) if line.strip(b" \t")]
    if len(numbers) != n_rows + 1:
        return None
    return np.asarray(numbers[1:], dtype=np.int64)


# --------------------------------------------------------------------------- XLSX


def _read_xlsx(path: Path, columns: ColumnMap | None) -> RawTable:
    import pandas as pd  # 0.6 s to import: paid only where a workbook is read

    _check_xlsx_size(path)
    try:
        frame = pd.read_excel(path, sheet_name=0, engine="openpyxl")
    except Exception as exc:  # openpyxl raises many kinds for a damaged workbook
        raise InputError(
            f"{path}: cannot read as an Excel workbook ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None
    return _table_from_frame(path, frame, _header_map(columns), row_offset=2, file_format="xlsx")


def _check_xlsx_size(path: Path) -> None:
    """Refuse a workbook whose parts inflate beyond :data:`MAX_INFLATED_BYTES` (the sizes its
    zip directory declares, which the zip reader holds each part to). A file that is not a
    zip is left to the workbook reader, which says what is wrong."""
    try:
        with zipfile.ZipFile(path) as z:
            total = sum(info.file_size for info in z.infolist())
    except (zipfile.BadZipFile, OSError, EOFError, ValueError):
        return
    if total > MAX_INFLATED_BYTES:
        raise InputError(
            f"{path}: inflates beyond {_size(MAX_INFLATED_BYTES)} (the cap for an .xlsx input); "
            "export the run as CSV if it is really that large"
        )


# --------------------------------------------------------------------------- shared table logic


def _header_map(columns: ColumnMap | None) -> dict[str, str]:
    if columns is None:
        return {c: c for c in CHANNELS}
    return {getattr(columns, c): c for c in CHANNELS}


def _table_from_frame(
    path: Path, frame, header_to_name: dict[str, str], *, row_offset: int, file_format: str
) -> RawTable:
    headers = [str(h).strip() for h in frame.columns]
    frame.columns = headers
    expected = list(header_to_name)
    missing = [h for h in expected if h not in headers]
    if missing and len(headers) == 1 and any(sep in headers[0] for sep in ";\t"):
        sep = "';'" if ";" in headers[0] else "a tab"
        raise InputError(
            f"{path}: the header looks separated by {sep}; hstid reads comma-separated files (export with ',')"
        )
    if missing:
        raise InputError(
            f"{where(path, column=missing[0])}: missing column (header has {','.join(headers)[:120]}; "
            f"expected {','.join(expected)})"
        )
    extra = [h for h in headers if h not in header_to_name]
    if extra:
        raise InputError(
            f"{where(path, column=extra[0])}: unexpected column (expected exactly {','.join(expected)})"
        )
    if len(frame) == 0:
        raise InputError(f"{path}: no data rows after the header")
    table = RawTable(run_name_for(path), path, {}, row_offset, file_format=file_format)
    n_rows = len(frame)
    for header, name in header_to_name.items():
        table.columns[name] = _numeric_column(
            path, frame[header], header, lambda i: table.row(i, n_rows=n_rows)
        )
    return table


def _numeric_column(path: Path, series, header: str, row_of: Callable[[int], int]) -> np.ndarray:
    import pandas as pd  # 0.6 s to import: paid only for a file pandas reads

    if pd.api.types.is_numeric_dtype(series.dtype) and not pd.api.types.is_bool_dtype(series.dtype):
        return series.to_numpy(dtype=np.float64, na_value=np.nan)
    text = series.astype("string").str.strip()
    values = pd.to_numeric(text, errors="coerce")
    bad = (
        values.isna()
        & text.notna()
        & (text != "")
        & ~text.str.lower().isin(["nan", "inf", "-inf", "+inf"])
    )
    if bad.any():
        i = int(np.flatnonzero(bad.to_numpy())[0])
        cell = str(text.iloc[i])[:40]
        raise InputError(f"{where(path, column=header, row=row_of(i))}: not a number: {cell!r}")
    text_l = text.str.lower()
    out = values.to_numpy(dtype=np.float64, na_value=np.nan)
    out[
        (text_l == "inf").to_numpy(dtype=bool, na_value=False)
        | (text_l == "+inf").to_numpy(dtype=bool, na_value=False)
    ] = np.inf
    out[(text_l == "-inf").to_numpy(dtype=bool, na_value=False)] = -np.inf
    return out


# --------------------------------------------------------------------------- MAT


def _read_mat(path: Path) -> list[RawTable]:
    import h5py  # 0.2 s to import: paid only where a .mat is read

    if h5py.is_hdf5(path):
        matrices, fmt = _mat73_matrices(path), "mat-v7.3"
    else:
        matrices, fmt = _mat5_matrices(path), "mat-v5"
    runs, seen = [], []
    for name, value in matrices:
        arr = np.asarray(value)
        seen.append(f"{name} [{'×'.join(str(s) for s in arr.shape)}]")
        if (
            arr.ndim == 2
            and arr.shape[1] == len(CHANNELS)
            and arr.shape[0] > len(CHANNELS)
            and arr.dtype.kind in "fiu"
        ):
            arr = arr.astype(np.float64)
            cols = {c: arr[:, k].copy() for k, c in enumerate(CHANNELS)}
            runs.append(
                RawTable(
                    check_run_name(name, path),
                    path,
                    cols,
                    row_offset=1,
                    variable=name,
                    file_format=fmt,
                )
            )
    if not runs:
        listed = ", ".join(seen[:8]) or "none"
        raise InputError(
            f"{path}: no N×7 numeric matrix (t,p_return,p,i_p,i_m,n_p,n_m) in the file; variables: {listed}"
        )
    return runs


def _mat5_matrices(path: Path):
    import scipy.io  # 0.45 s to import: paid only where a v4/v5 .mat is read

    try:
        data = scipy.io.loadmat(path)
    except NotImplementedError:  # pragma: no cover - v7.3 is caught by is_hdf5 above
        raise InputError(f"{path}: MATLAB v7.3 file that is not valid HDF5") from None
    except Exception as exc:  # scipy raises ValueError, TypeError, struct.error ... for bad files
        raise InputError(
            f"{path}: cannot read as a MATLAB file ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None
    return [
        (k, v)
        for k, v in sorted(data.items())
        if not k.startswith("__") and isinstance(v, np.ndarray)
    ]


def _mat73_matrices(path: Path):
    import h5py  # 0.2 s to import: paid only where a .mat is read

    out = []
    try:
        with h5py.File(path, "r") as f:
            for name in sorted(f.keys()):
                if name.startswith("#"):
                    continue
                _check_link_inside(path, f, name)
                obj = f[name]
                if not isinstance(obj, h5py.Dataset) or obj.dtype.kind not in "fiu":
                    continue
                _check_dataset_inside(path, name, obj)
                # MATLAB writes column-major: an N×7 matrix appears to h5py as 7×N.
                out.append((name, np.asarray(obj[()]).T))
    except OSError as exc:
        raise InputError(f"{path}: cannot read as a MATLAB v7.3 file ({exc})") from None
    return out


#: Soft links followed in a row before a v7.3 ``.mat`` variable counts as a link loop.
_MAX_LINK_HOPS = 16


def _check_link_inside(path: Path, f, name: str) -> None:
    """Refuse the variable ``name`` of the open HDF5 file ``f`` if reaching it leaves the
    file (an external link on the way, or a soft link to such a path) or reaches nothing;
    no link is followed before it is checked."""
    problem = _link_problem(f, "/" + name, 0)
    if problem:
        raise InputError(
            f"{path}: variable {name!r} {problem}; hstid reads only data inside the file it records as the run's source"
        )


def _link_problem(f, target: str, hops: int) -> str | None:
    """What is wrong with reaching ``target`` (an absolute path) in ``f``, or None."""
    import h5py  # 0.2 s to import: paid only where a .mat is read

    if hops > _MAX_LINK_HOPS:
        return "is reached through a loop of soft links"
    reached = ""
    for part in [p for p in target.split("/") if p]:
        here = posixpath.join(reached or "/", part)
        link = f.get(here, getlink=True)
        if link is None:
            return f"is a link to {target}, which is not in the file"
        if isinstance(link, h5py.ExternalLink):
            return f"is reached through an HDF5 external link to {link.filename}:{link.path}"
        if isinstance(link, h5py.SoftLink):
            to = posixpath.normpath(posixpath.join(posixpath.dirname(here), link.path))
            problem = _link_problem(f, to, hops + 1)
            if problem:
                return problem
            here = to
        reached = here
    return None


def _check_dataset_inside(path: Path, name: str, obj) -> None:
    """Refuse a v7.3 ``.mat`` variable whose data lives in other files (external storage, a
    virtual dataset) or would inflate beyond :data:`MAX_INFLATED_BYTES`."""
    if obj.external:
        files = ", ".join(sorted({str(e[0]) for e in obj.external}))
        raise InputError(
            f"{path}: variable {name!r} keeps its data in other files (HDF5 external storage: "
            f"{files}); hstid reads only data inside the file it records as the run's source"
        )
    if obj.is_virtual:
        raise InputError(
            f"{path}: variable {name!r} is an HDF5 virtual dataset (its data lives in other "
            "files); hstid reads only data inside the file it records as the run's source"
        )
    size = obj.size * obj.dtype.itemsize
    if size > MAX_INFLATED_BYTES:
        raise InputError(
            f"{path}: variable {name!r} holds {_size(size)}, beyond {_size(MAX_INFLATED_BYTES)} "
            "(the cap for a .mat variable)"
        )
