"""``hstid ingest FILE... [--workdir W]``: raw logger files -> ``W/<run>/ingest.h5``."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from ..stages.ingest import ingest_files
from ._checks import check_run_folders, run_sources
from ._common import (
    Gear,
    Shaft,
    check_outputs,
    command_line,
    load_user_config,
    progress,
    report_results,
)
from ._lock import NoWait, writing_into
from ._options import (
    WORKDIR,
    ArtifactForce,
    Config,
    Decimal,
    HeaderRow,
    JsonOut,
    Separator,
    UnitRows,
    Workdir,
)

__all__ = ["ingest"]


def ingest(
    files: Annotated[
        list[Path],
        typer.Argument(
            help="Run files, anywhere: .csv, .csv.gz, .xlsx (one run each) or .mat (one run per N×7 or 7×N "
            "matrix or per struct of channels, or one run of a vector per channel).",
            show_default=False,
            metavar="FILE",
        ),
    ],
    workdir: Workdir = WORKDIR,
    config: Config = None,
    gear: Annotated[
        Optional[Gear],
        typer.Option(
            help="Gear of every run given; default: the config's [campaign] lists, then [gearbox] gear."
        ),
    ] = None,
    n_m_shaft: Annotated[
        Optional[Shaft],
        typer.Option(
            "--n-m-shaft",
            help="Shaft the n_m column was measured on; default: [sensors] n_m_shaft.",
        ),
    ] = None,
    force: ArtifactForce = False,
    json_file: JsonOut = None,
    no_wait: NoWait = False,
    separator: Separator = None,
    decimal: Decimal = None,
    header_row: HeaderRow = None,
    unit_rows: UnitRows = None,
) -> None:
    """Check raw logger files and store each run in SI units, with missed reflexes repaired."""
    check_outputs(folders=[workdir], files=[json_file])
    check_run_folders(workdir, run_sources(files))
    cfg = load_user_config(
        config, separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows
    )
    with writing_into(workdir, no_wait), progress(len(files), "ingest") as advance:
        results = ingest_files(
            files,
            workdir,
            cfg,
            gear=gear.value if gear else None,
            n_m_shaft=n_m_shaft.value if n_m_shaft else None,
            force=force,
            command=command_line(),
            on_file=advance,
        )

    def describe(r) -> str:
        fixes = ", ".join(f"{c} {n}" for c, n in r.summary["reflexes_repaired"].items())
        return f"{r.summary['samples']} samples at {r.summary['fs_hz']:g} Hz, missed reflexes repaired: {fixes}"

    report_results(results, json_file, describe, "ingested")
