"""Track stage: fleet run files -> ``W/<machine>/<run>/track.h5`` per run, then each machine's
parameter series, trends and alarms (:mod:`hstid.fleet.track`).

A fleet file is ``<machine>/<YYYY-MM-DD>_<run>.<ext>``: its folder names the machine and its
name starts with the date. Each machine's runs are prepared (ingest, filter, torque) in a
workdir of its own, ``W/<machine>``, so that two machines' runs of the same name and date do
not collide; other commands keep their ``W/<run>`` layout.

On a scheduler other than serial, each file is a task (:func:`track_file`: ingest, filter,
torque and the flow balance of one run); the trends and alarms are the caller's.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from datetime import date
from pathlib import Path

import numpy as np

from ..config import Config, load_config
from ..configure import efficiency_table_si, hst_params_from_config
from ..errors import InputError
from ..fleet.track import (
    TRACKED,
    AlarmRule,
    FlowTables,
    RunEstimate,
    Trend,
    estimate_flow_balance,
    track_alarm,
)
from ..io.artifacts import file_sha256, parent_record, read_artifact, write_artifact
from ..io.readers import run_name_for
from .common import StageResult, reusable, run_artifact_path, run_of, skip_key
from .pipeline import check_task_files, prepare_runs
from .scheduler import SERIAL, Scheduler, map_tasks

__all__ = [
    "FleetFile",
    "MachineTrack",
    "fleet_file",
    "track_files",
    "track_file",
    "track_run",
    "flow_tables",
]


@dataclass(frozen=True)
class FleetFile:
    """A fleet run file: its machine, date and run name (the file stem)."""

    path: Path
    machine: str
    day: date
    run: str


@dataclass(frozen=True)
class MachineTrack:
    """One machine's tracked series and alarms.

    ``series[parameter]`` is ``[(date, value, std_error), …]`` in date order (runs without an
    estimate left out); ``trends[parameter]`` the weighted trend (None with too few runs);
    ``alarms`` ``[{"parameter", "since", "trend_per_week"}, …]``.
    """

    machine: str
    series: dict[str, list[tuple[str, float, float]]]
    trends: dict[str, Trend | None]
    alarms: list[dict]
    runs: list[StageResult]


def fleet_file(path: str | Path) -> FleetFile:
    """The machine (folder), date (leading ``YYYY-MM-DD``) and run of a fleet file; InputError
    when its name has no date."""
    path = Path(path)
    run = run_name_for(path)
    try:
        day = date.fromisoformat(run[:10])
    except ValueError:
        raise InputError(
            f"{path}: not a fleet run file (<machine>/<YYYY-MM-DD>_<run>.csv): no date in its name"
        ) from None
    machine = path.resolve().parent.name
    return FleetFile(path, machine, day, run)


def flow_tables(config: Config) -> FlowTables:
    """The config's volumetric-efficiency tables in SI (Tables 6.1, 6.2)."""
    return FlowTables(
        *efficiency_table_si(config.efficiency.volumetric_pump),
        *efficiency_table_si(config.efficiency.volumetric_motor),
    )


def hose_compliance(config: Config) -> float:
    """The hose's V/β [m³/Pa] of the config (eq 6.1, §6.2)."""
    params = hst_params_from_config(config)
    return params.V / params.beta


def track_run(
    torque_path: Path,
    out_path: Path,
    config: Config,
    run: str,
    *,
    force: bool = False,
    command: str | None = None,
) -> tuple[StageResult, RunEstimate]:
    """The flow-balance estimate of ``run``'s torque artifact, reused from ``out_path`` when it
    is intact, of that run and made from that artifact as it is now. The artifact holds one
    dataset per parameter: ``[value, std_error]`` in its unit."""
    sha = file_sha256(torque_path)
    key = skip_key(torque_sha256=sha, config=config.section_hash("efficiency", "hose"))
    art = reusable(out_path, "track", key, run=run, parents={torque_path: sha}, force=force)
    if art is not None:
        a = art.attrs
        est = RunEstimate(
            {k: _real(v) for k, v in a["values"].items()},
            {k: _real(v) for k, v in a["std_errors"].items()},
            _real(a["correlation"]),
            a["n_steady"],
            a["steady_fraction"],
            a["n_transient"],
        )
        return StageResult(a["run"], "track", out_path, True, {}), est
    torque = read_artifact(torque_path, "torque")
    run = run_of(torque)
    s = run.signals
    est = estimate_flow_balance(
        s["D_p"],
        s["D_m"],
        s["omega_p"],
        s["omega_m"],
        s["dp"],
        run.fs,
        flow_tables(config),
        compliance=hose_compliance(config),
    )
    attrs = {
        "run": run.name,
        "skip_key": key,
        "values": est.values,
        "std_errors": est.std_errors,
        "units": TRACKED,
        "correlation": est.correlation,
        "n_steady": est.n_steady,
        "steady_fraction": est.steady_fraction,
        "n_transient": est.n_transient,
    }
    parent = parent_record(torque_path, out_path, sha256=sha, schema=torque.schema)
    write_artifact(
        out_path,
        stage="track",
        datasets={
            k: (np.array([est.values[k], est.std_errors[k]]), unit) for k, unit in TRACKED.items()
        },
        attrs=attrs,
        config=config,
        parents=[parent],
        command=command,
    )
    return StageResult(run.name, "track", out_path, False, {}), est


def track_files(
    files: Sequence[str | Path],
    workdir: str | Path,
    config: Config | None = None,
    *,
    parameters: Sequence[str] = tuple(TRACKED),
    rule: AlarmRule = AlarmRule(),
    force: bool = False,
    command: str | None = None,
    on_run: Callable[[str], None] | None = None,
    scheduler: Scheduler = SERIAL,
) -> list[MachineTrack]:
    """Estimate every fleet file's parameters and each machine's trends and alarms, in machine
    order; the per-run work on ``scheduler`` (serial: machine by machine, each machine's files
    read and checked before its artifacts are written). ``on_run`` is called as each run is
    prepared."""
    config = config or load_config()
    unknown = [p for p in parameters if p not in TRACKED]
    if unknown:
        raise InputError(f"unknown parameter {unknown[0]!r}; tracked: {', '.join(TRACKED)}")
    by_machine: dict[str, list[FleetFile]] = {}
    for f in map(fleet_file, files):
        by_machine.setdefault(f.machine, []).append(f)
    if scheduler != SERIAL:
        return _tracked_on(
            scheduler, by_machine, workdir, config, parameters, rule, force, command, on_run
        )
    out = []
    for machine in sorted(by_machine):
        items = sorted(by_machine[machine], key=lambda f: (f.day, f.run))
        sub = Path(workdir) / machine
        prepare_runs(
            [f.path for f in items],
            sub,
            config,
            through="torque",
            force=force,
            command=command,
            on_run=on_run,
        )
        done = [_track_prepared(sub, f.run, config, force, command) for f in items]
        out.append(_machine_track(machine, items, done, parameters, rule))
    return out


def track_file(
    item: FleetFile,
    *,
    workdir: str | Path,
    config: Config,
    force: bool = False,
    command: str | None = None,
) -> tuple[StageResult, RunEstimate]:
    """One fleet file's task: ingest, filter and torque into ``W/<machine>``, then the flow
    balance (:func:`track_run`)."""
    sub = Path(workdir) / item.machine
    prepare_runs([item.path], sub, config, through="torque", force=force, command=command)
    return _track_prepared(sub, item.run, config, force, command)


def _track_prepared(sub: Path, run: str, config, force, command) -> tuple[StageResult, RunEstimate]:
    """:func:`track_run` of a run whose torque artifact is in the machine's workdir ``sub``."""
    return track_run(
        run_artifact_path(sub, run, "torque"),
        run_artifact_path(sub, run, "track"),
        config,
        run,
        force=force,
        command=command,
    )


def _tracked_on(
    scheduler, by_machine, workdir, config, parameters, rule, force, command, on_run
) -> list[MachineTrack]:
    """:func:`track_files` with a task per file (:func:`track_file`) on ``scheduler``."""
    machines = sorted(by_machine)
    items = [f for m in machines for f in sorted(by_machine[m], key=lambda f: (f.day, f.run))]
    for m in machines:
        check_task_files([f.path for f in by_machine[m]])
    done = map_tasks(
        scheduler,
        track_file,
        items,
        on_done=None if on_run is None else lambda k: on_run(items[k].run),
        workdir=workdir,
        config=config,
        force=force,
        command=command,
    )
    out, start = [], 0
    for m in machines:
        n = len(by_machine[m])
        out.append(
            _machine_track(m, items[start : start + n], done[start : start + n], parameters, rule)
        )
        start += n
    return out


def _real(value) -> float:
    """A number read back from an artifact's JSON attributes, where NaN is stored as null."""
    return float("nan") if value is None else float(value)


def _machine_track(machine, items, done, parameters, rule: AlarmRule) -> MachineTrack:
    """Series, trends and alarms of one machine from its runs' estimates."""
    start = min(f.day for f in items)
    series, trends, alarms = {}, {}, []
    for p in parameters:
        rows = [(f, e.values[p], e.std_errors[p]) for f, (_, e) in zip(items, done) if e.has(p)]
        series[p] = [(f.day.isoformat(), v, s) for f, v, s in rows]
        weeks = [(f.day - start).days / 7.0 for f, _, _ in rows]
        trend, first = track_alarm(p, weeks, [v for _, v, _ in rows], [s for _, _, s in rows], rule)
        trends[p] = trend
        if first is not None:
            alarms.append(
                {"parameter": p, "since": series[p][first][0], "trend_per_week": trend.slope}
            )
    return MachineTrack(machine, series, trends, alarms, [r for r, _ in done])
