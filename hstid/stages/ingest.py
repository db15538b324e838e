"""Ingest stage: raw logger files -> ``WORKDIR/<run>/ingest.h5`` (schema ``hstid.ingest/1``).

Every input file is read and checked before anything is written, so a bad file among
good ones leaves the workdir as it was.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

from ..config import Config, load_config
from ..data import SIGNAL_UNITS, Run
from ..errors import InputError
from ..io.artifacts import ParentRecord, file_sha256, parent_record, write_artifact
from ..io.checks import check_and_convert
from ..io.readers import read_runs, run_name_for
from .common import StageResult, is_up_to_date, run_artifact_path, skip_key

__all__ = ["ingest_files", "write_ingest_artifact"]


def ingest_files(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config | None = None,
    *,
    gear: str | None = None,
    n_m_shaft: str | None = None,
    force: bool = False,
    command: str | None = None,
    on_file: Callable[[Path], None] | None = None,
) -> list[StageResult]:
    """Ingest raw run files into ``workdir``.

    Parameters
    ----------
    files : sequence of paths
        CSV, CSV.gz, XLSX (one run each) or ``.mat`` (one run per N×7 variable).
    workdir : path
    config : Config, optional
        Default: the bundled Valmet 840.2 config.
    gear : {"low", "high"}, optional
        Gear of every run in ``files``; default: ``[campaign]`` lists, then ``[gearbox] gear``.
    n_m_shaft : {"motor", "drive_shaft"}, optional
        Overrides ``[sensors] n_m_shaft``.
    force : bool
        Recompute even where the artifact is up to date.
    command : str, optional
        Recorded in the artifacts.
    on_file : callable, optional
        Called after each file is read (progress display).

    Returns
    -------
    list of StageResult
        One per run, in input order.
    """
    config = config or load_config()
    n_m_shaft = n_m_shaft or config.sensors.n_m_shaft
    pending: list[tuple[Run, Path, str, str, Path]] = []
    results: list[StageResult | None] = []
    names: dict[str, Path] = {}
    # Hashing a file costs about as much as parsing it; hashlib releases the GIL, so the
    # hash runs beside the parser whenever no up-to-date artifact can make the parse moot.
    with ThreadPoolExecutor(max_workers=1) as pool:
        for f in map(Path, files):
            if not f.exists():
                raise InputError(f"{f}: file not found")
            sha_job = pool.submit(file_sha256, f)
            section = config.section_hash("ingest", "gearbox", "campaign", "sensors")
            # The path is part of the key: the artifact records where its parent is, so the same
            # bytes under another path are re-ingested rather than left pointing at the old one.
            where = str(f.resolve())
            if not f.name.lower().endswith(".mat"):
                name = run_name_for(f)
                _claim(names, name, f)
                out = run_artifact_path(workdir, name, "ingest")
                if not force and out.exists():
                    key = skip_key(source_sha256=sha_job.result(), source=where, config=section, shaft=n_m_shaft, variable="", gear=_gear(config, name, gear))
                    if is_up_to_date(out, "ingest", key):
                        results.append(StageResult(name, "ingest", out, True, {"source": str(f)}))
                        if on_file:
                            on_file(f)
                        continue
            tables = read_runs(f, config.ingest.columns)
            sha = sha_job.result()
            for raw in tables:
                if raw.variable:
                    _claim(names, raw.name, f)
                out = run_artifact_path(workdir, raw.name, "ingest")
                run_gear = _gear(config, raw.name, gear)
                key = skip_key(source_sha256=sha, source=where, config=section, shaft=n_m_shaft, variable=raw.variable, gear=run_gear)
                if not force and is_up_to_date(out, "ingest", key):
                    results.append(StageResult(raw.name, "ingest", out, True, {"source": str(f)}))
                    continue
                run = check_and_convert(raw, config, gear=run_gear, n_m_shaft=n_m_shaft)
                pending.append((run, f, sha, key, out))
                results.append(None)
            if on_file:
                on_file(f)
    written = iter(
        write_ingest_artifact(run, out, config, parent=parent_record(src, out, sha256=sha, schema=""), key=key, command=command)
        for run, src, sha, key, out in pending
    )
    return [r if r is not None else next(written) for r in results]


def write_ingest_artifact(run: Run, out: Path, config: Config, *, parent: ParentRecord, key: str, command: str | None) -> StageResult:
    """Write one checked run as an ingest artifact; the result carries the run (``.data``)."""
    datasets = {"t": (run.t, "s")}
    datasets.update({k: (run.signals[k], SIGNAL_UNITS[k]) for k in SIGNAL_UNITS})
    attrs = {"run": run.name, "n_samples": run.n_samples, "skip_key": key, **run.meta}
    write_artifact(out, stage="ingest", datasets=datasets, attrs=attrs, config=config, parents=[parent], command=command)
    repairs = {c: r["events"] for c, r in run.meta["reflex_repairs"].items()}
    summary = {"source": run.meta["source"], "samples": run.n_samples, "fs_hz": round(run.meta["fs_hz"], 6), "reflexes_repaired": repairs}
    return StageResult(run.name, "ingest", out, False, summary, data=run)


def _gear(config: Config, run: str, explicit: str | None) -> str:
    """An explicit ``--gear`` wins; then the config's ``[campaign]`` lists; then ``[gearbox] gear``."""
    return explicit or config.campaign.gear_of(run, config.gearbox.gear)


def _claim(names: dict[str, Path], name: str, f: Path) -> None:
    if name in names:
        raise InputError(f"{f}: run name '{name}' is also given by {names[name]}; run names must be unique")
    names[name] = f
