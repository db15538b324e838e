"""Benchmark: ingest + filter of a 120 s, 7-channel, 1 kHz CSV, as a ratio to a bare
``pandas.read_csv`` of the same file, both measured in this run (machines here are noisy,
so only the ratio means something). Target: ratio <= 2.0.

Each repeat times, back to back, a bare read, the pipeline's ingest+filter
(:func:`hstid.stages.prepare_runs`, what ``fit``/``validate``/``discover`` run) and
:func:`hstid.stages.ingest_files` then :func:`hstid.stages.filter_run` reading the
artifact back (what ``hstid ingest`` then ``hstid filter`` do); every artifact is written
(atomic, fsync'ed, with lineage). Printed: the median of the repeats (and the best).

    python scripts/bench_ingest.py [--repeat 11]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from hstid.config import CHANNELS, default_config
from hstid.stages import filter_run, ingest_files, prepare_runs


def make_csv(path: Path, seconds: float = 120.0, fs: float = 1000.0, seed: int = 0) -> Path:
    """A logger-like canonical CSV: noisy 1 kHz pressures/currents, 10 Hz held speeds."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fs)
    t = np.arange(n) / fs
    held = (np.arange(n) // 100) * 100
    frame = pd.DataFrame(
        {
            "t": np.round(t, 3),
            "p_return": np.round(26 + 0.3 * rng.standard_normal(n), 2),
            "p": np.round(100 + 30 * np.sin(0.5 * t) + 2 * rng.standard_normal(n), 2),
            "i_p": np.round(
                0.63 + 0.03 * np.sign(np.sin(2 * np.pi * 200 * t)) + 0.002 * rng.standard_normal(n),
                4,
            ),
            "i_m": np.round(
                0.43 + 0.02 * np.sign(np.sin(2 * np.pi * 200 * t)) + 0.002 * rng.standard_normal(n),
                4,
            ),
            "n_p": np.round(1400 + 20 * np.sin(0.3 * t[held])),
            "n_m": np.round(1000 + 80 * np.sin(0.2 * t[held])),
        }
    )
    frame.to_csv(path, index=False)
    return path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=11)
    args = ap.parse_args()
    cfg = default_config()
    with tempfile.TemporaryDirectory() as d:
        path = make_csv(Path(d) / "run_01.csv")
        work = Path(d) / "work"
        bare, pipeline, stages = [], [], []
        prepare_runs([path], work, cfg, force=True)  # warm caches and imports once
        for _ in range(args.repeat):
            t0 = time.perf_counter()
            pd.read_csv(path)
            bare.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            prepare_runs([path], work, cfg, force=True)
            pipeline.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            (r,) = ingest_files([path], work, cfg, force=True)
            filter_run(r.path, r.path.parent / "filter.h5", cfg, force=True)
            stages.append(time.perf_counter() - t0)
        size_mb = path.stat().st_size / 1e6
        # The pipeline parses with the compiled parser once numba is loaded (the warm-up's
        # filter loads it); say whether it takes this file, so a regression shows here.
        from hstid.io._fast_csv import parse_numeric_csv

        compiled = parse_numeric_csv(path.read_bytes(), list(CHANNELS)) is not None
    print(
        f"file: 120 s x 7 channels at 1 kHz, {size_mb:.1f} MB CSV; median (best) of {args.repeat} repeats, same run"
    )
    print(
        "CSV parser: "
        + (
            "compiled (hstid.io._fast_csv)"
            if compiled
            else "pandas (the compiled parser refuses the file)"
        )
    )
    b, b_best = float(np.median(bare)), min(bare)
    print(
        f"bare pandas.read_csv                          : {b * 1e3:6.1f} ms ({b_best * 1e3:5.1f})"
    )
    for label, times, note in (
        ("hstid pipeline (fit/validate): ingest+filter", pipeline, "  (target <= 2.0)"),
        ("hstid ingest, then filter reading it back  ", stages, ""),
    ):
        m = float(np.median(times))
        print(
            f"{label} : {m * 1e3:6.1f} ms ({min(times) * 1e3:5.1f})   "
            f"ratio {m / b:5.2f} ({min(times) / b_best:4.2f}){note}"
        )


if __name__ == "__main__":
    main()
