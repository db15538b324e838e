"""``hstid compare BASELINE.json NEW.json [--max-drop PERCENT] [--json FILE]``: scores side by side; exit 3
when any score drops by more than allowed (the CI job that guards the models). Exit 3, not 1,
so that a regression is never mistaken for an internal fault (1) or a bad option (2)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Annotated, Optional

import typer

from ..errors import InputError
from ..validation.baseline import compare_scores
from ._common import check_outputs, is_stdout, print_table, stdout, write_json
from ._options import JsonOut

__all__ = ["compare", "REGRESSION_EXIT_CODE"]

#: Exit code of ``hstid compare`` when a score regressed.
REGRESSION_EXIT_CODE = 3


def compare(
    baseline: Annotated[
        Path,
        typer.Argument(
            help="Baseline score file (JSON written by hstid fit/validate/discover).",
            show_default=False,
            metavar="BASELINE.json",
        ),
    ],
    new: Annotated[
        Path, typer.Argument(help="New score file.", show_default=False, metavar="NEW.json")
    ],
    max_drop: Annotated[
        float,
        typer.Option(
            "--max-drop",
            metavar="PERCENT",
            help="Largest allowed drop of a fit %, in percentage points.",
        ),
    ] = 1.0,
    json_file: JsonOut = None,
    only: Annotated[
        Optional[str],
        typer.Option(
            "--only",
            metavar="TEXT",
            help="Compare only scores whose path contains this text (e.g. /p).",
        ),
    ] = None,
) -> None:
    """Print every score of BASELINE beside NEW; exit with 3 if any dropped by more than --max-drop."""
    check_outputs(files=[json_file])
    try:
        changes = compare_scores(_load(baseline), _load(new), max_drop=max_drop)
    except ValueError as exc:
        raise InputError(f"{baseline} vs {new}: {exc}") from None
    if only:
        changes = [c for c in changes if only in c.path]
    if not changes:
        raise InputError(f"{baseline}: no scores to compare (fit_percent, p, n_p or n_m leaves)")
    regressions = [c for c in changes if c.regression]
    if not is_stdout(json_file):
        _print(changes, max_drop)
    if json_file is not None:
        write_json(
            json_file,
            {
                "max_drop": max_drop,
                "regressions": len(regressions),
                "changes": [c.to_dict() for c in changes],
            },
        )
    if regressions:
        raise typer.Exit(REGRESSION_EXIT_CODE)


def _load(path: Path):
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"{path}: file not found") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None


def _print(changes, max_drop: float) -> None:
    from rich.table import Table  # ~0.1 s to import (-X importtime): --json - never pays it

    def show(x):
        return "—" if x is None else f"{x:.2f}"

    table = Table(title=f"fit % against the baseline (allowed drop {max_drop:g} points)")
    for col in ("score", "baseline", "new", "change", ""):
        table.add_column(col, justify="left" if col == "score" else "right")
    for c in sorted(changes, key=lambda c: c.path):
        verdict = "[red]REGRESSION[/red]" if c.regression else ("new" if c.baseline is None else "")
        table.add_row(c.path, show(c.baseline), show(c.new), show(c.change), verdict)
    out = stdout()
    print_table(table, out)
    n = sum(c.regression for c in changes)
    out.print(
        f"{n} regression(s) among {len(changes)} scores"
        if n
        else f"no regression among {len(changes)} scores"
    )
