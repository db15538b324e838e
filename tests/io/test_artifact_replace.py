"""Rewriting an artifact: the new file is renamed over the old one, a reader of the old file
keeps reading it, and nothing is left behind, even when the rename fails."""

from __future__ import annotations

import numpy as np
import pytest

from hstid.io import artifacts
from hstid.io.artifacts import read_artifact, write_artifact


def test_rewrite_replaces_and_leaves_no_hidden_file(tmp_path):
    target = tmp_path / "ingest.h5"
    write_artifact(target, stage="ingest", datasets={"t": (np.arange(10.0), "s")})
    with open(target, "rb") as reader:  # a reader of the old file keeps reading it
        old = reader.read()
        write_artifact(target, stage="ingest", datasets={"t": (np.arange(20.0), "s")})
        reader.seek(0)
        assert reader.read() == old
    assert read_artifact(target)["t"].shape == (20,)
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
    assert target.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["filter.h5"]
