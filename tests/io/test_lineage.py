"""Nothing on disk is trusted: tampered, swapped, damaged, newer or half-written artifacts are
recomputed or refused (exit 2, one line), never reused or blessed; one writer per workdir."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from typer.testing import CliRunner

from conftest import synthetic_run, write_csv
from hstid.cli import app
from hstid.io.artifacts import read_artifact

runner = CliRunner()
HSTID = str(Path(sys.executable).with_name("hstid"))
RUNS = ("run_05", "run_09")


def _fit_args(files, work, *extra):
    return [
        "fit",
        *map(str, files),
        "-w",
        str(work),
        "--models",
        "arx",
        "--train",
        "run_09",
        "--plots",
        str(work.parent / "plots"),
        *extra,
    ]


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """A small workdir made by ``hstid fit`` (ingest, filter, torque of two short runs, an ARX fit)."""
    root = tmp_path_factory.mktemp("pristine")
    files = [
        write_csv(synthetic_run(4000, seed=k), root / f"{name}.csv") for k, name in enumerate(RUNS)
    ]
    work = root / "work"
    result = runner.invoke(app, _fit_args(files, work))
    assert result.exit_code == 0, result.output
    return work, files


@pytest.fixture
def workdir(pristine, tmp_path):
    """A copy of the pristine workdir, and the run files it was made from."""
    work, files = pristine
    copy = tmp_path / "work"
    shutil.copytree(work, copy)
    return copy, files


def _artifacts(work: Path) -> list[Path]:
    return sorted(work.rglob("*.h5"))


def _assert_strict_clean(work: Path) -> None:
    """``hstid inspect --strict`` passes on every artifact; no hidden temporary is left."""
    for path in _artifacts(work):
        result = runner.invoke(app, ["inspect", str(path), "--strict"])
        assert result.exit_code == 0, (path, result.output)
    hidden = [p for p in work.rglob(".*") if ".tmp-" in p.name]
    assert hidden == []


def _one_error_line(result, *fragments: str) -> str:
    """The exit code is 2 and stderr is one line holding every fragment (no internal error)."""
    assert result.exit_code == 2, result.output
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("hstid: error: ") and "internal error" not in lines[0]
    for fragment in fragments:
        assert fragment in lines[0], (fragment, lines[0])
    return lines[0]


def _notices(result) -> list[str]:
    return [line for line in result.stderr.splitlines() if line.endswith("; recomputing")]


def _scale_dataset(path: Path, name: str, factor: float) -> None:
    with h5py.File(path, "r+") as f:
        f[name][...] = f[name][()] * factor


def _set_root_attr(path: Path, key: str, value: str) -> None:
    with h5py.File(path, "r+") as f:
        f.attrs[key] = value


# --------------------------------------------------------------------------- verified reuse


def test_a_tampered_ingest_artifact_is_reingested_and_never_blessed(workdir):
    work, files = workdir
    ingest = work / "run_09" / "ingest.h5"
    pristine_p = read_artifact(ingest)["p"].copy()
    _scale_dataset(ingest, "p", 1.05)
    assert (
        runner.invoke(app, ["inspect", str(work / "run_09" / "filter.h5"), "--strict"]).exit_code
        == 2
    )
    assert (
        runner.invoke(app, ["inspect", str(ingest), "--strict"]).exit_code == 2
    )  # its own content is edited

    result = runner.invoke(app, _fit_args(files, work))
    assert result.exit_code == 0, result.output
    notices = _notices(result)
    assert any(str(ingest) in n and "differs from the digest" in n for n in notices), result.stderr
    np.testing.assert_array_equal(
        read_artifact(ingest)["p"], pristine_p
    )  # made again from the source
    _assert_strict_clean(work)


def test_filter_alone_refuses_an_edited_ingest_artifact_it_cannot_remake(workdir):
    work, _ = workdir
    ingest, filtered = work / "run_09" / "ingest.h5", work / "run_09" / "filter.h5"
    _scale_dataset(ingest, "p", 1.05)
    before = filtered.read_bytes()
    result = runner.invoke(app, ["filter", "run_09", "-w", str(work)])
    line = _one_error_line(result, str(ingest), "differs from the digest")
    assert "parent ingest.h5 changed" not in line
    assert filtered.read_bytes() == before  # nothing overwritten


def test_a_changed_parent_is_announced_and_recomputed(workdir):
    """ingest.h5 made again (a legitimate new ingest): filter.h5 is recomputed, and says why."""
    work, files = workdir
    assert runner.invoke(app, ["ingest", str(files[1]), "-w", str(work), "--force"]).exit_code == 0
    result = runner.invoke(app, ["filter", "run_09", "-w", str(work), "--json", "-"])
    assert result.exit_code == 0, result.output
    assert json.loads(result.stdout)[0]["skipped"] is False
    assert _notices(result) == [
        f"hstid: {work / 'run_09' / 'filter.h5'}: parent ingest.h5 changed since it was written; recomputing"
    ]
    assert (
        runner.invoke(app, ["inspect", str(work / "run_09" / "filter.h5"), "--strict"]).exit_code
        == 0
    )


def test_an_edited_fit_is_recomputed_not_reused(workdir):
    work, files = workdir
    fit = work / "run_09" / "fit-arx.h5"
    art = read_artifact(fit)
    scores = art.attrs["scores"]
    with h5py.File(fit, "r+") as f:
        attrs = json.loads(f.attrs["attrs_json"])
        attrs["scores"]["run_05"]["T_d"]["arx"]["fit_percent"] = 99.9
        f.attrs["attrs_json"] = json.dumps(attrs, sort_keys=True)
    out = work.parent / "fit.json"
    result = runner.invoke(app, _fit_args(files, work, "--json", str(out)))
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    assert data["skipped"] is False
    assert data["scores"] == scores
    assert any(str(fit) in n for n in _notices(result))
    _assert_strict_clean(work)


def test_an_edited_greybox_is_estimated_again_not_reused(workdir, tmp_path):
    from hstid.config import default_config_path

    work, files = workdir
    config = tmp_path / "few.toml"
    text = default_config_path().read_text()
    assert "max_evaluations = 60" in text
    config.write_text(text.replace("max_evaluations = 60", "max_evaluations = 3"))

    def greybox() -> tuple[dict, object]:
        out = tmp_path / "g.json"
        result = runner.invoke(
            app,
            [
                "greybox",
                *map(str, files),
                "--train",
                "run_09",
                "-w",
                str(work),
                "-c",
                str(config),
                "--json",
                str(out),
            ],
        )
        assert result.exit_code == 0, result.output
        return json.loads(out.read_text()), result

    first, _ = greybox()
    path = work / "run_09" / "greybox.h5"
    _scale_dataset(path, "cost_history", 0.5)
    again, result = greybox()
    assert again["skipped"] is False
    assert (again["estimates"], again["cost_history"]) == (
        first["estimates"],
        first["cost_history"],
    )  # estimated again, not read from the edit
    assert any(str(path) in n and "differs from the digest" in n for n in _notices(result)), (
        result.stderr
    )
    _assert_strict_clean(work)


def test_a_swapped_run_is_refused_by_filter_and_remade_by_fit(workdir):
    work, files = workdir
    shutil.copy2(work / "run_05" / "ingest.h5", work / "run_09" / "ingest.h5")
    filtered = work / "run_09" / "filter.h5"
    before = filtered.read_bytes()
    result = runner.invoke(app, ["filter", "run_09", "-w", str(work)])
    _one_error_line(result, str(work / "run_09" / "ingest.h5"), "'run_05'", "'run_09'")
    assert filtered.read_bytes() == before
    result = runner.invoke(
        app, ["torque", "run_09", "-w", str(work)]
    )  # torque.h5's parent is still run_09's filter.h5
    assert result.exit_code == 0, result.output

    result = runner.invoke(app, _fit_args(files, work))
    assert result.exit_code == 0, result.output
    assert any("holds run 'run_05', not 'run_09'" in n for n in _notices(result)), result.stderr
    assert read_artifact(work / "run_09" / "filter.h5").attrs["run"] == "run_09"
    _assert_strict_clean(work)


# --------------------------------------------------------------------------- newer schema


@pytest.mark.parametrize("target", ["run_09/ingest.h5", "run_09/fit-arx.h5"])
@pytest.mark.parametrize("command", ["filter", "fit", "fit --force", "ingest --force"])
def test_an_artifact_of_a_newer_schema_is_refused_and_never_overwritten(workdir, target, command):
    work, files = workdir
    path = work / target
    stage = path.stem.split("-")[0]
    _set_root_attr(path, "schema", f"hstid.{stage}/2")
    before = path.read_bytes()
    name, *flags = command.split()
    args = {
        "filter": ["filter", "-w", str(work)],
        "fit": _fit_args(files, work),
        "ingest": ["ingest", *map(str, files), "-w", str(work)],
    }[name] + flags
    result = runner.invoke(app, args)
    if name == "ingest" and stage == "fit" or name == "filter" and stage == "fit":
        assert result.exit_code == 0, result.output  # these commands neither read nor write fit.h5
    else:
        _one_error_line(result, str(path), f"hstid.{stage}/2", f"hstid.{stage}/1")
    assert path.read_bytes() == before


# --------------------------------------------------------------------------- bad artifacts


def _truncate(path: Path) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 3 // 5])


def _flip_data_bytes(path: Path) -> None:
    """Flip bytes inside the stored values of dataset p (seeded offsets)."""
    with h5py.File(path, "r") as f:
        offset, size = f["p"].id.get_offset(), f["p"].id.get_storage_size()
    rng = np.random.default_rng(7)
    with open(path, "r+b") as f:
        for k in sorted(rng.integers(offset, offset + size, 8).tolist()):
            f.seek(k)
            byte = f.read(1)
            f.seek(k)
            f.write(bytes([byte[0] ^ 0x5A]))


def _malformed_parents(path: Path) -> None:
    _set_root_attr(path, "parents_json", '[{"path": "x.h5", "sha256": 12}')


DAMAGES = {
    "truncated": (_truncate, "damaged or unreadable HDF5"),
    "flipped": (_flip_data_bytes, "differs from the digest"),
    "parents_json": (_malformed_parents, "malformed attribute parents_json"),
}


@pytest.mark.parametrize("damage", list(DAMAGES))
def test_a_damaged_artifact_is_a_user_error_and_remade_from_the_source(workdir, damage):
    work, files = workdir
    make, fragment = DAMAGES[damage]
    ingest = work / "run_09" / "ingest.h5"
    make(ingest)
    inspected = runner.invoke(app, ["inspect", str(ingest), "--strict"])
    if damage == "flipped":  # readable, but not what was written
        assert inspected.exit_code == 2 and "EDITED" in inspected.stdout
    else:
        _one_error_line(inspected, str(ingest), fragment)
    _one_error_line(
        runner.invoke(app, ["filter", "run_09", "-w", str(work)]), str(ingest), fragment
    )
    result = runner.invoke(app, _fit_args(files, work))
    assert result.exit_code == 0, result.output
    assert any(str(ingest) in n and fragment in n for n in _notices(result)), result.stderr
    _assert_strict_clean(work)


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([HSTID, *args], capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("kind", ["dev_zero", "fifo", "folder"])
def test_a_parent_that_is_no_regular_file_is_refused_not_hashed(workdir, kind):
    work, files = workdir
    where = {
        "dev_zero": Path("/dev/zero"),
        "fifo": work.parent / "fifo",
        "folder": work / "run_05",
    }[kind]
    if kind == "fifo":
        os.mkfifo(where)
    filtered = work / "run_09" / "filter.h5"
    record = [
        {"path": str(where), "sha256": "0" * 64, "schema": "hstid.ingest/1", "abspath": str(where)}
    ]
    _set_root_attr(filtered, "parents_json", json.dumps(record))
    done = _cli("inspect", str(filtered), "--strict")  # a subprocess: a hang fails by its timeout
    assert done.returncode == 2, done.stdout + done.stderr
    (line,) = done.stderr.strip().splitlines()
    assert (
        line.startswith("hstid: error: ") and str(filtered) in line and "not a regular file" in line
    )


# --------------------------------------------------------------------------- locks, temporaries, kills

_HOLDER = textwrap.dedent(
    """
    import sys, time
    from hstid.io.lock import workdir_lock
    with workdir_lock(sys.argv[1]):
        print("locked", flush=True)
        time.sleep(float(sys.argv[2]))
    """
)


def _hold_lock(work: Path, seconds: float) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", _HOLDER, str(work), str(seconds)], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout.readline().strip() == "locked"
    return proc


def test_a_second_writer_exits_with_no_wait_or_waits_and_says_for_whom(workdir):
    work, _ = workdir
    filtered = work / "run_09" / "filter.h5"
    before = filtered.read_bytes()
    holder = _hold_lock(work, 3.0)
    try:
        result = runner.invoke(app, ["filter", "--force", "-w", str(work), "--no-wait"])
        _one_error_line(result, str(work), f"pid {holder.pid}", "--no-wait")
        assert filtered.read_bytes() == before
        assert (
            runner.invoke(app, ["inspect", str(filtered), "--strict"]).exit_code == 0
        )  # readers take no lock
        result = runner.invoke(app, ["filter", "--force", "-w", str(work)])
        assert result.exit_code == 0, result.output
        waited = [
            line for line in result.stderr.splitlines() if line.startswith("hstid: waiting for")
        ]
        assert waited == [
            f"hstid: waiting for pid {holder.pid}, which is writing into {work} (it holds {work / '.hstid.lock'})"
        ]
        assert holder.wait(timeout=30) == 0
    finally:
        holder.kill()
    assert filtered.read_bytes() != before


def test_a_quiet_writer_waits_without_a_word(workdir):
    work, _ = workdir
    holder = _hold_lock(work, 1.5)
    try:
        result = runner.invoke(app, ["filter", "--force", "-w", str(work), "--quiet"])
        assert result.exit_code == 0, result.output
        assert result.stderr == "" and result.stdout == ""
        assert holder.wait(timeout=30) == 0
    finally:
        holder.kill()


def test_temporaries_of_dead_writers_are_removed_and_a_live_writers_kept(workdir):
    work, _ = workdir
    folder = work / "run_09"
    dead = subprocess.run(
        [sys.executable, "-c", "import os; print(os.getpid())"],
        capture_output=True,
        text=True,
        check=True,
    )
    dead_pid = int(dead.stdout)
    live = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    try:
        stale = [
            folder / f".filter.h5.tmp-{dead_pid}-k2j4h5",
            folder / f".ingest.h5.tmp-{dead_pid}-0",
            folder / ".fit.json.tmp-abc123",
        ]
        kept = folder / f".filter.h5.tmp-{live.pid}-q8w7e6"
        for p in (*stale, kept):
            p.write_bytes(b"half")
        long_ago = time.time() - 3600
        os.utime(stale[2], (long_ago, long_ago))  # no pid in its name: removed for its age
        result = runner.invoke(
            app, ["filter", "run_05", "-w", str(work)]
        )  # writes into run_05 only: run_09 is swept by the lock
        assert result.exit_code == 0, result.output
        assert [p.exists() for p in stale] == [False, False, False]
        assert kept.exists()
    finally:
        live.kill()
        live.wait()


def test_two_processes_writing_one_workdir_leave_every_artifact_strict_clean(pristine, tmp_path):
    _, files = pristine
    work = tmp_path / "work"
    cmd = [HSTID, *_fit_args(files, work, "--force")]
    jsons = [tmp_path / f"fit{k}.json" for k in range(2)]
    procs = [
        subprocess.Popen(
            [*cmd, "--json", str(j)], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True
        )
        for j in jsons
    ]
    errors = [p.communicate(timeout=120)[1] for p in procs]
    assert [p.returncode for p in procs] == [0, 0], errors
    first, second = (json.loads(j.read_text()) for j in jsons)
    assert first["scores"] == second["scores"]
    _assert_strict_clean(work)


def test_killed_writers_leave_a_workdir_that_one_rerun_makes_strict_clean(pristine, tmp_path):
    _, files = pristine
    work = tmp_path / "work"
    shutil.copytree(pristine[0], work)
    rng = np.random.default_rng(20240611)
    for delay in rng.uniform(0.8, 3.5, size=3):
        proc = subprocess.Popen(
            [HSTID, *_fit_args(files, work, "--force")],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        time.sleep(float(delay))
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    result = runner.invoke(app, _fit_args(files, work))
    assert result.exit_code == 0, result.output
    _assert_strict_clean(work)
