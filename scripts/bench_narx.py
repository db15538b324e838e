"""How long one polynomial NARX fit takes on long data, measured in one run of this script.

    .venv/bin/python scripts/bench_narx.py [--samples 100000] [--terms 15]

The fit is what ``hstid fit`` and ``hstid io-fit`` run for one NARX structure: degree 3 with
nonlinear output terms (``output_degree = degree``), two inputs, three lags of each signal
(220 candidate terms), up to ``--terms`` terms chosen by FROLS (BIC stop), their parameters
refined on the free-run simulation error. The data are a seeded Duffing-like system (a cubic
spring on the output, a bilinear input term) with a little output noise.

Printed: the fit with the compiled term selection, and the same fit with the numpy reference
selection (:mod:`hstid.estimators._frols`, ``compiled=False``) beside it, as a ratio; both
after a small warm-up fit, so that neither includes numba's compilation or cache loading.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from functools import partial
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hstid.estimators import _frols  # noqa: E402
from hstid.estimators._base import Experiment  # noqa: E402
from hstid.estimators.narx import narx  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=100_000)
    ap.add_argument("--terms", type=int, default=15)
    args = ap.parse_args(argv)
    print(f"cores: {os.cpu_count()}, samples: {args.samples}")
    fit = partial(_fit, n_terms=args.terms)
    fit(duffing_like(2_000, seed=1))  # warm-up: compile or load the kernels
    data = duffing_like(args.samples, seed=0)
    compiled, r = _timed(fit, data)
    print(f"compiled selection: {compiled:7.2f} s  terms: {', '.join(r.param_names)}")
    with (
        mock.patch("hstid.estimators.narx.frols", partial(_frols.frols, compiled=False)),
        mock.patch(
            "hstid.estimators.narx.candidate_matrix",
            partial(_frols.candidate_matrix, compiled=False),
        ),
    ):
        reference, r_ref = _timed(fit, data)
    same = "same terms" if r_ref.param_names == r.param_names else "OTHER terms"
    print(f"numpy selection:    {reference:7.2f} s  ({same})")
    print(f"ratio: {reference / compiled:.1f}x")
    return 0


def duffing_like(n: int, seed: int) -> Experiment:
    """Two uniform random inputs held for 1–5 samples, and the output of
    ``y(k) = 1.2 y(k-1) − 0.5 y(k-2) − 0.1 y(k-1)³ + 0.4 u1(k-1) + 0.2 u2(k-1)
    + 0.1 u2(k-2) y(k-1)`` plus white noise of 0.01."""
    rng = np.random.default_rng(seed)
    holds = rng.integers(1, 6, n)
    u = rng.uniform(-1.5, 1.5, (n, 2))[np.repeat(np.arange(n), holds)[:n]]
    y = _simulate(u)
    return Experiment(u, y + 0.01 * rng.standard_normal(n))


def _simulate(u: np.ndarray) -> np.ndarray:
    y = np.zeros(u.shape[0])
    for k in range(2, u.shape[0]):
        y1 = y[k - 1]
        y[k] = (
            1.2 * y1
            - 0.5 * y[k - 2]
            - 0.1 * y1**3
            + 0.4 * u[k - 1, 0]
            + 0.2 * u[k - 1, 1]
            + 0.1 * u[k - 2, 1] * y1
        )
    return y


def _fit(data: Experiment, n_terms: int):
    return narx(
        data,
        input_names=["u1", "u2"],
        ny=3,
        nu=3,
        nk=1,
        degree=3,
        output_degree=3,
        n_terms=n_terms,
        criterion="bic",
        focus="simulation",
        selection="frols",
    )


def _timed(fn, *args):
    t0 = time.perf_counter()
    out = fn(*args)
    return time.perf_counter() - t0, out


if __name__ == "__main__":
    raise SystemExit(main())
