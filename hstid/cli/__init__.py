"""The ``hstid`` command: a thin typer layer over :mod:`hstid.stages`.

One module per command; each command is wrapped by :func:`~hstid.cli._common.guarded`,
which turns a user's mistake into one line on stderr and exit code 2, and an internal
fault into exit code 1. A mistake in the command line itself (unknown option or command,
missing argument, bad value) is one line and exit code 2 as well (:func:`usage_error_line`).
"""

from __future__ import annotations

import contextlib
import importlib
from collections.abc import Callable, Iterator
from typing import Annotated, Any, Optional

import typer
from typer.core import TyperGroup

from .._version import __version__
from ._help import HelpCommand, ReadableHelp

__all__ = ["app", "main", "COMMANDS", "usage_error_line"]

#: Every command: name -> (module of hstid.cli, function, the one-line summary ``--help``
#: lists). A command's module (and so numpy, scipy, torch ...) is imported only when that
#: command runs or shows its own help; tests/cli/test_cli.py checks each summary is the first
#: line of its function's docstring.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "ingest": (
        "ingest",
        "ingest",
        "Check raw logger files and store each run in SI units, with missed reflexes repaired.",
    ),
    "filter": (
        "filter",
        "filter_command",
        "Zero-phase Butterworth per channel, decimate and trim (thesis Appendix C.1, C.3).",
    ),
    "torque": (
        "torque",
        "torque",
        "Back-calculate the probable torques Td and TL (thesis eqs 6.3, 6.5).",
    ),
    "fit": (
        "fit",
        "fit",
        "Estimate black-box models of the probable torques Td and TL and score them on every run.",
    ),
    "io-fit": (
        "iofit",
        "io_fit_command",
        "Fit the estimators on generic input-output data and score free-run simulation on a test part.",
    ),
    "inspect": (
        "inspect",
        "inspect",
        "Show an artifact's schema, provenance, lineage (parents' hashes checked) and datasets.",
    ),
    "apply": (
        "apply",
        "apply",
        "Score a saved fit or grey-box model on new runs without retraining.",
    ),
    "export": (
        "export",
        "export",
        "Write a saved fit or grey-box model in plain SI terms (JSON, MATLAB .mat, CSV).",
    ),
    "greybox": (
        "greybox",
        "greybox",
        "Estimate the complete model's free parameters (simulation error, or maximum likelihood through the observer).",
    ),
    "validate": (
        "validate",
        "validate",
        "Estimate the complete model on the training run(s), free-run simulate and k-step predict every run.",
    ),
    "compare": (
        "compare",
        "compare",
        "Print every score of BASELINE beside NEW; exit with 3 if any dropped by more than --max-drop.",
    ),
    "discover": (
        "discover",
        "discover",
        "Find the missing physical effect(s), add them, re-estimate, and show how much of the gap closed.",
    ),
    "observe": (
        "observe",
        "observe",
        "Estimate the ground torque TL, the engine torque and the pressure online (a Kalman filter on the HST model).",
    ),
    "predict": (
        "predict",
        "predict",
        "Predict the pressure over each horizon from the observer's state, beside persistence and an ARX predictor.",
    ),
    "track": (
        "track",
        "track",
        "Track each machine's pump efficiency, leakage and swashplate lag run by run and alarm on a drift.",
    ),
    "simulate": (
        "simulate",
        "simulate",
        "Simulate the virtual forwarder's test campaign and write it in an ingest format plus truth.h5.",
    ),
    "catalog": (
        "catalog",
        "catalog",
        "Gather every run's metadata and every model's scores in a workdir into one Parquet table.",
    ),
    "report": (
        "report",
        "report",
        "Summarise a workdir in one Markdown and HTML report: runs, scores, models, effects, provenance.",
    ),
    "config": (
        "config_cmd",
        "config",
        "Write a config that takes the rest from a base, or show a config merged over its bases.",
    ),
}


class _LazyGroup(ReadableHelp, TyperGroup):
    """The command group, loading a command's module on first use. Listing the commands
    (``hstid --help``, typo suggestions) uses :data:`COMMANDS` alone."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__(**kwargs)
        self._listing = False
        for name, (_, _, summary) in COMMANDS.items():
            self.commands.setdefault(name, HelpCommand(name, help=summary))
        self._loaded: set[str] = set()

    def get_command(self, ctx: typer.Context, cmd_name: str) -> Any:
        if cmd_name in COMMANDS and cmd_name not in self._loaded and not self._listing:
            self.commands[cmd_name] = _load(cmd_name)
            self._loaded.add(cmd_name)
        return super().get_command(ctx, cmd_name)

    def format_help(self, ctx: typer.Context, formatter: Any) -> None:
        self._listing = True
        try:
            super().format_help(ctx, formatter)
        finally:
            self._listing = False

    def make_context(
        self, info_name: str | None, args: list[str], parent: Any = None, **extra: Any
    ) -> Any:
        """Parse the options before the command name; a mistake in them is one line."""
        with _usage_errors_in_one_line(lambda: info_name or "hstid"):
            return super().make_context(info_name, args, parent, **extra)

    def invoke(self, ctx: typer.Context) -> Any:
        """Resolve, parse and run the command; a mistake in its command line is one line."""
        # Not filter(): the submodule hstid.cli.filter shadows the builtin in this package.
        with _usage_errors_in_one_line(
            lambda: " ".join(p for p in (ctx.command_path, ctx.invoked_subcommand) if p)
        ):
            return super().invoke(ctx)


@contextlib.contextmanager
def _usage_errors_in_one_line(command_path: Callable[[], str]) -> Iterator[None]:
    """Print a command-line mistake as :func:`usage_error_line` on stderr and exit with its
    code (2), instead of the usage text and a framed message. Bare ``hstid`` still shows the
    help. ``command_path``: the command being parsed, for an error that does not carry it."""
    try:
        yield
    except typer.TyperException as exc:
        if type(exc).__name__ == "NoArgsIsHelpError":
            raise
        ctx = getattr(exc, "ctx", None)
        typer.echo(
            usage_error_line(
                exc.format_message(), ctx.command_path if ctx is not None else command_path()
            ),
            err=True,
        )
        raise typer.Exit(exc.exit_code) from None


def usage_error_line(message: str, command_path: str = "hstid") -> str:
    """``hstid: error: <message> (see 'hstid <command> --help')``: a command-line mistake in
    one line, pointing at the help of the command it was made in."""
    return f"hstid: error: {' '.join(message.split()).rstrip('.')} (see '{command_path} --help')"


def _load(name: str) -> Any:
    """The click command of ``name``, built by typer from its function in its module."""
    # Here, not at the top: it loads the config (~30 ms), which --help need not.
    from ._common import cli_command

    module, function, _ = COMMANDS[name]
    mod = importlib.import_module(f"{__name__}.{module}")
    if isinstance(getattr(mod, "app", None), typer.Typer):  # a command with subcommands
        return typer.main.get_command(mod.app)
    fn = getattr(mod, function)
    one = typer.Typer(add_completion=False)
    one.command(name, cls=HelpCommand)(cli_command(fn))
    return typer.main.get_command(one)


app = typer.Typer(
    name="hstid",
    cls=_LazyGroup,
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
    version: Annotated[
        Optional[bool],
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = None,
) -> None:
    """hstid: ingest → filter → torque → fit → grey-box → validate → discover."""


def main() -> None:
    """Console entry point."""
    app(prog_name="hstid")
