"""Ingest stage: raw logger files -> ``WORKDIR/<run>/ingest.h5`` (schema ``hstid.ingest/1``).

Files are read by :mod:`hstid.io.readers` and checked and converted to SI by
:mod:`hstid.io.checks`; this stage decides what is up to date and writes the artifacts.
Every input file is read and checked before anything is written, so a bad file among good
ones leaves the workdir as it was.
"""

from __future__ import annotations

import hashlib
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import Config, load_config
from ..data import SIGNAL_UNITS, Run
from ..errors import InputError
from ..io.artifacts import ParentRecord, file_sha256, parent_record, write_hashed_artifact
from ..io.checks import check_and_convert
from ..io.layout import FileLayout
from ..io.readers import check_input_file, read_runs, run_name_for
from .common import StageResult, notice, reusable, run_artifact_path, skip_key

__all__ = ["ingest_files", "plan_ingest", "PendingIngest", "write_ingest_artifact"]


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
    compiled_csv: bool | None = None,
) -> list[StageResult]:
    """Ingest raw run files into ``workdir``.

    Parameters
    ----------
    files : sequence of paths
        CSV, CSV.gz, XLSX (one run each) or ``.mat`` (one run per N×7 or 7×N matrix or per
        struct of channels, or one run of a vector per channel); laid out as ``[ingest]``
        separator, decimal, header_row and unit_rows say or the file shows
        (:mod:`hstid.io.layout`).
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
    compiled_csv : bool, optional
        Parse CSVs with the compiled parser first (``compiled`` of
        :func:`~hstid.io.readers.read_runs`: same values and messages, two to three times as
        fast, but numba's start-up, some 0.4-0.7 s, on first use in a process). Default: when
        numba is already loaded, so its start-up is paid.

    Returns
    -------
    list of StageResult
        One per run, in input order.
    """
    config = config or load_config()
    planned = plan_ingest(
        files,
        workdir,
        config,
        gear=gear,
        n_m_shaft=n_m_shaft,
        force=force,
        on_file=on_file,
        compiled_csv=compiled_csv,
    )
    return [p if isinstance(p, StageResult) else p.write(config, command) for p in planned]


@dataclass
class PendingIngest:
    """A run read and checked by :func:`plan_ingest`, not yet written.

    Attributes
    ----------
    run : Run
        The checked run in SI units.
    out : Path
        Where its artifact goes.
    source : Path
    source_sha256 : str
        SHA-256 of the source file.
    source_key : dict
        Everything but that hash that the artifact's skip key depends on.
    """

    run: Run
    out: Path
    source: Path
    source_sha256: str
    source_key: dict

    def write(self, config: Config, command: str | None) -> StageResult:
        """Write the artifact (atomically, lineage to the source file)."""
        sha = self.source_sha256
        key = skip_key(source_sha256=sha, **self.source_key)
        parent = parent_record(self.source, self.out, sha256=sha, schema="")
        return write_ingest_artifact(
            self.run, self.out, config, parent=parent, key=key, command=command
        )


def plan_ingest(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config,
    *,
    gear: str | None = None,
    n_m_shaft: str | None = None,
    force: bool = False,
    on_file: Callable[[Path], None] | None = None,
    compiled_csv: bool | None = None,
) -> list[StageResult | PendingIngest]:
    """Read and check every file (so a bad file among good ones writes nothing); per run,
    the up-to-date result or a :class:`PendingIngest` to write. Same parameters as
    :func:`ingest_files`."""
    n_m_shaft = n_m_shaft or config.sensors.n_m_shaft
    if compiled_csv is None:
        compiled_csv = "numba" in sys.modules
    section = config.section_hash("ingest", "gearbox", "campaign", "sensors")
    layout = FileLayout.of(config.ingest)
    planned: list[StageResult | PendingIngest] = []
    names: dict[str, Path] = {}
    for f in map(Path, files):
        # A regular file of bounded size, checked before anything reads it.
        check_input_file(f)
        # The path is part of the key: the artifact records where its parent is, so the same
        # bytes under another path are re-ingested rather than left pointing at the old one.
        source_key = {"source": str(f.resolve()), "config": section, "shaft": n_m_shaft}
        # The compiled parser reads the bytes it hashes; pandas reads the file itself.
        data = (
            _read_bytes(f)
            if compiled_csv and f.name.lower().endswith((".csv", ".csv.gz"))
            else None
        )
        # The source's hash, once needed: a file that cannot be read is the reader's error.
        sha = hashlib.sha256(data).hexdigest() if data is not None else ""
        if not f.name.lower().endswith(".mat"):
            name = run_name_for(f)
            _claim(names, name, f)
            out = run_artifact_path(workdir, name, "ingest")
            if out.exists():
                sha = sha or file_sha256(f)
                run_key = {**source_key, "variable": "", "gear": _gear(config, name, gear)}
                if _reusable(out, name, run_key, f, sha, force):
                    planned.append(StageResult(name, "ingest", out, True, {"source": str(f)}))
                    if on_file:
                        on_file(f)
                    continue
        tables = read_runs(
            f, config.ingest.columns, layout=layout, data=data, compiled=compiled_csv
        )
        del data
        for raw in tables:
            for message in raw.notes:
                notice(message)
            if f.name.lower().endswith(".mat"):
                _claim(names, raw.name, f)
            out = run_artifact_path(workdir, raw.name, "ingest")
            run_key = {
                **source_key,
                "variable": raw.variable,
                "gear": _gear(config, raw.name, gear),
            }
            sha = sha or file_sha256(f)
            if out.exists() and _reusable(out, raw.name, run_key, f, sha, force):
                planned.append(StageResult(raw.name, "ingest", out, True, {"source": str(f)}))
                continue
            run = check_and_convert(raw, config, gear=run_key["gear"], n_m_shaft=n_m_shaft)
            planned.append(PendingIngest(run, out, f, sha, run_key))
        if on_file:
            on_file(f)
    return planned


def write_ingest_artifact(
    run: Run, out: Path, config: Config, *, parent: ParentRecord, key: str, command: str | None
) -> StageResult:
    """Write one checked run as an ingest artifact; the result carries the run (``.data``) and
    the artifact's SHA-256."""
    datasets = {"t": (run.t, "s")}
    datasets.update({k: (run.signals[k], SIGNAL_UNITS[k]) for k in SIGNAL_UNITS})
    attrs = {"run": run.name, "n_samples": run.n_samples, "skip_key": key, **run.meta}
    _, sha = write_hashed_artifact(
        out,
        stage="ingest",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=[parent],
        command=command,
    )
    repairs = {c: r["events"] for c, r in run.meta["reflex_repairs"].items()}
    summary = {
        "source": run.meta["source"],
        "samples": run.n_samples,
        "fs_hz": round(run.meta["fs_hz"], 6),
        "reflexes_repaired": repairs,
    }
    return StageResult(run.name, "ingest", out, False, summary, data=run, sha256=sha)


def _reusable(out: Path, run: str, run_key: dict, source: Path, sha: str, force: bool) -> bool:
    """Whether the ingest artifact ``out`` of ``run`` may be reused (:func:`~hstid.stages.common.reusable`:
    intact, of this run, its source unchanged, recorded with the skip key of ``sha`` and
    ``run_key``); under ``force`` it only must not be of a newer schema."""
    if force:
        return reusable(out, "ingest", "", force=True) is not None
    key = skip_key(source_sha256=sha, **run_key)
    return reusable(out, "ingest", key, run=run, parents={source: sha}) is not None


def _read_bytes(f: Path) -> bytes | None:
    """The file's bytes; None if they cannot be read (the reader then says why)."""
    try:
        return f.read_bytes()
    except OSError:
        return None


def _gear(config: Config, run: str, explicit: str | None) -> str:
    """An explicit ``--gear`` wins; then the config's ``[campaign]`` lists; then ``[gearbox] gear``."""
    return explicit or config.campaign.gear_of(run, config.gearbox.gear)


def _claim(names: dict[str, Path], name: str, f: Path) -> None:
    if name in names:
        raise InputError(
            f"{f}: run name '{name}' is also given by {names[name]}; run names must be unique"
        )
    names[name] = f
