"""Readers for the logger files a user of the thesis's workflow has.

- CSV (``.csv``, ``.csv.gz``) with the canonical header ``t,p_return,p,i_p,i_m,n_p,n_m``
  (s, bar, A, A, rpm, rpm), or other headers through ``[ingest.columns]`` of the config;
  separated by ``,``, ``;`` or a tab, with decimal points or commas, metadata lines above
  the header and unit rows under it (:mod:`hstid.io.layout`, ``[ingest]`` separator,
  decimal, header_row, unit_rows);
- MATLAB ``.mat``, v4/v5 through :func:`scipy.io.loadmat` and v7.3 (HDF5) through h5py,
  holding N×7 (or 7×N) matrices in the canonical column order, one run per variable (the
  thesis's ``umu_all_fix.mat`` with ``umu_01`` … ``umu_12``); or, in a file with no such
  matrix, structs with one field per channel (one run per struct), or one vector per
  channel (one run, named by the file), fields and vectors named by ``[ingest.columns]``;
- Excel ``.xlsx`` as exported from the Hydrotechnik MS5050 logger (§5.1): first sheet,
  header row (metadata rows above it and unit rows under it as for a CSV).

A reader returns :class:`RawTable` objects (columns in the *file's* units, canonical
names) and raises :class:`~hstid.errors.InputError` with one line naming the file, and
where it applies the column and row, for anything it cannot read. Checking values
(NaN, time, ranges) is :mod:`hstid.io.checks`'s job.

Row numbers in messages are those a person sees when opening the file: for CSV and
XLSX the file's line or row (the header is row 1 and the first data row is row 2 when
nothing is above or under the header); for ``.mat`` the matrix row (1-based).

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
from .layout import (
    HEADER_SEARCH_LINES,
    SAMPLE_LINES,
    CsvLayout,
    FileLayout,
    resolve_csv_layout,
    resolve_rows,
    split_lines,
)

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
    headers : dict of str -> str
        Canonical column name -> its name in the file, where messages name it otherwise than
        ``[ingest.columns]`` does (``.mat``: the canonical names, or the fields and vectors).
    first_data_line : int or None
        0-based line of a CSV from which its data lines are counted, when lines above the
        header or unit rows under it are skipped (None: the header is the first line).
    notes : tuple of str
        What reading found in the file and acted on (lines skipped), one line each.
    """

    name: str
    source: Path
    columns: dict[str, np.ndarray]
    row_offset: int
    variable: str = ""
    file_format: str = "csv"
    headers: dict[str, str] = field(default_factory=dict)
    first_data_line: int | None = None
    notes: tuple[str, ...] = ()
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
                n = self.n_rows if n_rows is None else n_rows
                lines = _csv_data_lines(self.source, n, self.first_data_line)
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
    """Run names of a ``.mat`` file (v4/v5 or v7.3) read from its headers alone: its N×7 and
    7×N numeric variables, each checked by :func:`check_run_name`; None if the file cannot be
    listed, or holds no such matrix (its structs or vectors are runs only as ``[ingest.columns]``
    names them: reading it says which)."""

    def n_by_7(shape) -> bool:
        n = len(CHANNELS)
        return len(shape) == 2 and n in shape and max(shape) > n and min(shape) == n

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
    return [check_run_name(n, path) for n in names] if names else None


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
    layout: FileLayout | None = None,
    data: bytes | None = None,
    compiled: bool = False,
) -> list[RawTable]:
    """Read every run in ``path`` (one for CSV/XLSX, one per matrix or struct for ``.mat``).

    ``layout``: the ``[ingest]`` layout keys (:class:`~hstid.io.layout.FileLayout.of` the
    config's ``[ingest]``); default: every key found in the file. ``data``: the file's bytes
    if the caller has already read them (to hash them), so a CSV is not read again.
    ``compiled``: try the compiled parser of :mod:`hstid.io._fast_csv` on a CSV first (5 ms
    for a 120 s, 1 kHz logger file where pandas takes 16-20 ms on two threads; 18 ms for a
    bundled ``.csv.gz`` run where pandas takes 35 ms; but the first use in a process imports
    and starts numba, some 0.4-0.7 s); a file it does not accept is read by pandas as without
    it, so the values and every message are the same either way.
    """
    path = Path(path)
    check_input_file(path)
    layout = layout or FileLayout()
    lower = path.name.lower()
    if lower.endswith((".csv", ".csv.gz")):
        return [_read_any_csv(path, columns, layout, data, compiled)]
    if lower.endswith(".xlsx"):
        return [_read_xlsx(path, columns, layout)]
    if lower.endswith(".mat"):
        return _read_mat(path, columns)
    raise InputError(f"{path}: unsupported file type (hstid reads {', '.join(SUPPORTED_SUFFIXES)})")


# --------------------------------------------------------------------------- CSV


def _read_any_csv(
    path: Path, columns: ColumnMap | None, layout: FileLayout, data: bytes | None, compiled: bool
) -> RawTable:
    """The run of a CSV or CSV.gz: by the compiled parser if ``compiled``, every layout key is
    left to the file and the parser accepts it (the canonical form), else by pandas in the
    layout ``layout`` and the file give. A ``.gz`` is inflated here, within the caps."""
    text = None
    gz = path.name.lower().endswith(".gz")
    if compiled or gz:
        try:
            text = read_input_bytes(path, data)
        except (EOFError, zlib.error, OSError) as exc:
            raise _csv_error(path, exc) from None
    table = _read_plain_csv(path, columns, text) if compiled and layout.detected else None
    if table is not None:
        return table
    resolved = _csv_layout(path, text if text is not None else _head(path), columns, layout)
    return _read_csv(path, columns, text if gz else None, resolved)


#: Bytes of a CSV's start read to find its layout (the header, unit rows, decimal mark).
_HEAD_BYTES = 1 << 20


def _head(path: Path) -> bytes:
    """The first :data:`_HEAD_BYTES` of ``path`` (b"" if it cannot be read: pandas says why)."""
    try:
        with _open_regular(path) as f:
            return f.read(_HEAD_BYTES)
    except (InputError, OSError):
        return b""


def _csv_layout(
    path: Path, text: bytes, columns: ColumnMap | None, layout: FileLayout
) -> CsvLayout:
    """The layout of the CSV whose bytes (or first bytes) are ``text``. A start that is not
    UTF-8 text is left to pandas as the canonical form (its message names the byte) unless a
    layout key is set."""
    head = text[:_HEAD_BYTES]
    try:
        # Up to the last whole line: the cut may fall inside a character.
        head[: head.rfind(b"\n") + 1 or len(head)].decode("utf-8")
    except UnicodeDecodeError:
        if layout.detected:
            return CsvLayout()
    above = max(HEADER_SEARCH_LINES, (layout.header_row or 0) + (layout.unit_rows or 0) + 1)
    lines = split_lines(head, above + SAMPLE_LINES + 2)
    return resolve_csv_layout(path, lines, list(_header_map(columns)), layout)


def _read_csv(
    path: Path, columns: ColumnMap | None, text: bytes | None, layout: CsvLayout
) -> RawTable:
    """The run of a CSV in ``layout`` parsed by pandas from ``text`` (the inflated bytes of a
    ``.gz``) or, if None, from the file."""
    import pandas as pd  # 0.6 s to import: the compiled parser's plain CSVs never pay it

    def source():
        return path if text is None else io.BytesIO(text)

    # The canonical form is parsed with pandas' defaults, as it always was.
    form = {}
    if not layout.canonical:
        form = {"sep": layout.separator, "decimal": layout.decimal}
        form["skiprows"] = list(layout.skipped)
    header_to_name = _header_map(columns)
    try:
        # Fast path: every cell numeric. A non-numeric cell makes the C parser raise
        # ValueError without saying where; we then reread as text to locate it.
        frame = _pandas_csv(source(), dtype=np.float64, **form)
    except ValueError as exc:
        if isinstance(exc, (pd.errors.ParserError, pd.errors.EmptyDataError, UnicodeDecodeError)):
            raise _csv_error(path, exc) from None
        try:
            frame = _pandas_csv(source(), dtype=str, keep_default_na=False, **form)
        except _CSV_FAILURES as exc2:
            raise _csv_error(path, exc2) from None
    except _CSV_FAILURES as exc:
        raise _csv_error(path, exc) from None
    first = layout.first_data_line if layout.skipped else None
    return _table_from_frame(
        path,
        frame,
        header_to_name,
        row_offset=2 if first is None else first + 1,
        file_format="csv",
        first_data_line=first,
        notes=layout.notes,
    )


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


def _csv_data_lines(path: Path, n_rows: int, first: int | None = None) -> np.ndarray | None:
    """Line number in the file (1-based) of each of the ``n_rows`` data rows pandas parsed.

    pandas skips blank lines (empty, or only spaces and tabs) before and after the header,
    so its row index undercounts the lines after each one. ``first``: the 0-based line the
    data rows start from, when lines above the header or under it were skipped (None: the
    header is the first line that is not blank). None if the file cannot be re-read or does
    not split into exactly a header and ``n_rows`` rows (quoted cells spanning lines); the
    caller then counts as if there were no blank lines.
    """
    try:
        text = read_input_bytes(path)
    except (InputError, OSError, EOFError, zlib.error):
        return None
    lines = re.split(rb"\r\n|\r|\n", text)
    if lines and lines[-1] == b"":
        lines.pop()
    numbers = [k + 1 for k, line in enumerate(lines) if line.strip(b" \t")]
    if first is not None:
        numbers = [0] + [n for n in numbers if n > first]  # a stand-in for the header
    if len(numbers) != n_rows + 1:
        return None
    return np.asarray(numbers[1:], dtype=np.int64)


# --------------------------------------------------------------------------- XLSX


def _read_xlsx(path: Path, columns: ColumnMap | None, layout: FileLayout) -> RawTable:
    """The run of a workbook's first sheet: read once with the header in its first row; read
    again without the rows above the header and the unit rows under it if it has any."""
    _check_xlsx_size(path)
    header_to_name = _header_map(columns)
    frame = _excel(path)
    if layout.header_row == 0 and layout.unit_rows == 0:
        row, skipped, notes = 0, (), ()
    else:
        rows = [[str(h).strip() for h in frame.columns]]
        above = max(HEADER_SEARCH_LINES, (layout.header_row or 0) + (layout.unit_rows or 0) + 1)
        head = frame.head(above + 2)
        rows += [["" if _blank(v) else str(v).strip() for v in r] for r in head.itertuples(False)]
        row, skipped, notes = resolve_rows(path, rows, list(header_to_name), layout)
    if skipped:
        frame = _excel(path, skiprows=list(skipped))
    return _table_from_frame(
        path,
        frame,
        header_to_name,
        row_offset=max([row, *skipped]) + 2,
        file_format="xlsx",
        notes=notes,
    )


def _excel(path: Path, **kwargs):
    """The first sheet of the workbook ``path`` as a frame (``pandas.read_excel``)."""
    import pandas as pd  # 0.6 s to import: paid only where a workbook is read

    try:
        return pd.read_excel(path, sheet_name=0, engine="openpyxl", **kwargs)
    except Exception as exc:  # openpyxl raises many kinds for a damaged workbook
        raise InputError(
            f"{path}: cannot read as an Excel workbook ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None


def _blank(value) -> bool:
    """An empty cell of a frame read from a workbook (NaN, None)."""
    return value is None or (isinstance(value, float) and value != value)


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
    path: Path,
    frame,
    header_to_name: dict[str, str],
    *,
    row_offset: int,
    file_format: str,
    first_data_line: int | None = None,
    notes: tuple[str, ...] = (),
) -> RawTable:
    """The run of a frame parsed from ``path``: the expected columns, each numeric (the other
    arguments are the :class:`RawTable`'s)."""
    headers = [str(h).strip() for h in frame.columns]
    frame.columns = headers
    expected = list(header_to_name)
    missing = [h for h in expected if h not in headers]
    other = [s for s in ";\t," if len(headers) == 1 and s in headers[0]]
    if missing and other:
        sep = {";": ("';'", '";"', "';'"), "\t": ("a tab", '"\\t"', "tab")}.get(
            other[0], ("','", '","', "','")
        )
        raise InputError(
            f"{path}: the header looks separated by {sep[0]}; set [ingest] separator = {sep[1]} "
            f"or pass --separator {sep[2]}"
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
    table = RawTable(
        run_name_for(path),
        path,
        {},
        row_offset,
        file_format=file_format,
        first_data_line=first_data_line,
        notes=notes,
    )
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


def _read_mat(path: Path, columns: ColumnMap | None) -> list[RawTable]:
    """The runs of a ``.mat`` file (:func:`_mat_runs`)."""
    import h5py  # 0.2 s to import: paid only where a .mat is read

    if h5py.is_hdf5(path):
        variables, fmt = _mat73_variables(path), "mat-v7.3"
    else:
        variables, fmt = _mat5_variables(path), "mat-v5"
    return _mat_runs(path, variables, _header_map(columns), fmt)


#: A ``.mat`` variable as read: a numeric array, or a struct (field name -> array).
_MatValue = np.ndarray | dict


def _mat_runs(
    path: Path, variables: list[tuple[str, _MatValue]], header_to_name: dict[str, str], fmt: str
) -> list[RawTable]:
    """The runs of a ``.mat`` file's ``variables``, in the first layout the file holds:

    1. N×7 or 7×N numeric matrices in the canonical column order: one run per matrix;
    2. structs with a field per channel (named by ``[ingest.columns]``): one run per struct;
    3. one vector per channel (named by ``[ingest.columns]``): one run, named by the file.

    A struct, or a set of vectors, holding some channels but not all is refused, naming what
    it lacks; a file with none of the three is refused, listing its variables and shapes."""
    matrices = [(n, m) for n, v in variables if (m := _as_matrix(v)) is not None]
    if matrices:
        return [
            _mat_table(path, name, name, {c: m[:, k] for k, c in enumerate(CHANNELS)}, fmt)
            for name, m in matrices
        ]
    structs = [(n, v) for n, v in variables if isinstance(v, dict)]
    runs = [
        _mat_table(path, name, name, cols, fmt, header_to_name)
        for name, fields in structs
        if (cols := _channels(path, f"struct {name!r}", fields, header_to_name, "fields"))
    ]
    if runs:
        return runs
    vectors = {n: v for n, v in variables if isinstance(v, np.ndarray) and _is_vector(v)}
    cols = _channels(path, "the file", vectors, header_to_name, "vectors")
    if cols:
        return [_mat_table(path, run_name_for(path), "", cols, fmt, header_to_name)]
    listed = ", ".join(_describe(n, v) for n, v in variables[:8]) or "none"
    names = ",".join(header_to_name)
    raise InputError(
        f"{path}: no N×7 numeric matrix (t,p_return,p,i_p,i_m,n_p,n_m; or 7×N) in the file, no "
        f"struct with a field per channel and no vector per channel, named by [ingest.columns] "
        f"({names}); variables: {listed}"
    )


def _as_matrix(value: _MatValue) -> np.ndarray | None:
    """An N×7 float matrix of a numeric N×7 or 7×N (N > 7) variable, else None."""
    if not isinstance(value, np.ndarray) or value.ndim != 2 or value.dtype.kind not in "fiu":
        return None
    n = len(CHANNELS)
    if value.shape[1] == n and value.shape[0] > n:
        return value.astype(np.float64)
    if value.shape[0] == n and value.shape[1] > n:
        return value.T.astype(np.float64)
    return None


def _is_vector(value: np.ndarray) -> bool:
    """A numeric array with more than one value along one axis, one along the others."""
    return value.dtype.kind in "fiu" and value.size > 1 and max(value.shape) == value.size


def _channels(
    path: Path, what: str, arrays: dict, header_to_name: dict[str, str], kind: str
) -> dict[str, np.ndarray] | None:
    """Canonical name -> values of the arrays named by ``header_to_name``; None if ``arrays``
    holds none of them. Refused: some but not all, or vectors of unequal lengths."""
    present = [h for h in header_to_name if h in arrays]
    if not present:
        return None
    missing = [h for h in header_to_name if h not in arrays]
    if missing:
        raise InputError(
            f"{path}: {what} has the {kind} {', '.join(present)} but not {', '.join(missing)} "
            f"(its {kind}: {', '.join(list(arrays)[:12])}); name them in [ingest.columns] "
            "(canonical name = name in the file)"
        )
    cols = {}
    for h, name in header_to_name.items():
        v = np.asarray(arrays[h])
        if v.dtype.kind not in "fiu" or not _is_vector(v):
            raise InputError(
                f"{path}: {what}: {h!r} is {_describe(h, v)}, not a numeric vector (one value per sample)"
            )
        cols[name] = v.reshape(-1).astype(np.float64)
    t = next(h for h, name in header_to_name.items() if name == "t")
    for h, name in header_to_name.items():
        if cols[name].size != cols["t"].size:
            raise InputError(
                f"{path}: {what}: {h!r} has {cols[name].size} values where {t!r} has {cols['t'].size}"
            )
    return cols


def _mat_table(
    path: Path,
    name: str,
    variable: str,
    cols: dict[str, np.ndarray],
    fmt: str,
    header_to_name: dict[str, str] | None = None,
) -> RawTable:
    """A run of a ``.mat`` file; messages name its columns by ``header_to_name`` (a struct's
    fields, vectors), else by the canonical names (a matrix's columns)."""
    headers = {c: c for c in CHANNELS}
    if header_to_name is not None:
        headers = {name_: h for h, name_ in header_to_name.items()}
    return RawTable(
        check_run_name(name, path),
        path,
        {c: np.ascontiguousarray(cols[c]) for c in CHANNELS},
        row_offset=1,
        variable=variable,
        file_format=fmt,
        headers=headers,
    )


def _describe(name: str, value: _MatValue) -> str:
    """A ``.mat`` variable as a message lists it: ``umu_01 [12000×7]``, ``s (struct: t, p)``."""
    if isinstance(value, dict):
        fields = ", ".join(list(value)[:8]) + (", …" if len(value) > 8 else "")
        return f"{name} (struct: {fields})"
    shape = "×".join(str(s) for s in np.shape(value))
    if getattr(value, "dtype", None) is not None and value.dtype.names:
        return f"{name} [{shape} struct array]"
    return f"{name} [{shape}]"


def _mat5_variables(path: Path) -> list[tuple[str, _MatValue]]:
    """The variables of a v4/v5 ``.mat`` file by name: arrays, and 1×1 structs as dicts."""
    import scipy.io  # 0.45 s to import: paid only where a v4/v5 .mat is read

    try:
        data = scipy.io.loadmat(path)
    except NotImplementedError:  # pragma: no cover - v7.3 is caught by is_hdf5 above
        raise InputError(f"{path}: MATLAB v7.3 file that is not valid HDF5") from None
    except Exception as exc:  # scipy raises ValueError, TypeError, struct.error ... for bad files
        raise InputError(
            f"{path}: cannot read as a MATLAB file ({type(exc).__name__}: {str(exc)[:120]})"
        ) from None
    out: list[tuple[str, _MatValue]] = []
    for k, v in sorted(data.items()):
        if k.startswith("__") or not isinstance(v, np.ndarray):
            continue
        if v.dtype.names and v.size == 1:
            out.append((k, {f: np.asarray(v[f].flat[0]) for f in v.dtype.names}))
        else:
            out.append((k, v))
    return out


def _mat73_variables(path: Path) -> list[tuple[str, _MatValue]]:
    """The numeric variables of a v7.3 ``.mat`` file by name, and its structs as dicts of
    their numeric fields, each in MATLAB's shape; every one checked to live in the file."""
    import h5py  # 0.2 s to import: paid only where a .mat is read

    out: list[tuple[str, _MatValue]] = []
    try:
        with h5py.File(path, "r") as f:
            for name in sorted(f.keys()):
                if name.startswith("#"):
                    continue
                _check_link_inside(path, f, name)
                obj = f[name]
                if isinstance(obj, h5py.Group) and _matlab_class(obj) == "struct":
                    out.append((name, _mat73_struct(path, f, name)))
                elif _mat73_numeric(obj):
                    out.append((name, _mat73_array(path, name, obj)))
    except OSError as exc:
        raise InputError(f"{path}: cannot read as a MATLAB v7.3 file ({exc})") from None
    return out


def _mat73_struct(path: Path, f, name: str) -> dict[str, np.ndarray]:
    """The numeric fields of the v7.3 struct ``name`` (field -> array in MATLAB's shape)."""
    fields = {}
    for field_name in sorted(f[name].keys()):
        _check_link_inside(path, f, f"{name}/{field_name}")
        obj = f[name][field_name]
        if _mat73_numeric(obj):
            fields[field_name] = _mat73_array(path, f"{name}.{field_name}", obj)
    return fields


def _mat73_array(path: Path, name: str, obj) -> np.ndarray:
    """A v7.3 dataset's values in MATLAB's shape (MATLAB writes column-major: an N×7 matrix
    appears to h5py as 7×N)."""
    _check_dataset_inside(path, name, obj)
    return np.asarray(obj[()]).T


def _mat73_numeric(obj) -> bool:
    """A v7.3 dataset of numbers (MATLAB stores text as uint16 of class "char")."""
    import h5py  # 0.2 s to import: paid only where a .mat is read

    return (
        isinstance(obj, h5py.Dataset) and obj.dtype.kind in "fiu" and _matlab_class(obj) != "char"
    )


def _matlab_class(obj) -> str:
    value = obj.attrs.get("MATLAB_class", b"")
    return value.decode(errors="replace") if isinstance(value, bytes) else str(value)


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
