"""The front of every pipeline command (``fit``, ``validate``, ``discover``): raw files in,
filtered runs out, reusing whatever in the workdir is still up to date."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from ..config import Config, load_config
from .common import StageResult, run_artifact_path
from .filter import filter_run
from .ingest import ingest_files

__all__ = ["prepare_runs"]


def prepare_runs(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config | None = None,
    *,
    gear: str | None = None,
    n_m_shaft: str | None = None,
    force: bool = False,
    command: str | None = None,
) -> list[tuple[StageResult, StageResult]]:
    """Ingest and filter ``files``; return (ingest, filter) results per run.

    Artifacts that are up to date are reused; a run ingested now is handed to the filter in
    memory rather than read back.
    """
    config = config or load_config()
    ingested = ingest_files(files, workdir, config, gear=gear, n_m_shaft=n_m_shaft, force=force, command=command)
    out = []
    for r in ingested:
        f = filter_run(r.path, run_artifact_path(workdir, r.run, "filter"), config, force=force, command=command, ingested=r.data)
        out.append((r, f))
    return out
