"""``hstid catalog [W] [--out FILE.parquet] [--json FILE]``.

Every run of a workdir with its metadata, the scores of every model on it, the estimates with
σ and the accepted effects, gathered from the artifacts into one Parquet table
(:mod:`hstid.stages.catalog`; the columns in docs/catalog.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from ..errors import InputError
from ..stages.catalog import CATALOG_NAME, Catalog, build_catalog, write_catalog
from ._common import check_outputs, detail, is_stdout, print_table, stderr, write_json
from ._options import WORKDIR, JsonOut

__all__ = ["catalog"]

_Workdir = Annotated[
    Path,
    typer.Argument(
        help="The workdir to catalog (the --workdir of the other commands, or of hstid track); "
        "default: work.",
        show_default=False,
        metavar="W",
    ),
]

_Out = Annotated[
    Optional[Path],
    typer.Option(
        "--out",
        "-o",
        metavar="FILE.parquet",
        help=f"Where to write the table; default: W/{CATALOG_NAME}.",
        show_default=False,
    ),
]


def catalog(workdir: _Workdir = WORKDIR, out: _Out = None, json_file: JsonOut = None) -> None:
    """Gather every run's metadata and every model's scores in a workdir into one Parquet table.

    One row per run and model that scores it (a fit's family, a complete model validated or
    applied, a discovery's final model), the run's machine and date (a fleet workdir of hstid
    track: W/<machine>/<date>_<run>/), source file and SHA-256, gear, sample rate and duration
    repeated on each; the fit % and RMSE, the complete model's estimates with σ, the effects,
    the track estimates with σ, and each artifact's schema, hstid version and config hash. A
    .h5 that is no readable hstid artifact is named on stderr and left out. --json writes
    {rows, columns, machines, runs, models, skipped, path}.
    """
    target = out or workdir / CATALOG_NAME
    if is_stdout(target):
        raise InputError("--out -: a Parquet file is binary; give a file name")
    check_outputs(files=[target, json_file])
    found = build_catalog(workdir)
    for s in found.skipped:
        stderr().print(f"catalog: skipped {s.path}: {s.reason}", markup=False)
    write_catalog(found, target)
    if json_file is not None:
        write_json(json_file, found.summary(target))
    _print_summary(found)
    detail(f"catalog: {len(found.skipped)} file(s) skipped")
    stderr().print(
        f"catalog: {target} ({found.table.num_rows} rows, {found.table.num_columns} columns)",
        markup=False,
    )


def _print_summary(found: Catalog) -> None:
    """Per machine: runs, rows, the dates covered and the models scoring them."""
    table = Table(title=f"catalog of {found.workdir}")
    for col in ("machine", "runs", "rows", "dates", "models"):
        table.add_column(col, justify="left" if col in ("machine", "models") else "right")
    for m in found.by_machine():
        dates = "—" if m["first"] is None else f"{m['first']} … {m['last']}"
        table.add_row(
            m["machine"] or "—",
            str(m["runs"]),
            str(m["rows"]),
            dates,
            ", ".join(m["models"]) or "—",
        )
    print_table(table)
