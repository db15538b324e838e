"""Where a stage writes when its artifact's place holds another call's results."""

from __future__ import annotations

import numpy as np

from hstid.io.artifacts import write_artifact
from hstid.stages.common import PRODUCER_KEY_LENGTH, keyed_path


def _discover_artifact(path, attrs):
    return write_artifact(
        path, stage="discover", datasets={"t": (np.arange(3) * 0.01, "s")}, attrs=attrs
    )


def test_another_producer_goes_beside_the_same_one_in_place(tmp_path):
    path = tmp_path / "discover.h5"
    assert keyed_path(path, "discover", "a" * 64) == path  # nothing there yet
    _discover_artifact(path, {"producer_key": "a" * 64})
    assert keyed_path(path, "discover", "a" * 64) == path
    beside = keyed_path(path, "discover", "b" * 64)
    assert beside == tmp_path / f"discover-{'b' * PRODUCER_KEY_LENGTH}.h5"


def test_an_artifact_without_a_producer_or_unreadable_is_replaced_in_place(tmp_path):
    old = _discover_artifact(tmp_path / "discover.h5", {})
    assert keyed_path(old, "discover", "b" * 64) == old
    damaged = tmp_path / "validate.h5"
    damaged.write_bytes(b"not an artifact")
    assert keyed_path(damaged, "validate", "b" * 64) == damaged
    other_stage = _discover_artifact(tmp_path / "x.h5", {"producer_key": "a" * 64})
    assert keyed_path(other_stage, "validate", "b" * 64) == other_stage
