"""hstid: system identification for hydrostatic transmissions (HST) in mobile machines.

Everything the ``hstid`` command does is a function here::

    import hstid
    cfg = hstid.load_config()                     # bundled Valmet 840.2 config
    hstid.ingest_files(["run_09.csv.gz"], "work", cfg)
    hstid.filter_runs(["run_09"], "work")
    run = hstid.read_run("work/run_09/filter.h5")
    run.to_pandas()

Layout: :mod:`hstid.physics` (the transmission), :mod:`hstid.preprocess` (signal
conditioning), :mod:`hstid.io` (files and artifacts), :mod:`hstid.stages` (artifact in,
artifact out), :mod:`hstid.cli` (the command).
"""

from ._version import __version__
from .config import Config, default_config, load_config
from .data import Run
from .errors import ConfigError, HstidError, InputError, LineageError, SchemaError
from .io.artifacts import Artifact, describe, read_artifact, write_artifact
from .stages import StageResult, filter_run, filter_runs, ingest_files, prepare_runs, read_run, results_to_pandas

__all__ = [
    "__version__",
    "Config",
    "default_config",
    "load_config",
    "Run",
    "HstidError",
    "InputError",
    "ConfigError",
    "SchemaError",
    "LineageError",
    "Artifact",
    "describe",
    "read_artifact",
    "write_artifact",
    "StageResult",
    "ingest_files",
    "filter_run",
    "filter_runs",
    "prepare_runs",
    "read_run",
    "results_to_pandas",
]
