"""``hstid track`` on simulated fleets through the CLI: alarms on every worn machine (naming the
worn parameter) and on none that does not wear.

Six machines, eight weeks, one run a week at a fifth of its length, seed 37: machine m002's
leakage grows, m005's pump efficiency falls, m003's swashplate slows (no claim: one run a week
seldom gives the four runs with pedal steps its trend needs), m001, m004 and m006 do not wear.
Five machines, eight weeks, two runs a week from a logging plan of four runs of which two have
pedal steps (runs 5, 8, 9, 11), seed 42: m001's swashplate slows, m004's leakage grows, m005's
pump efficiency falls, m002 and m003 do not wear. The truth (``fleet.json``) is read here only.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.virtual.settings import default_settings_path

pytestmark = pytest.mark.slow

#: The fleet's wear names → the tracked parameters'.
TRACKED_AS = {
    "leakage.coeff": "leakage_coeff",
    "eta_vp_scale": "eta_vp_scale",
    "swashplate_lag.tau": "swashplate_lag",
}


def test_track_alarms_on_the_worn_machines_only(tmp_path: Path):
    machines, truth = _tracked_fleet(tmp_path, machines=6, runs_per_week=1, seed=37)
    tracked = {
        m: TRACKED_AS[next(iter(t["wear"]))]
        for m, t in truth.items()
        if set(t["wear"]) & {"leakage.coeff", "eta_vp_scale"}
    }
    unworn = [m for m, t in truth.items() if not t["wear"]]
    assert tracked and len(set(tracked.values())) == 2 and unworn
    for m, parameter in tracked.items():
        assert [a["parameter"] for a in machines[m]["alarms"]] == [parameter], (m, machines[m])
    for m in unworn:
        assert machines[m]["alarms"] == [], (m, machines[m])
    for m in machines:
        assert (tmp_path / "w" / "track" / f"{m}.png").exists()


#: A logging plan with pedal steps half the time (runs 8 and 9 of §5.2.2).
STEP_PLAN = ("run_05", "run_08", "run_09", "run_11")


def test_with_pedal_steps_logged_every_kind_of_wear_alarms(tmp_path: Path):
    settings = tmp_path / "plan.toml"
    settings.write_text(_settings_with_runs(STEP_PLAN))
    machines, truth = _tracked_fleet(
        tmp_path, machines=5, runs_per_week=2, seed=42, extra=["--settings", str(settings)]
    )
    worn = {m: TRACKED_AS[next(iter(t["wear"]))] for m, t in truth.items() if t["wear"]}
    assert set(worn.values()) == set(TRACKED_AS.values())
    for m, t in truth.items():
        expected = [worn[m]] if m in worn else []
        assert [a["parameter"] for a in machines[m]["alarms"]] == expected, (m, machines[m])


def _settings_with_runs(keep: tuple[str, ...]) -> str:
    """The bundled virtual-forwarder settings with only the campaign runs ``keep``."""
    body, fleet = default_settings_path().read_text().split("\n[fleet]", 1)
    head, *runs = body.split("[[campaign.runs]]")
    kept = [r for r in runs if any(f'name = "{k}"' in r for k in keep)]
    assert len(kept) == len(keep)
    return head + "".join("[[campaign.runs]]" + r for r in kept) + "\n[fleet]" + fleet


def _tracked_fleet(
    tmp_path: Path, *, machines: int, runs_per_week: int, seed: int, extra: list[str] = ()
):
    """Simulate a fleet (eight weeks, runs at a fifth of their length) and track it; the track
    JSON's machines and the truth's."""
    out = tmp_path / "fleet"
    args = ["simulate", "--campaign", "fleet", "--machines", str(machines), "--weeks", "8"]
    args += ["--runs-per-week", str(runs_per_week), "--duration-scale", "0.2", *extra]
    r = CliRunner().invoke(app, [*args, "--seed", str(seed), "--out", str(out)])
    assert r.exit_code == 0, r.output
    files = [str(p) for p in sorted(out.glob("m*/*.csv"))]
    assert len(files) == machines * 8 * runs_per_week
    report = tmp_path / "track.json"
    r = CliRunner().invoke(
        app, ["track", *files, "--workdir", str(tmp_path / "w"), "--json", str(report)]
    )
    assert r.exit_code == 0, r.output
    truth = json.loads((out / "fleet.json").read_text())["machines"]
    return json.loads(report.read_text())["machines"], truth
