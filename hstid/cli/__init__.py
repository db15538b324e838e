"""The ``hstid`` command: a thin typer layer over :mod:`hstid.stages`.

One module per command; each command is wrapped by :func:`~hstid.cli._common.guarded`,
which turns a user's mistake into one line on stderr and exit code 2, and an internal
fault into exit code 1.
"""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from .._version import __version__
from . import compare as compare_cmd
from . import discover as discover_cmd
from . import filter as filter_cmd
from . import fit as fit_cmd
from . import ingest as ingest_cmd
from . import inspect as inspect_cmd
from . import iofit as iofit_cmd
from . import simulate as simulate_cmd
from . import torque as torque_cmd
from . import validate as validate_cmd
from ._common import guarded

__all__ = ["app", "main"]

app = typer.Typer(
    name="hstid",
    help="System identification for hydrostatic transmissions: raw logger files to a validated physical model.",
    no_args_is_help=True,
    add_completion=True,
    pretty_exceptions_enable=False,
)


def _version(value: bool) -> None:
    if value:
        typer.echo(f"hstid {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[Optional[bool], typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")] = None,
) -> None:
    """hstid: ingest → filter → torque → fit → grey-box → validate → discover."""


app.command("ingest")(guarded(ingest_cmd.ingest))
app.command("filter")(guarded(filter_cmd.filter_command))
app.command("torque")(guarded(torque_cmd.torque))
app.command("fit")(guarded(fit_cmd.fit))
app.command("io-fit")(guarded(iofit_cmd.io_fit_command))
app.command("inspect")(guarded(inspect_cmd.inspect))
app.command("greybox")(guarded(validate_cmd.greybox))
app.command("validate")(guarded(validate_cmd.validate))
app.command("compare")(guarded(compare_cmd.compare))
app.command("discover")(guarded(discover_cmd.discover))
app.command("simulate")(guarded(simulate_cmd.simulate))


def main() -> None:
    """Console entry point."""
    app(prog_name="hstid")
