"""Grey-box speed: parameter estimation on one 60 s run at 100 Hz, and one closed-loop simulation of 120 s.

    /work/venv/bin/python scripts/bench_greybox.py [--duration 60] [--sim-duration 120] [--repeat 3]

Data: the virtual forwarder's run 9 (steps down, stumps) at 1 kHz, decimated to 100 Hz;
the "measurement" is the grey-box model's own free run with the true parameters and the
true Td, TL, plus white sensor noise (0.3 rad/s, 0.5 rad/s, 1 bar; none at sample 0), so the recovered values
can be checked against the truth. The estimation starts from perturbed values of six free
parameters (V_over_beta, mu_p, mu_m, J_mw, J_pd, eta_vp_scale: 15-30 % off), free run
(optionally a multiple-shooting first stage). The closed-loop simulation runs an ARX Td model
(fitted here on the true Td) inside the loop. Times are after compilation (numba caches to
disk); the estimation is timed once, the simulation best of ``--repeat``.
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
from hstid.estimators import arx  # noqa: E402
from hstid.complete.estimation import GreyBoxSpec, estimate_greybox  # noqa: E402
from hstid.estimators.scaling import Normalisation, ScaledModel  # noqa: E402
from hstid.estimators._base import Experiment  # noqa: E402
from hstid.complete.inputs import GreyBoxInputs  # noqa: E402
from hstid.complete.simulation import simulate_greybox  # noqa: E402
from hstid.virtual import default_settings, simulate_run, true_params  # noqa: E402

FREE = ("V_over_beta", "mu_p", "mu_m", "J_mw", "J_pd", "eta_vp_scale")


def virtual_inputs(
    duration: float, seed: int = 3, decimate: int = 10
) -> tuple[GreyBoxInputs, object]:
    """Run 9 of the virtual forwarder, ``duration`` s, decimated to 100 Hz (no measured states)."""
    config, settings = default_config(), default_settings()
    spec = next(r for r in settings.campaign.runs if r.name == "run_09")
    run = simulate_run(
        config, settings, spec, 8, seed=seed, duration_scale=duration / spec.duration
    )
    tr = {k: v[::decimate] for k, (v, _) in run.truth.items()}
    inputs = GreyBoxInputs(
        tr["t"], tr["D_p_cmd"], tr["D_m"], tr["p_return"], tr["TL"], T_d=tr["Td"], name="run_09"
    )
    x0 = (tr["omega_p"][0], tr["omega_m"][0], tr["p"][0])
    return inputs, true_params(config, settings, "low"), x0


def measured(inputs: GreyBoxInputs, truth, x0, seed: int = 0) -> GreyBoxInputs:
    """Inputs with the true model's free run plus white sensor noise as the measured states."""
    sim = simulate_greybox(truth, inputs, x0=x0)
    rng = np.random.default_rng(seed)
    noise = rng.standard_normal((3, inputs.n)) * np.array([[0.3], [0.5], [1e5]])
    noise[:, 0] = (
        0.0  # the estimator starts from the measured sample 0: keep it exact (see tests/greybox_data.py)
    )
    return GreyBoxInputs(
        inputs.t,
        inputs.D_p_cmd,
        inputs.D_m,
        inputs.p_return,
        inputs.T_L,
        T_d=inputs.T_d,
        name=inputs.name,
        omega_p=sim.omega_p + noise[0],
        omega_m=sim.omega_m + noise[1],
        p=sim.p + noise[2],
    )


def perturbed(truth):
    return truth.replace(
        mu_p=truth.mu_p * 1.3,
        mu_m=truth.mu_m * 0.8,
        J_mw=truth.J_mw * 1.2,
        J_pd=truth.J_pd * 0.85,
        beta=truth.beta * 1.15,
        eta_vp=truth.eta_vp / 0.97,
    )


def truth_values(truth, p0) -> dict[str, float]:
    return {
        "V_over_beta": truth.V / truth.beta,
        "mu_p": truth.mu_p,
        "mu_m": truth.mu_m,
        "J_mw": truth.J_mw,
        "J_pd": truth.J_pd,
        "eta_vp_scale": float(np.mean(truth.eta_vp / p0.eta_vp)),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--sim-duration", type=float, default=120.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument(
        "--multiple-shooting", type=float, default=None, help="segment length [s] of a first stage"
    )
    args = ap.parse_args(argv)
    import numba

    print(f"cores: {os.cpu_count()}, numba threads: {numba.get_num_threads()}")

    inputs, truth, x0 = virtual_inputs(args.duration)
    data = measured(inputs, truth, x0)
    p0 = perturbed(truth)
    short = data.segment(0, 200)
    estimate_greybox([short], p0, GreyBoxSpec(FREE), max_nfev=2)  # compile / load cache
    t0 = time.perf_counter()
    res = estimate_greybox([data], p0, GreyBoxSpec(FREE), multiple_shooting=args.multiple_shooting)
    t_est = time.perf_counter() - t0
    print(
        f"estimation: {len(FREE)} free parameters, one {args.duration:g} s run at {1 / data.dt:g} Hz: {t_est:.2f} s "
        f"({res.n_iterations} iterations, {res.n_evaluations} simulated parameter sets, success={res.success})"
    )
    tv = truth_values(truth, p0)
    print(f"  {'parameter':<14}{'estimate':>14}{'std error':>12}{'truth':>14}{'error/se':>10}")
    for n in FREE:
        v, s = res.estimates[n], res.std_errors[n]
        print(f"  {n:<14}{v:>14.6g}{s:>12.3g}{tv[n]:>14.6g}{(v - tv[n]) / s:>10.2f}")
    for w in res.warnings:
        print("  warning:", w)

    # One closed-loop simulation of a long run with an ARX Td model in the loop.
    long_inputs, _, x0_long = virtual_inputs(args.sim_duration, seed=4)
    u = np.column_stack([long_inputs.D_p_cmd, simulate_greybox(truth, long_inputs, x0=x0_long).dp])
    norm = Normalisation.of([Experiment(u, long_inputs.T_d)])
    est = arx(norm.apply([Experiment(u, long_inputs.T_d)]), na=2, nb=[2, 2], nk=[1, 1])
    td_model = ScaledModel(est.model, norm)
    kw = dict(td_model=td_model, td_inputs=["D_p", "dp"], x0=x0_long)
    simulate_greybox(truth, long_inputs, **kw)
    best = np.inf
    for _ in range(args.repeat):
        t0 = time.perf_counter()
        simulate_greybox(truth, long_inputs, **kw)
        best = min(best, time.perf_counter() - t0)
    print(
        f"closed-loop simulation (ARX Td model in the loop), {args.sim_duration:g} s at 100 Hz, substeps 4: "
        f"{best * 1e3:.1f} ms ({args.sim_duration / best:.0f}x real time)"
    )
    print(
        f"hstid validate on the bundled 12-run campaign (ingest..validate, fresh workdir): "
        f"{_validate_seconds():.1f} s (target < 120 s)"
    )
    return 0


def _validate_seconds() -> float:
    """Wall time of the whole ``hstid validate`` command on ``datasets/virtual-840`` (one process)."""
    import subprocess
    import sys
    import tempfile

    files = sorted(
        str(p)
        for p in (Path(__file__).resolve().parents[1] / "datasets" / "virtual-840").glob(
            "run_*.csv.gz"
        )
    )
    with tempfile.TemporaryDirectory() as work:
        t0 = time.perf_counter()
        subprocess.run(
            [
                sys.executable,
                "-m",
                "hstid.cli",
                "validate",
                *files,
                "--train",
                "run_09",
                "--workdir",
                work,
            ],
            check=True,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        return time.perf_counter() - t0


if __name__ == "__main__":
    raise SystemExit(main())
