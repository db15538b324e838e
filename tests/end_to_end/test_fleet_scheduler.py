"""``--scheduler processes:2`` through the CLI: ``hstid track`` on a small simulated fleet,
``hstid fit`` and ``hstid observe`` on bundled runs give the JSON of the serial call, every
per-run stage a task on a local cluster of two worker processes.

Four machines, four weeks, one run a week at a fifth of its length, seed 37 (16 runs); fit on
runs 5, 8 and 9 of the bundled campaign with ARX models; the observer with the config's nominal
parameters on runs 5 and 9.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
from typer.testing import CliRunner

from hstid.cli import app

pytestmark = pytest.mark.slow

BUNDLED = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"


def test_track_on_two_processes_gives_the_serial_json(tmp_path: Path):
    out = tmp_path / "fleet"
    args = ["simulate", "--campaign", "fleet", "--machines", "4", "--weeks", "4"]
    args += ["--runs-per-week", "1", "--duration-scale", "0.2", "--seed", "37"]
    r = CliRunner().invoke(app, [*args, "--out", str(out)])
    assert r.exit_code == 0, r.output
    files = [str(p) for p in sorted(out.glob("m*/*.csv"))]
    assert len(files) == 16
    reports = {s: report.read_bytes() for s, (report, _) in _both(tmp_path, "track", files).items()}
    assert reports["serial"] == reports["processes:2"]
    assert len(list((tmp_path / "processes-2").glob("m*/*/track.h5"))) == 16
    machines = json.loads(reports["serial"])["machines"]
    assert len(machines) == 4
    assert any(rows for m in machines.values() for rows in m["params"].values())


def test_fit_on_two_processes_gives_the_serial_scores(tmp_path: Path):
    files = [str(BUNDLED / f"run_{k:02d}.csv.gz") for k in (5, 8, 9)]
    reports = {
        s: _without_timings(json.loads(report.read_text()), str(work))
        for s, (report, work) in _both(tmp_path, "fit", [*files, "--models", "arx"]).items()
    }
    assert reports["serial"] == reports["processes:2"]
    assert set(reports["serial"]["scores"]) == {"run_05", "run_08", "run_09"}


def test_observe_on_two_processes_gives_the_serial_json(tmp_path: Path):
    files = [str(BUNDLED / f"run_{k:02d}.csv.gz") for k in (5, 9)]
    args = [*files, "--train", "run_09", "--nominal"]
    reports = {
        s: report.read_bytes() for s, (report, _) in _both(tmp_path, "observe", args).items()
    }
    assert reports["serial"] == reports["processes:2"]
    assert set(json.loads(reports["serial"])["runs"]) == {"run_05", "run_09"}


def _both(tmp_path: Path, command: str, args: list[str]) -> dict[str, tuple[Path, Path]]:
    """``hstid COMMAND ARGS --json`` with ``--scheduler`` serial, then processes:2, each into a
    workdir of its own: per scheduler, the JSON file and the workdir."""
    out = {}
    for scheduler in ("serial", "processes:2"):
        report = tmp_path / f"{scheduler}.json"
        work = tmp_path / scheduler.replace(":", "-")
        r = CliRunner().invoke(
            app,
            [command, *args, "-w", str(work), "--json", str(report), "--scheduler", scheduler],
        )
        assert r.exit_code == 0, r.output
        out[scheduler] = report, work
    return out


def _without_timings(data, work: str):
    """The fit JSON but its wall-clock times, with the workdir's path written ``W``."""
    if isinstance(data, dict):
        return {k: _without_timings(v, work) for k, v in data.items() if k not in _TIMES}
    if isinstance(data, list):
        return [_without_timings(v, work) for v in data]
    return data.replace(work, "W") if isinstance(data, str) else data


#: The keys of the fit JSON that hold wall-clock times [s].
_TIMES = ("time_s", "timing_s")
