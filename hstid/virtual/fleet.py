"""A fleet on the virtual forwarder: many machines, dated runs from the thesis's test plan, slow wear.

Each machine is a plant drawn around the nominal one (:func:`~hstid.virtual.variation.draw_plant`
at the ``[fleet]`` variation scale). Every week it logs a few runs of the test plan (§5.2.2),
each on its own weekday. Some machines wear: one parameter moves linearly with the time in
service ``t`` [weeks] counted from the fleet's start date,

- ``leakage.coeff`` [m³/(s·Pa)]: the ``leakage`` effect's coefficient (eq 3.8),
- ``eta_vp_scale`` [1]: a factor on the pump's volumetric-efficiency table (Table 6.1),
- ``swashplate_lag.tau`` [s]: the ``swashplate_lag`` effect's time constant (§2.3),

from its value without wear (the effect given with ``--effect``, else the neutral one; a
factor of 1) at ``rate · t``, the rate drawn uniformly in the ``[fleet]`` range of its mode.

Random numbers: machine ``k``'s streams are ``SeedSequence(seed, spawn_key=(k, purpose, …))``
(what ``SeedSequence(seed).spawn(n)[k]`` spawns from), so a machine's plant, calendar, wear
and run noise do not depend on how many machines the fleet has. Each machine wears with
probability ``wearing_fraction`` from its own stream; one of the first two machines, chosen
by a stream of the seed alone, always wears, so a fleet of two or more has a worn machine.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from datetime import date, timedelta
from pathlib import Path

import numpy as np

from ..config import Config
from ..errors import InputError
from ..physics.effects import EFFECTS, Effect, parse_effects
from .campaign import RunResult, map_in_threads, simulate_run
from .settings import FleetSettings, RunSpec, VirtualSettings, settings_hash, true_params
from .variation import PlantDraw, draw_plant
from .writers import OutputFormat, file_names, write_runs_and_truth, write_truth

__all__ = [
    "WEAR_MODES",
    "FLEET_SCHEMA",
    "FLEET_FILE_NAME",
    "PlannedRun",
    "MachinePlan",
    "MachineOutput",
    "FleetOutput",
    "machine_id",
    "plan_machine",
    "simulate_machine",
    "make_fleet",
]

#: Worn parameter → (unit, ``[fleet]`` key prefix of its rate range).
WEAR_MODES = {
    "leakage.coeff": ("m3/(s*Pa)", "leakage_rate"),
    "eta_vp_scale": ("1", "eta_vp_scale_rate"),
    "swashplate_lag.tau": ("s", "swashplate_tau_rate"),
}
FLEET_SCHEMA = "hstid.fleet/1"
FLEET_FILE_NAME = "fleet.json"
#: Weekdays a machine logs on (Monday to Friday).
WORKDAYS = 5
#: The lowest pump volumetric-efficiency factor a worn plant may reach [1].
_ETA_VP_SCALE_MIN = 0.5
# spawn_key purposes of a machine's streams, and the seed's own stream for the fleet.
_PLANT, _CALENDAR, _WEAR, _RUNS = range(4)
_FLEET_STREAM = 0x464C454554  # "FLEET"


@dataclass(frozen=True)
class PlannedRun:
    """One dated run of a machine: what to simulate and with which worn plant.

    Attributes
    ----------
    name : str
        File stem ``YYYY-MM-DD_run_xx``.
    run : RunSpec
        The test-plan run.
    index : int
        Position of the run in the test plan.
    day : date
    week : int
        Week of the campaign (0 first).
    weeks_in_service : float
        Time since the fleet's start date [weeks].
    settings : VirtualSettings
        The machine's plant as worn on that day.
    effects : list of Effect
        Hidden effects on that day (given and worn).
    wear : dict of str -> float
        Each worn parameter's value on that day, in its unit (:data:`WEAR_MODES`).
    """

    name: str
    run: RunSpec
    index: int
    day: date
    week: int
    weeks_in_service: float
    settings: VirtualSettings
    effects: list[Effect]
    wear: dict[str, float]


@dataclass(frozen=True)
class MachinePlan:
    """A machine of the fleet: its drawn plant, wear rates per week and dated runs."""

    machine_id: str
    index: int
    seed: int
    plant_seed: int
    draw: PlantDraw
    wear: dict[str, float]
    runs: tuple[PlannedRun, ...]


@dataclass(frozen=True)
class MachineOutput:
    """What :func:`make_fleet` wrote for one machine."""

    machine_id: str
    wear: dict[str, float]
    files: list[Path]
    truth: Path
    days: list[date]
    logged_seconds: float


@dataclass(frozen=True)
class FleetOutput:
    """What :func:`make_fleet` wrote."""

    machines: list[MachineOutput]
    fleet_json: Path


def machine_id(index: int) -> str:
    """The id of machine ``index`` (0-based): ``m001``, ``m002``, …"""
    return f"m{index + 1:03d}"


def plan_machine(
    settings: VirtualSettings,
    seed: int,
    index: int,
    *,
    weeks: int,
    runs_per_week: int,
    plant_variation: float,
    effects: Iterable[Effect | str] = (),
) -> MachinePlan:
    """Draw machine ``index`` of the fleet of ``seed``: plant, wear and its dated runs.

    Raises
    ------
    InputError
        A variation scale the plant draw refuses, or wear that leaves the plant's bounds within
        ``weeks``.
    """
    fleet = _fleet_settings(settings)
    plant_seed = int(_stream(seed, index, _PLANT).generate_state(1, np.uint32)[0])
    try:
        draw = draw_plant(settings, plant_variation, plant_seed)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    wear = _wear_rates(fleet, seed, index)
    base = parse_effects(effects)
    start = date.fromisoformat(fleet.start_date)
    runs = []
    for week, day, (k, spec) in _calendar(settings, seed, index, weeks, runs_per_week):
        t = (day - start).days / 7.0
        worn, worn_effects, values = worn_plant(draw.settings, base, wear, t)
        runs.append(
            PlannedRun(
                f"{day.isoformat()}_{spec.name}", spec, k, day, week, t, worn, worn_effects, values
            )
        )
    return MachinePlan(machine_id(index), index, int(seed), plant_seed, draw, wear, tuple(runs))


def worn_plant(
    settings: VirtualSettings, effects: list[Effect], wear: dict[str, float], weeks: float
) -> tuple[VirtualSettings, list[Effect], dict[str, float]]:
    """The plant and effects after ``weeks`` [weeks] of wear at ``wear`` (rates per week).

    Returns the worn settings, the effects (those given, with worn ones changed or added) and
    each worn parameter's value.

    Raises
    ------
    InputError
        A worn effect parameter outside its bounds, or a pump efficiency factor below 0.5.
    """
    by_name = {e.name: e for e in effects}
    values: dict[str, float] = {}
    for param, rate in wear.items():
        if param == "eta_vp_scale":
            factor = 1.0 + rate * weeks
            if factor < _ETA_VP_SCALE_MIN:
                raise InputError(
                    f"after {weeks:g} weeks the pump's volumetric efficiency would fall below "
                    f"{_ETA_VP_SCALE_MIN:g} of itself; simulate fewer weeks"
                )
            settings = _scaled_pump_efficiency(settings, factor)
            values[param] = factor
            continue
        name, key = param.split(".")
        cls = EFFECTS[name]
        now = by_name[name].values if name in by_name else _neutral_values(cls)
        values[param] = now[key] + rate * weeks
        by_name[name] = cls(**{**now, key: values[param]})
    return settings, list(by_name.values()), values


def simulate_machine(
    config: Config,
    plan: MachinePlan,
    *,
    n_m_shaft: str = "motor",
    duration_scale: float = 1.0,
    jobs: int = 1,
    on_run: Callable[[RunResult], None] | None = None,
) -> list[RunResult]:
    """Simulate a machine's runs in date order (``jobs`` at once, in threads; the results do not
    depend on it); each run's attrs add its date, week, time in service, worn values, effects
    and true parameters."""

    def one(item: tuple[int, PlannedRun]) -> RunResult:
        i, pr = item
        result = simulate_run(
            config,
            pr.settings,
            pr.run,
            pr.index,
            effects=pr.effects,
            n_m_shaft=n_m_shaft,
            duration_scale=duration_scale,
            streams=_stream(plan.seed, plan.index, _RUNS, i).spawn(4),
        )
        attrs = {
            **result.attrs,
            "run": pr.run.name,
            "date": pr.day.isoformat(),
            "week": pr.week,
            "weeks_in_service": pr.weeks_in_service,
            "wear": pr.wear,
            "effects": [e.to_dict() for e in pr.effects],
            "true_params": true_params(config, pr.settings, pr.run.gear).to_dict(),
        }
        result = dataclasses.replace(result, name=pr.name, attrs=attrs)
        if on_run is not None:
            on_run(result)
        return result

    return map_in_threads(one, list(enumerate(plan.runs)), jobs)


def make_fleet(
    config: Config,
    settings: VirtualSettings,
    out: str | Path,
    *,
    machines: int,
    weeks: int,
    runs_per_week: int = 2,
    seed: int = 0,
    effects: Iterable[Effect | str] = (),
    fmt: OutputFormat | str = OutputFormat.csv,
    n_m_shaft: str = "motor",
    duration_scale: float = 1.0,
    plant_variation: float | None = None,
    jobs: int = 1,
    on_progress: Callable[[str], None] | None = None,
) -> FleetOutput:
    """Simulate a fleet and write ``OUT/<machine>/<date>_<run>.<ext>``, ``OUT/<machine>/truth.h5``
    and ``OUT/fleet.json`` (each machine's wear rates per week).

    Parameters
    ----------
    config : Config
    settings : VirtualSettings
        The nominal plant, with its ``[fleet]`` section.
    out : path
    machines, weeks, runs_per_week : int
        Fleet size, campaign length [weeks] and runs a machine logs a week (≤ 5, one a weekday).
    seed : int
    effects : hidden effects in every machine (a worn effect grows from the value given).
    fmt : OutputFormat
        One file per run: ``csv``, ``csv.gz`` or ``xlsx``.
    n_m_shaft, duration_scale
        As for :func:`~hstid.virtual.make_campaign`.
    plant_variation : float, optional
        Scale of the machines' draw (default ``[fleet].plant_variation``).
    jobs : int
        Runs simulated and files written at once, in threads; the files do not depend on it.
    on_progress : callable, optional
        Called with ``"run"``, ``"file"`` and ``"truth"`` as each is done.

    Raises
    ------
    InputError
        Bad sizes, a format of one file per campaign, settings without ``[fleet]``, or wear
        leaving the plant's bounds.
    """
    fleet = _fleet_settings(settings)
    _check_fleet_options(settings, machines, weeks, runs_per_week, fmt, duration_scale)
    scale = fleet.plant_variation if plant_variation is None else plant_variation
    plans = [
        plan_machine(
            settings,
            seed,
            k,
            weeks=weeks,
            runs_per_week=runs_per_week,
            plant_variation=scale,
            effects=effects,
        )
        for k in range(machines)
    ]
    out = Path(out)
    outputs = [
        _write_machine(
            config, plan, out, fleet, fmt, n_m_shaft, duration_scale, effects, jobs, on_progress
        )
        for plan in plans
    ]
    path = out / FLEET_FILE_NAME
    text = json.dumps(
        _fleet_record(plans, seed, weeks, runs_per_week, fleet, scale, fmt, duration_scale),
        indent=2,
        sort_keys=True,
    )
    path.write_text(text + "\n", encoding="utf-8")
    return FleetOutput(machines=outputs, fleet_json=path)


# --------------------------------------------------------------------------- helpers


def _write_machine(
    config, plan, out, fleet, fmt, n_m_shaft, duration_scale, effects, jobs, on_progress
) -> MachineOutput:
    """Simulate one machine and write its runs and truth file beside them."""
    results = simulate_machine(
        config,
        plan,
        n_m_shaft=n_m_shaft,
        duration_scale=duration_scale,
        jobs=jobs,
        on_run=None if on_progress is None else lambda _r: on_progress("run"),
    )
    folder = out / plan.machine_id
    settings = plan.draw.settings
    names = file_names(results, fmt)

    def truth() -> Path:
        path = write_truth(
            folder / "truth.h5",
            results,
            params_by_gear={
                g: true_params(config, settings, g).to_dict()
                for g in sorted({r.gear for r in results})
            },
            effects=[e.to_dict() for e in parse_effects(effects)],
            seed=plan.seed,
            settings_hash=settings_hash(settings),
            settings=settings.to_dict(),
            config=config,
            extra={
                "campaign": "fleet",
                "machine": plan.machine_id,
                "machine_index": plan.index,
                "plant_seed": plan.plant_seed,
                "wear": plan.wear,
                "wear_units": {p: f"{WEAR_MODES[p][0]} per week" for p in plan.wear},
                "fleet": dataclasses.asdict(fleet),
                "format": str(OutputFormat(fmt).value),
                "duration_scale": duration_scale,
                "files": names,
                "plant_variation": plan.draw.to_dict(),
            },
        )
        if on_progress is not None:
            on_progress("truth")
        return path

    files, truth_path = write_runs_and_truth(
        results,
        folder,
        fmt,
        truth=truth,
        quantum_rpm=settings.sensors.speed_quantum_rpm,
        jobs=jobs,
        on_file=None if on_progress is None else lambda _f: on_progress("file"),
    )
    return MachineOutput(
        machine_id=plan.machine_id,
        wear=plan.wear,
        files=files,
        truth=truth_path,
        days=[pr.day for pr in plan.runs],
        logged_seconds=sum(r.attrs["duration"] for r in results),
    )


def _fleet_record(plans, seed, weeks, runs_per_week, fleet, scale, fmt, duration_scale) -> dict:
    """The content of ``fleet.json``: each machine's wear rates per week, and the campaign."""
    return {
        "schema": FLEET_SCHEMA,
        "seed": int(seed),
        "weeks": int(weeks),
        "runs_per_week": int(runs_per_week),
        "start_date": fleet.start_date,
        "plant_variation": float(scale),
        "format": str(OutputFormat(fmt).value),
        "duration_scale": float(duration_scale),
        "units": {p: f"{unit} per week" for p, (unit, _) in WEAR_MODES.items()},
        "machines": {p.machine_id: {"wear": dict(p.wear)} for p in plans},
    }


def _check_fleet_options(settings, machines, weeks, runs_per_week, fmt, duration_scale) -> None:
    """Refuse fleet options that cannot make a fleet, in one line each."""
    if machines < 1:
        raise InputError(f"a fleet needs at least one machine, got {machines}")
    if weeks < 1:
        raise InputError(f"a fleet needs at least one week, got {weeks}")
    most = min(WORKDAYS, len(settings.campaign.runs))
    if not 1 <= runs_per_week <= most:
        raise InputError(
            f"runs per week must be 1 to {most} (one a weekday, each a different run), "
            f"got {runs_per_week}"
        )
    if OutputFormat(fmt) is OutputFormat.mat:
        raise InputError("the fleet writes one file per run: use csv, csv.gz or xlsx, not mat")
    if not duration_scale > 0:
        raise InputError(f"duration scale must be positive, got {duration_scale}")


def _fleet_settings(settings: VirtualSettings) -> FleetSettings:
    if settings.fleet is None:
        raise InputError("the virtual settings have no [fleet] section, which the fleet needs")
    return settings.fleet


def _stream(seed: int, index: int, *key: int) -> np.random.SeedSequence:
    """Machine ``index``'s stream for ``key`` (a purpose, then its own indices)."""
    return np.random.SeedSequence(int(seed), spawn_key=(int(index), *key))


def _wear_rates(fleet: FleetSettings, seed: int, index: int) -> dict[str, float]:
    """Machine ``index``'s wear: ``{parameter: rate per week}``, empty for a machine that does
    not wear. Three numbers are always drawn (wear or not, mode, rate), so the machine's other
    streams never depend on it."""
    rng = np.random.default_rng(_stream(seed, index, _WEAR))
    u, mode, fraction = rng.uniform(), int(rng.integers(len(WEAR_MODES))), rng.uniform()
    always = int(
        np.random.default_rng(np.random.SeedSequence([int(seed), _FLEET_STREAM])).integers(2)
    )
    if not (index == always or u < fleet.wearing_fraction):
        return {}
    param, (_, key) = list(WEAR_MODES.items())[mode]
    lo, hi = getattr(fleet, f"{key}_min"), getattr(fleet, f"{key}_max")
    return {param: float(lo + fraction * (hi - lo))}


def _calendar(settings: VirtualSettings, seed: int, index: int, weeks: int, per_week: int):
    """``(week, day, (plan index, run))`` of machine ``index``'s runs in date order: each week
    ``per_week`` different runs of the test plan on as many different weekdays."""
    rng = np.random.default_rng(_stream(seed, index, _CALENDAR))
    start = date.fromisoformat(_fleet_settings(settings).start_date)
    plan = settings.campaign.runs
    for week in range(weeks):
        days = np.sort(rng.choice(WORKDAYS, per_week, replace=False))
        picks = rng.choice(len(plan), per_week, replace=False)
        for d, k in zip(days, picks):
            yield week, start + timedelta(days=7 * week + int(d)), (int(k), plan[int(k)])


def _neutral_values(cls: type[Effect]) -> dict[str, float]:
    """An effect's parameters at their neutral (off) values, in its user units."""
    return {p.name: p.neutral / p.to_si for p in cls.params}


def _scaled_pump_efficiency(settings: VirtualSettings, factor: float) -> VirtualSettings:
    """``settings`` with the pump's volumetric-efficiency table multiplied by ``factor``."""
    table = settings.plant.volumetric_pump
    values = [[v * factor for v in row] for row in table.values]
    plant = dataclasses.replace(
        settings.plant, volumetric_pump=dataclasses.replace(table, values=values)
    )
    return dataclasses.replace(settings, plant=plant)
