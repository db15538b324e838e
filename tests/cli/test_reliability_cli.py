"""Probes from outside: every user mistake is one line ``hstid: error: ...`` on stderr, exit
code 2, and nothing written; run arguments stay inside the workdir."""

from __future__ import annotations

import errno
import os
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import scipy.io
from typer.testing import CliRunner

from conftest import COLUMNS, synthetic_run, write_csv
from hstid.cli import app
from hstid.errors import InputError

runner = CliRunner()


def _files(root: Path) -> set[Path]:
    """Every file and folder under ``root``."""
    return set(root.rglob("*"))


def _run_csv(folder: Path, name: str, seed: int = 0) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    return write_csv(synthetic_run(2000, seed=seed), folder / f"{name}.csv")


def _constant_csv(folder: Path, name: str) -> Path:
    frame = synthetic_run(2000)
    for column in COLUMNS[1:]:
        frame[column] = frame[column].iloc[0]
    return write_csv(frame, folder / f"{name}.csv")


def _one_error_line(result, fragment: str = "") -> str:
    """The one stderr line of a user mistake (exit 2), checked to hold ``fragment``."""
    assert result.exit_code == 2, (result.exit_code, result.output)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hstid: error: "), lines[0]
    assert fragment in lines[0], lines[0]
    assert "Traceback" not in result.output
    return lines[0]


# ------------------------------------------------------------------ command-line mistakes


@pytest.mark.parametrize(
    ("args", "message", "command"),
    [
        (["ingest", "run_01.csv", "-w", "W", "--bogus"], "No such option: --bogus", "hstid ingest"),
        (["ingest"], "Missing argument 'FILE'", "hstid ingest"),
        (
            ["ingest", "run_01.csv", "-w", "W", "--gear", "reverse"],
            "Invalid value for '--gear'",
            "hstid ingest",
        ),
        (["ingest", "run_01.csv", "-w"], "Option '-w' requires an argument", "hstid ingest"),
        (
            ["simulate", "--seed", "-1", "--out", "S"],
            "Invalid value for '--seed'",
            "hstid simulate",
        ),
        (["filtr"], "No such command 'filtr'", "hstid"),
        (["--bogus", "ingest"], "No such option: --bogus", "hstid"),
    ],
    ids=[
        "unknown-option",
        "missing-argument",
        "bad-choice",
        "option-without-value",
        "bad-value",
        "unknown-command",
        "unknown-root-option",
    ],
)
def test_command_line_mistake_is_one_line_naming_the_help(
    tmp_path, monkeypatch, args, message, command
):
    monkeypatch.chdir(tmp_path)
    _run_csv(tmp_path, "run_01")
    before = _files(tmp_path)
    line = _one_error_line(runner.invoke(app, args), message)
    assert line.endswith(f"(see '{command} --help')")
    assert _files(tmp_path) == before


def test_bare_hstid_still_shows_the_help():
    result = runner.invoke(app, [])
    assert "Usage" in result.output and "ingest" in result.output
    assert "hstid: error" not in result.output


# ------------------------------------------------------------------ the workdir and output paths


def test_read_only_workdir_is_refused_before_reading(tmp_path, monkeypatch):
    csv = _run_csv(tmp_path / "data", "run_01")
    work = tmp_path / "work"
    work.mkdir()
    if os.geteuid() == 0:  # root writes through mode bits: deny the folder where the CLI asks
        real = os.access
        monkeypatch.setattr(
            os,
            "access",
            lambda p, mode, **k: (
                False if Path(p) == work and mode & os.W_OK else real(p, mode, **k)
            ),
        )
    else:
        work.chmod(0o555)
    try:
        _one_error_line(
            runner.invoke(app, ["ingest", str(csv), "-w", str(work)]), f"{work}: permission denied"
        )
    finally:
        work.chmod(0o755)
    assert _files(work) == set()


def test_workdir_under_a_file_is_refused(tmp_path):
    csv = _run_csv(tmp_path, "run_01")
    before = _files(tmp_path)
    _one_error_line(
        runner.invoke(app, ["ingest", str(csv), "-w", str(csv / "work")]), "is a file, not a folder"
    )
    assert _files(tmp_path) == before


@pytest.mark.parametrize(
    ("error", "fragment", "code"),
    [
        (
            PermissionError(errno.EACCES, "Permission denied", "W/run_01/ingest.h5"),
            "hstid: error: W/run_01/ingest.h5: permission denied",
            2,
        ),
        (
            OSError(errno.EROFS, "Read-only file system", "W/run_01"),
            "hstid: error: W/run_01: read-only file system",
            2,
        ),
        (
            OSError(errno.ENOSPC, "No space left on device"),
            "hstid: error: no space left on the device",
            2,
        ),
        (
            OSError(errno.ENAMETOOLONG, "File name too long", "W/" + "r" * 300),
            "hstid: error: W/rrrrrrrrrrrrrrrrrrrr…(300 characters)…rrrrrrrrrrrrrrrrrrrr: file name too long",
            2,
        ),
        (OSError(errno.EIO, "Input/output error", "W/x"), "hstid: internal error: OSError", 1),
    ],
    ids=["permission", "read-only", "disk-full", "name-too-long", "io-error-is-internal"],
)
def test_os_errors_during_work_are_one_line(tmp_path, monkeypatch, error, fragment, code):
    import hstid.cli.ingest as mod

    def failing(*a, **k):
        raise error

    monkeypatch.setattr(mod, "ingest_files", failing)
    monkeypatch.delenv("HSTID_DEBUG", raising=False)
    result = runner.invoke(
        app, ["ingest", str(_run_csv(tmp_path, "run_01")), "-w", str(tmp_path / "w")]
    )
    assert result.exit_code == code
    assert result.stderr.strip().splitlines() == [result.stderr.strip()]
    assert result.stderr.startswith(fragment), result.stderr


LONG = "r" * 300


@pytest.mark.parametrize(
    "args",
    [
        lambda d: ["ingest", str(d / "run_01.csv"), "-w", str(d / "work" / LONG)],
        lambda d: [
            "fit",
            str(d / "run_01.csv"),
            str(d / "run_02.csv"),
            "-w",
            str(d / "work"),
            "--train",
            "run_01",
            "--json",
            str(d / f"{LONG}.json"),
        ],
        lambda d: [
            "validate",
            str(d / "run_01.csv"),
            "-w",
            str(d / "work"),
            "--train",
            "run_01",
            "--plots",
            str(d / LONG),
        ],
        lambda d: [
            "io-fit",
            str(d / "run_01.csv"),
            "--input",
            "i_p",
            "--output",
            "p",
            "--split",
            "1000",
            "--json",
            str(d / f"{LONG}.json"),
        ],
        lambda d: ["simulate", "--out", str(d / LONG)],
    ],
    ids=["ingest-workdir", "fit-json", "validate-plots", "io-fit-json", "simulate-out"],
)
def test_names_too_long_are_refused_before_work(tmp_path, args):
    _run_csv(tmp_path, "run_01")
    _run_csv(tmp_path, "run_02", seed=1)
    before = _files(tmp_path)
    line = _one_error_line(runner.invoke(app, args(tmp_path)), "file name too long")
    assert LONG not in line  # the name is shortened in the message
    assert _files(tmp_path) == before


def test_a_fit_folder_name_too_long_is_refused_before_work(tmp_path):
    names = [
        "a" * 90,
        "b" * 90,
        "c" * 90,
    ]  # each a fine run name; joined with '+' they name one folder of 272
    files = [str(_run_csv(tmp_path, n, seed=i)) for i, n in enumerate(names)]
    before = _files(tmp_path)
    _one_error_line(
        runner.invoke(
            app, ["fit", *files, "-w", str(tmp_path / "work"), "--train", ",".join(names)]
        ),
        "file name too long (a name of 272 bytes",
    )
    assert _files(tmp_path) == before


# ------------------------------------------------------------------ --train, --plot-run, --run


@pytest.mark.parametrize(
    ("command", "extra", "fragment"),
    [
        (
            "fit",
            ["--train", "run_07"],
            "training run 'run_07' is not among the runs given (run_01, run_02)",
        ),
        ("fit", [], "training run 'run_09' is not among the runs given (run_01, run_02)"),
        (
            "fit",
            ["--train", "run_01", "--plot-run", "run_05"],
            "--plot-run 'run_05' is not among the runs given (run_01, run_02)",
        ),
        ("greybox", ["--train", "run_07"], "training run 'run_07' is not among the runs given"),
        (
            "validate",
            ["--train", "run_01,run_07"],
            "training run 'run_07' is not among the runs given",
        ),
        ("discover", ["--train", "run_07"], "training run 'run_07' is not among the runs given"),
        ("discover", ["--train", "run_01,run_02"], "discovery needs at least one held-out run"),
    ],
    ids=[
        "fit-train",
        "fit-default-train",
        "fit-plot-run",
        "greybox-train",
        "validate-train",
        "discover-train",
        "discover-no-held-out",
    ],
)
def test_run_names_are_checked_before_anything_is_written(tmp_path, command, extra, fragment):
    files = [
        str(_run_csv(tmp_path / "data", "run_01")),
        str(_run_csv(tmp_path / "data", "run_02", seed=1)),
    ]
    work = tmp_path / "work"
    _one_error_line(runner.invoke(app, [command, *files, "-w", str(work), *extra]), fragment)
    assert not work.exists()


def test_run_names_of_mat_files_are_read_from_their_headers(tmp_path):
    import h5py

    table = synthetic_run(2000).to_numpy()
    v5 = tmp_path / "umu.mat"
    scipy.io.savemat(v5, {"umu_01": table, "umu_02": table, "notes": np.ones((3, 3))})
    v73 = tmp_path / "umu73.mat"
    with h5py.File(v73, "w") as f:
        f["umu_03"] = table.T  # MATLAB writes column-major: h5py sees 7×N
    work = tmp_path / "work"
    result = runner.invoke(app, ["fit", str(v5), str(v73), "-w", str(work), "--train", "umu_09"])
    _one_error_line(
        result, "training run 'umu_09' is not among the runs given (umu_01, umu_02, umu_03)"
    )
    assert not work.exists()


def test_simulate_refuses_an_unknown_run_before_simulating(tmp_path):
    out = tmp_path / "sim"
    _one_error_line(
        runner.invoke(app, ["simulate", "--out", str(out), "--run", "run_01", "--run", "run_99"]),
        "--run 'run_99' is not a run of campaign 'thesis'",
    )
    assert not out.exists()


# ------------------------------------------------------------------ degenerate training data


@pytest.mark.parametrize(
    ("command", "fragment"),
    [
        (
            "fit",
            "column 'i_p': constant (0.63 A) in training run 'run_03'; "
            "a model of Td on D_p, dp cannot be estimated from it",
        ),
        (
            "validate",
            "column 'p': constant (100.419 bar) in training run 'run_03'; the complete model",
        ),
        ("greybox", "in training run 'run_03'; the complete model"),
        ("discover", "in training run 'run_03'; the complete model"),
    ],
)
def test_constant_training_run_is_refused_before_work(tmp_path, command, fragment):
    data = tmp_path / "data"
    files = [str(_run_csv(data, "run_01")), str(_constant_csv(data, "run_03"))]
    work = tmp_path / "work"
    line = _one_error_line(
        runner.invoke(app, [command, *files, "-w", str(work), "--train", "run_03"]), fragment
    )
    assert str(data / "run_03.csv") in line
    assert not work.exists()


def _torque_run(**signals) -> SimpleNamespace:
    rng = np.random.default_rng(0)
    base = {
        k: rng.standard_normal(50)
        for k in ("T_d", "T_L", "D_p", "D_m", "dp", "omega_p", "omega_m", "p_return")
    }
    return SimpleNamespace(signals={**base, **signals})


def test_constant_torque_stage_signals_are_named_with_their_run():
    from hstid.cli._checks import check_training_signals_vary

    runs = {
        "run_01": _torque_run(),
        "run_02": _torque_run(D_p=np.full(50, 2e-5) + 1e-21 * np.arange(50)),
        "run_03": _torque_run(omega_p=np.full(50, 150.0)),
    }
    check_training_signals_vary(runs, ["run_01"], ["T_d", "D_p", "dp"], "a model of Td")
    with pytest.raises(
        InputError,
        match=r"^training run 'run_02': signal 'D_p' is constant; a model of Td cannot be estimated from it$",
    ):
        check_training_signals_vary(
            runs, ["run_01", "run_02"], ["T_d", "D_p", "dp"], "a model of Td"
        )
    # together: constant in one training run, varying over both
    check_training_signals_vary(
        runs, ["run_01", "run_03"], ["omega_p"], "the complete model", together=True
    )
    with pytest.raises(InputError, match=r"^training run 'run_03': signal 'omega_p' is constant"):
        check_training_signals_vary(
            runs, ["run_03"], ["p", "omega_p"], "the complete model", together=True
        )
    runs["run_04"] = _torque_run(dp=np.full(50, 1e7), p_return=np.full(50, 2.6e6))
    with pytest.raises(InputError, match=r"signal 'p' is constant"):
        check_training_signals_vary(runs, ["run_04"], ["p"], "the complete model")


# ------------------------------------------------------------------ runs stay inside the workdir


@pytest.fixture
def two_workdirs(tmp_path):
    """``W`` with run_01 ingested and ``OTHER`` beside it with run_09 ingested."""
    work, other = tmp_path / "W", tmp_path / "OTHER"
    for w, name in ((work, "run_01"), (other, "run_09")):
        result = runner.invoke(
            app, ["ingest", str(_run_csv(tmp_path / "data", name)), "-w", str(w)]
        )
        assert result.exit_code == 0, result.output
    return work, other


@pytest.mark.parametrize("command", ["filter", "torque"])
@pytest.mark.parametrize(
    ("run", "fragment"),
    [
        (lambda w, o: "../OTHER/run_09", "leads outside the workdir"),
        (lambda w, o: str(o / "run_09"), "leads outside the workdir"),
        (
            lambda w, o: _link(w / "run_09", o / "run_09"),
            "is a symbolic link leading out of the workdir",
        ),
        (lambda w, o: _nested(w), "is not a folder directly in the workdir"),
    ],
    ids=["dot-dot", "absolute", "symlink", "nested"],
)
def test_run_arguments_are_resolved_inside_the_workdir(two_workdirs, command, run, fragment):
    work, other = two_workdirs
    name = run(work, other)
    before = _files(work.parent)
    _one_error_line(
        runner.invoke(app, [command, name, "-w", str(work), "--force"]), f"run '{name}': "
    )
    assert fragment in runner.invoke(app, [command, name, "-w", str(work)]).stderr
    assert _files(work.parent) == before
    assert not (other / "run_09" / "filter.h5").exists()


def test_a_linked_run_leaving_the_workdir_is_refused_when_listing_too(two_workdirs):
    work, other = two_workdirs
    _link(work / "run_09", other / "run_09")
    _one_error_line(runner.invoke(app, ["filter", "-w", str(work)]), "run 'run_09': ")
    assert (
        not (work / "run_01" / "filter.h5").exists()
        and not (other / "run_09" / "filter.h5").exists()
    )


def test_a_run_given_by_its_path_inside_the_workdir_is_that_run(two_workdirs):
    work, _ = two_workdirs
    result = runner.invoke(app, ["filter", str(work.resolve() / "run_01"), "-w", str(work)])
    assert result.exit_code == 0, result.output
    assert (work / "run_01" / "filter.h5").exists()


def _link(link: Path, target: Path) -> str:
    link.symlink_to(target, target_is_directory=True)
    return link.name


def _nested(work: Path) -> str:
    (work / "group" / "run_02").mkdir(parents=True)
    return "group/run_02"
