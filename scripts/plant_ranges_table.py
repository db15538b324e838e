"""Write docs/plant-variation.md: the ranges a drawn plant's parameters come from, read from
hstid.virtual.variation (so the page cannot drift from the code).

    python scripts/plant_ranges_table.py [--out docs/plant-variation.md]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from hstid.virtual import PLANT_RANGES, default_settings
from hstid.virtual.variation import REFERENCE_LEVEL_FACTOR, TABLE_CELL_SHIFT, TABLE_SHIFT


def _nominal(settings, key: str):
    obj = settings
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def page() -> str:
    """The Markdown page."""
    s = default_settings()
    lines = [
        "# Drawn plants",
        "",
        "`hstid simulate --plant-variation SCALE --seed N` draws the virtual forwarder's plant around the",
        "nominal one (`configs/virtual-840.toml`); `truth.h5` records the draw under `plant_variation`",
        "(scale, seed, every drawn value, these ranges). At scale 1 a *factor* multiplies the nominal value",
        "by a log-uniform draw in [lo, hi]; a *shift* adds a uniform draw in [lo, hi] (in the key's unit).",
        "At scale s the logarithms (factors) or widths (shifts) are multiplied by s; s = 0 is the nominal plant.",
        "",
        "| key | nominal | kind | lo | hi | stands for |",
        "|---|---|---|---|---|---|",
    ]
    for key, r in PLANT_RANGES.items():
        lines.append(
            f"| `{key}` | {_nominal(s, key):g} | {r.kind} | {r.lo:g} | {r.hi:g} | {r.why} |"
        )
    lines += [
        f"| `plant.volumetric_pump.values`, `plant.volumetric_motor.values` | Tables 6.1, 6.2 (true plant) | shift | "
        f"{-TABLE_SHIFT:g} | {TABLE_SHIFT:g} | whole table, then ±{TABLE_CELL_SHIFT:g} per cell; "
        f"clipped to [0.3, 0.99] |",
        f"| `control_box.engine_speed_rpm` | {', '.join(f'{x:g}' for x in s.control_box.engine_speed_rpm)} | factor | "
        f"{REFERENCE_LEVEL_FACTOR[0]:g} | {REFERENCE_LEVEL_FACTOR[1]:g} | the engine-speed reference "
        f"levels: one common factor, then ±2 % each, kept increasing |",
        "",
        "Torque efficiencies are capped at 0.995. This page is written by `scripts/plant_ranges_table.py`.",
        "",
    ]
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out",
        type=Path,
        default=Path(__file__).resolve().parents[1] / "docs" / "plant-variation.md",
    )
    args = ap.parse_args()
    args.out.write_text(page(), encoding="utf-8")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
