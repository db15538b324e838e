"""Filter stage: ``ingest.h5`` -> ``filter.h5`` (schema ``hstid.filter/1``).

Zero-phase Butterworth per channel with the config's orders and cut-offs, then decimation
and trimming, as the thesis's ``filtrera.m`` and ``Hydrostatic_transmission.m`` did
(Appendix C.1, C.3); the numerics are :mod:`hstid.conditioning.chain`. The design (sos,
cut-offs) is stored in the artifact.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from ..conditioning.chain import channel_design, condition_signals, decimation_indices
from ..config import Config
from ..data import SIGNAL_UNITS, Run
from ..errors import InputError
from ..io.artifacts import (
    SCHEMA_VERSIONS,
    file_sha256,
    parent_record,
    read_artifact,
    refuse_newer_schema,
    require_intact,
    write_hashed_artifact,
)
from ..units import SI_UNITS
from .common import (
    StageResult,
    notice,
    read_parent_header,
    recorded_config,
    reusable,
    run_artifact_path,
    run_of,
    skip_key,
)

__all__ = [
    "filter_run",
    "filter_written",
    "filter_runs",
    "filter_signals",
    "ingest_paths",
    "list_runs",
]

#: Config channel name (raw column) for each SI signal.
_CHANNEL_OF = {si: raw for raw, (si, _) in SI_UNITS.items() if raw != "t"}


def filter_signals(run: Run, config: Config) -> tuple[Run, dict[str, dict]]:
    """Filter, decimate and trim one run (:mod:`hstid.conditioning.chain`); return the new run
    and the design of each signal (:func:`~hstid.conditioning.chain.channel_design`).

    Parameters
    ----------
    run : Run
        Full-rate run (1 kHz for the thesis's logger).
    config : Config
        ``[filter]`` section: per-channel order and ``cutoff_hz``, ``decimation``, trims.
    """
    fcfg = config.filter
    fs = run.fs
    keep = decimation_indices(
        run.n_samples, fcfg.decimation, fcfg.trim_start_samples, fcfg.trim_end_samples
    )
    if keep.size < 2:
        raise InputError(
            f"run '{run.name}': {run.n_samples} samples leave nothing after trimming "
            f"{fcfg.trim_start_samples} + {fcfg.trim_end_samples} samples ([filter] of the config)"
        )
    designs: dict[str, dict] = {}
    for name in run.signals:
        channel = _CHANNEL_OF[name]
        spec = getattr(fcfg.channels, channel)
        try:
            design = channel_design(spec.order, spec.cutoff_hz, spec.hold_rate_hz, fs)
        except ValueError as exc:
            raise InputError(f"run '{run.name}': filter.channels.{channel}: {exc}") from None
        if run.n_samples <= 3 * (2 * len(design["sos"]) + 1):
            raise InputError(
                f"run '{run.name}': too short ({run.n_samples} samples) to filter {name}"
            )
        designs[name] = design
    out = condition_signals(run.signals, designs, keep)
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
    ingest_sha256: str | None = None,
    run: str | None = None,
) -> StageResult:
    """Filter one ingest artifact into ``out_path``.

    ``config`` defaults to the config recorded in the ingest artifact, so a run filtered
    after ``hstid ingest --config C`` uses C. ``ingested`` is the run the ingest stage just
    wrote to ``ingest_path``, if the caller still has it (saves reading it back); with its
    ``ingest_sha256`` (:attr:`StageResult.sha256`) and a ``config``, the artifact is not
    opened at all. The ingest artifact must hold ``run`` (default: the name of its folder)
    and be intact; an existing ``out_path`` is reused only if it is intact, of that run and
    made from the ingest artifact as it is now (:func:`~hstid.stages.common.reusable`).
    """
    ingest_path, out_path = Path(ingest_path), Path(out_path)
    if ingested is not None and ingest_sha256 and config is not None:
        return filter_written(
            ingest_path,
            out_path,
            config,
            ingested=ingested,
            ingest_sha256=ingest_sha256,
            force=force,
            command=command,
        )
    head = read_parent_header(ingest_path, "ingest", run)
    if config is None:
        config = recorded_config(head)
    run_name = head.attrs["run"]
    ingest_sha = file_sha256(ingest_path)
    # Said once the ingest artifact is read: if it is damaged, its error alone is.
    notices: list[str] = []
    if out_path.exists():
        skipped = _up_to_date(
            out_path,
            run_name,
            None if force else ingest_sha,
            config,
            ingest_path,
            force=force,
            say=notices.append,
        )
        if skipped:
            return skipped
    stored = None if ingested is not None else read_artifact(ingest_path, "ingest", verify=False)
    filtered = filter_signals(ingested if ingested is not None else run_of(stored), config)
    if stored is not None:
        require_intact(stored)  # an edited or damaged ingest artifact: its error, nothing written
    for message in notices:
        notice(message)
    return _write_filtered(
        ingest_path,
        out_path,
        config,
        filtered,
        ingest_sha=ingest_sha,
        ingest_schema=head.schema,
        command=command,
    )


def filter_written(
    ingest_path: Path,
    out_path: Path,
    config: Config,
    *,
    ingested: Run,
    ingest_sha256: str,
    filtered: tuple[Run, dict[str, dict]] | None = None,
    force: bool = False,
    command: str | None = None,
) -> StageResult:
    """:func:`filter_run` of an ingest artifact this process has written: ``ingested`` is its
    run and ``ingest_sha256`` its hash, so the file is not read again. ``filtered`` is
    :func:`filter_signals` of the run if already computed."""
    if out_path.exists():
        if force:
            refuse_newer_schema(out_path)
        else:
            skipped = _up_to_date(
                out_path, ingested.name, ingest_sha256, config, ingest_path, parent_fresh=True
            )
            if skipped:
                return skipped
    filtered = filtered if filtered is not None else filter_signals(ingested, config)
    schema = f"hstid.ingest/{SCHEMA_VERSIONS['ingest']}"
    return _write_filtered(
        ingest_path,
        out_path,
        config,
        filtered,
        ingest_sha=ingest_sha256,
        ingest_schema=schema,
        command=command,
    )


def _key(ingest_sha: str, config: Config) -> str:
    return skip_key(ingest_sha256=ingest_sha, config=config.section_hash("filter"))


def _up_to_date(
    out_path: Path,
    run_name: str,
    ingest_sha: str | None,
    config: Config,
    ingest_path: Path,
    *,
    parent_fresh: bool = False,
    force: bool = False,
    say: Callable[[str], None] | None = None,
) -> StageResult | None:
    """The skipped result if ``out_path`` may be reused (None under ``force``, which only
    refuses an artifact of a newer schema)."""
    if force:
        refuse_newer_schema(out_path)
        return None
    parents = {ingest_path: ingest_sha}
    if reusable(
        out_path,
        "filter",
        _key(ingest_sha, config),
        run=run_name,
        parents=parents,
        parents_fresh=parent_fresh,
        say=say,
    ):
        return StageResult(run_name, "filter", out_path, True, {})
    return None


def _write_filtered(
    ingest_path: Path,
    out_path: Path,
    config: Config,
    result: tuple[Run, dict[str, dict]],
    *,
    ingest_sha: str,
    ingest_schema: str,
    command: str | None,
) -> StageResult:
    filtered, designs = result
    datasets = {"t": (filtered.t, "s")}
    datasets.update({k: (filtered.signals[k], SIGNAL_UNITS[k]) for k in filtered.signals})
    datasets.update({f"design/{k}/sos": (d["sos"], "1") for k, d in designs.items()})
    fcfg = config.filter
    attrs = {
        **filtered.meta,
        "run": filtered.name,
        "n_samples": filtered.n_samples,
        "decimation": fcfg.decimation,
        "trim_start_samples": fcfg.trim_start_samples,
        "trim_end_samples": fcfg.trim_end_samples,
        "filters": {k: {kk: vv for kk, vv in d.items() if kk != "sos"} for k, d in designs.items()},
        "skip_key": _key(ingest_sha, config),
    }
    _, sha = write_hashed_artifact(
        out_path,
        stage="filter",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=[parent_record(ingest_path, out_path, sha256=ingest_sha, schema=ingest_schema)],
        command=command,
    )
    summary = {"samples": filtered.n_samples, "fs_hz": round(filtered.meta["fs_hz"], 6)}
    return StageResult(filtered.name, "filter", out_path, False, summary, data=filtered, sha256=sha)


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
    return [
        filter_run(p, p.parent / "filter.h5", config, force=force, command=command) for p in paths
    ]


def ingest_paths(runs: Sequence[str], workdir: str | Path) -> list[Path]:
    """``W/<run>/ingest.h5`` of each named run; one clear error for the first that is missing."""
    workdir = Path(workdir)
    paths = []
    for name in runs:
        p = run_artifact_path(workdir, name, "ingest")
        if not p.exists():
            known = ", ".join(list_runs(workdir)[:12]) or "none"
            raise InputError(
                f"{p}: no ingest artifact for run '{name}' (runs in {workdir}: {known}); run `hstid ingest` first"
            )
        paths.append(p)
    return paths


def list_runs(workdir: str | Path) -> list[str]:
    """Names of the runs in ``workdir`` that have an ingest artifact."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        return []
    return sorted(p.parent.name for p in workdir.glob("*/ingest.h5"))
