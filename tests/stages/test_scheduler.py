"""The scheduler of the per-run stages: ``--scheduler`` parsed or refused in one line, tasks
in input order, a failed task's error raised, and a worker killed mid-write leaving the
artifacts of a serial run (its task rerun elsewhere, no file half-written)."""

from __future__ import annotations

import os
import signal
import sys
from pathlib import Path

import cloudpickle
from distributed import LocalCluster
import numpy as np
import pytest
from typer.testing import CliRunner

from hstid.cli import app
from hstid.config import load_config
from hstid.errors import InputError
from hstid.io import artifacts
from hstid.io.artifacts import read_artifact
from hstid.stages.pipeline import chain_runs, prepare_runs_on
from hstid.stages import scheduler
from hstid.stages.scheduler import SERIAL, Scheduler, map_tasks, parse_scheduler
from hstid.stages.track import fleet_file, track_file

#: Two local workers: one is killed, the other carries on (and the restarted one).
TWO = Scheduler("processes", workers=2)


@pytest.mark.parametrize(
    ("text", "expected"),
    [
        (None, SERIAL),
        ("serial", SERIAL),
        ("processes:3", Scheduler("processes", workers=3)),
        ("tcp://10.0.0.5:8786", Scheduler("address", address="tcp://10.0.0.5:8786")),
    ],
)
def test_parse_scheduler_reads_each_form(text, expected):
    assert parse_scheduler(text) == expected


def test_processes_alone_takes_a_worker_per_core():
    s = parse_scheduler("processes")
    assert s.kind == "processes" and s.workers >= 1
    assert s.describe() == f"processes:{s.workers}"


@pytest.mark.parametrize(
    ("text", "says"),
    [
        ("threads", "not one of serial, processes[:N] or tcp://host:port"),
        ("processes:0", "whole number ≥ 1"),
        ("processes:two", "whole number ≥ 1"),
        ("tcp://host", "tcp://host:port"),
        ("tcp://:8786", "tcp://host:port"),
        ("tcp://host:99999", "tcp://host:port"),
    ],
)
def test_parse_scheduler_refuses_a_bad_value_in_one_line(text, says):
    with pytest.raises(InputError, match=None) as caught:
        parse_scheduler(text)
    message = str(caught.value)
    assert says in message and "\n" not in message and repr(text) in message


@pytest.mark.parametrize("command", ["track", "fit", "validate", "discover", "observe", "predict"])
def test_a_bad_scheduler_is_refused_before_any_work(command, tmp_path):
    required = ["--horizon", "0.5"] if command == "predict" else []
    r = CliRunner().invoke(
        app,
        [command, "nothing.csv", "-w", str(tmp_path / "w"), "--scheduler", "threads:2", *required],
    )
    assert r.exit_code == 2
    assert "hstid: error: --scheduler 'threads:2': not one of" in r.output
    assert not (tmp_path / "w").exists()


def test_serial_runs_the_tasks_in_order_in_this_process():
    seen = []
    out = map_tasks(SERIAL, _scaled, [1, 2, 3], on_done=seen.append, factor=10)
    assert out == [10, 20, 30] and seen == [0, 1, 2]


def test_a_cluster_raises_the_first_failed_task_after_every_task_ended(tmp_path):
    done = []
    with pytest.raises(InputError, match="item 1 refused"):
        map_tasks(TWO, _refuse_odd, [0, 1, 2, 3], on_done=done.append, folder=str(tmp_path))
    assert sorted(done) == [0, 1, 2, 3]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["0", "2"]


def test_an_address_reaches_a_running_scheduler():
    with LocalCluster(
        n_workers=1, processes=False, protocol="tcp", dashboard_address=None
    ) as cluster:
        at = parse_scheduler(cluster.scheduler_address)
        assert at.kind == "address"
        assert map_tasks(at, _scaled, [1, 2], factor=3) == [3, 6]


def test_an_address_no_scheduler_answers_is_refused_in_one_line(monkeypatch):
    monkeypatch.setattr(scheduler, "CONNECT_TIMEOUT_S", 1)
    with pytest.raises(InputError, match="no Dask scheduler answers there"):
        map_tasks(parse_scheduler("tcp://127.0.0.1:1"), _scaled, [1], factor=1)


def test_a_killed_worker_leaves_the_artifacts_of_a_serial_run(fleet_runs, tmp_path):
    items = [fleet_file(p) for p in fleet_runs]
    config = load_config()
    serial = map_tasks(SERIAL, track_file, items, workdir=tmp_path / "serial", config=config)
    marker = tmp_path / "killed.pid"
    # By value: the workers import hstid, not this test module.
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    try:
        spread = map_tasks(
            TWO,
            _track_killing_once,
            items,
            workdir=tmp_path / "spread",
            config=config,
            marker=str(marker),
        )
    finally:
        cloudpickle.unregister_pickle_by_value(sys.modules[__name__])
    killed = int(marker.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(killed, 0)
    for (_, a), (_, b) in zip(serial, spread):
        for x, y in ((a.values, b.values), (a.std_errors, b.std_errors)):
            assert x.keys() == y.keys()
            assert np.array_equal(list(x.values()), list(y.values()), equal_nan=True)
    _assert_same_artifacts(tmp_path / "serial", tmp_path / "spread")


def test_prepared_on_a_cluster_the_runs_are_those_of_a_serial_call(fleet_runs, tmp_path):
    config = load_config()
    chains = {
        name: prepare_runs_on(s, fleet_runs, tmp_path / name, config, through="torque")
        for name, s in (("serial", SERIAL), ("spread", TWO))
    }
    for a, b in zip(*chains.values(), strict=True):
        assert [(r.run, r.stage, r.skipped, r.summary) for r in a] == [
            (r.run, r.stage, r.skipped, r.summary) for r in b
        ]
        assert [r.path.relative_to(tmp_path / "serial") for r in a] == [
            r.path.relative_to(tmp_path / "spread") for r in b
        ]
    runs = {name: chain_runs(c, "torque") for name, c in chains.items()}
    assert list(runs["serial"]) == list(runs["spread"])
    for name, run in runs["serial"].items():
        other = runs["spread"][name]
        assert run.signals.keys() == other.signals.keys() and run.fs == other.fs
        assert all(np.array_equal(run.signals[k], other.signals[k]) for k in run.signals)
    _assert_same_artifacts(tmp_path / "serial", tmp_path / "spread")


def test_a_missing_file_is_refused_before_any_task(fleet_runs, tmp_path):
    with pytest.raises(InputError, match="file not found"):
        prepare_runs_on(TWO, [*fleet_runs, tmp_path / "gone.csv"], tmp_path / "w")
    assert not (tmp_path / "w").exists()


@pytest.fixture(scope="module")
def fleet_runs(tmp_path_factory) -> list[Path]:
    out = tmp_path_factory.mktemp("fleet") / "f"
    args = ["simulate", "--campaign", "fleet", "--machines", "1", "--weeks", "4"]
    args += ["--runs-per-week", "1", "--duration-scale", "0.1", "--seed", "5", "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0, r.output
    return sorted(out.glob("m*/*.csv"))


def _scaled(x: int, *, factor: int) -> int:
    return x * factor


def _refuse_odd(k: int, *, folder: str) -> int:
    if k % 2:
        raise InputError(f"item {k} refused")
    Path(folder, str(k)).touch()
    return k


def _track_killing_once(item, *, marker: str, **kwargs):
    """:func:`track_file`; the first task to claim ``marker`` (writing its pid there) kills its
    own worker process while it writes the torque artifact: the temporary file written and
    fsync'ed, not yet renamed over the target."""
    try:
        fd = os.open(marker, os.O_CREAT | os.O_EXCL | os.O_WRONLY)
    except FileExistsError:
        return track_file(item, **kwargs)
    os.write(fd, str(os.getpid()).encode())
    os.close(fd)
    fsync = artifacts._fsync

    def fsync_then_die(path) -> None:
        fsync(path)
        if ".torque.h5.tmp-" in Path(path).name:
            os.kill(os.getpid(), signal.SIGKILL)

    artifacts._fsync = fsync_then_die
    return track_file(item, **kwargs)


def _assert_same_artifacts(a: Path, b: Path) -> None:
    """The same artifact files under ``a`` and ``b``, each intact, with the same arrays, units,
    config and stage attributes (but the skip keys and digests, which hold the parents' file
    hashes and so their time stamps), and no other file (no temporary) left."""
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    files_b = sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    assert files_a == files_b
    assert files_a and all(p.suffix == ".h5" and not p.name.startswith(".") for p in files_a)
    assert {p.name for p in files_a} <= {"ingest.h5", "filter.h5", "torque.h5", "track.h5"}
    for rel in files_a:
        x, y = read_artifact(a / rel), read_artifact(b / rel)
        assert x.intact and y.intact, rel
        assert (x.schema, x.units, x.config_json) == (y.schema, y.units, y.config_json), rel
        assert x.datasets.keys() == y.datasets.keys(), rel
        for name in x.datasets:
            assert np.array_equal(x.datasets[name], y.datasets[name], equal_nan=True), (rel, name)
        assert _own(x.attrs) == _own(y.attrs), rel
        assert [p.path for p in x.parents] == [p.path for p in y.parents], rel


def _own(attrs: dict) -> dict:
    return {k: v for k, v in attrs.items() if k not in ("skip_key", "content_sha256")}
