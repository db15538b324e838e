"""The complete model on drawn plants: simulate a campaign per plant, ``hstid validate`` it, and
print the held-out free-run fit of p, ωp and ωm and the grey-box estimates against the truth.

    python scripts/bench_plants.py [--seeds 41 42 43 44 45] [--plant-variation 1] [--train run_09]
                                   [--duration-scale 0.4] [--out DIR] [--json F] [--markdown F]
    python scripts/bench_plants.py --render F.json --markdown docs/complete-model-on-drawn-plants.md

Per seed: ``hstid simulate --plant-variation S --seed N`` (runs run_09, run_05, run_11, run_12),
then ``hstid validate`` with the default settings trained on ``--train``; the truth is read from
truth.h5 (only this script reads it). Summary: per plant the median held-out fit of each signal
and the estimates of V/β, J_mw and μm as ratios to the truth (in the training run's gear).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

RUNS = ("run_09", "run_05", "run_11", "run_12")


def hstid(*args: str) -> None:
    """Run an ``hstid`` command in-process; raise with its output if it fails."""
    from typer.testing import CliRunner

    from hstid.cli import app

    r = CliRunner().invoke(app, list(args))
    if r.exit_code != 0:
        raise RuntimeError(f"hstid {' '.join(args)} failed ({r.exit_code}): {r.output[-500:]}")


def one(seed: int, variation: float, train: str, scale: float, root: Path) -> dict:
    """Simulate and validate one drawn plant; the held-out medians and the estimate ratios."""
    from hstid.io.artifacts import read_artifact

    folder = root / f"plant_{seed}"
    args = [
        "simulate",
        "--seed",
        str(seed),
        "--plant-variation",
        str(variation),
        "--out",
        str(folder),
        "--duration-scale",
        str(scale),
    ]
    for r in RUNS:
        args += ["--run", r]
    hstid(*args)
    files = [str(f) for f in sorted(folder.glob("run_*.csv"))]
    hstid(
        "greybox",
        *files,
        "--train",
        train,
        "--workdir",
        str(folder / "work"),
        "--json",
        str(folder / "greybox.json"),
    )
    hstid(
        "validate",
        *files,
        "--train",
        train,
        "--workdir",
        str(folder / "work"),
        "--json",
        str(folder / "validate.json"),
    )
    rep = json.loads((folder / "validate.json").read_text())
    est = {
        k: v["value"]
        for k, v in json.loads((folder / "greybox.json").read_text())["params"].items()
    }
    truth = read_artifact(folder / "truth.h5", "truth").attrs
    gear = truth["runs"][train.split(",")[0]]["gear"]
    true = {k: v["value"] for k, v in truth["true_params"][gear].items() if isinstance(v, dict)}
    row = {"seed": seed, "held_out": _held_out_medians(rep, train.split(","))}
    ratios = {}
    if "V" in est and "beta" in est:
        ratios["V/beta"] = (est["V"] / est["beta"]) / (true["V"] / true["beta"])
    for k in ("J_mw", "mu_m", "mu_p"):
        if k in est and true.get(k):
            ratios[k] = est[k] / true[k]
    row["estimate_over_truth"] = ratios
    return row


def _held_out_medians(rep: dict, train: list[str]) -> dict[str, float | None]:
    out = {}
    for sig in ("p", "n_p", "n_m"):
        vals = [
            r[sig]
            for name, r in rep.items()
            if name not in (*train, "horizons_s") and r.get(sig) is not None
        ]
        out[sig] = statistics.median(vals) if vals else None
    return out


def markdown(result: dict) -> str:
    """The Markdown page of a benchmark result (the JSON this script writes)."""
    lines = [
        "# The complete model on drawn plants",
        "",
        f"`scripts/bench_plants.py`: per seed a plant drawn at `--plant-variation {result['plant_variation']:g}` "
        f"(ranges in `plant-variation.md`), runs run_09, run_05, run_11, run_12 at "
        f"{100 * result['duration_scale']:.0f} % "
        f"of their length, `hstid greybox` and `hstid validate` with the default settings trained on "
        f"{result['train']}; "
        "free-run fit % of the held-out runs (median), and the grey-box estimates as ratios to the truth "
        "(in the training run's gear); a parameter not among `[greybox] free` keeps the config's value "
        "(μp: the thesis's "
        "10 N·m·s). This page is written by the script from `data/bench_plants.json`.",
        "",
        "| plant (seed) | p | ωp | ωm | V/β est./true | J_mw est./true | μm est./true | μp est./true |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in result["plants"]:
        h, e = r["held_out"], r["estimate_over_truth"]
        cells = [f"{h[k]:.1f} %" if h[k] is not None else "—" for k in ("p", "n_p", "n_m")]
        cells += [f"×{e[k]:.2f}" if k in e else "—" for k in ("V/beta", "J_mw", "mu_m", "mu_p")]
        lines.append(f"| {r['seed']} | " + " | ".join(cells) + " |")
    for sig, label in (("p", "p"), ("n_p", "ωp"), ("n_m", "ωm")):
        vals = [r["held_out"][sig] for r in result["plants"] if r["held_out"][sig] is not None]
        if vals:
            lines.append("")
            lines.append(
                f"{label}: median over plants {statistics.median(vals):.1f} %, worst {min(vals):.1f} %."
            )
    lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--render", type=Path, default=None, help="only write --markdown from this result JSON"
    )
    ap.add_argument("--markdown", type=Path, default=None)
    ap.add_argument("--seeds", type=int, nargs="+", default=[41, 42, 43, 44, 45])
    ap.add_argument("--plant-variation", type=float, default=1.0)
    ap.add_argument("--train", default="run_09")
    ap.add_argument("--duration-scale", type=float, default=0.4)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    if a.render is not None:
        a.markdown.write_text(markdown(json.loads(a.render.read_text())), encoding="utf-8")
        return
    root = a.out or Path(tempfile.mkdtemp(prefix="bench_plants_"))
    rows = []
    for seed in a.seeds:
        r = one(seed, a.plant_variation, a.train, a.duration_scale, root)
        rows.append(r)
        h, e = r["held_out"], r["estimate_over_truth"]
        fits = ", ".join(f"{k} {'—' if v is None else f'{v:.1f}'} %" for k, v in h.items())
        ests = ", ".join(f"{k} ×{v:.2f}" for k, v in e.items())
        print(f"plant {seed}: held-out median fit {fits}; estimate / truth {ests}", flush=True)
    for sig in ("p", "n_p", "n_m"):
        vals = [r["held_out"][sig] for r in rows if r["held_out"][sig] is not None]
        print(
            f"{sig}: median over plants {statistics.median(vals):.1f} %, worst {min(vals):.1f} %"
            if vals
            else f"{sig}: no score"
        )
    result = {
        "plant_variation": a.plant_variation,
        "train": a.train,
        "duration_scale": a.duration_scale,
        "plants": rows,
    }
    if a.json:
        a.json.write_text(json.dumps(result, indent=2))
        print(f"results: {a.json}")
    if a.markdown:
        a.markdown.write_text(markdown(result), encoding="utf-8")


if __name__ == "__main__":
    main()
