"""The virtual forwarder: what only the simulator has (control box, governor, driver, ground, sensors).

The transmission physics itself lives in :mod:`hstid.physics` and is shared with the
grey-box model. :func:`make_campaign` is the one call the CLI and the dataset script make:
simulate the thesis's 12 runs, write them in an ingest format, and write ``truth.h5``;
:func:`make_fleet` does the same for a fleet of drawn, dated, wearing machines
(:mod:`hstid.virtual.fleet`).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from ..config import Config
from ..errors import InputError
from ..physics.effects import Effect, parse_effects
from .campaign import (
    CAMPAIGNS,
    RunResult,
    prepare_run,
    run_plant,
    run_plant_batch,
    simulate_campaign,
    simulate_run,
)
from .fleet import FLEET_FILE_NAME, WEAR_MODES, FleetOutput, MachineOutput, make_fleet
from .settings import VirtualSettings, default_settings, load_settings, settings_hash, true_params
from .variation import PLANT_RANGES, PlantDraw, draw_plant
from .writers import GZIP_LEVEL, OutputFormat, file_names, write_runs_and_truth, write_truth

__all__ = [
    "CAMPAIGNS",
    "CampaignOutput",
    "FLEET_FILE_NAME",
    "FleetOutput",
    "MachineOutput",
    "WEAR_MODES",
    "OutputFormat",
    "PLANT_RANGES",
    "PlantDraw",
    "draw_plant",
    "RunResult",
    "VirtualSettings",
    "default_settings",
    "load_settings",
    "make_campaign",
    "make_fleet",
    "prepare_run",
    "run_plant",
    "run_plant_batch",
    "settings_hash",
    "simulate_campaign",
    "simulate_run",
    "true_params",
]


@dataclass(frozen=True)
class CampaignOutput:
    """What :func:`make_campaign` wrote and simulated."""

    files: list[Path]
    truth: Path | None
    results: list[RunResult]


def make_campaign(
    config: Config,
    settings: VirtualSettings,
    out: str | Path,
    *,
    campaign: str = "thesis",
    effects: Iterable[Effect | str] = (),
    seed: int = 0,
    fmt: OutputFormat | str = OutputFormat.csv,
    n_m_shaft: str = "motor",
    duration_scale: float = 1.0,
    runs: Sequence[str] | None = None,
    truth: bool = True,
    truth_float32: bool = False,
    plant_variation: float = 0.0,
    compress_mat: bool = False,
    gzip_level: int = GZIP_LEVEL,
    jobs: int = 1,
    on_progress: Callable[[str], None] | None = None,
) -> CampaignOutput:
    """Simulate a campaign and write its runs and its truth file to ``out``.

    Parameters
    ----------
    config : Config
        Machine config (gearbox ratios, machine motor table).
    settings : VirtualSettings
        True plant, governor, ground, sensors, campaign.
    out : path
        Output folder (created).
    campaign : str
        Campaign name; only ``"thesis"`` (§5.2.2) (a fleet: :func:`make_fleet`).
    effects : hidden effects switched on in the plant.
    seed : int
        Same seed → same files.
    fmt : OutputFormat
    n_m_shaft : {"motor", "drive_shaft"}
    duration_scale : float
        Shorten (or lengthen) every run, e.g. 0.1 for quick tests.
    runs : names of the runs to simulate (default all).
    truth : bool
        Write ``truth.h5``.
    truth_float32 : bool
        Store the true series as float32 (the committed dataset does, to stay small).
    plant_variation : float
        Draw the plant around ``settings`` at this scale [1] with ``seed``
        (:func:`~hstid.virtual.variation.draw_plant`; 0 keeps the nominal plant); ``truth.h5``
        of a drawn plant records the draw under ``plant_variation``.
    compress_mat : bool
        zlib-compress the ``.mat`` file.
    gzip_level : int
        gzip level (1–9) of ``.csv.gz`` runs.
    jobs : int
        Runs simulated and files written at once, in threads; the files do not depend on it.
    on_progress : callable, optional
        Called with ``"run"`` for each run simulated, ``"file"`` for each file written and
        ``"truth"`` when ``truth.h5`` is written.

    Raises
    ------
    InputError
        Unknown campaign or effect.
    """
    if campaign not in CAMPAIGNS:
        raise InputError(f"unknown campaign '{campaign}' (known: {', '.join(CAMPAIGNS)})")
    if n_m_shaft not in ("motor", "drive_shaft"):
        raise InputError(f"n_m_shaft must be 'motor' or 'drive_shaft', got '{n_m_shaft}'")
    if not duration_scale > 0:
        raise InputError(f"duration scale must be positive, got {duration_scale}")
    effects = parse_effects(effects)
    try:
        draw = draw_plant(settings, plant_variation, seed)
    except ValueError as exc:
        raise InputError(str(exc)) from None
    settings = draw.settings
    results = simulate_campaign(
        config,
        settings,
        effects=effects,
        seed=seed,
        n_m_shaft=n_m_shaft,
        duration_scale=duration_scale,
        runs=runs,
        jobs=jobs,
        on_run=None if on_progress is None else lambda _r: on_progress("run"),
    )
    if runs is not None and not results:
        raise InputError(f"no run of campaign '{campaign}' is named {', '.join(runs)}")
    names = file_names(results, fmt)

    def write_truth_file() -> Path:
        path = write_truth(
            Path(out) / "truth.h5",
            results,
            params_by_gear={
                g: true_params(config, settings, g).to_dict()
                for g in sorted({r.gear for r in results})
            },
            effects=[e.to_dict() for e in effects],
            seed=seed,
            settings_hash=settings_hash(settings),
            settings=settings.to_dict(),
            config=config,
            extra={
                "campaign": campaign,
                "format": str(OutputFormat(fmt).value),
                "duration_scale": duration_scale,
                "files": names,
                **({"plant_variation": draw.to_dict()} if draw.scale > 0 else {}),
            },
            float32=truth_float32,
        )
        if on_progress is not None:
            on_progress("truth")
        return path

    files, truth_path = write_runs_and_truth(
        results,
        out,
        fmt,
        truth=write_truth_file if truth else None,
        quantum_rpm=settings.sensors.speed_quantum_rpm,
        compress_mat=compress_mat,
        gzip_level=gzip_level,
        jobs=jobs,
        on_file=None if on_progress is None else lambda _f: on_progress("file"),
    )
    return CampaignOutput(files=files, truth=truth_path, results=results)
