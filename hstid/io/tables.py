"""Reading named columns from any measured data set (``hstid io-fit``): CSV or ``.mat``.

Unlike :mod:`hstid.io.readers`, nothing here assumes a transmission: a CSV's header names
its columns; a ``.mat`` file's variables (vectors, or the columns of a matrix as
``name:k``, 1-based) are its columns.
"""

from __future__ import annotations

from pathlib import Path

import io
import zlib

import numpy as np

from ..errors import InputError, where
from .readers import check_input_file, read_input_bytes

__all__ = ["read_columns"]


def read_columns(path: str | Path, names: list[str]) -> dict[str, np.ndarray]:
    """The named columns of ``path`` as float arrays (each finite, 1-D).

    Columns may have different lengths (a ``.mat`` benchmark stores estimation and
    validation records separately); the caller pairs them.
    """
    path = Path(path)
    check_input_file(path)
    lower = path.name.lower()
    if lower.endswith(".mat"):
        table = _mat_columns(path)
    elif lower.endswith((".csv", ".csv.gz")):
        table = _csv_columns(path)
    else:
        raise InputError(f"{path}: unsupported file type (io-fit reads .csv, .csv.gz and .mat)")
    out = {}
    for name in names:
        if name not in table:
            raise InputError(
                f"{where(path, column=name)}: no such column (the file has {', '.join(list(table)[:12])})"
            )
        x = np.asarray(table[name], dtype=np.float64).reshape(-1)
        bad = ~np.isfinite(x)
        if bad.any():
            raise InputError(
                f"{where(path, column=name, row=int(np.flatnonzero(bad)[0]) + 1)}: value is not finite"
            )
        out[name] = x
    return out


def _csv_columns(path: Path) -> dict[str, np.ndarray]:
    import pandas as pd  # 0.6 s to import: paid only where a CSV is read

    source = path
    if path.name.lower().endswith(".gz"):
        try:
            source = io.BytesIO(read_input_bytes(path))
        except (EOFError, zlib.error, OSError) as exc:
            raise InputError(f"{path}: compressed file is truncated or corrupt ({exc})") from None
    try:
        frame = pd.read_csv(source)
    except Exception as exc:  # pandas raises many kinds for a bad file
        raise InputError(
            f"{path}: cannot parse as CSV ({' '.join(str(exc).split())[:120]})"
        ) from None
    out = {}
    for col in frame.columns:
        values = pd.to_numeric(frame[col], errors="coerce")
        text = frame[col].astype("string")
        bad = values.isna() & text.notna()
        if bad.any():
            row = int(np.flatnonzero(bad.to_numpy())[0]) + 2
            raise InputError(
                f"{where(path, column=str(col), row=row)}: not a number: {str(text[bad].iloc[0])[:30]!r}"
            )
        out[str(col).strip()] = values.to_numpy(dtype=np.float64)
    return out


def _mat_columns(path: Path) -> dict[str, np.ndarray]:
    import scipy.io  # 0.45 s to import: paid only where a .mat is read

    try:
        data = scipy.io.loadmat(path)
    except Exception as exc:
        raise InputError(
            f"{path}: cannot read as a MATLAB v4/v5 file ({type(exc).__name__}: {str(exc)[:100]})"
        ) from None
    out: dict[str, np.ndarray] = {}
    for name, value in data.items():
        if (
            name.startswith("__")
            or not isinstance(value, np.ndarray)
            or value.dtype.kind not in "fiu"
        ):
            continue
        arr = np.atleast_2d(value)
        if 1 in arr.shape:
            out[name] = arr.reshape(-1)
        else:
            for k in range(arr.shape[1]):
                out[f"{name}:{k + 1}"] = arr[:, k]
    return out
