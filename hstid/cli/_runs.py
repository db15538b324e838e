"""The front of the pipeline commands (fit, greybox, validate, discover): the runs prepared
through the torque stage, with a progress bar."""

from __future__ import annotations

from ..stages.pipeline import chain_runs, prepare_runs_on
from ..stages.scheduler import SERIAL
from ._common import command_line, detail, progress

__all__ = ["prepare_torque_runs"]


def prepare_torque_runs(files, workdir, cfg, force=False, scheduler=SERIAL):
    """Ingest, filter and back-calculate the torques of every file with a progress bar, on
    ``scheduler`` (artifacts reused when up to date, each said with ``--verbose``); the stage
    chains and the torque runs by name."""
    with progress(len(files), "ingest, filter, torques") as advance:
        chains = prepare_runs_on(
            scheduler,
            files,
            workdir,
            cfg,
            through="torque",
            force=force,
            command=command_line(),
            on_run=lambda _r: advance(),
        )
    for chain in chains:
        for result in chain:
            detail(f"{result.run}: {'reused' if result.skipped else 'wrote'} {result.path}")
    return chains, chain_runs(chains, "torque")
