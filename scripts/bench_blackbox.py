"""Benchmark of the linear black-box estimators, all measured in one run.

1. ARX: ``hstid.estimators.arx.arx`` (regressor building + TSQR + covariance, everything)
   against a bare ``numpy.linalg.lstsq`` on the same, prebuilt regressors, at 60 000 and
   10⁶ samples, 2 inputs, ARX(2, [2, 2], [1, 1]). Target: ratio <= 1.5.
2. ARMAX(2, [2, 2], 2, [1, 1]) on a seeded 2-input, 60 000-sample problem: hstid's time and
   coefficient error beside statsmodels SARIMAX (exact Gaussian ML; the ARMAX written as a
   regression on lagged y and u with MA(2) errors), and SysIdentPy (FROLS + extended least
   squares) and SIPPY (ILLS) when importable (``pip install -e '.[bench]'``). Target for
   hstid: <= 0.1 s, error no worse than SARIMAX's.

Coefficient error: RMS over the true (a1, a2, b1_1, b1_2, b2_1, b2_2, c1, c2); SysIdentPy's
FROLS returns no C, so its error is over the six A and B coefficients (marked).

Timings are the median of several repeats (SARIMAX and the peers: one run). On a machine
whose cores are busy with other work, numpy's multithreaded BLAS can slow down sharply;
``OPENBLAS_NUM_THREADS=1`` then gives steadier numbers for every contender alike.

Run:  python scripts/bench_blackbox.py
"""

from __future__ import annotations

import time
import warnings

import numpy as np
from scipy.signal import lfilter
from statsmodels.tsa.statespace.sarimax import SARIMAX

from hstid.estimators._regressors import lag_matrix
from hstid.estimators.armax import armax
from hstid.estimators.arx import arx, arx_terms

A_TRUE = np.array([1.0, -1.5, 0.7])
B1_TRUE = np.array([1.0, 0.5])
B2_TRUE = np.array([0.4, -0.3])
C_TRUE = np.array([1.0, 0.5, 0.2])
THETA_TRUE = np.r_[A_TRUE[1:], B1_TRUE, B2_TRUE, C_TRUE[1:]]


def make_data(n: int, seed: int, sigma: float = 0.3) -> tuple[np.ndarray, np.ndarray]:
    """Seeded ARMAX(2,[2,2],2,[1,1]) data: white unit-variance inputs, innovation std ``sigma``."""
    rng = np.random.default_rng(seed)
    u = rng.standard_normal((n, 2))
    e = sigma * rng.standard_normal(n)
    y = (
        lfilter(np.r_[0.0, B1_TRUE], A_TRUE, u[:, 0])
        + lfilter(np.r_[0.0, B2_TRUE], A_TRUE, u[:, 1])
        + lfilter(C_TRUE, A_TRUE, e)
    )
    return u, y


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.asarray(x) ** 2)))


def bench_arx() -> None:
    print(
        "ARX(2,[2,2],[1,1]), 2 inputs: hstid arx (build + solve + covariance) vs bare numpy.linalg.lstsq"
    )
    for n, repeats in ((60_000, 41), (1_000_000, 9)):
        u, y = make_data(n, seed=1)
        start, terms = arx_terms(2, (2, 2), (1, 1))
        phi = np.ascontiguousarray(lag_matrix([[y, *u.T]], terms, start))
        target = y[start:].copy()
        phi[:, :2] *= -1.0
        t_lstsq = median_time(lambda: np.linalg.lstsq(phi, target, rcond=None), repeats)
        t_arx = median_time(lambda: arx((u, y), 2, [2, 2], [1, 1]), repeats)
        ref = np.linalg.lstsq(phi, target, rcond=None)[0]
        dev = np.max(np.abs(arx((u, y), 2, [2, 2], [1, 1]).params - ref))
        print(
            f"  n={n:>9,d}: arx {t_arx * 1e3:8.2f} ms  lstsq {t_lstsq * 1e3:8.2f} ms  "
            f"ratio {t_arx / t_lstsq:5.2f} (target <= 1.5)  max |theta - lstsq| {dev:.1e}"
        )


def bench_armax(n: int = 60_000) -> None:
    print(f"\nARMAX(2,[2,2],2,[1,1]), 2 inputs, n={n:,d}, innovation std 0.3, seed 7")
    u, y = make_data(n, seed=7)
    rows = []

    t = median_time(lambda: armax((u, y), 2, [2, 2], 2, [1, 1]), 7)
    res = armax((u, y), 2, [2, 2], 2, [1, 1])
    rows.append(("hstid armax (PEM, GN/LM)", t, rms(res.params - THETA_TRUE), ""))

    t = median_time(lambda: arx((u, y), 2, [2, 2], [1, 1]), 21)
    rows.append(
        (
            "hstid arx (ignores C, biased)",
            t,
            rms(arx((u, y), 2, [2, 2], [1, 1]).params - THETA_TRUE[:6]),
            "a,b only",
        )
    )

    try:
        rows.append(_sarimax(u, y))
    except Exception as exc:  # a peer failing must not stop the benchmark
        print(f"  statsmodels SARIMAX failed: {exc!r}")
    missing = []
    for name, runner in (("sysidentpy", _sysidentpy), ("sippy_unipi", _sippy)):
        try:
            rows.append(runner(u, y))
        except ImportError:
            missing.append(name)
        except Exception as exc:
            print(f"  {name} failed: {exc!r}")

    print(f"  {'method':<36s} {'time':>10s} {'RMS coef. error':>16s}")
    for name, t, err, note in rows:
        print(f"  {name:<36s} {t:9.3f} s {err:16.5f}  {note}")
    print("  target for hstid armax: <= 0.100 s, error <= SARIMAX's")
    if missing:
        print(f"  not importable (pip install -e '.[bench]'): {', '.join(missing)}")


def _sarimax(u, y):
    exog = np.column_stack([-y[1:-1], -y[:-2], u[1:-1, 0], u[:-2, 0], u[1:-1, 1], u[:-2, 1]])
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        fit = SARIMAX(y[2:], exog=exog, order=(0, 0, 2), trend="n").fit(disp=False)
    t = time.perf_counter() - t0
    return ("statsmodels SARIMAX (exact ML)", t, rms(np.asarray(fit.params[:8]) - THETA_TRUE), "")


def _sysidentpy(u, y):
    # An optional peer (the bench extra): imported here, so that its absence is reported.
    from sysidentpy.basis_function import Polynomial
    from sysidentpy.model_structure_selection import FROLS
    from sysidentpy.parameter_estimation import LeastSquares

    model = FROLS(
        order_selection=False,
        n_terms=6,
        ylag=2,
        xlag=[[1, 2], [1, 2]],
        elag=2,
        estimator=LeastSquares(unbiased=True),  # extended least squares on the noise terms
        basis_function=Polynomial(degree=1),
    )
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        model.fit(X=u, y=y[:, None])
    t = time.perf_counter() - t0
    # Regressor codes: 1001/1002 = y(k-1)/y(k-2), 2001/2002 = x1, 3001/3002 = x2.
    codes = {1001: 0, 1002: 1, 2001: 2, 2002: 3, 3001: 4, 3002: 5}
    theta = np.zeros(6)
    for code, value in zip(np.asarray(model.final_model)[:, 0], np.asarray(model.theta).ravel()):
        if int(code) in codes:
            theta[codes[int(code)]] = value
    theta[:2] *= -1.0  # y(k) = -a1 y(k-1) - ...
    return ("SysIdentPy FROLS + ELS", t, rms(theta - THETA_TRUE[:6]), "a,b only (no C)")


def _sippy(u, y):
    # An optional peer (the bench extra): imported here, so that its absence is reported.
    from sippy_unipi import armaxMIMO

    t0 = time.perf_counter()
    # SIPPY's delay theta counts beyond one sample: MATLAB nk = 1 is theta = 0.
    den, num, numh, *_ = armaxMIMO.ARMAX_MISO_id(y.copy(), u.T.copy(), 2, [2, 2], 2, [0, 0], 200)
    t = time.perf_counter() - t0
    theta = np.r_[den[0, 1:3], num[0, 0:2], num[1, 0:2], numh[0, 1:3]]
    return ("SIPPY ARMAX ILLS", t, rms(theta - THETA_TRUE), "")


if __name__ == "__main__":
    bench_arx()
    bench_armax()
