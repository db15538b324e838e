"""Rewriting an artifact: the old file is set aside under a hidden name and unlinked in the
background, so the rename does not free it on the writer's path; nothing is left behind."""

from __future__ import annotations

import os

import numpy as np
import pytest

from hstid.io import artifacts
from hstid.io.artifacts import read_artifact, write_artifact


def _flush_discards() -> None:
    artifacts._pool("discard", 1).submit(lambda: None).result()


def test_rewrite_replaces_and_leaves_no_hidden_file(tmp_path):
    target = tmp_path / "ingest.h5"
    write_artifact(target, stage="ingest", datasets={"t": (np.arange(10.0), "s")})
    with open(target, "rb") as reader:  # a reader of the old file keeps reading it
        old = reader.read()
        write_artifact(target, stage="ingest", datasets={"t": (np.arange(20.0), "s")})
        reader.seek(0)
        assert reader.read() == old
    assert read_artifact(target)["t"].shape == (20,)
    _flush_discards()
    assert [p.name for p in tmp_path.iterdir()] == ["ingest.h5"]


def test_failed_rename_keeps_the_old_file_and_no_hidden_name(tmp_path, monkeypatch):
    target = write_artifact(
        tmp_path / "filter.h5", stage="filter", datasets={"t": (np.arange(5.0), "s")}
    )
    before = target.read_bytes()

    def refuse(src, dst):
        raise OSError("disk says no")

    monkeypatch.setattr(artifacts.os, "replace", refuse)
    with pytest.raises(OSError):
        write_artifact(target, stage="filter", datasets={"t": (np.arange(6.0), "s")})
    monkeypatch.undo()
    _flush_discards()
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["filter.h5"]


def test_no_hard_links_still_replaces(tmp_path, monkeypatch):
    target = write_artifact(tmp_path / "a.h5", stage="fit", datasets={"x": (np.zeros(3), "1")})

    def no_links(src, dst):
        raise OSError("no hard links on this file system")

    monkeypatch.setattr(os, "link", no_links)
    write_artifact(target, stage="fit", datasets={"x": (np.ones(4), "1")})
    assert read_artifact(target)["x"].tolist() == [1.0] * 4
    assert [p.name for p in tmp_path.iterdir()] == ["a.h5"]
