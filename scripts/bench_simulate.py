"""How many times faster than real time the simulator runs, measured in one run of this script.

    .venv/bin/python scripts/bench_simulate.py [--formats csv,csv.gz,mat,xlsx] [--command-scale 1]
                                               [--sets 64] [--duration 120]

1. The whole ``hstid simulate`` command (a fresh process: start-up, simulation, the run files
   and truth.h5) on the thesis campaign (1 133 s of logged data at ``--command-scale 1``), per
   output format: logged seconds per wall-clock second.
2. The kernels, after compilation (numba caches to disk), best of ``--repeat`` timings, on one
   ``--duration`` s run at 1 kHz: the closed-loop virtual forwarder (HST + governor + vehicle
   on the track: what ``hstid simulate`` runs) beside the limit, a bare compiled loop of the same
   states with the same substeps (semi-implicit shafts and hose, constant efficiencies, a PI
   governor, a constant load: no tables, effects, ground or envelope checks); and the HST model
   alone with given Td and TL (what the grey-box optimiser calls). Each also as a batch of
   ``--sets`` parameter sets (parallel over sets): worth it when its cost per run is below one
   run alone. Kernel and limit are timed alike: compiled by a first call, then the best of
   ``--repeat`` calls; the one run through ``run_plant`` as ``hstid simulate`` calls it, which
   adds a few microseconds (the parameter vector, the output array, numba's dispatch) to the
   kernel's milliseconds. Both are also given in the CPU time of their thread, which on cores
   busy with other work leaves out the waits for a core (a longer call waits more often). A
   batch's threads wait for each other, so there the batch's time is the slowest thread's.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from numba import njit

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hstid.config import default_config  # noqa: E402
from hstid.physics import simulate_hst, simulate_hst_batch  # noqa: E402
from hstid.virtual import default_settings, prepare_run, run_plant, run_plant_batch  # noqa: E402
from hstid.virtual.settings import RunSpec  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sets", type=int, default=64)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--formats", default="csv,csv.gz,mat,xlsx")
    ap.add_argument("--command-scale", type=float, default=1.0)
    args = ap.parse_args(argv)
    print(f"cores: {os.cpu_count()}")
    for fmt in [f for f in args.formats.split(",") if f]:
        _whole_command(fmt, args.command_scale)
    config, settings = default_config(), default_settings()
    run = RunSpec(
        name="bench",
        gear="low",
        duration=args.duration,
        pedal=["high", "mid", "low"],
        step_times=[args.duration / 3, 2 * args.duration / 3],
    )
    plant = prepare_run(config, settings, run, 0, seed=1)
    plant.n_warmup = 0
    n = int(round(args.duration / plant.dt))
    _trim(plant, n)
    theta = plant.params.to_vector()
    rng = np.random.default_rng(0)
    thetas = theta * (1.0 + 0.02 * rng.standard_normal((args.sets, theta.size)))
    thetas[:, 10:13] = theta[10:13]  # keep valve settings
    print(
        f"kernels: run {args.duration:g} s at {1 / plant.dt:g} Hz, substeps {plant.substeps}, "
        f"batch {args.sets}"
    )

    rec = run_plant(plant)  # compile
    run_plant_batch(plant, thetas[:2])
    t_one, cpu_one = _best_clocks(lambda: run_plant(plant), args.repeat)
    t_batch = _best(lambda: run_plant_batch(plant, thetas), args.repeat)
    _report("virtual forwarder (closed loop)", args.duration, t_one, t_batch, args.sets, cpu_one)
    _limit_loop(10, plant.dt, plant.substeps)  # compile
    t_limit, cpu_limit = _best_clocks(lambda: _limit_loop(n, plant.dt, plant.substeps), args.repeat)
    print(
        f"  limit loop   {t_limit * 1e3:8.1f} ms   {args.duration / t_limit:8.0f}x real time "
        f"{_cpu(args.duration, cpu_limit)} (the kernel reaches {t_limit / t_one:.2f} of it, "
        f"{cpu_limit / cpu_one:.2f} in CPU time)"
    )

    u = np.column_stack([plant.dp_cmd, plant.dm, rec[:, 6]])
    d = rec[:, 4:6]
    x0 = rec[0, :4]
    kw = dict(dt=plant.dt, substeps=plant.substeps)
    simulate_hst(plant.params, u, d, x0, **kw)
    simulate_hst_batch(plant.params, thetas[:2], u, d, x0, **kw)
    t_one = _best(lambda: simulate_hst(plant.params, u, d, x0, **kw), args.repeat)
    t_batch = _best(lambda: simulate_hst_batch(plant.params, thetas, u, d, x0, **kw), args.repeat)
    _report(
        "HST model with given Td, TL (grey-box kernel)", args.duration, t_one, t_batch, args.sets
    )
    return 0


def _whole_command(fmt: str, scale: float) -> None:
    """Time ``hstid simulate --format fmt`` in a fresh process (numba's cache already warm)."""
    with tempfile.TemporaryDirectory() as tmp:
        cmd = [sys.executable, "-m", "hstid.cli", "simulate", "--out", tmp, "--format", fmt]
        cmd += ["--duration-scale", str(scale)]
        subprocess.run(cmd + ["--run", "run_01"], check=True, capture_output=True)  # warm caches
        t0 = time.perf_counter()
        done = subprocess.run(cmd, check=True, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        size = sum(f.stat().st_size for f in Path(tmp).iterdir()) / 1e6
    logged = float(re.search(r"([0-9.]+) s of logged data", done.stdout).group(1))
    print(
        f"hstid simulate --format {fmt:6s} {logged:6.0f} s logged in {wall:6.1f} s: "
        f"{logged / wall:6.0f}x real time, {size:6.1f} MB"
    )


@njit(cache=True)
def _limit_loop(n: int, dt: float, substeps: int) -> float:
    """The same four states as the plant (ωp, ωm, p, governor integral), semi-implicit,
    constant efficiencies, a PI governor and a constant load: the floor of a loop this shape."""
    jp, jm, mup, mum, cap = 0.3, 0.5, 0.45, 0.4, 1.3e-12
    dp, dm, etv, ett, kp, ki, w_ref, tl = 1.6e-5, 1.8e-5, 0.9, 0.93, 10.0, 40.0, 150.0, 80.0
    wp, wm, p, integral = 150.0, 100.0, 1.5e7, 300.0
    h = dt / substeps
    acc = 0.0
    for _ in range(n):
        for _ in range(substeps):
            err = w_ref - wp
            integral += ki * err * h
            td = integral + kp * err
            wp = (wp + h * (td - dp * p / ett) / jp) / (1.0 + h * mup / jp)
            wm = (wm + h * (dm * p * ett - tl) / jm) / (1.0 + h * mum / jm)
            p = (p * cap / h + dp * wp * etv - dm * wm / etv) / (cap / h + 1e-12)
        acc += p
    return acc


def _trim(plant, n: int) -> None:
    for name in ("dp_cmd", "dm", "w_ref", "drift", "pedal", "i_p", "i_m"):
        setattr(plant, name, np.ascontiguousarray(getattr(plant, name)[-n:]))


def _best(fn, repeat: int) -> float:
    return _best_clocks(fn, repeat)[0]


def _best_clocks(fn, repeat: int) -> tuple[float, float]:
    """Shortest wall time and shortest CPU time of the calling thread [s] of ``repeat`` calls
    of ``fn``: the CPU time leaves out the waits for a core that other work on the machine
    causes (meaningful for a single-threaded ``fn`` only)."""
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.thread_time()
        fn()
        cpu = min(cpu, time.thread_time() - c0)
        wall = min(wall, time.perf_counter() - t0)
    return wall, cpu


def _cpu(duration: float, cpu: float) -> str:
    return f"(CPU {cpu * 1e3:.1f} ms: {duration / cpu:.0f}x)"


def _report(
    what: str,
    duration: float,
    t_one: float,
    t_batch: float,
    sets: int,
    cpu_one: float | None = None,
) -> None:
    per_run = t_batch / sets
    cpu = "" if cpu_one is None else " " + _cpu(duration, cpu_one)
    print(f"{what}:")
    print(f"  one run      {t_one * 1e3:8.1f} ms   {duration / t_one:8.0f}x real time{cpu}")
    print(
        f"  batch of {sets:<3d} {t_batch * 1e3:8.1f} ms   {duration / per_run:8.0f}x real time per run "
        f"({per_run * 1e3:.1f} ms/run, {t_one / per_run:.2f}x cheaper than one run alone)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
