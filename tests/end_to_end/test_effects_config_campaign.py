"""Discover → write config → validate with the effect, end to end through the CLI (slow).

A short campaign with a relief valve cracking at 260 bar hidden in the plant (run_09, run_05
low gear; run_11, run_12 high gear; 20 % of their length; seed fixed), trained on run_09 and
run_12. ``discover --write-config`` must write a config holding the relief valve at its
estimate, and ``validate --config`` with it must fit the held-out pressure better than the
bundled config (no effect) does: median held-out p fit 96.8 % without, 97.0 % with the
effect (the valve acts in the short high-pressure stretches only), a pressure error
(100 − fit) at least 5 % smaller.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import load_config

pytestmark = pytest.mark.slow

RUNS = ("run_09", "run_05", "run_11", "run_12")
TRAIN = "run_09,run_12"
HELD_OUT = ("run_05", "run_11")


def _invoke(args: list[str]):
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    return result


def _campaign(folder: Path) -> list[str]:
    args = [
        "simulate",
        "--campaign",
        "thesis",
        "--seed",
        "1",
        "--out",
        str(folder),
        "--duration-scale",
        "0.2",
        "--effect",
        "relief_valve:p_crack_bar=260",
    ]
    for r in RUNS:
        args += ["--run", r]
    _invoke(args)
    return [str(p) for p in sorted(folder.glob("run_*.csv"))]


def _held_out_p_fit(tmp_path: Path, files: list[str], name: str, config: Path | None) -> float:
    out = tmp_path / f"{name}.json"
    args = [
        "validate",
        *files,
        "--train",
        TRAIN,
        "--workdir",
        str(tmp_path / f"w_{name}"),
        "--json",
        str(out),
    ]
    _invoke(args + (["--config", str(config)] if config is not None else []))
    scores = json.loads(out.read_text())
    return float(np.median([scores[r]["p"] for r in HELD_OUT]))


def test_discover_writes_a_config_that_validates_better_with_the_effect(tmp_path):
    files = _campaign(tmp_path / "c")
    written = tmp_path / "with_effect.toml"
    _invoke(
        [
            "discover",
            *files,
            "--train",
            TRAIN,
            "--workdir",
            str(tmp_path / "w"),
            "--write-config",
            str(written),
        ]
    )
    cfg = load_config(written)
    assert cfg.greybox.effects is not None and "relief_valve" in cfg.greybox.effects
    assert cfg.greybox.effects["relief_valve"]["p_crack_bar"] == pytest.approx(260.0, rel=0.25)
    without, with_effect = (
        _held_out_p_fit(tmp_path, files, "nominal", None),
        _held_out_p_fit(tmp_path, files, "effect", written),
    )
    assert 100.0 - with_effect < 0.95 * (100.0 - without), (without, with_effect)
