"""How many times faster than real time the simulator runs: one 120 s run at 1 kHz, and a batch of 64.

    /work/venv/bin/python scripts/bench_simulate.py [--sets 64] [--duration 120]

Measured after compilation (numba caches to disk), best of ``--repeat`` timings, for

- the closed-loop virtual forwarder (HST + governor + vehicle on the track: what ``hstid
  simulate`` runs), and
- the HST model alone with given Td and TL (what the grey-box optimiser calls),

each as one run and as a batch of parameter sets (parallel over sets). A batch is worth it
when its cost per run is below one run alone.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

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
    args = ap.parse_args(argv)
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
        f"cores: {os.cpu_count()}, run: {args.duration:g} s at {1 / plant.dt:g} Hz, substeps "
        f"{plant.substeps}, batch {args.sets}"
    )

    rec = run_plant(plant)  # compile
    run_plant_batch(plant, thetas[:2])
    t_one = _best(lambda: run_plant(plant), args.repeat)
    t_batch = _best(lambda: run_plant_batch(plant, thetas), args.repeat)
    _report("virtual forwarder (closed loop)", args.duration, t_one, t_batch, args.sets)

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


def _trim(plant, n: int) -> None:
    for name in ("dp_cmd", "dm", "w_ref", "drift", "pedal", "i_p", "i_m"):
        setattr(plant, name, np.ascontiguousarray(getattr(plant, name)[-n:]))


def _best(fn, repeat: int) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _report(what: str, duration: float, t_one: float, t_batch: float, sets: int) -> None:
    per_run = t_batch / sets
    print(f"{what}:")
    print(f"  one run      {t_one * 1e3:8.1f} ms   {duration / t_one:8.0f}x real time")
    print(
        f"  batch of {sets:<3d} {t_batch * 1e3:8.1f} ms   {duration / per_run:8.0f}x real time per run "
        f"({per_run * 1e3:.1f} ms/run, {t_one / per_run:.2f}x cheaper than one run alone)"
    )


if __name__ == "__main__":
    raise SystemExit(main())
