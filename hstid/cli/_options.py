"""The options several commands declare alike, one ``Annotated`` alias each.

A command takes an alias as its parameter's type and gives the default itself
(``workdir: Workdir = Path("work")``), so that its signature reads as its option table.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

__all__ = [
    "Workdir",
    "WORKDIR",
    "Config",
    "ArtifactConfig",
    "ModelFile",
    "Train",
    "RawFiles",
    "ObservedFiles",
    "GreyboxForce",
    "GreyboxMethod",
    "ObserverMethod",
    "Nominal",
    "ArtifactForce",
    "JsonOut",
    "Separator",
    "Decimal",
    "HeaderRow",
    "UnitRows",
    "SchedulerOption",
]

#: ``--workdir``: the folder of the artifacts (``W/<run>/...``, ``W/<train>/...``); every
#: command that takes one defaults to :data:`WORKDIR`.
Workdir = Annotated[
    Path,
    typer.Option("--workdir", "-w", metavar="DIR", help="Folder of the artifacts (W/<run>/...)."),
]

#: The default of every ``--workdir``.
WORKDIR = Path("work")

#: ``--config``: the machine config TOML, or the bundled one.
Config = Annotated[
    Optional[Path],
    typer.Option(
        "--config", "-c", metavar="FILE", help="Machine config; default: the bundled Valmet 840.2."
    ),
]

#: The saved model of the commands that use one (apply, export).
ModelFile = Annotated[
    Path,
    typer.Argument(
        help="The saved model: fit.h5 or fit-<families>.h5 (hstid fit), greybox.h5 (hstid greybox).",
        show_default=False,
        metavar="MODEL.h5",
    ),
]

#: ``--config`` of the commands that read artifacts (filter, torque): their own config by default.
ArtifactConfig = Annotated[
    Optional[Path],
    typer.Option(
        "--config",
        "-c",
        metavar="FILE",
        help="Machine config; default: the one each run's input artifact was made with.",
    ),
]

#: ``--train`` of the grey-box commands (greybox, validate, discover, observe, predict).
Train = Annotated[
    Optional[str],
    typer.Option(
        "--train",
        metavar="NAME[,NAME...]",
        help="Training run(s), comma-separated; default: [greybox] train (run_09).",
    ),
]

#: The raw run files of the complete-model commands (greybox, validate).
RawFiles = Annotated[
    list[Path],
    typer.Argument(help="Raw run files, anywhere.", show_default=False, metavar="FILE"),
]

#: The raw run files of the observer commands (observe, predict).
ObservedFiles = Annotated[
    list[Path],
    typer.Argument(
        help="Raw run files; a truth.h5 beside them (hstid simulate) supplies the true TL.",
        show_default=False,
        metavar="FILE",
    ),
]

#: ``--force`` of the commands that prepare the runs and estimate the complete model.
GreyboxForce = Annotated[
    bool,
    typer.Option(
        "--force",
        help="Recompute even where the artifacts (ingest, filter, torque, greybox) are up to date.",
    ),
]

#: ``--method`` of greybox and validate: how the physical parameters are estimated.
GreyboxMethod = Annotated[
    str,
    typer.Option(
        "--method",
        metavar="simulation|ml",
        help="How the physical parameters are estimated: simulation (free-run simulation error on p, "
        "ωp, ωm) or ml (maximum likelihood through the observer's Kalman filter, TL and Td as "
        "states with free means per run); greybox.h5 records it and is reused only for the "
        "same method.",
    ),
]

#: ``--method`` of observe and predict: the grey-box estimate the observer's parameters come from.
ObserverMethod = Annotated[
    str,
    typer.Option(
        "--method",
        metavar="simulation|ml",
        help="Grey-box estimate the observer's parameters come from: simulation or ml "
        "(as hstid greybox --method).",
    ),
]

#: ``--nominal`` of observe and predict.
Nominal = Annotated[
    bool,
    typer.Option(
        "--nominal",
        help="Use the config's nominal parameters instead of the grey-box estimate.",
    ),
]

#: ``--force`` of the one-stage commands (ingest, filter, torque).
ArtifactForce = Annotated[
    bool, typer.Option("--force", help="Recompute even where the artifact is up to date.")
]

#: ``--json`` of the commands whose JSON is their results as printed (ingest, filter, torque,
#: inspect, compare); the others declare their own, as ``--json FILE`` with ``-`` for stdout.
JsonOut = Annotated[
    Optional[Path],
    typer.Option("--json", metavar="FILE", help="Write the results as JSON to FILE ('-': stdout)."),
]


#: The separators ``--separator`` takes, as typed -> as ``[ingest] separator`` holds them.
_SEPARATORS = {",": ",", ";": ";", "\t": "\t", "tab": "\t", "\\t": "\t", "auto": "auto"}


def _separator(value: Optional[str]) -> Optional[str]:
    if value is None or value in _SEPARATORS:
        return None if value is None else _SEPARATORS[value]
    raise typer.BadParameter(f"{value!r} is not one of ',', ';', 'tab', 'auto'")


def _decimal(value: Optional[str]) -> Optional[str]:
    if value is None or value in (".", ",", "auto"):
        return value
    raise typer.BadParameter(f"{value!r} is not one of '.', ',', 'auto'")


#: The options of the commands that read raw files: how their CSVs and workbooks are laid
#: out (each overrides its key of the config's ingest table; hstid.io.layout).
_LAYOUT_PANEL = "Raw file layout"

#: ``--separator``: ``[ingest] separator``.
Separator = Annotated[
    Optional[str],
    typer.Option(
        "--separator",
        metavar="SEP",
        help="Cell separator of the CSV files: ',', ';', 'tab' or 'auto'; default: the config's "
        "ingest.separator, else found in the file.",
        callback=_separator,
        rich_help_panel=_LAYOUT_PANEL,
        show_default=False,
    ),
]

#: ``--decimal``: ``[ingest] decimal``.
Decimal = Annotated[
    Optional[str],
    typer.Option(
        "--decimal",
        metavar="MARK",
        help="Decimal mark of the CSV files' numbers: '.', ',' or 'auto'; default: the config's "
        "ingest.decimal, else found in the file.",
        callback=_decimal,
        rich_help_panel=_LAYOUT_PANEL,
        show_default=False,
    ),
]

#: ``--header-row``: ``[ingest] header_row``.
HeaderRow = Annotated[
    Optional[int],
    typer.Option(
        "--header-row",
        metavar="LINE",
        min=0,
        help="0-based line (CSV) or row (.xlsx) of the header; the lines above it are skipped; "
        "default: the config's ingest.header_row, else the first line holding the column names.",
        rich_help_panel=_LAYOUT_PANEL,
        show_default=False,
    ),
]

#: ``--unit-rows``: ``[ingest] unit_rows``.
UnitRows = Annotated[
    Optional[int],
    typer.Option(
        "--unit-rows",
        metavar="N",
        min=0,
        help="Lines right under the header that hold units, skipped; default: the config's "
        "ingest.unit_rows, else one if the line under the header is units.",
        rich_help_panel=_LAYOUT_PANEL,
        show_default=False,
    ),
]

#: ``--scheduler`` of the commands whose per-run stages are tasks (track, fit, validate,
#: discover, observe, predict); parsed by :func:`hstid.stages.scheduler.parse_scheduler`.
SchedulerOption = Annotated[
    str,
    typer.Option(
        "--scheduler",
        metavar="serial|processes[:N]|tcp://HOST:PORT",
        help="Where the per-run stages run: serial (this process), processes[:N] (a local Dask "
        "cluster of N worker processes; default N: the cores) or a Dask scheduler's address "
        "(its workers must see the workdir and the files at the same paths).",
    ),
]
