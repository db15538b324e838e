"""What every command shares: error mapping, consoles, progress, option types."""

from __future__ import annotations

import contextlib
import enum
import functools
import json
import os
import shlex
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any

import typer

from ..config import Config, load_config
from ..errors import HstidError, InputError
from ._checks import USER_OS_ERRORS, check_file_target, check_writable_folder, os_error_message
from ._lock import writing_into

__all__ = [
    "guarded",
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
    "print_json",
    "stdout",
    "stderr",
]


class Gear(str, enum.Enum):
    low = "low"
    high = "high"


class Shaft(str, enum.Enum):
    motor = "motor"
    drive_shaft = "drive_shaft"


def stdout():
    from rich.console import Console  # 40 ms to import: paid only by a command that prints

    return Console(soft_wrap=True, highlight=False)


def stderr():
    from rich.console import Console  # 40 ms to import: paid only by a command that prints

    return Console(stderr=True, soft_wrap=True, highlight=False)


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
    options given on the command line (``--separator`` …) set in its ``[ingest]``."""
    config = load_config(path)
    given = dict(separator=separator, decimal=decimal, header_row=header_row, unit_rows=unit_rows)
    changes = {k: v for k, v in given.items() if v is not None}
    return config.replace(ingest=changes) if changes else config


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
    """A progress bar on stderr when it is a terminal (silent otherwise); yields ``advance()``."""
    from rich.progress import Progress  # 60 ms to import: paid only with a progress bar

    console = stderr()
    with Progress(console=console, disable=not console.is_terminal, transient=True) as bar:
        task = bar.add_task(description, total=total)
        yield lambda *_: bar.advance(task)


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
    results: list, json_out: bool, describe: Callable[[Any], str], verb: str
) -> None:
    """Print per-run stage results (or JSON), saying which were up to date and skipped."""
    if json_out:
        print_json([r.to_dict() for r in results])
        return
    out = stdout()
    for r in results:
        out.print(
            f"{r.run}: up to date, skipped ({r.path})"
            if r.skipped
            else f"{r.run}: {describe(r)} -> {r.path}"
        )
    stderr().print(
        f"{verb} {sum(not r.skipped for r in results)} run(s), {sum(r.skipped for r in results)} up to date"
    )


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
        if f is not None:
            check_file_target(f)


def write_json(path: Path, data: Any) -> None:
    """Write JSON atomically (temporary file, fsync, rename): a CI job never reads half a file."""
    write_text(path, json.dumps(data, indent=2, sort_keys=True, default=str))


def write_text(path: Path, text: str) -> None:
    """Write ``text`` (UTF-8) atomically: temporary file beside ``path``, fsync, rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.tmp-", dir=path.parent)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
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


def print_json(data: Any) -> None:
    """Machine-readable output on stdout."""
    typer.echo(json.dumps(data, indent=2, sort_keys=True, default=str))
