"""The ``--no-wait`` option and the lock every writing command holds on its workdir."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from ._output import output_mode

__all__ = ["NoWait", "writing_into"]

#: The ``--no-wait`` option of every command that writes into a workdir.
NoWait = Annotated[
    bool,
    typer.Option(
        "--no-wait",
        help="If another hstid process is writing into the workdir, exit with 2 instead of waiting for it.",
    ),
]


@contextlib.contextmanager
def writing_into(folder: Path, no_wait: bool) -> Iterator[None]:
    """Hold ``folder``'s workdir lock (waiting, with one line on stderr, unless ``no_wait``)
    and remove the temporaries that killed writers left in it and in its run folders."""
    # Imported here: hstid.io.artifacts loads h5py and numpy (0.3 s), which --help never needs.
    from ..io.artifacts import remove_stale_temporaries
    from ..io.lock import workdir_lock

    with workdir_lock(folder, wait=not no_wait, on_wait=_say_waiting):
        remove_stale_temporaries(folder)
        for sub in _subfolders(folder):
            remove_stale_temporaries(sub)
        yield


def _say_waiting(message: str) -> None:
    """The one line saying whom the command waits for (on stderr; not with ``--quiet``)."""
    if not output_mode.quiet:
        typer.echo(f"hstid: {message}", err=True)


def _subfolders(folder: Path) -> list[Path]:
    try:
        return [p for p in folder.iterdir() if p.is_dir() and not p.is_symlink()]
    except OSError:
        return []
