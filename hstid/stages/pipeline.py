"""The front of every pipeline command (``fit``, ``validate``, ``discover``): raw files in,
filtered runs (and probable torques) out, reusing whatever in the workdir is up to date."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

from ..config import Config, load_config
from ..data import Run
from .common import StageResult, read_run, run_artifact_path
from .filter import filter_run, filter_written
from .ingest import PendingIngest, plan_ingest

__all__ = ["prepare_runs", "chain_runs"]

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
