"""Fixed-decimal CSV text of a numeric table, compiled: the bytes ``"%.{d}f"`` formatting gives
for values already rounded to each column's decimals, at tens of nanoseconds per value.

Python's ``%`` formatting costs about half a microsecond per value, which for a logged run at
1 kHz (seven columns) is several times the simulation of that run. Here each value is turned
into the integer ``rint(v · 10^d)`` and written as digits, with a minus sign for a negative
value (also one that rounds to zero, as ``%`` does; ``-0.0`` has none). For a value that is
the double nearest to a number with ``d`` decimals — what :func:`numpy.round` to ``d``
decimals returns — that integer is exact, so the text equals ``%`` formatting's.

Pure numerics: arrays in, bytes out; no files.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit

__all__ = ["fixed_decimal_csv", "MAX_DECIMALS", "MAX_MAGNITUDE"]

#: Most decimals a column may have.
MAX_DECIMALS = 9
#: Largest magnitude a value may have: its scaled integer stays exact in a double below 2⁵³.
MAX_MAGNITUDE = 1e6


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
    head = (header + "\n").encode("ascii") if header else b""
    # Per value: sign, 7 integer digits, point, decimals, separator.
    width = int(np.sum(dec + 10))
    out = np.empty(table.shape[0] * width, dtype=np.uint8)
    used = _format_rows(table, dec, out)
    return head + out[:used].tobytes()


@njit(cache=True, nogil=True)
def _format_rows(table, dec, out):
    """Write every row of ``table`` into ``out``; the number of bytes written."""
    pow10 = np.empty(dec.max() + 1, dtype=np.float64)
    ipow10 = np.empty(dec.max() + 1, dtype=np.int64)
    pow10[0], ipow10[0] = 1.0, 1
    for d in range(1, pow10.size):
        pow10[d] = pow10[d - 1] * 10.0
        ipow10[d] = ipow10[d - 1] * 10
    digits = np.empty(20, dtype=np.uint8)
    pos = 0
    n, m = table.shape
    for i in range(n):
        for j in range(m):
            d = dec[j]
            v = table[i, j]
            if v < 0.0:
                out[pos] = 45  # "-"
                pos += 1
                v = -v
            q = np.int64(np.rint(v * pow10[d]))
            whole, frac = q // ipow10[d], q % ipow10[d]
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
            if d > 0:
                out[pos] = 46  # "."
                pos += 1
                for s in range(d - 1, -1, -1):
                    out[pos + s] = 48 + frac % 10
                    frac //= 10
                pos += d
            out[pos] = 44 if j < m - 1 else 10  # "," or "\n"
            pos += 1
    return pos
