"""Torque stage: ``filter.h5`` -> ``torque.h5`` (schema ``hstid.torque/1``).

Displacements from the currents (§6.1.1), Δp = p − p_return, then the probable torques of
eqs 6.3 and 6.5 (:mod:`hstid.physics.back_calculation`). Parameters come from the config; a
grey-box artifact's estimates can be passed instead (``params``).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..config import Config
from ..data import TORQUE_UNITS, Run
from ..io.artifacts import file_sha256, parent_record, write_artifact
from ..physics.back_calculation import back_calculate_torques
from ..configure import motor_map_from_config, pump_map_from_config, torque_params_from_config
from ..physics.torques import TorqueParams, motor_friction, pump_friction
from .common import (
    StageResult,
    notice,
    read_parent_header,
    read_run,
    recorded_config,
    reusable,
    skip_key,
)

__all__ = ["torque_run", "torque_signals"]

#: The equations, as recorded in every torque artifact.
_EQUATIONS = (
    "Td = mu_p*omega_p + K_p + D_p*dp/eta_tp [+ J_pd*dω_p/dt]; "
    "TL = D_m*dp*eta_tm - mu_m*omega_m - K_m*sign(omega_m) [- J_mw*dω_m/dt] "
    "(Carlsson 2006, eqs 6.3, 6.5)"
)


def torque_signals(
    run: Run, config: Config, params: TorqueParams | None = None
) -> dict[str, np.ndarray]:
    """All signals of the torque artifact for one filtered run (SI, see :data:`TORQUE_UNITS`):
    :func:`~hstid.physics.back_calculation.back_calculate_torques` with the config's maps,
    inertia terms and derivative filter, and ``params`` (default: the config's)."""
    tq = config.torque
    return back_calculate_torques(
        run.signals,
        pump_map_from_config(config),
        motor_map_from_config(config),
        params or torque_params_from_config(config),
        inertia=tq.inertia,
        fs=run.fs,
        derivative_window=tq.derivative_window,
        derivative_polyorder=tq.derivative_polyorder,
    )


def torque_run(
    filter_path: str | Path,
    out_path: str | Path,
    config: Config | None = None,
    *,
    params: TorqueParams | None = None,
    force: bool = False,
    command: str | None = None,
    filtered: Run | None = None,
    run: str | None = None,
) -> StageResult:
    """Back-calculate the probable torques of one filtered run into ``out_path``.

    ``filtered`` is the run the filter stage has just written to ``filter_path``, if the
    caller still has it. The filter artifact must hold ``run`` (default: the name of its
    folder) and be intact; an existing ``out_path`` is reused only if it is intact, of that
    run and made from the filter artifact as it is now.
    """
    filter_path, out_path = Path(filter_path), Path(out_path)
    head = read_parent_header(filter_path, "filter", run)
    if config is None:
        config = recorded_config(head)
    params = params or torque_params_from_config(config)
    sha = file_sha256(filter_path)
    key = skip_key(
        filter_sha256=sha,
        config=config.section_hash("pump", "motor", "torque"),
        params=params.to_dict(),
    )
    parents = {filter_path: sha}
    # Said once the filter artifact is read: if it is damaged, its error alone is.
    notices: list[str] = []
    if reusable(
        out_path,
        "torque",
        key,
        run=head.attrs["run"],
        parents=parents,
        parents_fresh=filtered is not None,
        force=force,
        say=notices.append,
    ):
        return StageResult(head.attrs["run"], "torque", out_path, True, {})
    run = filtered if filtered is not None else read_run(filter_path)
    for message in notices:
        notice(message)
    signals = torque_signals(run, config, params)
    datasets = {"t": (run.t, "s"), **{k: (v, TORQUE_UNITS[k]) for k, v in signals.items()}}
    attrs = {
        "run": run.name,
        "gear": run.meta.get("gear", ""),
        "fs_hz": run.fs,
        "n_samples": run.n_samples,
        "skip_key": key,
        "params": params.to_dict(),
        "inertia_terms": config.torque.inertia,
        "pump_map": config.pump.map,
        "equations": _EQUATIONS,
    }
    parent = parent_record(filter_path, out_path, sha256=sha, schema=head.schema)
    write_artifact(
        out_path,
        stage="torque",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=[parent],
        command=command,
    )
    summary = {
        "samples": run.n_samples,
        "T_d_mean": float(np.mean(signals["T_d"])),
        "T_L_mean": float(np.mean(signals["T_L"])),
        "pump_friction_mean": float(np.mean(pump_friction(signals["omega_p"], params))),
        "motor_friction_mean": float(np.mean(motor_friction(signals["omega_m"], params))),
    }
    return StageResult(
        run.name, "torque", out_path, False, summary, data=Run(run.name, run.t, signals, attrs)
    )
