"""Discovery benchmark: hide effects in virtual-forwarder campaigns, run ``hstid discover``, score it.

    python scripts/bench_discover.py [--seeds 1 2 3] [--effects ... | --pairs]
        [--plant-variation S] [--duration-scale 0.4] [--out DIR] [--config C]

Per hidden effect (or pair of effects hidden at once, ``--pairs``; named = both named) and
seed: simulate a four-run campaign (run_09, run_05 low gear; run_11, run_12 high gear; with
``--plant-variation S`` on the plant drawn at scale S with that seed), run
discovery through the CLI (trained on run_09 and run_12), then read the truth (only this script
and the tests may) and print whether the effect was named, the error of its first parameter,
and the held-out pressure gap shrink ``(fit_after − fit_before) / (fit_truth − fit_before)``
where ``fit_truth`` is the median held-out p fit of the complete model with the true effects
switched on, at its best (:func:`truth_fit`). Summary: identification rate, false-positive
rate (an effect accepted that is not hidden, or anything accepted when nothing identifiable is
hidden), median gap shrink.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from typer.testing import CliRunner

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

# hstid from this checkout (the path above), not an installed one.
from hstid.cli import app  # noqa: E402
from hstid.complete.discovery import DiscoveryOptions  # noqa: E402
from hstid.config import load_config  # noqa: E402
from hstid.complete.estimation import GreyBoxSpec, estimate_greybox  # noqa: E402
from hstid.io.artifacts import read_artifact  # noqa: E402
from hstid.complete.simulation import simulate_greybox  # noqa: E402
from hstid.configure import hst_params_from_config  # noqa: E402
from hstid.complete.model import estimate_complete_model  # noqa: E402
from hstid.stages.pipeline import chain_runs, prepare_runs  # noqa: E402
from hstid.validation.metrics import fit_percent  # noqa: E402

RUNS = ("run_09", "run_05", "run_11", "run_12")
TRAIN = "run_09,run_12"
#: Pairs hidden at once (``--pairs``): a pressure-limiting valve with a dynamic effect, and the
#: two flow losses at high pressure that the workflow does not tell apart (docs/results.md).
DEFAULT_PAIRS = (
    "relief_valve:p_crack_bar=260+swashplate_lag:tau=0.15,rate=1e12",
    "pressure_override:p_set_bar=250+swashplate_lag:tau=0.15,rate=1e12",
    "relief_valve:p_crack_bar=260+delay:time=0.08",
    "leakage:coeff=3e-11+relief_valve:p_crack_bar=260",
)
#: Hidden effect specs (the first parameter is the one scored).
DEFAULT_EFFECTS = (
    "pressure_override:p_set_bar=250",
    "relief_valve:p_crack_bar=260",
    "swashplate_lag:tau=0.15,rate=1e12",
    "leakage:coeff=3e-11",
    "delay:time=0.08",
    "displacement_sag:per_bar=5e-4",
    "air_in_oil:fraction=0.05",
    "coulomb_friction:motor=80",
    "none",
)


def hstid(*args: str) -> None:
    """Run an ``hstid`` command in-process."""
    r = CliRunner().invoke(app, list(args))
    if r.exit_code != 0:
        raise RuntimeError(f"hstid {' '.join(args)} failed ({r.exit_code}): {r.output[-500:]}")


def truth_fit(
    folder: Path,
    work: Path,
    effects: list[str],
    starts: Sequence[Mapping[str, float]] = (),
    config: Path | None = None,
) -> float:
    """Median held-out p fit of the complete model with the true effects switched on, at its best.

    Candidates: the nominal model's parameters with the true effects added (what discovery's
    effect-only trial tests), and the model re-estimated with the true effects fixed, as
    discovery refits (criterion over its fit signals, p and ωm by default), from the config's
    values, from the nominal estimate and from ``starts`` (e.g. the estimates of discovery's
    final model). The best held-out fit among them is the target: one estimate alone can stop
    in a poorer valley than the nominal model found, and the truth would then look worse than
    the model without the effect; the best is the strictest target for the gap."""
    cfg = load_config(config)
    chains = prepare_runs(sorted(folder.glob("run_*.csv")), work, cfg, through="torque")
    runs = chain_runs(chains, "torque")
    train = TRAIN.split(",")
    nominal = estimate_complete_model(runs, cfg, train=train)
    fit_signals = DiscoveryOptions().fit_signals
    keys = {"p": "p", "n_p": "omega_p", "n_m": "omega_m"}
    weights = {
        keys[k]: (nominal.result.scales[keys[k]] if k in fit_signals else float("inf"))
        for k in keys
    }
    spec = GreyBoxSpec(
        tuple(cfg.greybox.free), lower=cfg.greybox.lower or None, upper=cfg.greybox.upper or None
    )
    lo, hi = spec.bounds(hst_params_from_config(cfg))
    results = []
    for given in (None, nominal.result.estimates, *starts):
        start = (
            None
            if given is None
            else {
                k: float(np.clip(given[k], a, b))
                for k, a, b in zip(spec.free, lo, hi)
                if k in given
            }
        )
        with np.errstate(all="ignore"):
            results.append(
                estimate_greybox(
                    [nominal.inputs(runs[r]) for r in train],
                    hst_params_from_config(cfg),
                    spec,
                    td_model=nominal.td_model,
                    td_inputs=nominal.td_inputs,
                    effects=effects,
                    start=start,
                    weights=weights,
                    max_nfev=cfg.greybox.max_evaluations,
                    substeps=cfg.greybox.substeps,
                )
            )

    def held_out_fit(res) -> float:
        fits = []
        for name, run in runs.items():
            if name in train:
                continue
            with np.errstate(all="ignore"):
                tr = simulate_greybox(
                    res.params,
                    nominal.inputs(run),
                    td_model=nominal.td_model,
                    td_inputs=nominal.td_inputs,
                    effects=effects,
                    pump_gain=res.pump.get("pump_gain", 1.0),
                    pump_offset=res.pump.get("pump_offset", 0.0),
                )
            fits.append(
                fit_percent(run.signals["dp"] + run.signals["p_return"], tr.p)
                if np.all(np.isfinite(tr.p))
                else -np.inf
            )
        return float(np.median(fits))

    return max(held_out_fit(r) for r in (nominal.result, *results))


def gap_halved(before: float, after: float, truth: float) -> bool:
    """Whether the held-out pressure fit gap to the truth model shrinks by at least half,
    signed: ``truth − after <= (truth − before) / 2``. Where the nominal model already fits
    better than the truth model (a weak effect, a nominal model that absorbed it), the gap is
    negative and this asks the accepted model to widen the lead by half, not merely to hold it."""
    return bool(truth - after <= 0.5 * (truth - before))


def one(
    spec: str,
    seed: int,
    scale: float,
    root: Path,
    config: Path | None = None,
    plant_variation: float = 0.0,
) -> dict:
    """One case: ``spec`` is an effect spec, several joined by ``+`` (hidden at once), or "none";
    the plant drawn at ``plant_variation`` with ``seed`` (0: the nominal plant)."""
    parts = [] if spec == "none" else spec.split("+")
    folder = root / f"{'+'.join(x.split(':')[0] for x in parts) or 'none'}_{seed}"
    args = [
        "simulate",
        "--campaign",
        "thesis",
        "--seed",
        str(seed),
        "--out",
        str(folder),
        "--duration-scale",
        str(scale),
        "--plant-variation",
        str(plant_variation),
    ]
    for part in parts:
        args += ["--effect", part]
    for r in RUNS:
        args += ["--run", r]
    hstid(*args)
    t0 = time.perf_counter()
    out = folder / "report.json"
    hstid(
        "discover",
        *map(str, sorted(folder.glob("run_*.csv"))),
        "--train",
        TRAIN,
        "--workdir",
        str(folder / "work"),
        "--json",
        str(out),
        *(["--config", str(config)] if config is not None else []),
    )
    elapsed = time.perf_counter() - t0
    rep = json.loads(out.read_text())
    truth = read_artifact(folder / "truth.h5").attrs
    hidden = [e["name"] for e in truth.get("effects", [])]
    specs = [
        f"{e['name']}:" + ",".join(f"{k}={v:.12g}" for k, v in e["values"].items())
        for e in truth.get("effects", [])
    ]
    row = {
        "effect": spec,
        "seed": seed,
        "plant_variation": plant_variation,
        "accepted": rep["accepted"],
        "time": elapsed,
        "named": None,
        "param_error": None,
        "gap_shrink": None,
    }
    identifiable = [h for h in hidden if h != "coulomb_friction"]
    row["false_positive"] = any(a not in hidden for a in rep["accepted"]) or (
        not identifiable and bool(rep["accepted"])
    )
    if identifiable:
        # Every identifiable hidden effect named; the error of each one's first parameter in the spec.
        row["named"] = all(h in rep["accepted"] for h in identifiable)
        errors = {}
        for h in identifiable:
            truth_vals = truth["effects"][hidden.index(h)]["values"]
            cand = next(c for c in rep["candidates"] if c["name"] == h)
            part = next(x for x in parts if x.split(":")[0] == h)
            if cand["params"]:
                p = part.split(":")[1].split("=")[0] if ":" in part else next(iter(cand["params"]))
                errors[h] = cand["params"][p]["value"] / truth_vals[p] - 1.0
        row["param_errors"] = errors
        # the worst of them (in size) stands for the case
        row["param_error"] = max(errors.values(), key=abs) if errors else None
        fit_t = truth_fit(
            folder,
            folder / "work",
            specs,
            starts=[rep["final"]["estimates"], rep["nominal"]["estimates"]],
            config=config,
        )
        b, a = rep["fit_before"]["p"], rep["fit_after"]["p"]
        row.update(
            fit_before=b,
            fit_after=a,
            fit_truth=fit_t,
            gap_shrink=(a - b) / (fit_t - b) if fit_t - b > 1e-6 else None,
            gap_halved=gap_halved(b, a, fit_t),
        )
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument(
        "--effects",
        nargs="+",
        default=None,
        help="effect specs, several hidden at once joined by '+' (default: each effect alone)",
    )
    ap.add_argument(
        "--pairs",
        action="store_true",
        help="the pairs of DEFAULT_PAIRS instead (named = both named)",
    )
    ap.add_argument("--duration-scale", type=float, default=0.4)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument(
        "--config",
        type=Path,
        default=None,
        help="machine config for discovery (default: the bundled one)",
    )
    ap.add_argument(
        "--plant-variation",
        type=float,
        default=0.0,
        help="draw each seed's plant at this scale (0: the nominal plant)",
    )
    a = ap.parse_args()
    root = a.out or Path(tempfile.mkdtemp(prefix="bench_discover_"))
    rows = []
    for spec in a.effects or list(DEFAULT_PAIRS if a.pairs else DEFAULT_EFFECTS):
        for seed in a.seeds:
            r = one(spec, seed, a.duration_scale, root, a.config, a.plant_variation)
            rows.append(r)
            pe = "—" if r["param_error"] is None else f"{100 * r['param_error']:+.0f} %"
            gs = "—" if r["gap_shrink"] is None else f"{100 * r['gap_shrink']:.0f} %"
            fits = (
                ""
                if r.get("fit_truth") is None
                else f" (p fit {r['fit_before']:.1f} -> {r['fit_after']:.1f}, "
                f"truth {r['fit_truth']:.1f})"
            )
            print(
                f"{spec:40s} seed {seed}: accepted {r['accepted'] or 'none'}; "
                f"named {r['named']}; param error {pe}; gap shrink {gs}{fits}; "
                f"gap halved {r.get('gap_halved')}; false positive {r['false_positive']}; {r['time']:.0f} s",
                flush=True,
            )
    ident = [r for r in rows if r["named"] is not None]
    rate = np.mean([r["named"] for r in ident]) if ident else float("nan")
    print(f"identification rate: {rate:.2f} ({len(ident)} cases)")
    print(
        f"false-positive rate: {np.mean([r['false_positive'] for r in rows]):.2f} ({len(rows)} cases)"
    )
    gs = [r["gap_shrink"] for r in ident if r["gap_shrink"] is not None]
    print(
        f"median gap shrink: {np.median(gs) if gs else float('nan'):.2f} (cases with a positive gap: {len(gs)})"
    )
    named = [r for r in ident if r["named"]]
    halved = np.mean([r["gap_halved"] for r in named]) if named else float("nan")
    print(f"gap halved where named: {halved:.2f} ({len(named)} cases)")
    (root / "bench.json").write_text(json.dumps(rows, indent=2, default=str))
    print(f"results: {root / 'bench.json'}")


if __name__ == "__main__":
    main()
