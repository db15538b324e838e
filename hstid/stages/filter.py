"""Filter stage: ``ingest.h5`` -> ``filter.h5`` (schema ``hstid.filter/1``).

Zero-phase Butterworth per channel with the config's orders and cut-offs, then
decimation and trimming, as the thesis's ``filtrera.m`` and ``Hydrostatic_transmission.m``
did (Appendix C.1, C.3). The design (sos, cut-offs) is stored in the artifact.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from ..config import Config
from ..data import SIGNAL_UNITS, Run
from ..errors import InputError
from ..io.artifacts import file_sha256, parent_record, read_header, write_artifact
from ..preprocess import decimation_indices, design_lowpass, zero_phase
from ..units import SI_UNITS
from .common import StageResult, is_up_to_date, read_run, recorded_config, run_artifact_path, skip_key

__all__ = ["filter_run", "filter_runs", "filter_signals", "ingest_paths", "list_runs"]

#: Config channel name (raw column) for each SI signal.
_CHANNEL_OF = {si: raw for raw, (si, _) in SI_UNITS.items() if raw != "t"}


def filter_signals(run: Run, config: Config) -> tuple[Run, dict[str, dict]]:
    """Filter, decimate and trim one run; return the new run and the design per signal.

    Parameters
    ----------
    run : Run
        Full-rate run (1 kHz for the thesis's logger).
    config : Config
        ``[filter]`` section: per-channel order and ``cutoff_hz``, ``decimation``, trims.
    """
    fcfg = config.filter
    fs = run.fs
    keep = decimation_indices(run.n_samples, fcfg.decimation, fcfg.trim_start_samples, fcfg.trim_end_samples)
    if keep.size < 2:
        raise InputError(
            f"run '{run.name}': {run.n_samples} samples leave nothing after trimming "
            f"{fcfg.trim_start_samples} + {fcfg.trim_end_samples} samples ([filter] of the config)"
        )
    designs: dict[str, dict] = {}
    groups: dict[tuple[int, float], list[str]] = {}
    for name in run.signals:
        spec = getattr(fcfg.channels, _CHANNEL_OF[name])
        groups.setdefault((spec.order, spec.cutoff_hz), []).append(name)
    out: dict[str, np.ndarray] = {}
    for (order, cutoff_hz), names in groups.items():
        try:
            sos = design_lowpass(order, cutoff_hz, fs)
        except ValueError as exc:
            raise InputError(f"run '{run.name}': filter.channels.{_CHANNEL_OF[names[0]]}: {exc}") from None
        if run.n_samples <= 3 * (2 * len(sos) + 1):
            raise InputError(f"run '{run.name}': too short ({run.n_samples} samples) to filter {names[0]}")
        # Channels sharing a design are filtered together, as columns of one array.
        smooth = zero_phase(np.column_stack([run.signals[n] for n in names]), sos)[keep]
        for k, name in enumerate(names):
            out[name] = np.ascontiguousarray(smooth[:, k])
            designs[name] = {"order": order, "cutoff_hz": cutoff_hz, "fs_hz": fs, "sos": sos}
    out = {name: out[name] for name in run.signals}
    meta = dict(run.meta, fs_hz=fs / fcfg.decimation)
    return Run(run.name, np.ascontiguousarray(run.t[keep]), out, meta), designs


def filter_run(
    ingest_path: str | Path,
    out_path: str | Path,
    config: Config | None = None,
    *,
    force: bool = False,
    command: str | None = None,
    ingested: Run | None = None,
) -> StageResult:
    """Filter one ingest artifact into ``out_path``.

    ``config`` defaults to the config recorded in the ingest artifact, so a run filtered
    after ``hstid ingest --config C`` uses C. ``ingested`` is the run the ingest stage just
    wrote to ``ingest_path``, if the caller still has it (saves reading it back).
    """
    ingest_path, out_path = Path(ingest_path), Path(out_path)
    head = read_header(ingest_path, "ingest")
    if config is None:
        config = recorded_config(head)
    run_name = head.attrs["run"]
    with ThreadPoolExecutor(max_workers=1) as pool:
        # The parent's hash runs beside the filtering (hashlib releases the GIL) unless an
        # up-to-date artifact may make the filtering unnecessary.
        sha_job = pool.submit(file_sha256, ingest_path)
        section = config.section_hash("filter")
        if not force and out_path.exists():
            key = skip_key(ingest_sha256=sha_job.result(), config=section)
            if is_up_to_date(out_path, "filter", key):
                return StageResult(run_name, "filter", out_path, True, {})
        run = ingested if ingested is not None else read_run(ingest_path)
        filtered, designs = filter_signals(run, config)
        ingest_sha = sha_job.result()
    key = skip_key(ingest_sha256=ingest_sha, config=section)
    datasets = {"t": (filtered.t, "s")}
    datasets.update({k: (filtered.signals[k], SIGNAL_UNITS[k]) for k in filtered.signals})
    datasets.update({f"design/{k}/sos": (d["sos"], "1") for k, d in designs.items()})
    fcfg = config.filter
    attrs = {
        **filtered.meta,
        "run": run_name,
        "n_samples": filtered.n_samples,
        "skip_key": key,
        "decimation": fcfg.decimation,
        "trim_start_samples": fcfg.trim_start_samples,
        "trim_end_samples": fcfg.trim_end_samples,
        "filters": {k: {kk: vv for kk, vv in d.items() if kk != "sos"} for k, d in designs.items()},
    }
    parent = parent_record(ingest_path, out_path, sha256=ingest_sha, schema=head.schema)
    write_artifact(out_path, stage="filter", datasets=datasets, attrs=attrs, config=config, parents=[parent], command=command)
    summary = {"samples": filtered.n_samples, "fs_hz": round(filtered.meta["fs_hz"], 6)}
    return StageResult(run_name, "filter", out_path, False, summary, data=filtered)


def filter_runs(
    runs: Sequence[str],
    workdir: str | Path,
    config: Config | None = None,
    *,
    force: bool = False,
    command: str | None = None,
) -> list[StageResult]:
    """Filter the named runs of ``workdir`` (``W/<run>/ingest.h5`` -> ``W/<run>/filter.h5``).

    All runs are checked to exist before any is filtered.
    """
    paths = ingest_paths(runs, workdir)
    return [filter_run(p, p.parent / "filter.h5", config, force=force, command=command) for p in paths]


def ingest_paths(runs: Sequence[str], workdir: str | Path) -> list[Path]:
    """``W/<run>/ingest.h5`` of each named run; one clear error for the first that is missing."""
    workdir = Path(workdir)
    paths = []
    for name in runs:
        p = run_artifact_path(workdir, name, "ingest")
        if not p.exists():
            known = ", ".join(list_runs(workdir)[:12]) or "none"
            raise InputError(f"{p}: no ingest artifact for run '{name}' (runs in {workdir}: {known}); run `hstid ingest` first")
        paths.append(p)
    return paths


def list_runs(workdir: str | Path) -> list[str]:
    """Names of the runs in ``workdir`` that have an ingest artifact."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        return []
    return sorted(p.parent.name for p in workdir.glob("*/ingest.h5"))
