"""The command contract: help, version, ingest -> filter -> inspect, skips, JSON."""

from __future__ import annotations

import json

import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import synthetic_run, write_csv
from hstid import __version__, read_run
from hstid.cli import app
from hstid.config import default_config_path
from hstid.io.artifacts import read_artifact

runner = CliRunner()


def test_help_and_version():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    for command in ("ingest", "filter", "inspect"):
        assert command in result.stdout
    result = runner.invoke(app, ["--version"])
    assert result.exit_code == 0 and result.stdout.strip() == f"hstid {__version__}"
    assert runner.invoke(app, []).exit_code in (0, 2)  # no_args_is_help


@pytest.fixture
def workdir(tmp_path):
    files = [
        write_csv(synthetic_run(6000, seed=k), tmp_path / f"run_{k:02d}.csv.gz") for k in (9, 10)
    ]
    work = tmp_path / "work"
    result = runner.invoke(app, ["ingest", *map(str, files), "--workdir", str(work)])
    assert result.exit_code == 0, result.output
    return work, files


def test_ingest_filter_inspect(workdir):
    work, files = workdir
    result = runner.invoke(
        app, ["filter", "run_09", "run_10", "--workdir", str(work), "--json", "-"]
    )
    assert result.exit_code == 0, result.output
    rows = json.loads(result.stdout)
    assert [(r["run"], r["skipped"], r["samples"]) for r in rows] == [
        ("run_09", False, 450),
        ("run_10", False, 450),
    ]
    run = read_run(work / "run_10" / "filter.h5")
    assert run.fs == pytest.approx(100.0) and run.meta["gear"] == "high"
    art = read_artifact(work / "run_10" / "filter.h5", "filter")
    assert art.attrs["filters"]["omega_m"] == {
        "order": 2,
        "cutoff_hz": 4.0,
        "hold_rate_hz": 10.0,
        "fs_hz": 1000.0,
    }
    assert art["design/i_p/sos"].shape == (1, 6)  # order 2: one second-order section

    result = runner.invoke(app, ["inspect", str(work / "run_10" / "filter.h5"), "--json", "-"])
    assert result.exit_code == 0
    info = json.loads(result.stdout)
    assert info["schema"] == "hstid.filter/1"
    assert [n["status"] for n in info["lineage"]] == ["root", "ok", "ok"]
    assert info["lineage"][2]["path"].endswith("run_10.csv.gz")
    assert {d["name"]: d["units"] for d in info["datasets"]}["omega_p"] == "rad/s"
    text = runner.invoke(app, ["inspect", str(work / "run_10" / "filter.h5")]).stdout
    assert "hstid.ingest/1" in text and "omega_m" in text and "rad/s" in text


def test_skips_say_so_and_config_changes_rerun_only_what_they_touch(workdir, tmp_path):
    work, files = workdir
    assert runner.invoke(app, ["filter", "--workdir", str(work)]).exit_code == 0
    again = runner.invoke(app, ["filter", "--workdir", str(work)])
    assert "run_09: up to date, skipped" in again.stdout
    assert (
        "up to date, skipped"
        in runner.invoke(app, ["ingest", str(files[0]), "-w", str(work)]).stdout
    )

    cfg = tmp_path / "slow.toml"
    cfg.write_text(
        default_config_path().read_text().replace("cutoff_hz = 25.0", "cutoff_hz = 10.0")
    )
    before = read_run(work / "run_09" / "filter.h5").signals["p"]
    result = runner.invoke(
        app, ["filter", "run_09", "-w", str(work), "--config", str(cfg), "--json", "-"]
    )
    assert json.loads(result.stdout)[0]["skipped"] is False
    after = read_run(work / "run_09" / "filter.h5").signals["p"]
    assert np.std(np.diff(after)) < np.std(np.diff(before))
    # The ingest sections did not change: re-ingesting with the new config skips.
    result = runner.invoke(
        app, ["ingest", str(files[0]), "-w", str(work), "--config", str(cfg), "--json", "-"]
    )
    assert json.loads(result.stdout)[0]["skipped"] is True


def test_filter_uses_the_config_the_run_was_ingested_with(tmp_path):
    cfg = tmp_path / "trim.toml"
    cfg.write_text(
        default_config_path().read_text().replace("trim_end_samples = 1000", "trim_end_samples = 0")
    )
    path = write_csv(synthetic_run(3000), tmp_path / "run_01.csv")
    work = tmp_path / "w"
    assert runner.invoke(app, ["ingest", str(path), "-w", str(work), "-c", str(cfg)]).exit_code == 0
    assert runner.invoke(app, ["filter", "-w", str(work)]).exit_code == 0
    assert (
        read_run(work / "run_01" / "filter.h5").n_samples == 250
    )  # 3000 samples, 500 trimmed at the start


def test_inspect_strict_fails_on_a_changed_parent(workdir):
    work, files = workdir
    files[0].write_bytes(files[0].read_bytes() + b"\n")
    result = runner.invoke(app, ["inspect", str(work / "run_09" / "ingest.h5"), "--strict"])
    assert result.exit_code == 2
    assert "CHANGED" in result.stdout


def test_help_lists_every_command_without_importing_them():
    """``hstid --help`` is answered from hstid.cli.COMMANDS; each summary there is the first
    paragraph of the command's docstring, and the listed commands are the registered ones."""
    import importlib
    import inspect
    import subprocess
    import sys

    from hstid.cli import COMMANDS

    for name, (module, function, summary) in COMMANDS.items():
        doc = inspect.getdoc(getattr(importlib.import_module(f"hstid.cli.{module}"), function))
        assert summary == doc.split("\n\n")[0], name
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert all(name in result.stdout for name in COMMANDS)
    code = (
        "import sys; from hstid.cli import main; sys.argv = ['hstid', '--help']\n"
        "try:\n    main()\nexcept SystemExit:\n    pass\n"
        "print(sorted(m for m in ('hstid.cli.fit', 'hstid.cli.simulate', 'hstid.cli.validate') "
        "if m in sys.modules))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True
    ).stdout
    assert out.strip().splitlines()[-1] == "[]"
