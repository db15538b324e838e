"""``hstid filter RUN... --workdir W``: ``W/<run>/ingest.h5`` -> ``W/<run>/filter.h5``."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ..errors import InputError
from ..stages.filter import filter_run, ingest_paths, list_runs
from ._checks import run_folder
from ._common import check_outputs, load_user_config, report_results, run_over
from ._lock import NoWait
from ._options import WORKDIR, ArtifactConfig, ArtifactForce, JsonOut, Workdir

__all__ = ["filter_command"]


def filter_command(
    runs: Annotated[
        Optional[list[str]],
        typer.Argument(
            help="Run names (run_01 …): folders directly in the workdir (a path leaving it is "
            "refused); default: every ingested run in the workdir.",
            show_default=False,
            metavar="RUN",
        ),
    ] = None,
    workdir: Workdir = WORKDIR,
    config: ArtifactConfig = None,
    force: ArtifactForce = False,
    json_file: JsonOut = None,
    no_wait: NoWait = False,
) -> None:
    """Zero-phase Butterworth per channel, decimate and trim (thesis Appendix C.1, C.3)."""
    check_outputs(files=[json_file])
    cfg = load_user_config(config) if config else None
    names = list(runs) if runs else list_runs(workdir)
    if not names:
        raise InputError(
            f"{workdir}: no ingested runs (run `hstid ingest FILE... --workdir {workdir}` first)"
        )
    paths = ingest_paths([run_folder(workdir, n).name for n in names], workdir)
    results = run_over(
        paths, filter_run, "filter", cfg, workdir=workdir, force=force, no_wait=no_wait
    )
    report_results(
        results,
        json_file,
        lambda r: f"{r.summary['samples']} samples at {r.summary['fs_hz']:g} Hz",
        "filtered",
    )
