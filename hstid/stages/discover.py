"""Discover stage: torque-stage runs → :func:`hstid.complete.discovery.discover` → ``W/<train>/discover.h5``.

The artifact (schema ``hstid.discover/1``) stores per run the measured and the simulated
(before/after) p [Pa], ωp, ωm [rad/s] and, as attributes, the whole report
(:meth:`~hstid.complete.discovery.DiscoveryReport.to_dict`). :func:`discovered_config_text`
is the config that was used with the final model's effects in ``[greybox.effects]``, the text
a ``validate --config`` runs with.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ..config import Config, canonical_hash, config_text_with_effects
from ..errors import InputError
from ..data import Run
from ..io.artifacts import ParentRecord, refuse_newer_schema, write_artifact
from ..complete.discovery import DiscoveryOptions, DiscoveryReport, discover
from .common import keyed_path, skip_key
from .fit import fit_run_name

__all__ = [
    "run_discover",
    "discover_key",
    "write_discover_artifact",
    "discovered_config_text",
    "check_config_rewritable",
]

_UNITS = {"p": "Pa", "n_p": "rad/s", "n_m": "rad/s"}


def run_discover(
    runs: Mapping[str, Run],
    config: Config,
    out_dir: Path,
    *,
    train: Sequence[str] | None = None,
    options: DiscoveryOptions | None = None,
    parents: Sequence[ParentRecord | Path] = (),
    command: str | None = None,
    on_progress=None,
) -> tuple[DiscoveryReport, Path]:
    """Run discovery on ``runs`` and write ``out_dir/<train>/discover.h5``; return the report and the path.

    A ``discover.h5`` of a newer schema than this hstid reads is refused before discovery runs
    (:class:`~hstid.errors.SchemaError`): it is never overwritten. One of another call (other
    runs, options or config: :func:`discover_key`) is not either: the artifact then goes to
    ``discover-<key head>.h5`` beside it (:func:`~hstid.stages.common.keyed_path`).
    """
    refuse_newer_schema(
        Path(out_dir) / fit_run_name(list(train or config.greybox.train)) / "discover.h5"
    )
    report = discover(runs, config, train=train, options=options, on_progress=on_progress)
    key = discover_key(runs, config, report.train, options)
    path = keyed_path(Path(out_dir) / fit_run_name(report.train) / "discover.h5", "discover", key)
    write_discover_artifact(report, config, path, parents=parents, command=command, key=key)
    return report, path


def discover_key(
    runs: Mapping[str, Run],
    config: Config,
    train: Sequence[str],
    options: DiscoveryOptions | None,
) -> str:
    """The producer key of a discovery (:func:`~hstid.stages.common.keyed_path`): its runs,
    training runs, thresholds and the whole config, hashed; not the runs' content."""
    return skip_key(
        stage="discover",
        runs=list(runs),
        train=list(train),
        options=dataclasses.asdict(options or DiscoveryOptions()),
        config=canonical_hash(config.to_dict()),
    )


def write_discover_artifact(
    report: DiscoveryReport,
    config: Config,
    out: Path,
    *,
    parents: Sequence[ParentRecord | Path],
    command: str | None,
    key: str | None = None,
) -> Path:
    """``discover.h5``: traces before/after per run, the report as attributes, ``key``
    (:func:`discover_key`) as ``producer_key``."""
    datasets: dict[str, tuple[np.ndarray, str]] = {}
    for run, tr in report.traces.items():
        datasets[f"{run}/t"] = (np.asarray(tr["t"]), "s")
        for key, unit in _UNITS.items():
            for which in ("measured", "before", "after"):
                datasets[f"{run}/{key}_{which}"] = (np.asarray(tr[f"{key}/{which}"]), unit)
    write_artifact(
        out,
        stage="discover",
        datasets=datasets,
        attrs={**report.to_dict(), **({} if key is None else {"producer_key": key})},
        config=config,
        parents=list(parents),
        command=command,
        compress=True,
    )
    return out


def discovered_config_text(report: DiscoveryReport, config: Config) -> str:
    """The TOML text of ``config`` (its file, comments kept) with ``[greybox.effects]`` set to the
    final model's effects (:attr:`~hstid.complete.discovery.DiscoveryReport.effect_values`:
    the configured ones and the accepted ones at their estimates, in the parameters' units)."""
    accepted = ", ".join(report.accepted) or "none"
    comment = (
        f"hstid discover: accepted {accepted}; trained on {'+'.join(report.train)}, "
        f"held out {', '.join(report.held_out)}"
    )
    return _with_effects(config, report.effect_values, comment)


def check_config_rewritable(config: Config) -> None:
    """Refuse, before discovery runs, a config whose text cannot be written back with
    ``[greybox.effects]`` set (not a readable file, or effects given in another form)."""
    _with_effects(config, config.greybox.effects or {}, "")


def _with_effects(config: Config, effects: dict[str, dict[str, float]], comment: str) -> str:
    try:
        text = Path(config.source).read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(
            f"--write-config: cannot read the config {config.source} to write it back ({exc})"
        ) from None
    try:
        return config_text_with_effects(text, effects, comment, source=config.source)
    except ValueError as exc:
        raise InputError(f"--write-config: {config.source}: {exc}") from None
