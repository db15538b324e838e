"""What a command checks before any work: output paths, the workdir, run names, training data.

Every check raises :class:`~hstid.errors.InputError` with one line naming the path, option
or run; none of them writes anything.
"""

from __future__ import annotations

import errno
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = [
    "check_writable_folder",
    "check_file_target",
    "check_name_lengths",
    "run_folder",
    "check_run_folders",
    "run_sources",
    "check_runs_named",
    "check_held_out",
    "check_training_columns_vary",
    "check_training_signals_vary",
    "os_error_message",
    "USER_OS_ERRORS",
]

#: OS errors that a path, disk or permission the user chose causes, with the cause as said.
USER_OS_ERRORS = {
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.EROFS: "read-only file system",
    errno.ENOSPC: "no space left on the device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EFBIG: "file too large",
    errno.ENAMETOOLONG: "file name too long",
    errno.ENOTDIR: "a part of the path is a file, not a folder",
    errno.EISDIR: "is a folder",
    errno.ELOOP: "too many levels of symbolic links",
}

#: The longest name a shown path keeps whole; longer ones are shortened in messages.
_SHOWN_NAME = 48


def os_error_message(exc: OSError) -> str:
    """``<path>: <cause>`` for an OS error of :data:`USER_OS_ERRORS` (the cause alone when the
    error names no path)."""
    cause = USER_OS_ERRORS.get(exc.errno or 0) or (exc.strerror or str(exc)).lower()
    if exc.filename is None:
        return cause
    return f"{shown(Path(os.fsdecode(exc.filename)))}: {cause}"


def shown(path: Path) -> str:
    """``path`` for a one-line message: a name longer than 48 characters is shortened to its
    first and last 20 with the length between."""
    parts = [
        p if len(p) <= _SHOWN_NAME else f"{p[:20]}…({len(p)} characters)…{p[-20:]}"
        for p in path.parts
    ]
    return str(Path(*parts)) if parts else str(path)


def _existing_ancestor(path: Path) -> Path:
    """``path`` itself if it exists, else its nearest existing parent."""
    path = path.absolute()
    return next(p for p in (path, *path.parents) if _exists(p))


def _exists(path: Path) -> bool:
    try:
        return path.exists()
    except OSError:  # a name too long, say: it does not exist
        return False


def _limit(path: Path, name: str, default: int) -> int:
    try:
        return os.pathconf(path, name)
    except (OSError, ValueError):
        return default


def check_name_lengths(path: Path) -> None:
    """Refuse a path with a name longer than its file system allows (255 bytes on most)."""
    anchor = _existing_ancestor(path)
    anchor = anchor if anchor.is_dir() else anchor.parent
    name_max = _limit(anchor, "PC_NAME_MAX", 255)
    for part in path.parts:
        size = len(os.fsencode(part))
        if size > name_max:
            raise InputError(
                f"{shown(path)}: file name too long (a name of {size} bytes; at most {name_max})"
            )
    size = len(os.fsencode(str(path.absolute())))
    path_max = _limit(anchor, "PC_PATH_MAX", 4096)
    if size >= path_max:
        raise InputError(f"{shown(path)}: path too long ({size} bytes; at most {path_max - 1})")


def check_writable_folder(folder: Path) -> None:
    """Refuse, before any work, a folder that cannot be written or created: a name too long,
    a file in its place or on its way, a read-only file system, no permission."""
    check_name_lengths(folder)
    base = _existing_ancestor(folder)
    if not base.is_dir():
        raise InputError(
            f"{shown(folder)}: exists and is not a folder"
            if base == folder.absolute()
            else f"{shown(folder)}: {base} is a file, not a folder"
        )
    where = "" if base == folder.absolute() else f" (cannot create it in {base})"
    if _read_only(base):
        raise InputError(f"{shown(folder)}: read-only file system{where}")
    if not os.access(base, os.W_OK | os.X_OK):
        raise InputError(f"{shown(folder)}: permission denied{where or ' (cannot write in it)'}")


def _read_only(folder: Path) -> bool:
    try:
        return bool(os.statvfs(folder).f_flag & os.ST_RDONLY)
    except OSError:
        return False


def check_file_target(file: Path) -> None:
    """Refuse, before any work, a file option that cannot be written: a folder, a name too
    long, a folder it goes in that cannot be written or created."""
    check_name_lengths(file)
    if file.is_dir():
        raise InputError(f"{shown(file)}: is a folder; give a file name")
    base = _existing_ancestor(file.parent)
    if not base.is_dir():
        raise InputError(f"{shown(file)}: {base} is a file, not a folder")
    check_writable_folder(file.parent)


def run_folder(workdir: Path, run: str) -> Path:
    """``workdir/<run>``, the folder of a run, refusing a run argument that is not a folder
    directly in the workdir: ``..``, an absolute path elsewhere, a nested folder, or a
    symbolic link that leaves the workdir."""
    root = workdir.resolve()
    target = (workdir / run).resolve()
    if target.parent == root and target.name not in ("", ".", ".."):
        return workdir / target.name
    if root in target.parents:
        raise InputError(
            f"run '{run}': {target} is not a folder directly in the workdir {workdir}; "
            "give the run's name (e.g. run_09)"
        )
    if (workdir / run).is_symlink():
        raise InputError(
            f"run '{run}': {workdir / run} is a symbolic link leading out of the workdir (to {target})"
        )
    raise InputError(
        f"run '{run}': leads outside the workdir {workdir} (to {target}); "
        "give the name of a run folder in it (e.g. run_09)"
    )


def check_run_folders(workdir: Path, runs: Iterable[str] | None) -> list[Path]:
    """The folders ``workdir/<run>`` of ``runs`` (None: none known), each a folder directly in
    the workdir (:func:`run_folder`) that can be written or created."""
    folders = [run_folder(workdir, r) for r in runs or ()]
    for f in folders:
        check_writable_folder(f)
    return folders


def run_sources(files: Sequence[Path]) -> dict[str, Path] | None:
    """Run name -> file, as ingest names the runs of ``files`` (a CSV or XLSX file's stem,
    a ``.mat`` file's N×7 numeric variables), read from names and ``.mat`` headers alone;
    None when a file cannot be listed (ingest then says why). A file that is missing, not a
    regular file or too large is refused here, before anything is written."""
    # Imported here: every command loads this module, and hstid.io.readers 0.25 s with numpy.
    from ..io.readers import check_input_file, mat_run_names, run_name_for

    out: dict[str, Path] = {}
    for f in map(Path, files):
        check_input_file(f)
        lower = f.name.lower()
        if lower.endswith(".mat"):
            names = mat_run_names(f)
            if names is None:
                return None
        elif lower.endswith((".csv", ".csv.gz", ".xlsx")):
            names = [run_name_for(f)]
        else:
            return None
        for name in names:
            out.setdefault(name, f)
    return out


def check_runs_named(
    names: Iterable[str],
    runs: Sequence[str] | None,
    what: str,
    *,
    listed: Sequence[str] | None = None,
) -> None:
    """Refuse a name not among ``runs`` (the runs the files give; None: not known, nothing
    checked); the message starts with ``what 'name'`` and lists ``listed`` (default: the runs)."""
    if runs is None:
        return
    missing = [n for n in names if n not in runs]
    if missing:
        raise InputError(
            f"{what} '{missing[0]}' is not among the runs given "
            f"({', '.join(runs if listed is None else listed) or 'none'})"
        )


def check_held_out(train: Sequence[str], runs: Sequence[str] | None) -> None:
    """Refuse a discovery without a held-out run."""
    if runs is not None and not [r for r in runs if r not in train]:
        raise InputError(
            "discovery needs at least one held-out run: give more files than --train names"
        )


def _is_constant(x: Any) -> bool:
    """True if the finite values of ``x`` (two or more; fewer are for the ingest checks to
    refuse) vary by no more than 1e-9 of their magnitude (a filtered constant keeps rounding
    noise)."""
    import numpy as np  # 0.16 s to import: every command loads this module, few need numpy

    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return False
    return float(np.ptp(x)) <= 1e-9 * float(np.max(np.abs(x)))


#: Raw columns a torque-stage signal moves with: the signal is constant where they are
#: (``dp`` where ``p - p_return`` is).
_RAW_COLUMNS = {
    "D_p": ("i_p",),
    "D_m": ("i_m",),
    "omega_p": ("n_p",),
    "omega_m": ("n_m",),
    "p_return": ("p_return",),
    "p": ("p",),
}


def _training_groups(train: Sequence[str], known: Iterable[str], together: bool) -> list[list[str]]:
    present = [r for r in train if r in known]
    if not present:
        return []
    return [present] if together else [[r] for r in present]


def _runs_label(group: Sequence[str]) -> str:
    return f"training run{'s' if len(group) > 1 else ''} '{', '.join(group)}'"


def check_training_columns_vary(
    sources: Mapping[str, Path] | None,
    train: Sequence[str],
    needs: Mapping[str, Iterable[str]],
    config: Any,
    *,
    together: bool = False,
) -> None:
    """Read the training runs' files once (nothing is written) and refuse, before any work, a
    training run in which a raw column behind a signal is constant. ``needs``: what is to be
    estimated (as the message says it) -> the signals it is estimated from. ``together``: only
    where the column is constant over all training runs together."""
    # Imported here: every command loads this module; these take 0.25 s (numpy with them).
    import numpy as np

    from ..io.layout import FileLayout
    from ..io.readers import read_runs
    from ..units import FILE_UNITS

    if sources is None:
        return
    tables: dict[str, Any] = {}
    for f in dict.fromkeys(sources[r] for r in train if r in sources):
        layout = FileLayout.of(config.ingest)
        tables.update((t.name, t) for t in read_runs(f, config.ingest.columns, layout=layout))
    for group in _training_groups(train, tables, together):
        source = tables[group[0]].source
        for purpose, signals in needs.items():
            for signal in dict.fromkeys(signals):
                if signal == "dp":
                    if _is_constant(
                        np.concatenate(
                            [tables[r].columns["p"] - tables[r].columns["p_return"] for r in group]
                        )
                    ):
                        raise InputError(
                            f"{source}, columns 'p' and 'p_return': their difference is constant "
                            f"in {_runs_label(group)}; {purpose} cannot be estimated from it"
                        )
                    continue
                for c in _RAW_COLUMNS.get(signal, ()):
                    values = np.concatenate([tables[r].columns[c] for r in group])
                    if _is_constant(values):
                        raise InputError(
                            f"{source}, column '{c}': constant ({float(values[0]):g} {FILE_UNITS[c]}) "
                            f"in {_runs_label(group)}; {purpose} cannot be estimated from it"
                        )


def check_training_signals_vary(
    runs: Mapping[str, Any],
    train: Sequence[str],
    signals: Iterable[str],
    purpose: str,
    *,
    together: bool = False,
) -> None:
    """Refuse a training run (a :class:`~hstid.data.Run` of the torque stage) in which one of
    ``signals`` is constant (``p``: ``dp + p_return``): ``purpose`` cannot be estimated from
    it. ``together``: only where it is constant over all training runs together."""
    import numpy as np  # 0.16 s to import: every command loads this module, few need numpy

    def values(run: Any, name: str):
        s = run.signals
        return s["dp"] + s["p_return"] if name == "p" and "p" not in s else s[name]

    for group in _training_groups(train, runs, together):
        for name in dict.fromkeys(signals):
            if _is_constant(
                np.concatenate([np.asarray(values(runs[r], name), dtype=float) for r in group])
            ):
                raise InputError(
                    f"{_runs_label(group)}: signal '{name}' is constant; {purpose} cannot be estimated from it"
                )
