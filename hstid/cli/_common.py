"""What every command shares: error mapping, consoles, progress, option types.

Every command prints through :func:`stdout`, :func:`stderr` and :func:`detail`, which honour
the ``--quiet`` and ``--verbose`` options that :func:`with_output_options` gives it: quiet
leaves the errors alone (and JSON on stdout for ``--json -``), verbose adds the detail lines.
"""

from __future__ import annotations

import contextlib
import dataclasses
import enum
import functools
import inspect
import json
import os
import shlex
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Annotated, Any

import typer

from ..config import Config, load_config
from ..errors import HstidError, InputError
from ._checks import USER_OS_ERRORS, check_file_target, check_writable_folder, os_error_message
from ._lock import writing_into
from ._output import OutputMode, output_mode

__all__ = [
    "guarded",
    "cli_command",
    "with_output_options",
    "output_mode",
    "Gear",
    "Shaft",
    "load_user_config",
    "split_names",
    "command_line",
    "progress",
    "run_over",
    "report_results",
    "check_outputs",
    "write_json",
    "write_text",
    "write_bytes",
    "print_json",
    "print_text",
    "is_stdout",
    "print_table",
    "stdout",
    "stderr",
    "detail",
    "print_total_time",
    "steps",
]


class Gear(str, enum.Enum):
    low = "low"
    high = "high"


class Shaft(str, enum.Enum):
    motor = "motor"
    drive_shaft = "drive_shaft"


def stdout():
    """The console of a command's results: silent with ``--quiet`` or when ``--json -`` has
    stdout."""
    from rich.console import Console  # 40 ms to import: paid only by a command that prints

    return Console(
        soft_wrap=True, highlight=False, quiet=output_mode.quiet or output_mode.json_stdout
    )


def stderr():
    """The console of a command's status lines (artifacts written, warnings): silent with
    ``--quiet``."""
    from rich.console import Console  # 40 ms to import: paid only by a command that prints

    return Console(stderr=True, soft_wrap=True, highlight=False, quiet=output_mode.quiet)


#: A command that ran this long [s] ends with its total time (every command does with --verbose).
LONG_COMMAND_SECONDS = 5.0


def print_total_time() -> None:
    """``total time: 12.3 s`` on stderr: the time since the command started (a long command's
    last line; every command's with ``--verbose``)."""
    stderr().print(f"total time: {time.perf_counter() - output_mode.start:.1f} s")
    output_mode.timed = True


def detail(message: str) -> None:
    """A line on stderr with ``--verbose`` alone (timings, the path of every artifact)."""
    if output_mode.verbose and not output_mode.quiet:
        stderr().print(message, markup=False)


#: ``--quiet`` and ``--verbose``, added to every command by :func:`with_output_options`.
_Quiet = Annotated[
    bool,
    typer.Option("--quiet", "-q", help="Print only errors (and the JSON of --json -)."),
]
_Verbose = Annotated[
    bool,
    typer.Option(
        "--verbose", "-v", help="Also print details: every artifact's path, timings, steps."
    ),
]


def with_output_options(fn: Callable) -> Callable:
    """``fn`` with the options ``--quiet`` and ``--verbose`` appended to its signature (for
    typer), setting :data:`output_mode` for the call (a ``--json -``, the parameter
    ``json_file``, gives stdout to the JSON alone); with ``--verbose`` it ends with the
    command's total time, as does a command that ran :data:`LONG_COMMAND_SECONDS` or longer."""
    signature = inspect.signature(fn, eval_str=True)
    added = [
        inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=False, annotation=kind)
        for name, kind in (("quiet", _Quiet), ("verbose", _Verbose))
    ]

    @functools.wraps(fn)
    def wrapper(*args: Any, quiet: bool = False, verbose: bool = False, **kwargs: Any) -> Any:
        if quiet and verbose:
            raise InputError("give --quiet or --verbose, not both")
        before = dataclasses.replace(output_mode)
        output_mode.quiet, output_mode.verbose = quiet, verbose
        output_mode.json_stdout = is_stdout(kwargs.get("json_file"))
        output_mode.start, output_mode.timed = time.perf_counter(), False
        try:
            result = fn(*args, **kwargs)
            long = time.perf_counter() - output_mode.start >= LONG_COMMAND_SECONDS
            if (long or output_mode.verbose) and not output_mode.timed:
                print_total_time()
            return result
        finally:
            for field in dataclasses.fields(OutputMode):
                setattr(output_mode, field.name, getattr(before, field.name))

    wrapper.__signature__ = signature.replace(  # type: ignore[attr-defined]
        parameters=[*signature.parameters.values(), *added]
    )
    return wrapper


def cli_command(fn: Callable) -> Callable:
    """A command function as typer runs it: :func:`guarded`, with the ``--quiet`` and
    ``--verbose`` options (:func:`with_output_options`)."""
    return guarded(with_output_options(fn))


def guarded(fn: Callable) -> Callable:
    """Map a user's mistake (:class:`HstidError`, or an OS error of a path, disk or permission:
    :data:`~hstid.cli._checks.USER_OS_ERRORS`) to one line on stderr and exit code 2; anything
    unexpected to one line and exit code 1 (``HSTID_DEBUG=1`` shows the traceback)."""

    @functools.wraps(fn)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return fn(*args, **kwargs)
        except HstidError as exc:
            typer.echo(f"hstid: error: {_one_line(exc)}", err=True)
            raise typer.Exit(exc.exit_code) from None
        except (typer.Exit, typer.Abort):
            raise
        except KeyboardInterrupt:
            typer.echo("hstid: interrupted", err=True)
            raise typer.Exit(130) from None
        except OSError as exc:
            if exc.errno not in USER_OS_ERRORS or os.environ.get("HSTID_DEBUG"):
                _internal_error(exc)
                raise
            typer.echo(f"hstid: error: {_one_line(os_error_message(exc))}", err=True)
            raise typer.Exit(2) from None
        except Exception as exc:
            _internal_error(exc)
            raise

    return wrapper


def _internal_error(exc: Exception) -> None:
    """Report an internal fault in one line and exit with 1; with ``HSTID_DEBUG`` set, return
    so that the caller re-raises it with its traceback."""
    if os.environ.get("HSTID_DEBUG"):
        return
    typer.echo(
        f"hstid: internal error: {type(exc).__name__}: {_one_line(exc)} "
        "(set HSTID_DEBUG=1 for the traceback, and please report it)",
        err=True,
    )
    raise typer.Exit(1) from None


def _one_line(exc: BaseException) -> str:
    return " ".join(str(exc).split())


def load_user_config(
    path: Path | None,
    *,
    separator: str | None = None,
    decimal: str | None = None,
    header_row: int | None = None,
    unit_rows: int | None = None,
) -> Config:
    """The config named by ``--config``, or the bundled default, with the raw-file layout
    options given on the command line (``--separator`` …) set in its ``[ingest]`` (named with
    its hash by ``--verbose``)."""
    config = load_config(path)
    given = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    changes = {k: v for k, v in given.items() if v is not None}
    config = config.replace(ingest=changes) if changes else config
    detail(f"config: {path or 'the bundled one'} (hash {config.hash()[:12]})")
    return config


def split_names(text: str | None, what: str = "a run would count double") -> list[str] | None:
    """``"run_08,run_09"`` -> ``["run_08", "run_09"]``; None stays None. A name given twice
    is refused, the message ending in ``what``."""
    if text is None:
        return None
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise InputError(f"empty list: {text!r}")
    twice = sorted({n for n in names if names.count(n) > 1})
    if twice:
        raise InputError(f"'{twice[0]}' is named twice in {text!r}: {what}")
    return names


def command_line() -> str:
    """This process's command line, as recorded in artifacts."""
    return " ".join(shlex.quote(a) for a in ["hstid", *sys.argv[1:]])


@contextlib.contextmanager
def progress(total: int, description: str) -> Iterator[Callable[..., None]]:
    """A progress bar on stderr when it is a terminal (silent otherwise, and with ``--quiet``);
    yields ``advance()``."""
    from rich.progress import Progress  # 60 ms to import: paid only with a progress bar

    console = stderr()
    with Progress(console=console, disable=_no_bar(console), transient=True) as bar:
        task = bar.add_task(description, total=total)
        yield lambda *_: bar.advance(task)


@contextlib.contextmanager
def steps(description: str) -> Iterator[Callable[[str], None]]:
    """A progress display on stderr for work of an unknown number of steps (silent where
    :func:`progress` is); yields ``step(message)``, which counts a step and shows its message
    beside ``description`` (and prints it as a :func:`detail` line)."""
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn  # as progress()

    console = stderr()
    columns = (
        TextColumn("{task.description}"),
        BarColumn(),
        TextColumn("step {task.completed}"),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, disable=_no_bar(console), transient=True) as bar:
        task = bar.add_task(description, total=None)

        def step(message: str) -> None:
            bar.update(task, advance=1, description=f"{description}: {message}")
            detail(f"{description}: {message}")

        yield step


def _no_bar(console) -> bool:
    """No progress bar: stderr not a terminal, or ``--quiet``."""
    return output_mode.quiet or not console.is_terminal


def run_over(
    paths: list[Path],
    stage: Callable[..., Any],
    name: str,
    config: Config | None,
    *,
    workdir: Path,
    force: bool,
    no_wait: bool,
) -> list:
    """Run a one-stage command's ``stage`` on each run's input artifact in ``paths``, writing
    ``<its run folder>/<name>.h5``: every run folder checked writable first, then under the
    workdir's lock with a progress bar; the results in order."""
    for p in paths:
        check_writable_folder(p.parent)
    results = []
    with writing_into(workdir, no_wait), progress(len(paths), name) as advance:
        for p in paths:
            results.append(
                stage(p, p.parent / f"{name}.h5", config, force=force, command=command_line())
            )
            advance()
    return results


def report_results(
    results: list, json_file: Path | None, describe: Callable[[Any], str], verb: str
) -> None:
    """Print per-run stage results, saying which were up to date and skipped, and write them
    as JSON to ``json_file`` (``-``: stdout, which then holds the JSON alone)."""
    out = stdout()
    for r in results:
        out.print(
            f"{r.run}: up to date, skipped ({r.path})"
            if r.skipped
            else f"{r.run}: {describe(r)} -> {r.path}",
            markup=False,
        )
    if json_file is not None:
        write_json(json_file, [r.to_dict() for r in results])
    stderr().print(
        f"{verb} {sum(not r.skipped for r in results)} run(s), {sum(r.skipped for r in results)} up to date"
    )


def print_table(table, console=None) -> None:
    """Print a rich table whole: no cell cut (``candi…``) nor split over lines (``97.0 (0.3`` /
    ``bar)``). A table wider than the console, its cells kept on one line each, is printed as
    stacked rows instead: each row's first cell, then ``header: cell`` per other column."""
    from rich.text import Text  # as stdout(): paid only by a command that prints

    console = console or stdout()
    for column in table.columns:
        column.no_wrap, column.overflow = True, "ignore"
    unbounded = console.options.update(width=1_000_000)  # the table's natural width, unclamped
    if console.measure(table, options=unbounded).maximum <= console.width:
        console.print(table, soft_wrap=False)  # the title wrapped to the table's width
        return
    if table.title:
        console.print(table.title, style="italic")
    headers = [Text.from_markup(str(c.header)).plain for c in table.columns]
    for row in zip(*(list(c.cells) for c in table.columns)):
        console.print(row[0])
        for header, cell in zip(headers[1:], row[1:]):
            if str(cell):
                console.print(Text.assemble(f"  {header}: ", _text(cell)))
    if table.caption:
        console.print(table.caption, style="dim")


def _text(cell):
    """A table cell as rich text: a string parsed as markup, as the table would."""
    from rich.text import Text  # as print_table()

    return Text.from_markup(cell) if isinstance(cell, str) else cell


def check_outputs(
    *, folders: Iterable[Path | None] = (), files: Iterable[Path | None] = ()
) -> None:
    """Refuse, before any work, output paths that cannot be written: a folder option naming an
    existing file, a file option naming an existing folder, a name too long, a read-only file
    system or a folder without write permission on the way."""
    for d in folders:
        if d is not None:
            check_writable_folder(d)
    for f in files:
        if f is not None and not is_stdout(f):
            check_file_target(f)


def is_stdout(path: Path | str | None) -> bool:
    """True for the ``-`` of ``--json -``: the JSON goes to stdout."""
    return path is not None and str(path) == "-"


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temporary file, fsync, rename): a CI job never reads half a file.
    ``-`` (:func:`is_stdout`) prints it on stdout instead."""
    if is_stdout(path):
        print_json(data)
        return
    write_text(path, json.dumps(data, indent=2, sort_keys=True, default=str))
    detail(f"JSON: {path}")


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically (:func:`write_bytes`)."""
    write_bytes(path, text.encode("utf-8"))


def write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` atomically: temporary file beside ``path``, fsync, rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def print_text(text: str) -> None:
    """``text`` on stdout as it is (no markup, no wrapping), unless :func:`stdout` is silent."""
    if not (output_mode.quiet or output_mode.json_stdout):
        typer.echo(text, nl=False)


def print_json(data: Any) -> None:
    """Machine-readable output on stdout (also with ``--quiet``)."""
    typer.echo(json.dumps(data, indent=2, sort_keys=True, default=str))
