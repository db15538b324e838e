"""``hstid simulate``: write the thesis's test campaign, or a fleet, from the virtual forwarder.

Thin by design: parse options, call :func:`hstid.virtual.make_campaign` (``--campaign thesis``)
or :func:`hstid.virtual.make_fleet` (``--campaign fleet``), print a summary.
User mistakes raise :class:`~hstid.errors.HstidError` subclasses; the CLI maps them to exit codes.
"""

from __future__ import annotations

import enum
import os
import time
from pathlib import Path
from typing import Annotated

import typer

from ..config import load_config
from ..errors import InputError
from ..physics.effects import parse_effects
from ..virtual import OutputFormat, load_settings, make_campaign, make_fleet
from ._common import check_outputs, progress, stdout

__all__ = ["simulate", "Campaign", "NmShaft"]


class Campaign(str, enum.Enum):
    """Campaigns the simulator knows."""

    thesis = "thesis"
    fleet = "fleet"


class NmShaft(str, enum.Enum):
    """Which shaft the ``n_m`` column measures."""

    motor = "motor"
    drive_shaft = "drive_shaft"


def simulate(
    out: Annotated[
        Path,
        typer.Option(
            "--out", metavar="DIR", help="Output folder for the runs and truth.h5, anywhere."
        ),
    ],
    campaign: Annotated[
        Campaign,
        typer.Option(
            "--campaign",
            help="thesis: the test plan of §5.2.2; fleet: many drawn machines, dated runs, wear.",
        ),
    ] = Campaign.thesis,
    machines: Annotated[
        int | None,
        typer.Option("--machines", min=1, metavar="N", help="Machines of the fleet (fleet only)."),
    ] = None,
    weeks: Annotated[
        int | None,
        typer.Option("--weeks", min=1, metavar="W", help="Weeks the fleet logs (fleet only)."),
    ] = None,
    runs_per_week: Annotated[
        int | None,
        typer.Option(
            "--runs-per-week",
            min=1,
            metavar="K",
            help="Runs a machine logs a week, one a weekday (fleet only; default 2).",
        ),
    ] = None,
    effect: Annotated[
        list[str] | None,
        typer.Option(
            "--effect",
            metavar="NAME[:PARAM=VALUE,...]",
            help="Hidden effect NAME[:param=value,...]; repeatable.",
        ),
    ] = None,
    seed: Annotated[
        int,
        typer.Option(
            "--seed", min=0, metavar="N", help="Random seed (>= 0): same seed, same files."
        ),
    ] = 0,
    fmt: Annotated[
        OutputFormat, typer.Option("--format", help="File format of the runs.")
    ] = OutputFormat.csv,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config", metavar="FILE", help="Machine config TOML (default: bundled Valmet 840.2)."
        ),
    ] = None,
    settings: Annotated[
        Path | None,
        typer.Option(
            "--settings", metavar="FILE", help="Virtual forwarder settings TOML (default: bundled)."
        ),
    ] = None,
    n_m_shaft: Annotated[
        NmShaft, typer.Option("--n-m-shaft", help="n_m column: motor or drive-shaft speed.")
    ] = NmShaft.motor,
    duration_scale: Annotated[
        float,
        typer.Option(
            "--duration-scale", metavar="FACTOR", help="Scale every run's duration (quick runs)."
        ),
    ] = 1.0,
    run: Annotated[
        list[str] | None,
        typer.Option("--run", metavar="RUN", help="Simulate only this run (repeatable)."),
    ] = None,
    plant_variation: Annotated[
        float | None,
        typer.Option(
            "--plant-variation",
            min=0.0,
            metavar="SCALE",
            help="Draw the plant around the nominal one at this scale with --seed (0: nominal; 1: the "
            "documented ranges; default 0, a fleet's [fleet] plant_variation).",
        ),
    ] = None,
    compress: Annotated[
        bool,
        typer.Option(
            "--compress",
            help="zlib-compress the .mat file (smaller, several times slower to write).",
        ),
    ] = False,
    jobs: Annotated[
        int,
        typer.Option(
            "--jobs",
            min=0,
            metavar="N",
            help="Runs simulated and files written at once (threads); 0: one per CPU. The files do "
            "not depend on it.",
        ),
    ] = 0,
) -> None:
    """Simulate the virtual forwarder's test campaign and write it in an ingest format plus truth.h5.

    With --campaign fleet: drawn machines, their dated runs, slow wear on some, fleet.json.
    """
    check_outputs(folders=[out])
    effects = parse_effects(effect or [])
    if duration_scale <= 0:
        raise InputError(f"--duration-scale must be positive, got {duration_scale}")
    plant = load_settings(settings)
    jobs = jobs or os.cpu_count() or 1
    _check_fleet_options(campaign, machines=machines, weeks=weeks, per_week=runs_per_week, run=run)
    if campaign is Campaign.fleet:
        _simulate_fleet(
            load_config(config),
            plant,
            out,
            machines=machines,
            weeks=weeks,
            runs_per_week=2 if runs_per_week is None else runs_per_week,
            seed=seed,
            effects=effects,
            fmt=fmt,
            n_m_shaft=n_m_shaft.value,
            duration_scale=duration_scale,
            plant_variation=plant_variation,
            jobs=jobs,
        )
        return
    names = [r.name for r in plant.campaign.runs]
    _check_run_names(run or [], names, campaign.value)
    n_runs = len(set(run)) if run else len(names)
    n_files = 1 if fmt is OutputFormat.mat else n_runs
    start = time.perf_counter()
    with progress(2 * n_runs + n_files, f"simulate and write ({fmt.value})") as advance:
        result = make_campaign(
            load_config(config),
            plant,
            out,
            campaign=campaign.value,
            effects=effects,
            seed=seed,
            fmt=fmt,
            n_m_shaft=n_m_shaft.value,
            duration_scale=duration_scale,
            runs=run or None,
            plant_variation=plant_variation or 0.0,
            compress_mat=compress,
            jobs=jobs,
            on_progress=lambda what: advance(n_runs if what == "truth" else 1),
        )
    _print_summary(result, effects, out, time.perf_counter() - start)


def _check_fleet_options(campaign: Campaign, *, machines, weeks, per_week, run) -> None:
    """Refuse fleet options without ``--campaign fleet``, and a fleet without its size or with
    ``--run``."""
    options = {"--machines": machines, "--weeks": weeks, "--runs-per-week": per_week}
    if campaign is not Campaign.fleet:
        given = [name for name, value in options.items() if value is not None]
        if given:
            raise InputError(f"{given[0]} is an option of --campaign fleet only")
        return
    missing = [name for name in ("--machines", "--weeks") if options[name] is None]
    if missing:
        raise InputError(f"--campaign fleet needs {missing[0]}")
    if run:
        raise InputError("--run is for --campaign thesis; a fleet draws its runs from the plan")


def _simulate_fleet(config, plant, out: Path, *, machines: int, weeks: int, **options) -> None:
    """Simulate and write a fleet with a progress bar, then print its summary."""
    n_runs = weeks * options["runs_per_week"]
    start = time.perf_counter()
    # A machine's truth file counts as much as its runs: it holds all their true series.
    with progress(machines * 3 * n_runs, f"simulate and write a fleet ({out})") as advance:
        result = make_fleet(
            config,
            plant,
            out,
            machines=machines,
            weeks=weeks,
            on_progress=lambda what: advance(n_runs if what == "truth" else 1),
            **options,
        )
    _print_fleet_summary(result, options["effects"], out, time.perf_counter() - start)


def _check_run_names(names: list[str], known: list[str], campaign: str) -> None:
    """Refuse a --run that is not a run of the campaign."""
    unknown = [n for n in names if n not in known]
    if unknown:
        raise InputError(
            f"--run '{unknown[0]}' is not a run of campaign '{campaign}' (runs: {', '.join(known)})"
        )


def _print_summary(result, effects, out: Path, seconds: float) -> None:
    # rich's table: ~0.15 s to import (-X importtime), paid only for the summary.
    from rich.table import Table

    table = Table(title=f"virtual forwarder → {out}")
    for col in ("run", "gear", "s", "p [bar] p1–max", "n_m [rpm] median"):
        table.add_column(col)
    for r in result.results:
        p, nm = r.table[:, 2], r.table[:, 6]
        table.add_row(
            r.name,
            r.gear,
            f"{r.table[-1, 0] + 0.001:.0f}",
            f"{_pct(p, 1):.0f}–{p.max():.0f}",
            f"{_pct(nm, 50):.0f}",
        )
    console = stdout()
    console.print(table)
    logged = sum(r.attrs["duration"] for r in result.results)
    console.print(
        f"effects: {', '.join(e.spec() for e in effects) or 'none'}; files: {len(result.files)}; truth: {result.truth}"
    )
    console.print(
        f"{logged:.0f} s of logged data in {seconds:.1f} s ({logged / max(seconds, 1e-9):.0f}x real time)"
    )


def _print_fleet_summary(result, effects, out: Path, seconds: float) -> None:
    # rich's table: as in _print_summary.
    from rich.table import Table

    table = Table(title=f"virtual fleet → {out}")
    for col in ("machine", "runs", "first–last day", "wear per week"):
        table.add_column(col)
    for m in result.machines:
        wear = ", ".join(f"{k} {v:+.3g}" for k, v in m.wear.items()) or "none"
        table.add_row(m.machine_id, str(len(m.files)), f"{m.days[0]} – {m.days[-1]}", wear)
    console = stdout()
    console.print(table)
    logged = sum(m.logged_seconds for m in result.machines)
    files = sum(len(m.files) for m in result.machines)
    console.print(
        f"effects: {', '.join(e.spec() for e in effects) or 'none'}; files: {files}; "
        f"wear: {result.fleet_json}"
    )
    console.print(
        f"{logged:.0f} s of logged data in {seconds:.1f} s ({logged / max(seconds, 1e-9):.0f}x real time)"
    )


def _pct(x, q: float) -> float:
    import numpy as np  # 0.16 s to import: `simulate --help` need not pay it

    return float(np.percentile(x, q))
