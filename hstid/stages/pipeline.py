"""The front of every pipeline command (``fit``, ``validate``, ``discover``): raw files in,
filtered runs (and probable torques) out, reusing whatever in the workdir is up to date."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Literal

from ..config import Config, load_config
from .common import StageResult, run_artifact_path
from .filter import filter_run
from .ingest import ingest_files
from .torque import torque_run

__all__ = ["prepare_runs"]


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

    Artifacts that are up to date are reused; a run computed now is handed to the next stage
    in memory rather than read back.
    """
    config = config or load_config()
    ingested = ingest_files(files, workdir, config, gear=gear, n_m_shaft=n_m_shaft, force=force, command=command)
    out = []
    for r in ingested:
        f = filter_run(r.path, run_artifact_path(workdir, r.run, "filter"), config, force=force, command=command, ingested=r.data)
        chain = [r, f]
        if through == "torque":
            chain.append(torque_run(f.path, run_artifact_path(workdir, r.run, "torque"), config, force=force, command=command, filtered=f.data))
        out.append(chain)
        if on_run:
            on_run(r.run)
    return out
