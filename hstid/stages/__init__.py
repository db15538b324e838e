"""Stage functions: read an artifact (or raw files), call the numerical core, write an artifact.

Each stage works on one run at a time and keeps no global state, so runs can be spread
over processes or a cluster; the ``*_files``/``*_runs`` functions are plain loops over them.
"""

from .common import StageResult, read_run, results_to_pandas, run_artifact_path
from .filter import filter_run, filter_runs
from .ingest import ingest_files
from .pipeline import prepare_runs

__all__ = [
    "StageResult",
    "read_run",
    "results_to_pandas",
    "run_artifact_path",
    "ingest_files",
    "filter_run",
    "filter_runs",
    "prepare_runs",
]
