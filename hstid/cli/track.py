"""``hstid track FILE... --workdir W [--scheduler S] [--json FILE] [--plots DIR] [--parameters N,...]``:
each fleet run's wear-sensitive parameters (the flow balance of thesis eqs 3.8, 3.15), each
machine's trend per week and the alarms of the rule printed with them; a PNG per machine."""

from __future__ import annotations

from datetime import date
from pathlib import Path
from typing import Annotated, Optional

import numpy as np
import typer
from rich.table import Table

from ..fleet.track import TRACKED, AlarmRule
from ..stages.scheduler import parse_scheduler
from ..stages.track import MachineTrack, track_files
from ._common import (
    check_outputs,
    command_line,
    load_user_config,
    print_table,
    progress,
    split_names,
    stderr,
    stdout,
    write_json,
)
from ._lock import NoWait, writing_into
from ._options import WORKDIR, Config, SchedulerOption, Workdir

__all__ = ["track"]


def track(
    files: Annotated[
        list[Path],
        typer.Argument(
            help="Fleet run files <machine>/<YYYY-MM-DD>_<run>.csv (hstid simulate --campaign "
            "fleet): the folder names the machine, the name starts with the date.",
            show_default=False,
            metavar="FILE",
        ),
    ],
    workdir: Workdir = WORKDIR,
    config: Config = None,
    json_file: Annotated[
        Optional[Path],
        typer.Option(
            "--json",
            metavar="FILE",
            help="Write {machines: {ID: {alarms: [{parameter, since, trend_per_week}], params: "
            "{NAME: [[date, value, std_error], ...]}}}, trends, rule, units} to FILE; '-': stdout.",
        ),
    ] = None,
    plots: Annotated[
        Optional[Path],
        typer.Option(
            "--plots",
            metavar="DIR",
            help="Folder for the PNG per machine (series, error bars, trend); default: W/track.",
        ),
    ] = None,
    parameters: Annotated[
        Optional[str],
        typer.Option(
            "--parameters",
            metavar="NAME[,NAME...]",
            help=f"Parameters to track, comma-separated: {', '.join(TRACKED)}; default: all.",
        ),
    ] = None,
    force: Annotated[
        bool,
        typer.Option(
            "--force",
            help="Recompute even where the artifacts (ingest, filter, torque, track) are up to date.",
        ),
    ] = False,
    no_wait: NoWait = False,
    scheduler: SchedulerOption = "serial",
) -> None:
    """Track each machine's pump efficiency, leakage and swashplate lag run by run and alarm on a drift."""
    check_outputs(folders=[workdir, plots], files=[json_file])
    where = parse_scheduler(scheduler)
    cfg = load_user_config(config) if config else None
    names = split_names(parameters, "a parameter would count double") or list(TRACKED)
    rule = AlarmRule()
    with writing_into(workdir, no_wait):
        with progress(len(files), "ingest, filter, torques, flow balance") as advance:
            machines = track_files(
                files,
                workdir,
                cfg,
                parameters=names,
                rule=rule,
                force=force,
                command=command_line(),
                on_run=lambda _r: advance(),
                scheduler=where,
            )
        _print(machines, rule)
        plot_dir = plots or Path(workdir) / "track"
        for m in machines:
            _figure(plot_dir / f"{m.machine}.png", m)
    if json_file is not None:
        write_json(json_file, _report(machines, rule))
    stderr().print(f"plots: {plot_dir} ({len(machines)} PNG)", markup=False)


def _report(machines: list[MachineTrack], rule: AlarmRule) -> dict:
    return {
        "machines": {
            m.machine: {
                "alarms": m.alarms,
                "params": {p: [list(row) for row in rows] for p, rows in m.series.items()},
            }
            for m in machines
        },
        "trends": {
            m.machine: {p: None if t is None else _trend(t) for p, t in m.trends.items()}
            for m in machines
        },
        "rule": rule.describe(),
        "units": TRACKED,
    }


def _trend(t) -> dict:
    return {
        "slope_per_week": t.slope,
        "slope_se": t.slope_se,
        "change": t.change,
        "scatter": t.scatter,
        "runs": t.n,
    }


def _print(machines: list[MachineTrack], rule: AlarmRule) -> None:
    table = Table(title="trend per week ± standard error (alarm: *)")
    table.add_column("machine")
    params = list(machines[0].series) if machines else []
    for p in params:
        table.add_column(p, justify="right")
    table.add_column("alarms")
    for m in machines:
        alarmed = {a["parameter"]: a["since"] for a in m.alarms}
        cells = []
        for p in params:
            t = m.trends[p]
            star = " *" if p in alarmed else ""
            cells.append("—" if t is None else f"{t.slope:.3g} ± {t.slope_se:.2g}{star}")
        text = ", ".join(f"{p} since {d}" for p, d in alarmed.items()) or "none"
        table.add_row(m.machine, *cells, text)
    out = stdout()
    print_table(table, out)
    out.print(f"rule: {rule.describe()}", markup=False)


def _figure(path: Path, m: MachineTrack) -> Path:
    """The machine's series with error bars and each trend, one panel per parameter."""
    # Imported here: matplotlib takes about a second to load, paid only when plotting.
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = list(m.series)
    fig, axes = plt.subplots(len(params), 1, figsize=(8, 3 * len(params)), squeeze=False)
    for ax, p in zip(axes[:, 0], params):
        rows = m.series[p]
        if rows:
            days = [date.fromisoformat(d) for d, _, _ in rows]
            weeks = np.array([(d - days[0]).days / 7.0 for d in days])
            ax.errorbar(weeks, [v for _, v, _ in rows], [s for _, _, s in rows], fmt="o")
            t = m.trends[p]
            if t is not None:
                ax.plot(weeks, t.intercept + t.slope * weeks, label=f"{t.slope:.3g}/week")
                ax.legend(fontsize=8)
        alarmed = any(a["parameter"] == p for a in m.alarms)
        ax.set_title(f"{m.machine}: {p}{' (alarm)' if alarmed else ''}", fontsize=10)
        ax.set_xlabel("weeks since the first run")
        ax.set_ylabel(f"{p} [{TRACKED[p]}]")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
