"""Write docs/results.md from the committed outputs, so that its numbers cannot drift from the data.

    python scripts/make_results_doc.py [--out docs/results.md] [--check]

Reads the score baselines ``datasets/virtual-840/baselines/{fit,validate}.json`` (written by
``scripts/make_baselines.py``, compared in CI) and the benchmark outputs ``docs/data/*.json``
(``scripts/bench_plants.py --json``, ``scripts/probe_kills.py``). Every number on the page comes
from these files; the prose around them holds none. ``--check`` exits 1 if the page on disk
differs from the one these files give now.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "docs" / "results.md"
FIT = "datasets/virtual-840/baselines/fit.json"
VALIDATE = "datasets/virtual-840/baselines/validate.json"
PLANTS = "docs/data/bench_plants.json"
KILLS = "docs/data/probe_kills.json"

#: Black-box families in the order of the thesis's toolbox, with their names on the page.
FAMILIES = {
    "arx": "ARX",
    "armax": "ARMAX",
    "oe": "OE",
    "narx": "NARX (FROLS)",
    "nn": "neural NARX",
}
#: Complete-model signals of validate.json: key, name on the page, RMSE key and unit.
SIGNALS = (("p", "pressure p", "p_bar", "bar"), ("n_p", "pump speed ωp", "n_p_rpm", "rpm"))
SIGNALS += (("n_m", "motor speed ωm", "n_m_rpm", "rpm"),)
#: The thesis's validation run for the torque models (Figures 6.13, 6.15).
THESIS_RUN = "run_05"


def load(root: Path, rel: str) -> dict:
    """The JSON object of the committed file ``rel`` under ``root``."""
    return json.loads((root / rel).read_text(encoding="utf-8"))


def pct(x: float | None) -> str:
    """A fit % with one decimal (three significant digits beyond ±1000); ``unstable`` for None."""
    if x is None:
        return "unstable"
    return f"{x:.1f}" if abs(x) < 1000 else f"{x:.3g}"


def median_score(values: Sequence[float | None]) -> str:
    """Median of the scores, an unstable run (None) ranked below every stable one."""
    ranked = sorted(values, key=lambda v: (v is not None, 0.0 if v is None else v))
    n = len(ranked)
    low, high = ranked[(n - 1) // 2], ranked[n // 2]
    if low is None or high is None:
        return "unstable"
    return pct((low + high) / 2)


def worst(values: Sequence[float | None]) -> str:
    """The lowest score, ``unstable`` if any run is unstable."""
    if any(v is None for v in values):
        return "unstable"
    return pct(min(values))


def fit_score(entry: Mapping) -> float | None:
    """The fit % of one black-box score, None where the simulation is unstable."""
    return entry["fit_percent"] if entry["stable"] else None


def blackbox_section(fit: Mapping) -> list[str]:
    """The black-box torque models: fit % on the training run, run 5 and the held-out runs."""
    train = fit["train"]
    scores = fit["scores"]
    held = [r for r in sorted(scores) if r not in train]
    lines = [
        "## Black-box torque models (`hstid fit`)",
        "",
        f"Estimated on {', '.join(train)}, free-run simulated on every run (`{FIT}`). "
        "Td from (Dp, Δp), TL from (Dm, Δp); orders and settings in `configs/valmet-840.toml` `[fit]`. "
        "Fit %:",
        "",
        f"| target, run | {' | '.join(FAMILIES.values())} |",
        "|---|" + "---|" * len(FAMILIES),
    ]
    for target in ("T_d", "T_L"):
        name = target.replace("_", "")
        rows = {
            f"{name} on {', '.join(train)} (training)": [
                pct(fit_score(scores[train[0]][target][f])) for f in FAMILIES
            ],
            f"{name} on {THESIS_RUN}": [
                pct(fit_score(scores[THESIS_RUN][target][f])) for f in FAMILIES
            ],
            f"{name}, median of the {len(held)} held-out runs": [
                median_score([fit_score(scores[r][target][f]) for r in held]) for f in FAMILIES
            ],
            f"{name}, worst held-out run": [
                worst([fit_score(scores[r][target][f]) for r in held]) for f in FAMILIES
            ],
            f"{name}, unstable held-out runs": [
                str(sum(fit_score(scores[r][target][f]) is None for r in held)) for f in FAMILIES
            ],
        }
        lines += [f"| {label} | {' | '.join(cells)} |" for label, cells in rows.items()]
    lines += [
        "",
        "Score policy (from the baseline file): " + fit["score_policy"] + ".",
        "",
    ]
    return lines


def complete_section(validate: Mapping, train: Sequence[str]) -> list[str]:
    """The complete model: per-run fit % and RMSE, and the held-out medians."""
    runs = sorted(validate)
    held = [r for r in runs if r not in train]
    lines = [
        "## Complete model (`hstid validate`)",
        "",
        f"Estimated on {', '.join(train)} with the default `[greybox]` settings, free-run simulated on "
        f"every run (`{VALIDATE}`). Fit % (RMSE):",
        "",
        "| run | "
        + " | ".join(name for _, name, _, _ in SIGNALS)
        + " | Td model in the loop | stable |",
        "|---|" + "---|" * (len(SIGNALS) + 2),
    ]
    for r in runs:
        v = validate[r]
        cells = [f"{pct(v[k])} ({v['rmse'][rk]:.2f} {u})" for k, _, rk, u in SIGNALS]
        mark = " (training)" if r in train else ""
        stable = "yes" if v["stable"] else "no"
        lines.append(
            f"| {r}{mark} | {' | '.join(cells)} | {pct(v['T_d_model_fit_percent'])} | {stable} |"
        )
    medians = []
    for k, _, rk, u in SIGNALS:
        fit_median = statistics.median(validate[r][k] for r in held)
        rmse_median = statistics.median(validate[r]["rmse"][rk] for r in held)
        medians.append(f"{fit_median:.1f} ({rmse_median:.2f} {u})")
    td_median = statistics.median(validate[r]["T_d_model_fit_percent"] for r in held)
    lines.append(
        f"| median of the {len(held)} held-out runs | {' | '.join(medians)} | {td_median:.1f} | |"
    )
    worst_cells = [f"{min(validate[r][k] for r in held):.1f}" for k, _, _, _ in SIGNALS]
    td_worst = min(validate[r]["T_d_model_fit_percent"] for r in held)
    lines.append(f"| worst held-out run | {' | '.join(worst_cells)} | {td_worst:.1f} | |")
    lines += [
        "",
        "Initial state (from the baseline file): " + validate[runs[0]]["initial_state"] + ".",
        "",
        "TL is back-calculated from the measured Δp and ωm (Figure 6.16), so the measured pressure",
        "reaches the simulation through TL: the pressure fit is not an independent prediction of",
        "pressure. The estimated parameters are not the plant's physical values",
        '([model.md](model.md), "Caveats").',
        "",
    ]
    return lines


def plants_section(plants: Mapping) -> list[str]:
    """The complete model on drawn plants: median and worst over the plants."""
    entries = plants["plants"]
    seeds = ", ".join(str(e["seed"]) for e in entries)
    lines = [
        "## Complete model on drawn plants (`scripts/bench_plants.py`)",
        "",
        f"{len(entries)} plants drawn at `--plant-variation {plants['plant_variation']:g}` (seeds {seeds}), "
        f"runs at {plants['duration_scale']:g} of their length, trained on {plants['train']} (`{PLANTS}`). "
        "Per plant the median held-out fit %, then over the plants:",
        "",
        "| signal | median over plants | worst plant |",
        "|---|---|---|",
    ]
    for k, name, _, _ in SIGNALS:
        values = [e["held_out"][k] for e in entries]
        lines.append(f"| {name} | {statistics.median(values):.1f} | {min(values):.1f} |")
    lines += [
        "",
        "Per plant, with the estimates against the truth:",
        "[complete-model-on-drawn-plants.md](complete-model-on-drawn-plants.md); the ranges the plants",
        "are drawn from: [plant-variation.md](plant-variation.md).",
        "",
    ]
    return lines


def kills_section(kills: Mapping) -> list[str]:
    """The kill probe: what killed writers leave."""
    codes = ", ".join(str(c) for c in kills["writer_exit_codes"])
    clean = "yes" if kills["writers_strict_clean"] else "no"
    return [
        "## Killed and concurrent writers (`scripts/probe_kills.py`)",
        "",
        f"`hstid fit --force` killed with SIGKILL at {kills['kills']} random instants (seed {kills['seed']}; "
        f"{KILLS}):",
        "",
        "| check | count |",
        "|---|---|",
        f"| workdirs passing `inspect --strict` as killed | {kills['strict_clean_as_killed']} of {kills['kills']} |",
        f"| workdirs passing `inspect --strict` after the next run | "
        f"{kills['strict_clean_after_rerun']} of {kills['kills']} |",
        f"| hidden temporaries left after the next run | {kills['hidden_temporaries_after_rerun']} |",
        "",
        f"{kills['writers']} writers on one workdir at once: exit codes {codes}; every artifact passes "
        f"`inspect --strict`: {clean}; hidden temporaries left: {kills['writers_hidden_temporaries']}. "
        "What is refused and recomputed: [reliability.md](reliability.md).",
        "",
    ]


def page(root: Path = ROOT) -> str:
    """The Markdown text of docs/results.md from the committed files under ``root``."""
    fit = load(root, FIT)
    lines = [
        "# Results",
        "",
        "<!-- Generated by scripts/make_results_doc.py from the committed files it names; edit the script. -->",
        "",
        "Every number on this page is read from a committed file named in its section: the score",
        "baselines CI compares against (`bash .ci/run` fails when a score drops) and the outputs of",
        "the benchmark scripts ([benchmarks.md](benchmarks.md)). All runs are hstid's virtual forwarder",
        "(`datasets/virtual-840/`): no measured run of the thesis's machine is public. Fit % is MATLAB",
        "`compare`'s 100·(1 − ‖y − ŷ‖/‖y − ȳ‖) of a free-run simulation.",
        "",
    ]
    lines += blackbox_section(fit)
    lines += complete_section(load(root, VALIDATE), fit["train"])
    lines += plants_section(load(root, PLANTS))
    lines += kills_section(load(root, KILLS))
    lines += [
        "## Elsewhere",
        "",
        "- the ground-torque observer and the maximum-likelihood estimate: [observer.md](observer.md);",
        "- the thesis's chapter 6 redone step by step, with its figures:",
        "  [thesis-walkthrough.md](thesis-walkthrough.md);",
        "- discovery of hidden effects: run `scripts/bench_discover.py` ([benchmarks.md](benchmarks.md)); its slow",
        "  tests (`tests/end_to_end/test_discover_campaign.py`) state what it must name and recover.",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=OUT, help="page to write (default docs/results.md)")
    ap.add_argument(
        "--check", action="store_true", help="exit 1 if the page on disk is out of date"
    )
    args = ap.parse_args(argv)
    text = page()
    if args.check:
        current = args.out.read_text(encoding="utf-8") if args.out.exists() else ""
        if current != text:
            print(
                f"{args.out} is out of date: run python scripts/make_results_doc.py",
                file=sys.stderr,
            )
            return 1
        return 0
    args.out.write_text(text, encoding="utf-8")
    return 0


if __name__ == "__main__":
    sys.exit(main())
