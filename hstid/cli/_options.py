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
    "Config",
    "RawFiles",
    "ObservedFiles",
    "GreyboxForce",
    "GreyboxMethod",
    "ObserverMethod",
    "Nominal",
    "ArtifactForce",
    "JsonOut",
]

#: ``--workdir``: the folder of the artifacts (``W/<run>/...``, ``W/<train>/...``).
Workdir = Annotated[Path, typer.Option("--workdir", "-w", help="Folder of the artifacts.")]

#: ``--config``: the machine config TOML, or the bundled one.
Config = Annotated[
    Optional[Path],
    typer.Option("--config", "-c", help="Machine config; default: the bundled Valmet 840.2."),
]

#: The raw run files of the complete-model commands (greybox, validate).
RawFiles = Annotated[
    list[Path], typer.Argument(help="Raw run files, anywhere.", show_default=False)
]

#: The raw run files of the observer commands (observe, predict).
ObservedFiles = Annotated[
    list[Path],
    typer.Argument(
        help="Raw run files; a truth.h5 beside them (hstid simulate) supplies the true TL.",
        show_default=False,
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

#: ``--json`` of the one-stage commands: their results on stdout.
JsonOut = Annotated[bool, typer.Option("--json", help="Print the results as JSON on stdout.")]
