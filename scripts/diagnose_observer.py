"""Which unknown spoils the observer's physical estimates: the maximum-likelihood estimate of
``hstid greybox --method ml`` on one training run, with one thing at a time taken out of the
problem, against the truth of the virtual forwarder.

    python scripts/diagnose_observer.py [--out DIR] [--json F] [--markdown F] [--cases NAME ...]
    python scripts/diagnose_observer.py --render F.json --markdown F.md

``--json F`` adds the cases to those already in F (an estimate takes minutes: run cases apart).

Campaigns (simulated into ``--out``, run_09 only, the training run): the nominal plant with
seed 77 at 40 % of the run's length ("stumps"); the same plant and seed on a track without
stumps or roughness, the full 120 s ("smooth"); drawn plants ``--plant-variation 1`` with seeds
51–53 at 40 % ("drawn").

What a case changes (``CASES``), on top of the default estimate (free: V/β, J_mw, μm, μp, the
pump-map gain and offset, the run's TL and Td means, the noise intensities of ``ML_NOISE``):

- ``pump=speed``: the pump shaft out of the problem. J_pd is set to 10⁴ kg·m² and the pump
  torque noise so that ωp is a random walk of 0.5 rad/s per sample, followed through its
  readings: μp, J_pd, Td and the engine governor no longer act on the estimate, and μp is not
  estimated.
- ``fixed=truth``: every parameter the estimate does not free (efficiency tables, torque
  efficiencies, Coulomb frictions, J_pd, maps) at the plant's value in the run's gear; V too,
  so that V/β (free, β the config's) starts at V_true/β_config.
- ``tl_tau=0.25``: TL's correlation time [s] (``[observer] tl_time_constant``) set to this.
- ``free=J_pd``: the pump-side inertia J_pd estimated as well.
- ``flow_floor=3e-7``: the lower bound of the flow noise [m³/s] given as this number, where the
  default is 1 % of its start value, 3e-5 · 1e-2, which differs from it in the last bit.
- ``readings=truth``: the true displacements as inputs, the true pressure plus 0.3 bar of white
  noise every sample, the true speeds plus 0.1 rad/s at the 10 Hz reading instants.

Ratios are estimate / truth (truth.h5's ``true_params`` in the run's gear). Slow: one estimate
takes one to five minutes on a 2-core machine; not part of the test suite.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hstid.cli import app  # noqa: E402

from hstid.complete.ml import MLRun, MLSpec, estimate_ml  # noqa: E402
from hstid.complete.model import (  # noqa: E402
    ML_NOISE,
    ML_PHYSICAL,
    ml_runs,
    observer_noise_from_config,
)
from hstid.complete.observer import ObserverInputs, ObserverReadings  # noqa: E402
from hstid.config import load_config  # noqa: E402
from hstid.configure import hst_params_from_config  # noqa: E402
from hstid.io.artifacts import read_artifact  # noqa: E402
from hstid.stages.pipeline import chain_runs, prepare_runs  # noqa: E402
from hstid.virtual.settings import default_settings_path  # noqa: E402

TRAIN = "run_09"
#: Campaigns: name -> (simulate arguments, settings overrides of [ground]).
CAMPAIGNS = {
    "stumps": (["--seed", "77", "--duration-scale", "0.4"], None),
    "smooth": (["--seed", "77"], {"roughness_std": "0.0", "stump_spacing": "100000.0"}),
    **{
        f"drawn{s}": (["--seed", str(s), "--plant-variation", "1", "--duration-scale", "0.4"], None)
        for s in (51, 52, 53)
    },
}
#: Cases: name -> (campaign, changes).
CASES = {
    "stumps/default": ("stumps", {}),
    "stumps/pump=speed,fixed=truth": ("stumps", {"pump": "speed", "fixed": "truth"}),
    "stumps/pump=speed,fixed=truth,readings=truth": (
        "stumps",
        {"pump": "speed", "fixed": "truth", "readings": "truth"},
    ),
    "smooth/pump=speed,fixed=truth": ("smooth", {"pump": "speed", "fixed": "truth"}),
    **{f"drawn{s}/default": (f"drawn{s}", {}) for s in (51, 52, 53)},
    **{f"drawn{s}/pump=speed": (f"drawn{s}", {"pump": "speed"}) for s in (51, 52, 53)},
    **{
        f"drawn{s}/pump=speed,fixed=truth": (f"drawn{s}", {"pump": "speed", "fixed": "truth"})
        for s in (51, 52, 53)
    },
    "smooth/default": ("smooth", {}),
    "smooth/pump=speed,fixed=truth,flow_floor=3e-7": (
        "smooth",
        {"pump": "speed", "fixed": "truth", "flow_floor": "3e-7"},
    ),
    "drawn51/pump=speed,tl_tau=0.25": ("drawn51", {"pump": "speed", "tl_tau": "0.25"}),
    "drawn53/pump=speed,flow_floor=3e-7": ("drawn53", {"pump": "speed", "flow_floor": "3e-7"}),
    **{f"drawn{s}/free=J_pd": (f"drawn{s}", {"free": "J_pd"}) for s in (51, 52, 53)},
}
#: Random-walk step of ωp per sample with ``pump=speed`` [rad/s], and the pump inertia then [kg·m²].
PUMP_WALK = 0.5
PUMP_INERTIA = 1e4
RATIOS = ("V_over_beta", "J_mw", "mu_m", "mu_p", "J_pd")


def hstid(*args: str) -> None:
    """Run an ``hstid`` command in-process; raise with its output if it fails."""
    r = CliRunner().invoke(app, list(args))
    if r.exit_code != 0:
        raise RuntimeError(f"hstid {' '.join(args)} failed ({r.exit_code}): {r.output[-500:]}")


def simulate(name: str, root: Path) -> Path:
    """The campaign's folder under ``root``, simulated unless it holds a truth.h5 already."""
    folder = root / name
    if (folder / "truth.h5").exists():
        return folder
    args, ground = CAMPAIGNS[name]
    extra = []
    if ground:
        settings = root / f"{name}.toml"
        settings.write_text(ground_settings(ground))
        extra = ["--settings", str(settings)]
    hstid("simulate", "--out", str(folder), "--run", TRAIN, *args, *extra)
    return folder


def ground_settings(ground: dict[str, str]) -> str:
    """The bundled virtual-forwarder settings with some ``[ground]`` keys replaced."""
    out, section = [], ""
    for line in default_settings_path().read_text().splitlines():
        if line.startswith("["):
            section = line.split("]")[0].strip("[")
        key = line.split("=")[0].strip()
        if section == "ground" and key in ground:
            line = f"{key} = {ground[key]}"
        out.append(line)
    return "\n".join(out) + "\n"


def truth_of(folder: Path) -> tuple[dict, float, object]:
    """truth.h5's parameters in the training run's gear, its J_mw, and the artifact."""
    truth = read_artifact(folder / "truth.h5", "truth")
    gear = truth.attrs["runs"][TRAIN]["gear"]
    return truth.attrs["true_params"][gear], float(truth.attrs["runs"][TRAIN]["J_mw"]), truth


def estimate(folder: Path, changes: dict, work: Path) -> dict:
    """One maximum-likelihood estimate with ``changes``; ratios to the truth and the record."""
    cfg = load_config(None)
    chains = prepare_runs([str(folder / f"{TRAIN}.csv")], str(work), cfg, through="torque")
    runs, ingested = chain_runs(chains, "torque"), chain_runs(chains, "ingest")
    base = ml_runs(runs, ingested, [TRAIN], cfg)[0]
    true_params, true_j_mw, truth = truth_of(folder)
    t = runs[TRAIN].t
    inputs, readings = base.inputs, base.readings
    if changes.get("readings") == "truth":
        inputs, readings = true_readings(truth, t, inputs, readings)
    params, noise = hst_params_from_config(cfg), observer_noise_from_config(cfg)
    physical = ML_PHYSICAL
    if changes.get("fixed") == "truth":
        kw = {
            k: np.asarray(v["value"]) if isinstance(v["value"], list) else v["value"]
            for k, v in true_params.items()
        }
        keep = {k: getattr(params, k) for k in ("J_mw", "mu_m", "mu_p", "beta")}
        params = params.replace(**kw).replace(**keep)
    # The flow noise's floor, given exactly instead of as 1 % of its start value (the two
    # differ in the last bit): shows how far the optimiser's end point moves with that bit.
    lower = {"noise.flow_std": float(changes["flow_floor"])} if "flow_floor" in changes else {}
    if "tl_tau" in changes:
        noise = dataclasses.replace(noise, tl_time_constant=float(changes["tl_tau"]))
    if "free" in changes:
        physical = physical + (changes["free"],)
    if changes.get("pump") == "speed":
        params = params.replace(J_pd=PUMP_INERTIA)
        dt = 1.0 / runs[TRAIN].fs
        noise = dataclasses.replace(noise, pump_torque_std=PUMP_WALK * PUMP_INERTIA / dt)
        physical = tuple(n for n in physical if n != "mu_p")
    t0 = time.perf_counter()
    res = estimate_ml(
        [MLRun(inputs, readings, TRAIN)],
        params,
        noise,
        MLSpec(physical=physical, noise=ML_NOISE, lower=lower),
        dt=1.0 / runs[TRAIN].fs,
        substeps=cfg.observer_settings.substeps,
        max_iterations=cfg.greybox.max_evaluations,
    )
    truth_values = {
        "V_over_beta": true_params["V"]["value"] / true_params["beta"]["value"],
        "J_mw": true_j_mw,
        "mu_m": true_params["mu_m"]["value"],
        "mu_p": true_params["mu_p"]["value"],
        "J_pd": true_params["J_pd"]["value"],
    }
    est = {
        "V_over_beta": res.params.V / res.params.beta,
        "J_mw": res.params.J_mw,
        "mu_m": res.params.mu_m,
        "mu_p": res.params.mu_p,
        "J_pd": res.params.J_pd,
    }
    return {
        "ratios": {k: est[k] / truth_values[k] for k in RATIOS},
        "free": list(physical),
        "estimates": {k: float(v) for k, v in res.estimates.items()},
        "warnings": list(res.warnings),
        "neg_log_likelihood": float(res.neg_log_likelihood),
        "seconds": time.perf_counter() - t0,
    }


def true_readings(truth, t, inputs: ObserverInputs, readings: ObserverReadings):
    """Inputs and readings from the truth: true displacements, true p + 0.3 bar, true speeds
    + 0.1 rad/s at the reading instants (seeded)."""
    d = truth.datasets
    t_true = np.asarray(d[f"{TRAIN}/t"])

    def at(name):
        return np.interp(t, t_true, np.asarray(d[f"{TRAIN}/{name}"]))

    inputs = ObserverInputs(at("D_p_cmd"), at("D_m"), inputs.p_return)
    y = readings.y.copy()
    y[:, 0] = at("p") + 0.3e5 * np.random.default_rng(0).standard_normal(t.size)
    for j, name in ((1, "omega_p"), (2, "omega_m")):
        m = readings.mask[:, j]
        y[m, j] = at(name)[m] + 0.1 * np.random.default_rng(j).standard_normal(int(m.sum()))
    return inputs, ObserverReadings(y, readings.mask)


def ground_statistics(folder: Path) -> dict:
    """The true ground torque TL of the training run (truth.h5): mean and standard deviation
    [N·m], its autocorrelation at 0.2 s and 0.5 s, the range of ωm [rad/s]."""
    d = read_artifact(folder / "truth.h5", "truth").datasets
    tl, t = np.asarray(d[f"{TRAIN}/TL"]), np.asarray(d[f"{TRAIN}/t"])
    w = np.asarray(d[f"{TRAIN}/omega_m"])
    x = tl - tl.mean()
    lag = {s: int(round(s / float(np.median(np.diff(t))))) for s in (0.2, 0.5)}
    return {
        "TL_mean": float(tl.mean()),
        "TL_std": float(tl.std()),
        **{
            f"TL_autocorrelation_{s}s": float(np.corrcoef(x[:-k], x[k:])[0, 1])
            for s, k in lag.items()
        },
        "omega_m_range": [float(w.min()), float(w.max())],
    }


def flagged(result: dict) -> list[str]:
    """The free physical parameters reported as not identifiable, and every unknown at a bound."""
    out = []
    for w in result["warnings"]:
        parts = w.split(": ", 2)
        if len(parts) < 3:
            continue
        name, why = parts[1], parts[2]
        if "bound" in why:
            out.append(f"{name} (bound)")
        elif name in result["free"]:
            out.append(name)
    return out


PAGE = """# Which unknown spoils the observer's physical estimates

Written by `scripts/diagnose_observer.py` from `docs/data/diagnose_observer.json`: the
maximum-likelihood estimate of `hstid greybox --method ml` on run_09 alone, each case changing
one thing (the script's docstring defines them), ratios estimate / truth in the run's gear.
"stumps": the nominal plant, seed 77, 40 % of the run; "smooth": the same plant and seed on a
track without stumps or roughness, 120 s; "drawn51–53": plants of `--plant-variation 1`, 40 %.
The last column: the free physical parameters the estimate reports as not identifiable, and any
unknown at a bound of its box.

"""


def markdown(data: dict) -> str:
    """The page: the cases' ratios, then the ground torque of each campaign."""
    lines = [
        "| case | V/β | J_mw | μm | μp | J_pd | −ln L | not identifiable or at a bound |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for case, r in data["cases"].items():
        q = r["ratios"]
        mu_p = f"{q['mu_p']:.2f}" if "mu_p" in r["free"] else "—"
        j_pd = f"{q['J_pd']:.2f}" if "J_pd" in r["free"] else "—"
        flags = "; ".join(flagged(r)) or "—"
        lines.append(
            f"| {case} | {q['V_over_beta']:.2f} | {q['J_mw']:.2f} | {q['mu_m']:.2f} | {mu_p} "
            f"| {j_pd} | {r['neg_log_likelihood']:.0f} | {flags} |"
        )
    lines += [
        "",
        "The true ground torque of run_09 in each campaign:",
        "",
        "| campaign | TL mean [N·m] | TL std [N·m] | autocorrelation at 0.2 s / 0.5 s | ωm [rad/s] |",
        "|---|---|---|---|---|",
    ]
    for name, g in data.get("campaigns", {}).items():
        lo, hi = g["omega_m_range"]
        lines.append(
            f"| {name} | {g['TL_mean']:.0f} | {g['TL_std']:.0f} | "
            f"{g['TL_autocorrelation_0.2s']:.2f} / {g['TL_autocorrelation_0.5s']:.2f} "
            f"| {lo:.0f}–{hi:.0f} |"
        )
    return PAGE + "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, default=Path("diagnose-observer"))
    ap.add_argument("--cases", nargs="*", default=list(CASES))
    ap.add_argument("--json", type=Path)
    ap.add_argument("--markdown", type=Path)
    ap.add_argument("--render", type=Path, help="only render this JSON as Markdown")
    a = ap.parse_args(argv)
    if a.render:
        data = json.loads(a.render.read_text())
    else:
        unknown = [c for c in a.cases if c not in CASES]
        if unknown:
            ap.error(f"unknown case {unknown[0]!r}; choose from {', '.join(CASES)}")
        a.out.mkdir(parents=True, exist_ok=True)
        # Cases estimated by an earlier call stay: the file collects cases run one at a time.
        data = json.loads(a.json.read_text()) if a.json and a.json.exists() else {"cases": {}}
        data["train"] = TRAIN
        for case in a.cases:
            campaign, changes = CASES[case]
            folder = simulate(campaign, a.out)
            data["cases"][case] = r = estimate(folder, changes, a.out / f"{campaign}_work")
            print(case, {k: round(v, 2) for k, v in r["ratios"].items()}, f"{r['seconds']:.0f} s")
        data["campaigns"] = {
            c: ground_statistics(a.out / c) for c in CAMPAIGNS if (a.out / c / "truth.h5").exists()
        }
        if a.json:
            a.json.write_text(json.dumps(data, indent=1) + "\n")
    page = markdown(data)
    if a.markdown:
        a.markdown.write_text(page)
    print(page)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
