"""The thesis's test campaign (§5.2.2) on the virtual forwarder: 12 runs, logged and with their truth.

Runs 1–7: constant speed in low gear (low ×2, mid ×3, high ×2); run 8: steps up; run 9:
steps down; runs 10–12: high gear at the three levels. Each run is simulated from a
warm-up at its first pedal level (the logger starts while the machine is driving), then
logged at 1 kHz.

Random numbers: one :class:`numpy.random.SeedSequence` per run, ``(seed, run index)``,
spawned into independent streams for track, driver, return-line drift and sensors, so a
run does not change when another run or an effect changes, and the same seed gives the
same files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.signal import lfilter

from ..config import Config
from ..physics.effects import Effect, effect_vector, parse_effects
from ..physics.kernels import hst_flows
from ..physics.maps import motor_map, pump_map_text
from ..physics.params import HstParams
from ..units import PA_PER_BAR
from .controlbox import control_box
from .driver import pedal_profile
from .forwarder import N_OUT, forwarder_batch_kernel, forwarder_kernel
from .ground import GroundProfile, make_ground
from .sensors import measure
from .settings import RunSpec, VirtualSettings, overall_ratio, true_motor_table, true_params

__all__ = [
    "RunResult",
    "PlantInputs",
    "simulate_run",
    "simulate_campaign",
    "prepare_run",
    "run_plant",
    "run_plant_batch",
    "column_decimals",
    "map_in_threads",
    "CAMPAIGNS",
]

#: Campaign names the CLI accepts.
CAMPAIGNS = ("thesis",)

#: Litres per minute in m³/s.
_LPM = 1e-3 / 60.0


@dataclass
class RunResult:
    """One simulated run.

    Attributes
    ----------
    name : str
        ``run_01`` … ``run_12``.
    gear : str
    table : ndarray (n, 7)
        Logged columns :data:`~hstid.virtual.sensors.COLUMNS` in file units (s, bar, bar, A, A, rpm, rpm).
    truth : dict of str -> (ndarray, units)
        True series at 1 kHz, SI.
    attrs : dict
        Run facts for the truth file (gear, J_mw, ratio, missed reflexes, stumps, ...).
    """

    name: str
    gear: str
    table: np.ndarray
    truth: dict[str, tuple[np.ndarray, str]]
    attrs: dict = field(default_factory=dict)


@dataclass
class PlantInputs:
    """Everything the closed-loop kernel needs for one run (built by :func:`prepare_run`)."""

    params: HstParams
    eff: np.ndarray
    dp_cmd: np.ndarray
    dm: np.ndarray
    w_ref: np.ndarray
    drift: np.ndarray
    gov: np.ndarray
    veh: np.ndarray
    ret: np.ndarray
    ground: GroundProfile
    x0: np.ndarray
    extra0: np.ndarray
    dt: float
    substeps: int
    n_warmup: int
    pedal: np.ndarray
    i_p: np.ndarray
    i_m: np.ndarray
    gear: str
    ratio_gearbox: float


def simulate_campaign(
    config: Config,
    settings: VirtualSettings,
    *,
    effects: Iterable[Effect | str] = (),
    seed: int = 0,
    n_m_shaft: str = "motor",
    duration_scale: float = 1.0,
    runs: Sequence[str] | None = None,
    jobs: int = 1,
    on_run: Callable[[RunResult], None] | None = None,
) -> list[RunResult]:
    """Simulate the campaign's runs (all, or those named in ``runs``), in campaign order.

    Parameters
    ----------
    config : Config
    settings : VirtualSettings
    effects : hidden effects in the plant.
    seed : int
    n_m_shaft : {"motor", "drive_shaft"}
    duration_scale : float
        Multiply every run's duration by this [1].
    runs : names of the runs to simulate (default all).
    jobs : int
        Runs simulated at once, in threads (the compiled plant releases the GIL); each run
        draws from its own random streams, so the results do not depend on it.
    on_run : callable, optional
        Called with each run as it is done (in any order).
    """
    effects = parse_effects(effects)
    chosen = [
        (index, run)
        for index, run in enumerate(settings.campaign.runs)
        if runs is None or run.name in runs
    ]

    def one(item):
        result = simulate_run(
            config,
            settings,
            item[1],
            item[0],
            effects=effects,
            seed=seed,
            n_m_shaft=n_m_shaft,
            duration_scale=duration_scale,
        )
        if on_run is not None:
            on_run(result)
        return result

    return map_in_threads(one, chosen, jobs)


def map_in_threads(func: Callable, items: Sequence, jobs: int) -> list:
    """``[func(x) for x in items]``, with up to ``jobs`` calls at once in threads (in order)."""
    if jobs <= 1 or len(items) <= 1:
        return [func(item) for item in items]
    with ThreadPoolExecutor(max_workers=min(jobs, len(items))) as pool:
        return list(pool.map(func, items))


def simulate_run(
    config: Config,
    settings: VirtualSettings,
    run: RunSpec,
    index: int,
    *,
    effects: Iterable[Effect | str] = (),
    seed: int = 0,
    n_m_shaft: str = "motor",
    duration_scale: float = 1.0,
    streams: Sequence[np.random.SeedSequence] | None = None,
) -> RunResult:
    """Simulate and log one run.

    Parameters
    ----------
    config : Config
        Machine config (gear ratios, the machine table the true motor map is derived from).
    settings : VirtualSettings
    run : RunSpec
    index : int
        Position of the run in the campaign (seeds its random streams).
    effects : hidden effects in the plant.
    seed : int
    n_m_shaft : {"motor", "drive_shaft"}
        What the ``n_m`` column measures.
    duration_scale : float
        Multiply the run's duration (and step times) by this, for quick runs.
    streams : four SeedSequences, optional
        Random streams of track, driver, return-line drift and sensors (default: spawned from
        ``(seed, index)``).
    """
    effects = parse_effects(effects)
    if streams is None:
        streams = np.random.SeedSequence([int(seed), int(index)]).spawn(4)
    rng_sensor = np.random.default_rng(streams[3])
    plant = prepare_run(
        config,
        settings,
        run,
        index,
        effects=effects,
        seed=seed,
        duration_scale=duration_scale,
        streams=streams,
    )
    rec = run_plant(plant)
    fs = settings.campaign.sample_rate_hz
    n_w = plant.n_warmup
    n = rec.shape[0] - n_w
    t = np.round(np.arange(n) / fs, 9)
    series = {
        name: rec[:, j]
        for j, name in enumerate(
            ("omega_p", "omega_m", "p", "D_p", "Td", "TL", "p_return", "position")
        )
    }
    series["i_p"], series["i_m"] = plant.i_p, plant.i_m
    table, missed = measure(
        t,
        series,
        settings.sensors,
        d_p_max=plant.params.D_p_max,
        n_skip=n_w,
        fs=fs,
        n_m_shaft=n_m_shaft,
        gear_ratio=plant.ratio_gearbox,
        rng=rng_sensor,
    )
    table = _round_to_file_precision(table, settings.sensors.speed_quantum_rpm)
    sl = slice(n_w, None)
    truth = {
        "t": (t, "s"),
        "Td": (rec[sl, 4], "N*m"),
        "TL": (rec[sl, 5], "N*m"),
        "D_p": (rec[sl, 3], "m^3/rad"),
        "D_p_cmd": (plant.dp_cmd[sl], "m^3/rad"),
        "D_m": (plant.dm[sl], "m^3/rad"),
        "omega_p": (rec[sl, 0], "rad/s"),
        "omega_m": (rec[sl, 1], "rad/s"),
        "p": (rec[sl, 2], "Pa"),
        "p_return": (rec[sl, 6], "Pa"),
        "i_p": (plant.i_p[sl], "A"),
        "i_m": (plant.i_m[sl], "A"),
        "omega_ref": (plant.w_ref[sl], "rad/s"),
        "position": (rec[sl, 7] - rec[n_w, 7], "m"),
    }
    attrs = {
        "gear": plant.gear,
        "J_mw": plant.params.J_mw,
        "gear_ratio": plant.ratio_gearbox,
        "overall_ratio": overall_ratio(config, settings, plant.gear),
        "duration": n / fs,
        "warmup": n_w / fs,
        "pedal_levels": list(run.pedal),
        "step_times": [x * duration_scale for x in run.steps],
        "n_m_shaft": n_m_shaft,
        "stumps": plant.ground.stumps.tolist(),
        **missed,
    }
    return RunResult(name=run.name, gear=plant.gear, table=table, truth=truth, attrs=attrs)


def prepare_run(
    config: Config,
    settings: VirtualSettings,
    run: RunSpec,
    index: int,
    *,
    effects: Iterable[Effect | str] = (),
    seed: int = 0,
    duration_scale: float = 1.0,
    streams: Sequence[np.random.SeedSequence] | None = None,
) -> PlantInputs:
    """Build the kernel inputs of one run: pedal, control box, true maps, track, initial state."""
    if streams is None:
        streams = np.random.SeedSequence([int(seed), int(index)]).spawn(4)
    rng_ground, rng_driver, rng_drift = (np.random.default_rng(s) for s in streams[:3])
    fs = settings.campaign.sample_rate_hz
    dt = 1.0 / fs
    duration = run.duration * duration_scale
    params = true_params(config, settings, run.gear)
    pedal = pedal_profile(run, settings.driver, duration, fs, rng_driver)
    i_p, i_m, w_ref = control_box(pedal, settings.control_box, fs)
    pm = settings.plant.pump_map
    dp_cmd = pump_map_text(i_p, pm.zero_current_a, pm.full_current_a, params.D_p_max)
    cur, disp = true_motor_table(config, settings)
    dm = motor_map(i_m, cur, disp)
    ratio_n = overall_ratio(config, settings, run.gear)
    r_over_n = settings.vehicle.wheel_radius / ratio_n
    # Track long enough for the fastest conceivable drive (full pump flow into the smallest motor).
    w_max = float(np.max(w_ref)) * params.D_p_max / float(np.min(disp)) * 1.2
    length = (settings.driver.warmup + duration) * w_max * r_over_n + 20.0
    ground = make_ground(settings.ground, settings.vehicle, length, rng_ground)
    rl = settings.return_line
    a = math.exp(-dt / rl.drift_time)
    white = rng_drift.standard_normal(pedal.size)
    drift, _ = lfilter(
        [rl.drift_bar * PA_PER_BAR * math.sqrt(1 - a * a)],
        [1.0, -a],
        white,
        zi=[a * rl.drift_bar * PA_PER_BAR * white[0]],
    )
    gv = settings.governor
    gov = np.array([gv.kp, gv.ki, gv.torque_max, gv.torque_min, gv.time_constant, gv.droop])
    veh = np.array([r_over_n, settings.ground.drag])
    ret = np.array(
        [
            rl.charge_bar * PA_PER_BAR,
            rl.flow_bar_per_lpm * PA_PER_BAR / _LPM,
            rl.stump_bar * PA_PER_BAR,
            rl.time_constant,
            ground.nominal,
        ]
    )
    eff = effect_vector(list(effects))
    x0, extra0 = _initial_state(
        params, eff, dp_cmd[0], dm[0], w_ref[0], ground, r_over_n, settings, ret[0]
    )
    return PlantInputs(
        params=params,
        eff=eff,
        dp_cmd=dp_cmd,
        dm=dm,
        w_ref=w_ref,
        drift=np.ascontiguousarray(drift),
        gov=gov,
        veh=veh,
        ret=ret,
        ground=ground,
        x0=x0,
        extra0=extra0,
        dt=dt,
        substeps=settings.campaign.substeps,
        n_warmup=int(round(settings.driver.warmup * fs)),
        pedal=pedal,
        i_p=i_p,
        i_m=i_m,
        gear=run.gear,
        ratio_gearbox=config.gearbox.ratio(run.gear),
    )


def run_plant(plant: PlantInputs, *, substeps: int | None = None) -> np.ndarray:
    """Run the closed-loop kernel on prepared inputs; returns (n, N_OUT) including the warm-up."""
    out = np.empty((plant.dp_cmd.size, N_OUT))
    forwarder_kernel(
        *_kernel_args(plant, plant.params.to_vector(), plant.eff),
        plant.dt,
        int(substeps or plant.substeps),
        out,
    )
    return out


def run_plant_batch(
    plant: PlantInputs, thetas: np.ndarray, effs: np.ndarray | None = None
) -> np.ndarray:
    """Run the closed-loop kernel for many plant parameter vectors (parallel); (m, n, N_OUT)."""
    thetas = np.ascontiguousarray(np.atleast_2d(thetas), dtype=float)
    if effs is None:
        effs = np.tile(plant.eff, (thetas.shape[0], 1))
    out = np.empty((thetas.shape[0], plant.dp_cmd.size, N_OUT))
    forwarder_batch_kernel(
        *_kernel_args(plant, thetas, np.ascontiguousarray(effs, dtype=float)),
        plant.dt,
        plant.substeps,
        out,
    )
    return out


# --------------------------------------------------------------------------- helpers


def _kernel_args(plant: PlantInputs, theta: np.ndarray, eff: np.ndarray) -> tuple:
    g = plant.ground
    return (
        theta,
        eff,
        *plant.params.grid(),
        np.ascontiguousarray(plant.dp_cmd),
        np.ascontiguousarray(plant.dm),
        np.ascontiguousarray(plant.w_ref),
        plant.drift,
        plant.gov,
        plant.veh,
        plant.ret,
        g.rolling,
        g.stump,
        g.slope,
        g.ds,
        plant.x0,
        plant.extra0,
    )


def _initial_state(params, eff, dp0, dm0, w0, ground, r_over_n, settings, p_ret0):
    """A state near the steady state of the first pedal level (the warm-up settles the rest)."""
    wm0 = dp0 * w0 * 0.87 * 0.9 / max(dm0, 1e-9)
    tl0 = r_over_n * (ground.rolling[0] + ground.slope[0] + settings.ground.drag * wm0 * r_over_n)
    dpress = (tl0 + params.mu_m * wm0) / (dm0 * params.eta_tm)
    x0 = np.array([w0, wm0, p_ret0 + dpress, dp0])
    t_eng = dp0 * dpress / params.eta_tp + params.mu_p * w0 + params.K_p
    theta = params.to_vector()
    _ = hst_flows(
        x0, dp0, dm0, p_ret0, theta, eff, *params.grid()
    )  # compiles and checks the state is finite
    return x0, np.array([t_eng, t_eng, 0.0, p_ret0])


def _round_to_file_precision(table: np.ndarray, quantum_rpm: float) -> np.ndarray:
    """Round each column to the decimals the file keeps (so every format holds the same numbers)."""
    out = table.copy()
    for j, dec in enumerate(column_decimals(quantum_rpm)):
        out[:, j] = np.round(out[:, j], dec)
    return out


def column_decimals(quantum_rpm: float) -> tuple[int, ...]:
    """Decimals per column: t 1 ms, pressures 0.01 bar, currents 0.1 mA, speeds the sensor's quantum."""
    speed_dec = max(0, int(math.ceil(-math.log10(quantum_rpm) - 1e-9)))
    return (3, 2, 2, 4, 4, speed_dec, speed_dec)
