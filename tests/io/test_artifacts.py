"""Versioned HDF5 artifacts: round trip, schema checks, lineage, atomic writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from hstid.config import default_config
from hstid.errors import InputError, LineageError, SchemaError
from hstid.io.artifacts import (
    describe,
    file_sha256,
    lineage,
    read_artifact,
    read_header,
    verify_parents,
    write_artifact,
)


def _write(path: Path, **kw) -> Path:
    datasets = kw.pop(
        "datasets", {"t": (np.arange(10) * 0.01, "s"), "p": (np.linspace(1e6, 2e7, 10), "Pa")}
    )
    return write_artifact(path, stage=kw.pop("stage", "ingest"), datasets=datasets, **kw)


def test_round_trip_keeps_arrays_units_attrs_and_record(tmp_path):
    raw = tmp_path / "raw.csv"
    raw.write_text("t\n0\n")
    cfg = default_config()
    path = _write(
        tmp_path / "run" / "ingest.h5",
        attrs={"run": "run_01", "nested": {"a": [1, 2]}, "n": np.int64(3)},
        config=cfg,
        parents=[raw],
        command="hstid ingest raw.csv",
    )
    art = read_artifact(path, "ingest")
    assert art.schema == "hstid.ingest/1"
    np.testing.assert_array_equal(art["t"], np.arange(10) * 0.01)
    assert art.units == {"t": "s", "p": "Pa"}
    assert art.attrs == {"run": "run_01", "nested": {"a": [1, 2]}, "n": 3}
    assert art.header["command"] == "hstid ingest raw.csv"
    assert art.config_hash == cfg.hash()
    assert art.config_json == cfg.to_json()
    assert art.header["hstid_version"]
    assert art.header["created_utc"].endswith("+00:00")
    (parent,) = art.parents
    assert parent.sha256 == file_sha256(raw)
    assert parent.resolve(path) == raw


def test_every_dataset_has_units_and_no_object_is_pickled(tmp_path):
    path = _write(
        tmp_path / "a.h5",
        datasets={"g/x": (np.ones((4, 3)), "rad/s"), "names": (np.array(["p", "n_p"]), "1")},
    )
    with h5py.File(path) as f:
        kinds = []
        f.visititems(
            lambda n, o: (
                kinds.append((n, o.attrs.get("units"), o.dtype))
                if isinstance(o, h5py.Dataset)
                else None
            )
        )
    assert all(units for _, units, _ in kinds)
    assert read_artifact(path)["names"].tolist() == ["p", "n_p"]
    with pytest.raises(TypeError):
        _write(tmp_path / "b.h5", datasets={"x": (np.array([{"a": 1}], dtype=object), "1")})
    with pytest.raises(TypeError):
        _write(tmp_path / "c.h5", datasets={"x": (np.ones(3), None)})


def test_reader_refuses_wrong_stage_unknown_and_newer_schema(tmp_path):
    path = _write(tmp_path / "a.h5")
    with pytest.raises(SchemaError, match="is a 'ingest' artifact, expected 'filter'"):
        read_artifact(path, "filter")
    for schema, message in [
        ("hstid.ingest/2", "newer than this hstid"),
        ("hstid.wombat/1", "unknown artifact schema"),
        ("other/1", "not an hstid artifact"),
    ]:
        with h5py.File(path, "a") as f:
            f.attrs["schema"] = schema
        with pytest.raises(SchemaError, match=message):
            read_artifact(path)
    (tmp_path / "x.h5").write_text("hello")
    with pytest.raises(InputError, match="not an HDF5 file"):
        read_artifact(tmp_path / "x.h5")
    with pytest.raises(InputError, match="artifact not found"):
        read_artifact(tmp_path / "missing.h5")


def test_lineage_is_verified_through_the_chain(tmp_path):
    raw = tmp_path / "raw.csv"
    raw.write_text("t\n0\n")
    a = _write(tmp_path / "r" / "ingest.h5", parents=[raw])
    b = _write(tmp_path / "r" / "filter.h5", stage="filter", parents=[a])
    nodes = lineage(b)
    assert [(n["depth"], n["status"]) for n in nodes] == [(0, "root"), (1, "ok"), (2, "ok")]
    assert [n["schema"] for n in nodes] == ["hstid.filter/1", "hstid.ingest/1", ""]
    verify_parents(read_header(b))
    raw.write_text("t\n1\n")
    assert [n["status"] for n in lineage(b)] == ["root", "ok", "changed"]
    with pytest.raises(LineageError, match="changed"):
        verify_parents(read_header(a))
    raw.unlink()
    assert lineage(b)[2]["status"] == "missing"
    info = describe(b)
    assert {d["name"] for d in info["datasets"]} == {"t", "p"}


def test_moved_workdir_still_resolves_parents(tmp_path):
    raw = tmp_path / "data" / "raw.csv"
    raw.parent.mkdir()
    raw.write_text("t\n0\n")
    a = _write(tmp_path / "w" / "r" / "ingest.h5", parents=[raw])
    _write(tmp_path / "w" / "r" / "filter.h5", stage="filter", parents=[a])
    (tmp_path / "w").rename(tmp_path / "w2")
    nodes = lineage(tmp_path / "w2" / "r" / "filter.h5")
    assert [n["status"] for n in nodes] == [
        "root",
        "ok",
        "ok",
    ]  # ingest via relative path, raw via absolute


def test_failed_write_leaves_neither_target_nor_temp(tmp_path):
    target = tmp_path / "a.h5"
    with pytest.raises(TypeError):
        _write(
            target, datasets={"t": (np.ones(3), "s"), "bad": (np.array([None], dtype=object), "1")}
        )
    assert list(tmp_path.iterdir()) == []


def test_failed_rewrite_keeps_the_old_file(tmp_path):
    target = _write(tmp_path / "a.h5")
    before = target.read_bytes()
    with pytest.raises(TypeError):
        _write(target, datasets={"bad": (np.array([None], dtype=object), "1")})
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]


def test_killed_writer_leaves_no_file_where_a_reader_looks(tmp_path):
    """SIGKILL in the middle of writing: the target never appears (only a hidden temp may)."""
    target = tmp_path / "run" / "filter.h5"
    script = textwrap.dedent(
        f"""
        import sys, time, numpy as np
        from hstid.io import artifacts

        real = artifacts._write_dataset
        def slow(f, name, array, units, compress):
            real(f, name, array, units, compress)
            print("writing", flush=True)
            time.sleep(60)
        artifacts._write_dataset = slow
        artifacts.write_artifact({str(target)!r}, stage="filter", datasets={{"t": (np.arange(1_000_000.0), "s")}})
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "writing"
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert not target.exists()
    leftovers = list(target.parent.iterdir())
    assert all(p.name.startswith(".filter.h5.tmp-") for p in leftovers)
    assert not list(target.parent.glob("*.h5"))
