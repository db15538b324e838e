"""A compiled parser for the canonical numeric CSV, the fast path of :mod:`hstid.io.readers`.

It accepts only the plainest form of the file: an ASCII header of exactly the expected
column names (any order, no quotes, no spaces), then rows of exactly that many plain
decimal numbers (``-12.345``, ``+1``, ``1.``, ``6e-3``) separated by ``,``, lines ending in
``\\n`` or ``\\r\\n``, no blank line, nothing else. Anything else — a quoted or empty cell,
``nan``, a blank line, another separator, a row with more or fewer cells, a BOM — makes it
answer ``None``, and the reader parses the file with pandas as before, so every error
message (and the line it names) is the one pandas' path gives.

Values are bit-identical to pandas' C reader (``float_precision="high"``, its default):
a number is accepted only if it has at most 15 digits (leading zeros included, as pandas
counts them) and a decimal exponent of at most 22 in magnitude. Then the digits are an
exact integer ``m < 2**53`` and ``10**|e|`` an exact double, and pandas' ``m * 10**e`` or
``m / 10**-e`` is one correctly rounded operation, which this parser repeats. A number
outside those bounds sends the whole file to pandas.

The kernel is compiled by numba on first use and cached on disk (``cache=True``); it runs
on one thread.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["parse_numeric_csv"]

#: Exact doubles 10**0 … 10**22.
_POW10 = np.array([10.0**k for k in range(23)], dtype=np.float64)


@njit(cache=True, nogil=True)
def _parse_rows(buf, start, stop, out, row0, pow10):  # pragma: no cover - compiled
    """Parse the rows in ``buf[start:stop]`` into ``out[:, row0:]``; ``buf[stop - 1]`` must
    be ``'\\n'`` (every row then ends before ``stop`` without a bounds check per byte).

    Returns the number of rows parsed, or -1 if anything in the range is not the plain
    form (the caller then leaves the file to pandas)."""
    ncols = out.shape[0]
    nmax = out.shape[1]
    # ``buf[np.uint64(pos)]``: an unsigned index spares numba's negative-index wraparound
    # on every byte read (15-20 % of the kernel's time, measured).
    pos = start
    row = row0
    while pos < stop:
        if row >= nmax:
            return -1
        for c in range(ncols):
            ch = buf[np.uint64(pos)]
            neg = ch == 45  # '-'
            if neg or ch == 43:  # '+'
                pos += 1
            # The digits, accumulated into an integer: written out three times (whole part,
            # fraction, exponent) because a shared helper measured twice as slow.
            m = np.uint64(0)
            digits = 0
            d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
            while d < 10:
                m = m * np.uint64(10) + d
                digits += 1
                pos += 1
                d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
            if digits == 0:
                return -1
            exp = 0
            if buf[np.uint64(pos)] == 46:  # '.'
                pos += 1
                d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
                while d < 10:
                    m = m * np.uint64(10) + d
                    exp -= 1
                    pos += 1
                    d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
            if digits - exp > 15:
                return -1
            ch = buf[np.uint64(pos)]
            if ch == 101 or ch == 69:  # 'e', 'E'
                pos += 1
                eneg = buf[np.uint64(pos)] == 45
                if eneg or buf[np.uint64(pos)] == 43:
                    pos += 1
                e = np.uint64(0)
                edigits = 0
                d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
                while d < 10:
                    e = e * np.uint64(10) + d
                    edigits += 1
                    pos += 1
                    d = np.uint64(buf[np.uint64(pos)]) - np.uint64(48)
                if edigits == 0 or edigits > 3:
                    return -1
                exp += -np.int64(e) if eneg else np.int64(e)
                ch = buf[np.uint64(pos)]
            if exp > 22 or exp < -22:
                return -1
            v = float(m)
            if neg:
                v = -v
            if exp > 0:
                v = v * pow10[exp]
            elif exp < 0:
                v = v / pow10[-exp]
            out[c, row] = v
            pos += 1
            if c < ncols - 1:
                if ch != 44:  # ','
                    return -1
            elif ch == 13:  # '\\r\\n'
                if buf[np.uint64(pos)] != 10:
                    return -1
                pos += 1
            elif ch != 10:
                return -1
        row += 1
    return row - row0


def parse_numeric_csv(data: bytes, expected: list[str]) -> dict[str, np.ndarray] | None:
    """Header name -> values of a canonical numeric CSV held in ``data``; None if the file is
    not in the plain form this parser accepts (see the module's docstring).

    ``expected``: the header names the file must have, each exactly once, in any order.
    """
    header_end = data.find(b"\n")
    if header_end < 0:
        return None
    header = data[:header_end]
    if header.endswith(b"\r"):
        header = header[:-1]
    try:
        names = header.decode("ascii").split(",")
    except UnicodeDecodeError:
        return None
    if len(names) != len(expected) or set(names) != set(expected):
        return None
    start = header_end + 1
    if len(data) <= start:
        return None  # no data row: pandas' path says so
    if not data.endswith(b"\n"):
        data = data + b"\n"  # the kernel relies on a last '\n'
    buf = np.frombuffer(data, dtype=np.uint8)
    stop = len(buf)
    ncols = len(names)
    # A row has at least a digit and a separator per cell: room for every row (the pages
    # past the last row are never touched, so never allocated; counting lines costs more).
    out = np.empty((ncols, (stop - start) // (2 * ncols) + 1), dtype=np.float64)
    n = _parse_rows(buf, start, stop, out, 0, _POW10)
    if n <= 0:
        return None
    return {name: out[k, :n] for k, name in enumerate(names)}
