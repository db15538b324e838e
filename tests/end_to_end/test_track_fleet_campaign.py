"""``hstid track`` on a simulated fleet through the CLI: alarms on every machine whose wear is
tracked (naming the worn parameter) and on none that does not wear.

Six machines, eight weeks, one run a week at a fifth of its length, seed 37: machine m002's
leakage grows, m005's pump efficiency falls, m003's swashplate slows (not tracked: no claim),
m001, m004 and m006 do not wear. The truth (``fleet.json``) is read here only.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app

pytestmark = pytest.mark.slow

#: The fleet's wear names → the tracked parameters'.
TRACKED_AS = {"leakage.coeff": "leakage_coeff", "eta_vp_scale": "eta_vp_scale"}


def test_track_alarms_on_the_worn_machines_only(tmp_path: Path):
    out = tmp_path / "fleet"
    args = ["simulate", "--campaign", "fleet", "--machines", "6", "--weeks", "8"]
    args += ["--runs-per-week", "1", "--duration-scale", "0.2", "--seed", "37"]
    r = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    files = [str(p) for p in sorted(out.glob("m*/*.csv"))]
    assert len(files) == 48
    report = tmp_path / "track.json"
    r = CliRunner().invoke(
        app, ["track", *files, "--workdir", str(tmp_path / "w"), "--json", str(report)]
    )
    assert r.exit_code == 0, r.output
    machines = json.loads(report.read_text())["machines"]
    truth = json.loads((out / "fleet.json").read_text())["machines"]
    tracked = {
        m: TRACKED_AS[next(iter(t["wear"]))]
        for m, t in truth.items()
        if set(t["wear"]) & set(TRACKED_AS)
    }
    unworn = [m for m, t in truth.items() if not t["wear"]]
    assert tracked and len(set(tracked.values())) == 2 and unworn
    for m, parameter in tracked.items():
        assert [a["parameter"] for a in machines[m]["alarms"]] == [parameter], (m, machines[m])
    for m in unworn:
        assert machines[m]["alarms"] == [], (m, machines[m])
    for m in machines:
        assert (tmp_path / "w" / "track" / f"{m}.png").exists()
