"""What every stage shares: where artifacts live, skip keys, verified reuse, results,
reading a run back."""

from __future__ import annotations

import os
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._version import __version__
from ..config import Config, canonical_hash, config_from_json, load_config
from ..data import SIGNAL_UNITS, TORQUE_UNITS, Run
from ..errors import ConfigError, HstidError, SchemaError
from ..io.artifacts import Artifact, read_artifact, read_header, refuse_newer_schema

__all__ = [
    "StageResult",
    "run_artifact_path",
    "skip_key",
    "keyed_path",
    "is_up_to_date",
    "reusable",
    "notice",
    "read_parent_header",
    "recorded_config",
    "read_run",
    "run_of",
    "results_to_pandas",
    "speed_reading_rates",
]


@dataclass(frozen=True)
class StageResult:
    """What one stage did for one run.

    Attributes
    ----------
    run : str
    stage : str
    path : Path
        The artifact written (or found up to date).
    skipped : bool
        True if the artifact was up to date and nothing was recomputed.
    summary : dict
        Stage-specific numbers for the printed table and ``--json``.
    data : Run, optional
        The run just computed, kept in memory so that the next stage of a pipeline need not
        read it back (None when skipped).
    sha256 : str
        SHA-256 of the artifact just written, for the next stage's lineage ("" when skipped
        or not known).
    """

    run: str
    stage: str
    path: Path
    skipped: bool
    summary: dict[str, Any] = field(default_factory=dict)
    data: Run | None = field(default=None, repr=False, compare=False)
    sha256: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "run": self.run,
            "stage": self.stage,
            "path": str(self.path),
            "skipped": self.skipped,
            **self.summary,
        }


def results_to_pandas(results: list[StageResult]):
    """Stage results as a DataFrame, one row per run."""
    import pandas as pd  # 0.6 s to import: paid only by a caller that asks for a DataFrame

    return pd.DataFrame([r.to_dict() for r in results])


def run_artifact_path(workdir: str | Path, run: str, stage: str) -> Path:
    """``WORKDIR/<run>/<stage>.h5``."""
    return Path(workdir) / run / f"{stage}.h5"


def speed_reading_rates(config: Config) -> dict[str, float]:
    """The rates [Hz] at which new ωp and ωm readings arrive (``[filter.channels]``'s
    ``hold_rate_hz``), by state name: what the observer reads the held speeds at (§5.2.3)."""
    return {
        "omega_p": config.filter.channels.n_p.hold_rate_hz,
        "omega_m": config.filter.channels.n_m.hold_rate_hz,
    }


def skip_key(**inputs: Any) -> str:
    """Hash of everything a stage's output depends on (input hashes, config sections, options,
    hstid version). Equal keys mean the stored artifact can be reused."""
    return canonical_hash({"hstid_version": __version__, **inputs})


def is_up_to_date(path: Path, stage: str, key: str) -> bool:
    """True if ``path`` is an intact ``stage`` artifact recorded with skip key ``key`` (see
    :func:`reusable`, which also checks its run and parents)."""
    return reusable(path, stage, key) is not None


#: Hex digits of a producer key in the name of an artifact written beside another producer's.
PRODUCER_KEY_LENGTH = 12


def keyed_path(path: Path, stage: str, producer: str) -> Path:
    """Where a ``stage`` artifact of the call identified by ``producer`` is written.

    ``producer`` hashes what the call is, not what its inputs hold: the scored runs, the
    training runs, the settings and options (a re-ingested run with new content is the same
    producer, and its artifact is remade in place). ``path`` is returned unless it holds an
    intact ``stage`` artifact recorded with another ``producer_key``; then
    ``<stem>-<producer head><suffix>`` beside it, so that no call replaces the results of
    another. An artifact without a producer key, or that cannot be read as a ``stage``
    artifact, is replaced as before (the stage recomputes it)."""
    path = Path(path)
    if not os.path.lexists(path):
        return path
    try:
        recorded = read_header(path, stage).attrs.get("producer_key")
    except HstidError:
        return path
    if recorded is None or recorded == producer:
        return path
    return path.with_name(f"{path.stem}-{producer[:PRODUCER_KEY_LENGTH]}{path.suffix}")


def rebuilt_or_none(art: Artifact, rebuild: Callable[[Artifact], Any], what: str) -> Any:
    """``rebuild(art)`` of a verified artifact; None (and a notice) if ``what`` (e.g. "a complete
    fit") cannot be rebuilt from what it holds, so that the stage computes it again."""
    try:
        return rebuild(art)
    except HstidError as exc:
        notice(f"{exc}; recomputing")
    except (KeyError, IndexError, TypeError, ValueError, AttributeError) as exc:
        notice(f"{art.path}: does not hold {what} ({type(exc).__name__}: {exc}); recomputing")
    return None


def notice(message: str) -> None:
    """One line on stderr: something in the workdir is not as it was written, and what is done about it."""
    print(f"hstid: {message}", file=sys.stderr, flush=True)


def reusable(
    path: Path,
    stage: str,
    key: str,
    *,
    run: str | None = None,
    train: Sequence[str] | None = None,
    parents: Mapping[Path, str] | None = None,
    parents_fresh: bool = False,
    force: bool = False,
    say: Callable[[str], None] | None = None,
) -> Artifact | None:
    """The artifact at ``path``, read and verified, if it may be reused; else None (recompute).

    Reused only if it is an intact ``stage`` artifact (its content matches the digest recorded
    when it was written), of ``run`` (attribute ``run``) or trained on ``train``, recorded with
    skip key ``key``, and each recorded parent that is one of ``parents`` (path -> its SHA-256
    now) has that hash. An artifact found damaged, edited, of another run, or whose parent
    changed is recomputed and :func:`notice` says so (a parent that changed is not announced
    when ``parents_fresh``: this process has just recomputed it); a skip key that differs
    (another config, another source) is recomputed silently, as is any artifact under
    ``force``. ``say`` receives the notice instead of :func:`notice` (a caller that may yet
    fail on the parent then shows only its error).

    Raises
    ------
    SchemaError
        The artifact is of a schema newer than this hstid reads: it is never overwritten,
        not even with ``force``.
    """
    if not os.path.lexists(path):
        return None
    refuse_newer_schema(path)
    if force:
        return None
    say = say or notice
    try:
        art = read_artifact(path, stage)
    except HstidError as exc:
        say(f"{exc}; recomputing")
        return None
    problem = _not_of(art, run, train) or _changed_parent(
        art, parents or {}, announce=not parents_fresh
    )
    if problem:
        say(f"{path}: {problem}; recomputing")
        return None
    if art.attrs.get("skip_key") != key:
        return None
    return art


def _not_of(art: Artifact, run: str | None, train: Sequence[str] | None) -> str:
    """Why ``art`` is not the artifact of ``run`` / trained on ``train`` ("" if it is)."""
    if run is not None and art.attrs.get("run") != run:
        return f"holds run {art.attrs.get('run')!r}, not {run!r}"
    if train is not None and art.attrs.get("train") != list(train):
        return f"was trained on {art.attrs.get('train')!r}, not {list(train)!r}"
    return ""


def _changed_parent(art: Artifact, parents: Mapping[Path, str], *, announce: bool) -> str:
    """Which recorded parent of ``art`` that is one of ``parents`` has another hash now ("" if
    none, or if ``announce`` is False: the skip key, which holds the parents' hashes, then
    tells the artifact is out of date)."""
    for record in art.parents:
        where = record.resolve(art.path)
        for known, sha in parents.items():
            if _same_file(where, known) and sha != record.sha256:
                return f"parent {record.path} changed since it was written" if announce else ""
    return ""


def _same_file(a: Path, b: Path) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def read_parent_header(path: Path, stage: str, run: str | None = None) -> Artifact:
    """The header of the parent artifact a stage reads: of ``stage``, and of ``run`` (default:
    the name of its folder, ``W/<run>/<stage>.h5``); :class:`SchemaError` naming the file
    otherwise, so that another run's artifact is never read in its place."""
    head = read_header(path, stage)
    run = Path(os.path.abspath(path)).parent.name if run is None else run
    if head.attrs.get("run") != run:
        raise SchemaError(
            f"{path}: holds run {head.attrs.get('run')!r}, not {run!r} (an artifact of another "
            f"run); make it again from run {run!r}'s file"
        )
    return head


#: Stages whose artifacts are time series of one run.
RUN_STAGES = {"ingest": SIGNAL_UNITS, "filter": SIGNAL_UNITS, "torque": TORQUE_UNITS}


def recorded_config(head: Artifact) -> Config:
    """The config an artifact was made with, for the next stage when the user names none."""
    if not head.config_json:
        return load_config()
    try:
        return config_from_json(head.config_json, source=str(head.path))
    except ConfigError as exc:
        raise ConfigError(
            f"{exc} (the config recorded in the artifact is not valid for hstid {__version__}; pass --config)"
        ) from None


def read_run(path: str | Path) -> Run:
    """Read an ingest, filter or torque artifact back as a :class:`~hstid.data.Run` (refused
    if edited or damaged since it was written)."""
    return run_of(read_artifact(path))


def run_of(art: Artifact) -> Run:
    """An ingest, filter or torque artifact read with its arrays, as a :class:`~hstid.data.Run`."""
    path = art.path
    if art.stage not in RUN_STAGES:
        raise SchemaError(
            f"{path}: is a '{art.stage}' artifact, expected one of {', '.join(RUN_STAGES)}"
        )
    missing = [k for k in ("t", *RUN_STAGES[art.stage]) if k not in art.datasets]
    if missing:
        raise SchemaError(
            f"{path}: has no dataset '{missing[0]}' "
            f"(a '{art.stage}' artifact holds t, {', '.join(RUN_STAGES[art.stage])})"
        )
    if not isinstance(art.attrs.get("run"), str):
        raise SchemaError(f"{path}: has no run name (attribute 'run')")
    signals = {k: art.datasets[k] for k in RUN_STAGES[art.stage]}
    return Run(art.attrs["run"], art.datasets["t"], signals, dict(art.attrs))
