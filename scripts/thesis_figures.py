"""Redo the thesis's Figures 6.13, 6.15, 6.17 and 6.19 on the bundled virtual campaign.

    python scripts/thesis_figures.py [--out docs/figures] [--workdir work-thesis]

Runs the same stages as ``hstid fit`` and ``hstid validate`` (estimated on run 9, as the
thesis did) through the public API and writes four PNGs; ``docs/thesis-walkthrough.md``
explains each one and what differs from the thesis.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

import hstid
import hstid.configure
from hstid.plots import complete_model_figure, measured_vs_simulated
from hstid.stages.fit import fit_torque_models
from hstid.complete.model import estimate_complete_model, validate_runs
from hstid.validation import fit_percent

ROOT = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "figures")
    ap.add_argument("--workdir", type=Path, default=ROOT / "work-thesis")
    args = ap.parse_args()
    cfg = hstid.load_config()
    files = sorted((ROOT / "datasets" / "virtual-840").glob("run_*.csv.gz"))
    chains = hstid.prepare_runs(files, args.workdir, cfg, through="torque")
    runs = {c[2].run: hstid.read_run(c[2].path) for c in chains}

    # Figures 6.13 and 6.15: the ARMAX models of Td and TL, estimated on run 9, simulated on run 5.
    report = fit_torque_models(runs, cfg, families=["armax"])
    for target, figure, label in [("T_d", "6.13", "Td"), ("T_L", "6.15", "TL")]:
        model = report.fitted[target]["armax"]
        e = hstid.stages.fit.experiment_of(runs["run_05"], report.inputs[target], target)
        score = report.score("run_05", target, "armax")
        measured_vs_simulated(
            args.out / f"figure-{figure}.png",
            runs["run_05"].t,
            e.y,
            {f"ARMAX ({score.fit_percent:.1f} %)": model.simulate(e.u, e.y)},
            title=f"Figure {figure} redone: {label} on run 5, ARMAX estimated on run 9",
            ylabel=label,
            si_unit="N*m",
            measured_label="probable",
        )

    # Figure 6.17: the motor equation (6.4) alone, driven by the probable TL and the *measured* Δp.
    run8 = runs["run_08"]
    s = run8.signals
    p = hstid.configure.torque_params_from_config(cfg)
    omega = _motor_alone(
        run8.t, s["D_m"], s["dp"], s["T_L"], s["omega_m"][0], p.J_mw, p.mu_m, p.eta_tm
    )
    measured_vs_simulated(
        args.out / "figure-6.17.png",
        run8.t,
        s["omega_m"],
        {f"eq 6.4 with probable TL ({fit_percent(s['omega_m'], omega):.1f} %)": omega},
        title="Figure 6.17 redone: motor speed on run 8, motor equation driven by the probable TL",
        ylabel="ωm",
        si_unit="rad/s",
    )

    # Figure 6.19: the complete model on run 5 (states, Td model in the loop, probable TL).
    model = estimate_complete_model(runs, cfg)
    (v,) = validate_runs(model, {"run_05": runs["run_05"]})
    complete_model_figure(
        args.out / "figure-6.19.png",
        v.t,
        v.measured,
        v.simulated,
        scores={k: f"{v.fit_percent[k]:.1f} %" for k in ("p", "n_p", "n_m")},
        title="Figure 6.19 redone: the complete model on run 5, estimated on run 9",
    )
    print(f"wrote Figures 6.13, 6.15, 6.17, 6.19 to {args.out}")
    return 0


def _motor_alone(t, D_m, dp, T_L, omega0, J, mu, eta_tm):
    """Integrate Jmw dωm/dt = Dm Δp ηtm − μm ωm − TL exactly per sample (inputs held)."""
    dt = np.diff(t, prepend=t[0])
    out = np.empty_like(t)
    w = omega0
    for k in range(len(t)):
        w_inf = (D_m[k] * dp[k] * eta_tm - T_L[k]) / mu
        w = w_inf + (w - w_inf) * np.exp(-mu * dt[k] / J)
        out[k] = w
    return out


if __name__ == "__main__":
    raise SystemExit(main())
