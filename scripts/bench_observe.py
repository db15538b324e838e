"""Observer speed: the ground-torque observer on one run at 100 Hz, as a multiple of real time,
beside a plain simulation of the same run.

    .venv/bin/python scripts/bench_observe.py [--run run_09] [--repeat 5] [--measure p,n_p,n_m]

Data: the bundled virtual campaign's run (``datasets/virtual-840``), ingested, filtered and
back-calculated into a temporary workdir (hstid's own stages). Model: the config's nominal
parameters, ``[observer]``'s noises and substeps, the torque means of the run itself. Timed,
best of ``--repeat`` after one call that compiles: the filter alone (the online observer),
the filter with the Rauch–Tung–Striebel smoother (the offline estimate), the observability
report; and the complete model's open-loop simulation of the same run
(:func:`hstid.complete.simulation.simulate_greybox` with the probable Td and TL, the same
substeps). The compile time of the first call is printed too. Then one maximum-likelihood
estimate (``hstid greybox --method ml``'s physical parameters and noises) on the run's first
``--ml-seconds`` (60 s), from the config's values, timed once (target < 60 s on 2 cores).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path


ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from hstid.complete.ml import MLRun, MLSpec, estimate_ml  # noqa: E402
from hstid.complete.model import ML_NOISE, ML_PHYSICAL, observer_noise_from_config  # noqa: E402
from hstid.complete.observer import (  # noqa: E402
    ObserverInputs,
    ObserverReadings,
    observability,
    run_observer,
)
from hstid.configure import hst_params_from_config  # noqa: E402
from hstid.config import default_config  # noqa: E402
from hstid.complete.simulation import simulate_greybox  # noqa: E402
from hstid.stages.common import read_run  # noqa: E402
from hstid.complete.runs import greybox_inputs, observer_inputs, observer_readings  # noqa: E402
from hstid.stages.observe import observer_model  # noqa: E402
from hstid.stages.pipeline import prepare_runs  # noqa: E402


def best_time(fn, repeat: int) -> float:
    """Shortest wall time [s] of ``repeat`` calls of ``fn``."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", default="run_09")
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--measure", default="p,n_p,n_m")
    ap.add_argument("--ml-seconds", type=float, default=60.0)
    a = ap.parse_args()
    cfg = default_config()
    measure = tuple(a.measure.split(","))
    with tempfile.TemporaryDirectory() as work:
        chain = prepare_runs(
            [ROOT / "datasets" / "virtual-840" / f"{a.run}.csv.gz"], work, cfg, through="torque"
        )[0]
        ingested, run = read_run(chain[0].path), read_run(chain[2].path)
    model = observer_model(cfg, 1.0 / run.fs, [run])
    inputs = observer_inputs(run)
    rates = {
        "omega_p": cfg.filter.channels.n_p.hold_rate_hz,
        "omega_m": cfg.filter.channels.n_m.hold_rate_hz,
    }
    readings = observer_readings(run, ingested, rates)
    duration = run.t[-1] - run.t[0] + 1.0 / run.fs

    t0 = time.perf_counter()
    res = run_observer(model, inputs, readings, measure=measure)
    compile_s = time.perf_counter() - t0
    assert res.filtered.valid == run.t.size, "the filter stopped"
    t_filter = best_time(
        lambda: run_observer(model, inputs, readings, measure=measure, smooth=False), a.repeat
    )
    t_smooth = best_time(lambda: run_observer(model, inputs, readings, measure=measure), a.repeat)
    t_obs = best_time(
        lambda: observability(
            res.filtered, readings, model, measure=measure, window=cfg.observer_settings.window
        ),
        a.repeat,
    )
    g_in = greybox_inputs(run)
    simulate_greybox(model.params, g_in, substeps=model.substeps)
    t_sim = best_time(
        lambda: simulate_greybox(model.params, g_in, substeps=model.substeps), a.repeat
    )

    print(
        f"{a.run}: {duration:.1f} s at {run.fs:g} Hz ({run.t.size} samples), measuring {', '.join(measure)}, "
        f"{model.substeps} substeps, 5 states; best of {a.repeat}"
    )
    rows = [
        ("observer: filter (online)", t_filter),
        ("observer: filter + RTS smoother", t_smooth),
        ("observability report", t_obs),
        ("plain simulation (open loop, probable Td, TL)", t_sim),
    ]
    for name, t in rows:
        print(f"  {name:<48s} {t * 1e3:8.1f} ms   {duration / t:8.0f} x real time")
    print(f"  first observer call (compiles the filter loop)   {compile_s:8.1f} s")
    print(f"  observer filter / plain simulation: {t_filter / t_sim:.1f} x the time")
    n = min(run.t.size, int(round(a.ml_seconds * run.fs)))
    part = MLRun(
        ObserverInputs(inputs.D_p_cmd[:n], inputs.D_m[:n], inputs.p_return[:n]),
        ObserverReadings(readings.y[:n], readings.mask[:n]),
        a.run,
    )
    t0 = time.perf_counter()
    ml = estimate_ml(
        [part],
        hst_params_from_config(cfg),
        observer_noise_from_config(cfg),
        MLSpec(physical=ML_PHYSICAL, noise=ML_NOISE),
        dt=1.0 / run.fs,
        substeps=cfg.observer_settings.substeps,
        max_iterations=cfg.greybox.max_evaluations,
    )
    t_ml = time.perf_counter() - t0
    print(
        f"  maximum-likelihood estimate on {n / run.fs:.0f} s: {t_ml:.1f} s "
        f"({ml.n_evaluations} filter runs, {ml.n_iterations} iterations; target < 60 s), "
        f"{t_ml / 60.0:.2f} x the target"
    )


if __name__ == "__main__":
    main()
