"""The front of every pipeline command (``fit``, ``validate``, ``discover``): raw files in,
filtered runs (and probable torques) out, reusing whatever in the workdir is up to date;
in this process (:func:`prepare_runs`) or as one task per file on a scheduler
(:func:`prepare_runs_on`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any, Literal

from ..config import Config, load_config
from ..data import Run
from ..errors import InputError
from ..io.readers import check_input_file, mat_run_names, run_name_for
from .common import StageResult, read_run, run_artifact_path
from .filter import filter_run, filter_written
from .ingest import PendingIngest, plan_ingest
from .scheduler import SERIAL, Scheduler, map_tasks

__all__ = ["prepare_runs", "prepare_runs_on", "prepare_file", "check_task_files", "chain_runs"]

#: The stages of a chain of :func:`prepare_runs`, in its order.
_STAGES = ("ingest", "filter", "torque")


def prepare_runs(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config | None = None,
    *,
    through: Literal["filter", "torque"] = "filter",
    gear: str | None = None,
    n_m_shaft: str | None = None,
    force: bool = False,
    command: str | None = None,
    on_run: Callable[[str], None] | None = None,
) -> list[list[StageResult]]:
    """Ingest, filter (and back-calculate torques for) ``files``; per run, the stage results.

    Artifacts that are up to date are reused. As with :func:`~hstid.stages.ingest_files`,
    every file is read and checked before any artifact is written. A run ingested now is
    handed to the next stage in memory rather than read back.
    """
    # Imported here: the torque stage loads scipy.signal (1-3 s), which `hstid ingest` never needs.
    from .torque import torque_run

    config = config or load_config()
    # The compiled CSV parser needs numba, whose start-up (about 0.5 s) the filter pays anyway.
    planned = plan_ingest(
        files, workdir, config, gear=gear, n_m_shaft=n_m_shaft, force=force, compiled_csv=True
    )
    out = []
    for k, item in enumerate(planned):
        try:
            chain = _ingest_and_filter(item, workdir, config, force, command)
            if through == "torque":
                r, f = chain
                chain.append(
                    torque_run(
                        f.path,
                        run_artifact_path(workdir, r.run, "torque"),
                        config,
                        force=force,
                        command=command,
                        filtered=f.data,
                    )
                )
        except Exception:
            # Leave the workdir as ingesting every file, then filtering run by run, would:
            # every ingest artifact written.
            for rest in planned[k + 1 :]:
                if isinstance(rest, PendingIngest):
                    rest.write(config, command)
            raise
        out.append(chain)
        if on_run:
            on_run(chain[0].run)
    return out


def prepare_runs_on(
    scheduler: Scheduler,
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config | None = None,
    *,
    on_run: Callable[[str], None] | None = None,
    **options: Any,
) -> list[list[StageResult]]:
    """:func:`prepare_runs` on ``scheduler`` (``options``: its ``through``, ``gear``,
    ``n_m_shaft``, ``force``, ``command``): serial is :func:`prepare_runs` itself; elsewhere
    each file is a task (:func:`prepare_file`), its results without the runs in memory.

    Off the serial path a file is read by its own task: a bad file fails the call after the
    other files' artifacts are written (reused by the next call). Every file is checked there
    and its run names unique across the files first, so that no two tasks write one run's
    folder. ``on_run`` receives each file's path as its task completes.
    """
    if scheduler == SERIAL:
        return prepare_runs(files, workdir, config, on_run=on_run, **options)
    config = config or load_config()
    paths = [Path(f) for f in files]
    check_task_files(paths)
    per_file = map_tasks(
        scheduler,
        prepare_file,
        paths,
        on_done=None if on_run is None else lambda k: on_run(str(paths[k])),
        workdir=workdir,
        config=config,
        **options,
    )
    return [chain for chains in per_file for chain in chains]


def prepare_file(
    file: Path, *, workdir: str | Path, config: Config, **options: Any
) -> list[list[StageResult]]:
    """One file's task: :func:`prepare_runs` of ``file`` alone (``options``: its keywords),
    per run its stage results without the run in memory (a task hands back paths and
    summaries, not arrays)."""
    chains = prepare_runs([file], workdir, config, **options)
    return [[replace(r, data=None) for r in chain] for chain in chains]


def chain_runs(
    chains: Sequence[Sequence[StageResult]], stage: Literal["ingest", "filter", "torque"]
) -> dict[str, Run]:
    """The run each of :func:`prepare_runs`' chains holds after ``stage``, by the run's name:
    the one handed on in memory where the stage made it now, else read from its artifact."""
    k = _STAGES.index(stage)
    return {c[-1].run: c[k].data if c[k].data is not None else read_run(c[k].path) for c in chains}


def _ingest_and_filter(
    item: StageResult | PendingIngest,
    workdir,
    config: Config,
    force: bool,
    command: str | None,
) -> list[StageResult]:
    """Ingest result and filter result of one planned run."""
    if isinstance(item, StageResult):  # ingest up to date: filter from the artifact
        filter_path = run_artifact_path(workdir, item.run, "filter")
        return [item, filter_run(item.path, filter_path, config, force=force, command=command)]
    written = item.write(config, command)
    filtered = filter_written(
        item.out,
        run_artifact_path(workdir, item.run.name, "filter"),
        config,
        ingested=item.run,
        ingest_sha256=written.sha256,
        force=force,
        command=command,
    )
    return [written, filtered]


def check_task_files(files: Sequence[Path]) -> None:
    """Refuse, before the files are spread over tasks, a file that is missing or not a
    regular file of bounded size, and two files that give a run of one name (ingest's own
    checks); a ``.mat`` file whose runs its headers do not list is left to its task."""
    names: dict[str, Path] = {}
    for f in files:
        check_input_file(f)
        listed = mat_run_names(f) if f.name.lower().endswith(".mat") else [run_name_for(f)]
        for name in listed or ():
            if name in names:
                raise InputError(
                    f"{f}: run name '{name}' is also given by {names[name]}; "
                    "run names must be unique"
                )
            names[name] = f
