"""Shared data of the grey-box tests: a virtual-forwarder run at 100 Hz and its 'measurement'.

The inputs (Dp(ip), Dm(im), p_return, the true Td and TL) come from the virtual forwarder's
run 9 at 1 kHz, decimated to 100 Hz. The measurement is the grey-box model's own free run
with the true parameters plus seeded white sensor noise; sample 0 is left noise-free
because the estimator starts every run from the measured state at sample 0 (a noisy start
of the slow shafts biases the estimate by several standard errors, see the report).
"""

from __future__ import annotations

import numpy as np

from hstid.config import default_config
from hstid.complete.inputs import GreyBoxInputs
from hstid.complete.simulation import simulate_greybox
from hstid.virtual import default_settings, simulate_run, true_params

NOISE = {"omega_p": 0.3, "omega_m": 0.5, "p": 1e5}  # rad/s, rad/s, Pa


def virtual_run(
    duration: float = 30.0, seed: int = 3
) -> tuple[GreyBoxInputs, object, tuple[float, float, float]]:
    """Run-9 inputs at 100 Hz (no measured states), the true plant, and the true initial state."""
    config, settings = default_config(), default_settings()
    spec = next(r for r in settings.campaign.runs if r.name == "run_09")
    run = simulate_run(
        config, settings, spec, 8, seed=seed, duration_scale=duration / spec.duration
    )
    tr = {k: v[::10] for k, (v, _) in run.truth.items()}
    inputs = GreyBoxInputs(
        tr["t"], tr["D_p_cmd"], tr["D_m"], tr["p_return"], tr["TL"], T_d=tr["Td"], name="run_09"
    )
    return (
        inputs,
        true_params(config, settings, "low"),
        (tr["omega_p"][0], tr["omega_m"][0], tr["p"][0]),
    )


def measured(inputs: GreyBoxInputs, truth, x0, *, seed: int = 0, **sim_kw) -> GreyBoxInputs:
    """The inputs with the true model's free run (+ noise after sample 0) as measured states."""
    sim = simulate_greybox(truth, inputs, x0=x0, **sim_kw)
    rng = np.random.default_rng(seed)
    noisy = {}
    for key, sd in NOISE.items():
        e = sd * rng.standard_normal(inputs.n)
        e[0] = 0.0
        noisy[key] = getattr(sim, key) + e
    return GreyBoxInputs(
        inputs.t,
        inputs.D_p_cmd,
        inputs.D_m,
        inputs.p_return,
        inputs.T_L,
        T_d=inputs.T_d,
        name=inputs.name,
        **noisy,
    )
