"""hstid: system identification for hydrostatic transmissions (HST) in mobile machines.

Everything the ``hstid`` command does is a function here::

    import hstid
    cfg = hstid.load_config()                     # bundled Valmet 840.2 config
    hstid.ingest_files(["run_09.csv.gz"], "work", cfg)
    hstid.filter_runs(["run_09"], "work")
    run = hstid.read_run("work/run_09/filter.h5")
    run.to_pandas()

    # the whole chain of ``hstid fit`` and ``hstid validate``
    chains = hstid.prepare_runs(files, "work", cfg, through="torque")
    runs = {c[2].run: hstid.read_run(c[2].path) for c in chains}
    report = hstid.fit_torque_models(runs, cfg)            # report.to_pandas()
    model = hstid.estimate_complete_model(runs, cfg)       # model.result.to_pandas()
    scores = hstid.validate_runs(model, runs)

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
from .stages.fit import FitReport, fit_torque_models
from .stages.greybox import CompleteModel, estimate_complete_model, validate_runs
from .stages.iofit import IoOrders, io_fit
from .stages.torque import torque_run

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
    "torque_run",
    "FitReport",
    "fit_torque_models",
    "CompleteModel",
    "estimate_complete_model",
    "validate_runs",
    "IoOrders",
    "io_fit",
]
