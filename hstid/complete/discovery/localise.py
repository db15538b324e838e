"""Where the complete model disagrees with the measurement: the free-run simulation error of
each run and signal, its RMS by operating region, and the residual tests of
:func:`hstid.validation.residuals.resid`.

The residual tests run on *simulation* errors, not one-step prediction errors, so "not white"
is expected of any imperfect model; they describe, they do not decide.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ...units import PA_PER_BAR, RAD_S_PER_RPM
from ...validation.residuals import resid

__all__ = ["SIGNAL_KEYS", "locate_residuals", "describe_signature"]

#: Report key -> (column of the simulated state, display unit, SI per display unit).
SIGNAL_KEYS = {
    "p": (2, "bar", PA_PER_BAR),
    "n_p": (0, "rpm", RAD_S_PER_RPM),
    "n_m": (1, "rpm", RAD_S_PER_RPM),
}

_REGIONS = ("pressure", "motor_speed", "displacement", "dip_dt", "stumps")


def locate_residuals(
    runs: Mapping[str, Any], errors: Mapping[str, Mapping[str, np.ndarray]], *, max_lag: int = 25
) -> dict[str, Any]:
    """Where the model disagrees: per run and signal, RMS by operating region and residual tests.

    The regions: pressure level, motor speed, pump displacement (thirds of each), the sign of
    d(i_p)/dt through dDp/dt, and stumps (T_L peaks).

    Parameters
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (SI).
    errors : mapping run name -> {"p": ndarray (n,) [Pa], "n_p", "n_m": [rad/s]}
        Free-run simulation errors (simulated − measured).
    max_lag : int
        Lags of the residual tests [samples at 20 Hz].

    Returns
    -------
    dict
        ``{run: {signal: {"rms", "unit", "regions": {region: {bin: rms}}, "whiteness_pass",
        "autocorr_outside", "cross": {input: {"max_abs", "lag", "pass"}}}}}`` (display units).
    """
    out: dict[str, Any] = {}
    for name, run in runs.items():
        s = run.signals
        dt = float(np.median(np.diff(run.t)))
        regions = _regions(s, dt)
        u = np.column_stack([s["D_p"], s["D_m"], s["T_L"]])
        per = {}
        for key, (_, unit, factor) in SIGNAL_KEYS.items():
            e = np.asarray(errors[name][key], dtype=float) / factor
            if not np.all(np.isfinite(e)):
                per[key] = {"rms": None, "unit": unit, "stable": False}
                continue
            rec = {
                "rms": float(np.sqrt(np.mean(e**2))),
                "unit": unit,
                "stable": True,
                "regions": _region_rms(e, regions),
            }
            rec.update(_residual_tests(e, u, dt, max_lag))
            per[key] = rec
        out[name] = per
    return out


def describe_signature(loc: Mapping[str, Any], runs: Sequence[str] | None = None) -> str:
    """Words for a residual's signature in the localisation ``loc`` of :func:`locate_residuals`
    over ``runs`` (default all): per signal its median RMS, the region where it is largest
    (relative to the RMS), and the residual-test findings.

    Parameters
    ----------
    loc : mapping
        The localisation.
    runs : sequence of str, optional
        Runs described.
    """
    runs = list(runs or loc)
    lines = []
    for key, (_, unit, _) in SIGNAL_KEYS.items():
        recs = [loc[r][key] for r in runs if r in loc and loc[r][key].get("stable")]
        if not recs:
            lines.append(f"{key}: unstable simulation on {', '.join(runs)}")
            continue
        rms = float(np.median([x["rms"] for x in recs]))
        text = f"{key}: median RMS {rms:.3g} {unit}"
        best = _largest_region(recs, rms)
        if best is not None:
            text += f", largest in {best[1]}={best[2]} ({best[0]:.2f}x the overall RMS)"
        white = [x.get("whiteness_pass") for x in recs if "whiteness_pass" in x]
        if white:
            text += _residual_test_words(recs, white)
        lines.append(text)
    return "; ".join(lines)


def _regions(s: Mapping[str, np.ndarray], dt: float) -> dict[str, dict[str, np.ndarray]]:
    """Region -> bin -> mask over the samples of the signals ``s`` (SI, interval ``dt`` [s])."""
    p = s["dp"] + s["p_return"]
    out = {}
    for key, x in (
        ("pressure", p),
        ("motor_speed", np.abs(s["omega_m"])),
        ("displacement", s["D_p"]),
    ):
        lo, hi = np.percentile(x, [33.3, 66.7])
        out[key] = {"low": x <= lo, "mid": (x > lo) & (x <= hi), "high": x > hi}
    ddp = np.gradient(s["D_p"], dt)
    thr = 0.05 * (np.abs(ddp).max() or 1.0)
    out["dip_dt"] = {"rising": ddp > thr, "steady": np.abs(ddp) <= thr, "falling": ddp < -thr}
    tl = s["T_L"]
    med = np.median(tl)
    mad = np.median(np.abs(tl - med)) or (tl.std() or 1.0)
    stump = tl > med + 4.0 * 1.4826 * mad
    out["stumps"] = {"stump": stump, "no_stump": ~stump}
    return out


def _region_rms(e: np.ndarray, regions) -> dict[str, dict[str, float | None]]:
    """RMS of ``e`` in each bin of ``regions`` (None for a bin of 10 samples or fewer)."""
    return {
        r: {
            b: (float(np.sqrt(np.mean(e[m] ** 2))) if m.sum() > 10 else None)
            for b, m in bins.items()
        }
        for r, bins in regions.items()
    }


def _residual_tests(e: np.ndarray, u: np.ndarray, dt: float, max_lag: int) -> dict[str, Any]:
    """Whiteness of ``e`` and its cross-correlation with the inputs ``u`` (D_p, D_m, T_L) at
    20 Hz (every fifth sample of ``dt`` [s]); empty when the tests cannot be made."""
    try:
        ra = resid(e[::5], u[::5], max_lag=max_lag)  # 20 Hz: lags up to 1.25 s
        cross = {}
        for j, inp in enumerate(("D_p", "D_m", "T_L")):
            cc = ra.crosscorr[j]
            i = int(np.argmax(np.abs(cc)))
            cross[inp] = {
                "max_abs": float(abs(cc[i])),
                "lag_s": float(ra.cross_lags[i]) * 5 * dt,
                "pass": bool(ra.independence_pass[j]),
            }
        return {
            "whiteness_pass": bool(ra.whiteness_pass),
            "autocorr_lag1": float(ra.autocorr[1]),
            "autocorr_outside": int(ra.auto_outside.size),
            "bound": float(ra.bound),
            "cross": cross,
        }
    except ValueError:
        return {}


def _largest_region(recs: Sequence[Mapping[str, Any]], rms: float):
    """(ratio to ``rms``, region, bin) of the bin with the largest median RMS, or None."""
    best = None
    for region in _REGIONS:
        bins: dict[str, list[float]] = {}
        for x in recs:
            for b, v in x["regions"][region].items():
                if v is not None:
                    bins.setdefault(b, []).append(v)
        for b, vs in bins.items():
            ratio = float(np.median(vs)) / rms if rms > 0 else 0.0
            if best is None or ratio > best[0]:
                best = (ratio, region, b)
    return best


def _residual_test_words(recs: Sequence[Mapping[str, Any]], white: list) -> str:
    """The autocorrelation and the strongest input cross-correlation over ``recs``, in words."""
    lag1 = np.median([x["autocorr_lag1"] for x in recs if "autocorr_lag1" in x])
    band = "inside" if all(white) else "outside"
    text = f"; autocorrelation {band} the 99 % band (lag-1 r = {lag1:.2f})"
    worst = max(
        ((inp, c["max_abs"], c["lag_s"]) for x in recs for inp, c in x.get("cross", {}).items()),
        key=lambda z: z[1],
    )
    return text + (
        f"; strongest input cross-correlation with {worst[0]} "
        f"(|r| = {worst[1]:.2f} at {worst[2]:+.2f} s)"
    )
