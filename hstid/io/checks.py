"""Checks a raw table must pass before it becomes a :class:`~hstid.data.Run`.

Each failed check raises :class:`~hstid.errors.InputError` with one line naming the file,
the column and the row (as a person opening the file would count them). The checks, in
order: enough rows; finite values; strictly increasing time; a regular sample interval
(within ``[ingest] max_interval_jitter`` of the median, which tolerates the rounding a text
file puts on time); values inside ``[ingest.ranges]``. Then missed reflexes on the 10 Hz
speed channels are repaired (§5.2.3) and counted, the drive-shaft speed is converted to
motor speed if the config says so (§5.2.1), and everything becomes SI.
"""

from __future__ import annotations

import numpy as np

from ..config import CHANNELS, Config
from ..data import Run, sample_rate_of_interval
from ..errors import InputError, where
from ..conditioning.reflexes import repair_missed_reflexes
from ..units import SI_UNITS, to_si
from .readers import RawTable

__all__ = ["check_and_convert"]


def check_and_convert(
    raw: RawTable, config: Config, *, gear: str | None = None, n_m_shaft: str | None = None
) -> Run:
    """Validate ``raw`` against ``config`` and return the run in SI units.

    Parameters
    ----------
    raw : RawTable
    config : Config
    gear : {"low", "high"}, optional
        Overrides ``[gearbox] gear``.
    n_m_shaft : {"motor", "drive_shaft"}, optional
        Overrides ``[sensors] n_m_shaft``.
    """
    gear = gear or config.gearbox.gear
    n_m_shaft = n_m_shaft or config.sensors.n_m_shaft
    label = _label(raw)
    icfg = config.ingest
    if raw.n_rows < icfg.min_samples:
        raise InputError(
            f"{label}: only {raw.n_rows} data rows, need at least {icfg.min_samples} (empty or truncated file?)"
        )
    units = {c: getattr(icfg.column_units, c) for c in CHANNELS}
    cols = {c: raw.columns[c] for c in CHANNELS}
    if units["t"] != "s":  # time in ms: in s from here on, so every check and message is in s
        cols["t"] = to_si(cols["t"], units["t"])
    header = _headers(raw, config)
    for c in CHANNELS:
        _check_finite(raw, label, header[c], cols[c])
    fs = _check_time(raw, label, header["t"], cols["t"], icfg.max_interval_jitter)
    expected = icfg.expected_sample_rate_hz
    if expected > 0 and abs(fs - expected) > 0.01 * expected:
        hint = ""
        if units["t"] == "s" and abs(fs * 1000 - expected) < 0.01 * expected:
            hint = ' (is time in ms? set [ingest.column_units] t = "ms")'
        elif units["t"] == "ms" and abs(fs / 1000 - expected) < 0.01 * expected:
            hint = ' (is time in s? set [ingest.column_units] t = "s")'
        raise InputError(
            f"{where(label, column=header['t'])}: sample rate {fs:g} Hz, expected {expected:g} Hz{hint} "
            "([ingest] expected_sample_rate_hz of the config; [filter] decimation assumes it)"
        )
    for c in CHANNELS[1:]:
        values = cols[c] * 1e-3 if units[c] == "mA" else cols[c]
        _check_range(raw, label, header[c], values, *icfg.ranges.limits(c))

    repairs: dict[str, dict[str, int]] = {}
    for c in icfg.reflex.channels:
        rep = repair_missed_reflexes(
            cols[c],
            drop_fraction=icfg.reflex.drop_fraction,
            max_samples=int(round(icfg.reflex.max_dip_duration * fs)),
            min_level=icfg.reflex.min_speed_rpm,
        )
        cols[c] = rep.values
        repairs[c] = {"events": rep.events, "samples": rep.samples}

    ratio = config.gearbox.ratio(gear) if n_m_shaft == "drive_shaft" else 1.0
    signals = {}
    for c in CHANNELS[1:]:
        si_name, _ = SI_UNITS[c]
        values = to_si(cols[c], units[c])
        if c == "n_m":
            values = values * ratio  # §5.2.1: motor speed = drive-shaft speed × gear ratio
        signals[si_name] = np.ascontiguousarray(values, dtype=np.float64)
    t = np.ascontiguousarray(cols["t"], dtype=np.float64)
    meta = {
        "source": str(raw.source),
        "source_format": raw.file_format,
        "source_variable": raw.variable,
        "gear": gear,
        "n_m_shaft": n_m_shaft,
        "n_m_ratio_applied": ratio,
        "fs_hz": fs,
        "reflex_repairs": repairs,
    }
    return Run(raw.name, t, signals, meta)


def _label(raw: RawTable) -> str:
    return f"{raw.source}:{raw.variable}" if raw.variable else str(raw.source)


def _headers(raw: RawTable, config: Config) -> dict[str, str]:
    if raw.headers:
        return raw.headers
    if raw.file_format.startswith("mat"):
        return {c: c for c in CHANNELS}
    return {c: getattr(config.ingest.columns, c) for c in CHANNELS}


def _first(mask: np.ndarray) -> int:
    return int(np.flatnonzero(mask)[0])


def _check_finite(raw: RawTable, label: str, header: str, x: np.ndarray) -> None:
    bad = ~np.isfinite(x)
    if bad.any():
        i = _first(bad)
        what = "empty or NaN" if np.isnan(x[i]) else "infinite"
        hint = " (truncated file?)" if i == raw.n_rows - 1 else ""
        raise InputError(f"{where(label, column=header, row=raw.row(i))}: value is {what}{hint}")


def _check_time(raw: RawTable, label: str, header: str, t: np.ndarray, jitter: float) -> float:
    """Check the time axis; return its sample rate [Hz]."""
    dt = np.diff(t)
    bad = dt <= 0
    if bad.any():
        i = _first(bad) + 1
        raise InputError(
            f"{where(label, column=header, row=raw.row(i))}: time not strictly increasing "
            f"({t[i - 1]:.6g} s then {t[i]:.6g} s)"
        )
    median = float(np.median(dt))
    bad = np.abs(dt - median) > jitter * median
    if bad.any():
        i = _first(bad) + 1
        raise InputError(
            f"{where(label, column=header, row=raw.row(i))}: irregular sample interval "
            f"({dt[i - 1]:.6g} s where the median is {median:.6g} s)"
        )
    return sample_rate_of_interval(median)


def _check_range(
    raw: RawTable, label: str, header: str, x: np.ndarray, lo: float, hi: float, unit: str
) -> None:
    bad = (x < lo) | (x > hi)
    if bad.any():
        i = _first(bad)
        raise InputError(
            f"{where(label, column=header, row=raw.row(i))}: {x[i]:.6g} {unit} is outside the physical "
            f"range [{lo:g}, {hi:g}] {unit} ([ingest.ranges] of the config)"
        )
