"""Validate stage: the complete model free-run simulated on every run ->
``W/<train>/validate.h5`` (schema ``hstid.validate/1``), the scores of Figure 6.19 beside the
simulated signals.

The model comes from the grey-box stage (:func:`hstid.stages.greybox.build_complete_model`);
:func:`validate_complete_model` scores every run with it
(:func:`hstid.complete.model.validate_runs`) and writes the artifact.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..complete.model import INITIAL_STATE_POLICY, CompleteModel, RunValidation, validate_runs
from ..config import Config
from ..data import Run
from ..io.artifacts import ParentRecord, write_artifact

__all__ = ["validate_complete_model", "write_validate_artifact"]


def validate_complete_model(
    model: CompleteModel,
    runs: Mapping[str, Run],
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
) -> list[RunValidation]:
    """Free-run simulate and score every run with ``model`` and write ``out`` (``validate.h5``).

    Parameters
    ----------
    model : CompleteModel
        The complete model (``skipped`` is recorded as ``greybox_skipped``).
    runs : mapping of str -> Run
        Torque-stage runs to score.
    config : Config
        Recorded in the artifact.
    out : Path
        The ``validate.h5`` to write.
    parents : sequence of path or ParentRecord
        The ``greybox.h5`` and the runs' torque artifacts.
    command : str, optional
        Recorded in the artifact.
    """
    results = validate_runs(model, runs)
    write_validate_artifact(
        results, config, out, parents=parents, command=command, greybox_skipped=model.skipped
    )
    return results


def write_validate_artifact(
    results: list[RunValidation],
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    greybox_skipped: bool = False,
) -> Path:
    """``validate.h5``: per run the simulated p, ωp, ωm beside the scores; ``greybox_skipped``
    records that the model was read from an up-to-date ``greybox.h5``."""
    datasets: dict[str, tuple[np.ndarray, str]] = {}
    for v in results:
        datasets[f"{v.run}/t"] = (v.t, "s")
        datasets[f"{v.run}/p"] = (v.simulated["p"], "Pa")
        datasets[f"{v.run}/omega_p"] = (v.simulated["n_p"], "rad/s")
        datasets[f"{v.run}/omega_m"] = (v.simulated["n_m"], "rad/s")
    attrs = {
        "scores": {v.run: v.to_dict() for v in results},
        "initial_state": INITIAL_STATE_POLICY,
        "greybox_skipped": bool(greybox_skipped),
    }
    write_artifact(
        out,
        stage="validate",
        datasets=datasets,
        attrs=attrs,
        config=config,
        parents=list(parents),
        command=command,
        compress=True,
    )
    return out
