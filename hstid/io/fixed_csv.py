"""Fixed-decimal text of a numeric table, compiled: the bytes ``"%.{d}f"`` formatting gives for
values already rounded to each column's decimals, at tens of nanoseconds per value, as CSV
lines or as the rows of a spreadsheet's sheet XML (SpreadsheetML, ECMA-376 Part 1 §18.3).

Python's ``%`` formatting costs about half a microsecond per value, which for a logged run at
1 kHz (seven columns) is several times the simulation of that run. Here each value is turned
into the integer ``rint(v · 10^d)`` and written as digits, with a minus sign for a negative
value (also one that rounds to zero, as ``%`` does; ``-0.0`` has none). For a value that is
the double nearest to a number with ``d`` decimals — what :func:`numpy.round` to ``d``
decimals returns — that integer is exact, so the text equals ``%`` formatting's. A sheet's
cell holds the same text as the CSV's field.

Pure numerics: arrays in, bytes out; no files.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

__all__ = [
    "fixed_decimal_csv",
    "fixed_decimal_sheet_rows",
    "MAX_DECIMALS",
    "MAX_MAGNITUDE",
    "MAX_SHEET_ROW",
]

#: Most decimals a column may have.
MAX_DECIMALS = 9
#: Largest magnitude a value may have: its scaled integer stays exact in a double below 2⁵³.
MAX_MAGNITUDE = 1e6
#: Largest row number of a sheet (Excel's last row).
MAX_SHEET_ROW = 1_048_576


def fixed_decimal_csv(table: np.ndarray, decimals: Sequence[int], header: str = "") -> bytes:
    """The CSV text of ``table``: ``header`` (if any) and one line per row, column ``j`` with
    ``decimals[j]`` decimals, comma-separated, ``\\n``-terminated, ASCII.

    Parameters
    ----------
    table : ndarray (n, m)
        Finite values [any unit], each column rounded to its decimals (:func:`numpy.round`);
        a value not so rounded is written rounded half to even from ``v · 10^d``.
    decimals : sequence of int (m,)
        Decimals per column, 0 … :data:`MAX_DECIMALS`.
    header : str
        First line, without its newline (ASCII); empty for none.

    Raises
    ------
    ValueError
        Wrong shape, decimals out of range, a value not finite or above :data:`MAX_MAGNITUDE`.
    """
    table, dec = _checked(table, decimals)
    head = (header + "\n").encode("ascii") if header else b""
    # Per value: sign, 7 integer digits, point, decimals, separator.
    width = int(np.sum(dec + 10))
    out = np.empty(table.shape[0] * width, dtype=np.uint8)
    used = _format_rows(table, dec, 0, out)
    return head + out[:used].tobytes()


def fixed_decimal_sheet_rows(
    table: np.ndarray, decimals: Sequence[int], first_row: int = 1
) -> bytes:
    """The ``<row>`` elements of a sheet's ``<sheetData>`` for ``table``, numbered from
    ``first_row``: ``<row r="2"><c><v>0.001</v></c>…</row>``, each cell a number whose text
    is the field :func:`fixed_decimal_csv` writes for it; ASCII, no separators.

    The cells carry no ``r`` reference: it is optional (ECMA-376 Part 1 §18.3.1.4), and
    Excel, LibreOffice and openpyxl place such cells in order from column A; with it the
    sheet would be half as large again and take twice as long to deflate.

    Parameters
    ----------
    table : ndarray (n, m)
        As for :func:`fixed_decimal_csv`.
    decimals : sequence of int (m,)
        Decimals per column, 0 … :data:`MAX_DECIMALS`.
    first_row : int
        Row number (1-based, as in the sheet's ``A1`` references) of the table's first row.

    Raises
    ------
    ValueError
        As :func:`fixed_decimal_csv`; a row number outside 1 … :data:`MAX_SHEET_ROW`.
    """
    table, dec = _checked(table, decimals)
    last = first_row + table.shape[0] - 1
    if first_row < 1 or last > MAX_SHEET_ROW:
        raise ValueError(f"rows {first_row}..{last} do not fit a sheet's rows 1..{MAX_SHEET_ROW}")
    # Per row: '<row r="', 7 digits, '">', '</row>'; per value: '<c><v>', the CSV's width
    # less its separator, '</v></c>'.
    width = 23 + int(np.sum(dec + 9 + 14))
    out = np.empty(table.shape[0] * width, dtype=np.uint8)
    used = _format_rows(table, dec, int(first_row), out)
    return out[:used].tobytes()


def _checked(table: np.ndarray, decimals: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """``table`` as a C-contiguous float array and ``decimals`` as int64, checked as
    :func:`fixed_decimal_csv` says (shape, decimals' range, finite values below the bound)."""
    table = np.ascontiguousarray(table, dtype=float)
    dec = np.asarray(decimals, dtype=np.int64)
    if table.ndim != 2 or dec.shape != (table.shape[1],):
        raise ValueError(
            f"table must be (n, {dec.size}) for {dec.size} decimals, got {table.shape}"
        )
    if np.any((dec < 0) | (dec > MAX_DECIMALS)):
        raise ValueError(f"decimals must lie in 0..{MAX_DECIMALS}, got {dec.tolist()}")
    if table.size and not (np.all(np.isfinite(table)) and np.max(np.abs(table)) < MAX_MAGNITUDE):
        raise ValueError(f"values must be finite and below {MAX_MAGNITUDE:g} in magnitude")
    return table, dec


@njit(cache=True, nogil=True)
def _format_rows(table, dec, first_row, out):
    """Write every row of ``table`` into ``out`` — CSV lines if ``first_row`` is 0, else sheet
    ``<row>`` elements numbered from ``first_row`` — and return the number of bytes written.

    One loop for both, the markup behind a branch on ``first_row`` and copied byte by byte
    (by slices it takes a third longer); only the digits of an integer are a helper, inlined:
    the whole value's text written by one would take twice as long (numba makes it less tight).
    """
    pow10 = np.empty(dec.max() + 1, dtype=np.float64)
    ipow10 = np.empty(dec.max() + 1, dtype=np.int64)
    pow10[0], ipow10[0] = 1.0, 1
    for d in range(1, pow10.size):
        pow10[d] = pow10[d - 1] * 10.0
        ipow10[d] = ipow10[d - 1] * 10
    digits = np.empty(20, dtype=np.uint8)
    row_open = np.frombuffer(b'<row r="', dtype=np.uint8)
    cell_open = np.frombuffer(b'"><c><v>', dtype=np.uint8)  # the row's '">' then a cell's
    cell_close = np.frombuffer(b"</v></c>", dtype=np.uint8)
    row_close = np.frombuffer(b"</row>", dtype=np.uint8)
    sheet = first_row > 0
    pos = 0
    n, m = table.shape
    for i in range(n):
        if sheet:
            for s in range(row_open.size):
                out[pos + s] = row_open[s]
            pos += row_open.size
            pos = _put_digits(out, pos, first_row + i, digits)
            out[pos], out[pos + 1] = cell_open[0], cell_open[1]
            pos += 2
        for j in range(m):
            if sheet:
                for s in range(2, 8):
                    out[pos + s - 2] = cell_open[s]
                pos += 6
            d = dec[j]
            v = table[i, j]
            if v < 0.0:
                out[pos] = 45  # "-"
                pos += 1
                v = -v
            q = np.int64(np.rint(v * pow10[d]))
            whole, frac = q // ipow10[d], q % ipow10[d]
            pos = _put_digits(out, pos, whole, digits)
            if d > 0:
                out[pos] = 46  # "."
                pos += 1
                for s in range(d - 1, -1, -1):
                    out[pos + s] = 48 + frac % 10
                    frac //= 10
                pos += d
            if sheet:
                for s in range(8):
                    out[pos + s] = cell_close[s]
                pos += 8
            else:
                out[pos] = 44 if j < m - 1 else 10  # "," or "\n"
                pos += 1
        if sheet:
            for s in range(row_close.size):
                out[pos + s] = row_close[s]
            pos += row_close.size
    return pos


@njit(cache=True, nogil=True, inline="always")
def _put_digits(out, pos, whole, digits):
    """Write the non-negative integer ``whole`` in decimal at ``out[pos]``; the position after
    it (``digits``: 20 bytes of scratch)."""
    k = 0
    while True:
        digits[k] = 48 + whole % 10
        whole //= 10
        k += 1
        if whole == 0:
            break
    for s in range(k - 1, -1, -1):
        out[pos] = digits[s]
        pos += 1
    return pos
