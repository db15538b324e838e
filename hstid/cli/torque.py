"""``hstid torque RUN... --workdir W``: ``W/<run>/filter.h5`` -> ``W/<run>/torque.h5``."""

from __future__ import annotations

from typing import Annotated, Optional

import typer

from ..errors import InputError
from ..stages.common import run_artifact_path
from ..stages.filter import list_runs
from ..stages.torque import torque_run
from ._checks import run_folder
from ._common import check_outputs, load_user_config, report_results, run_over, stderr
from ._lock import NoWait
from ._options import WORKDIR, ArtifactConfig, ArtifactForce, JsonOut, Workdir

__all__ = ["torque"]


def torque(
    runs: Annotated[
        Optional[list[str]],
        typer.Argument(
            help="Run names: folders directly in the workdir (a path leaving it is refused); "
            "default: every filtered run in the workdir.",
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
    """Back-calculate the probable torques Td and TL (thesis eqs 6.3, 6.5)."""
    check_outputs(files=[json_file])
    cfg = load_user_config(config) if config else None
    names = (
        list(runs)
        if runs
        else [r for r in list_runs(workdir) if run_artifact_path(workdir, r, "filter").exists()]
    )
    if not names:
        raise InputError(
            f"{workdir}: no filtered runs (run `hstid filter --workdir {workdir}` first)"
        )
    paths = []
    for name in (run_folder(workdir, n).name for n in names):
        p = run_artifact_path(workdir, name, "filter")
        if not p.exists():
            raise InputError(
                f"{p}: no filter artifact for run '{name}'; run `hstid filter {name} --workdir {workdir}` first"
            )
        paths.append(p)
    results = run_over(
        paths, torque_run, "torque", cfg, workdir=workdir, force=force, no_wait=no_wait
    )
    report_results(results, json_file, _summary, "torques for")
    if any(not r.skipped for r in results):
        stderr().print(PROBABLE_TORQUE_CAVEAT, markup=False)


#: What the probable torques contain, printed where their means are.
PROBABLE_TORQUE_CAVEAT = (
    "probable torques (eqs 6.3, 6.5): Td includes the config's pump friction and TL is net of its "
    "motor friction,\nso with frictions unlike the machine's (the thesis's mu_p = 10, mu_m = 5 "
    "N*m*s/rad) TL is not the ground torque and can be negative."
)


def _summary(r) -> str:
    s = r.summary
    return (
        f"mean Td {s['T_d_mean']:.0f} N·m (pump friction {s['pump_friction_mean']:.0f}), "
        f"mean TL {s['T_L_mean']:.0f} N·m (net of motor friction {s['motor_friction_mean']:.0f})"
    )
