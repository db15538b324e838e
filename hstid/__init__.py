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

Layout: :mod:`hstid.physics` (the transmission's equations and compiled kernels),
:mod:`hstid.conditioning` (signal conditioning), :mod:`hstid.estimators` (black-box and
Kalman estimators), :mod:`hstid.complete` (the complete model, its observer and discovery),
:mod:`hstid.validation` (metrics and residual tests), :mod:`hstid.io` (files and artifacts),
:mod:`hstid.stages` (artifact in, artifact out), :mod:`hstid.cli` (the command).
"""

from . import _numba_cache
from ._version import __version__

# Before any module of hstid imports numba: a cache folder for the compiled kernels where
# the package's own and numba's user cache cannot be written.
_numba_cache.install()

#: Public name -> module that defines it; imported on first use (PEP 562), so that
#: ``import hstid`` and ``hstid --help`` do not load scipy, numba, torch.
_LAZY = {
    "Config": "config",
    "default_config": "config",
    "load_config": "config",
    "Run": "data",
    "ConfigError": "errors",
    "HstidError": "errors",
    "InputError": "errors",
    "LineageError": "errors",
    "SchemaError": "errors",
    "Artifact": "io.artifacts",
    "describe": "io.artifacts",
    "read_artifact": "io.artifacts",
    "write_artifact": "io.artifacts",
    "StageResult": "stages",
    "filter_run": "stages",
    "filter_runs": "stages",
    "ingest_files": "stages",
    "prepare_runs": "stages",
    "read_run": "stages",
    "results_to_pandas": "stages",
    "FitReport": "stages.fit",
    "fit_torque_models": "stages.fit",
    "CompleteModel": "complete.model",
    "estimate_complete_model": "complete.model",
    "validate_runs": "complete.model",
    "IoOrders": "stages.iofit",
    "io_fit": "stages.iofit",
    "torque_run": "stages.torque",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib  # only on first use: `import hstid` loads none of the numerics

        value = getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'hstid' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))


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
