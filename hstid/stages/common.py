"""What every stage shares: where artifacts live, skip keys, results, reading a run back."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .._version import __version__
from ..config import Config, canonical_hash, config_from_json, load_config
from ..data import SIGNAL_UNITS, TORQUE_UNITS, Run
from ..errors import ConfigError, SchemaError
from ..io.artifacts import Artifact, read_artifact, read_header

__all__ = ["StageResult", "run_artifact_path", "skip_key", "is_up_to_date", "recorded_config", "read_run", "results_to_pandas"]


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
        return {"run": self.run, "stage": self.stage, "path": str(self.path), "skipped": self.skipped, **self.summary}


def results_to_pandas(results: list[StageResult]):
    """Stage results as a DataFrame, one row per run."""
    import pandas as pd

    return pd.DataFrame([r.to_dict() for r in results])


def run_artifact_path(workdir: str | Path, run: str, stage: str) -> Path:
    """``WORKDIR/<run>/<stage>.h5``."""
    return Path(workdir) / run / f"{stage}.h5"


def skip_key(**inputs: Any) -> str:
    """Hash of everything a stage's output depends on (input hashes, config sections, options,
    hstid version). Equal keys mean the stored artifact can be reused."""
    return canonical_hash({"hstid_version": __version__, **inputs})


def is_up_to_date(path: Path, stage: str, key: str) -> bool:
    """True if ``path`` is a readable ``stage`` artifact recorded with skip key ``key``."""
    if not path.exists():
        return False
    try:
        head = read_header(path, stage)
    except (SchemaError, OSError, ValueError):
        return False
    return head.attrs.get("skip_key") == key


#: Stages whose artifacts are time series of one run.
RUN_STAGES = {"ingest": SIGNAL_UNITS, "filter": SIGNAL_UNITS, "torque": TORQUE_UNITS}


def recorded_config(head: Artifact) -> Config:
    """The config an artifact was made with, for the next stage when the user names none."""
    if not head.config_json:
        return load_config()
    try:
        return config_from_json(head.config_json, source=str(head.path))
    except ConfigError as exc:
        raise ConfigError(f"{exc} (the config recorded in the artifact is not valid for hstid {__version__}; pass --config)") from None


def read_run(path: str | Path) -> Run:
    """Read an ingest, filter or torque artifact back as a :class:`~hstid.data.Run`."""
    art = read_artifact(path)
    if art.stage not in RUN_STAGES:
        raise SchemaError(f"{path}: is a '{art.stage}' artifact, expected one of {', '.join(RUN_STAGES)}")
    signals = {k: art.datasets[k] for k in RUN_STAGES[art.stage]}
    return Run(art.attrs["run"], art.datasets["t"], signals, dict(art.attrs))
