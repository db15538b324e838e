"""An artifact is byte for byte the file of h5py's plain calls (``f.attrs[k] = v``,
``f.create_dataset(...).attrs["units"] = u``) in its schema's order: the header before the
datasets, or after them in the stages of ``HEADER_AFTER_ARRAYS``. Files regenerated from the
same inputs are then byte-identical."""

from __future__ import annotations

import h5py
import numpy as np
import pytest

from hstid.config import default_config
from hstid.io.artifacts import HEADER_AFTER_ARRAYS, read_artifact, write_artifact

RNG = np.random.default_rng(0)
CASES = {
    "floats": {"t": (np.arange(1000) / 1e3, "s"), "p": (RNG.standard_normal(1000), "Pa")},
    "groups": {
        "design/p/sos": (RNG.standard_normal((2, 6)), "1"),
        "design/q/sos": (RNG.standard_normal((3, 6)), "1"),
    },
    "kinds": {
        "scalar": (np.float64(3.0), "1"),
        "int0": (np.int64(4), "1"),
        "bools": (np.array([True, False]), "1"),
        "names": (np.array(["a", "bcd"]), "1"),
        "i32": (np.arange(4, dtype=np.int32), "1"),
        "empty": (np.zeros((0, 3)), "1"),
        "f32_fortran": (np.asfortranarray(np.ones((4, 2), np.float32)), "m"),
        "list": ([1.0, 2.0], "1"),
    },
    "compressed": {"big": (RNG.standard_normal(5000), "Pa"), "small": (np.arange(3.0), "Pa")},
}


#: The root attributes in the order write_artifact sets them.
ROOT = [
    "schema",
    "hstid_version",
    "created_utc",
    "command",
    "config_hash",
    "config_json",
    "parents_json",
    "attrs_json",
]


def _high_level_copy(src, dst, case: str, header_last: bool) -> None:
    """Rewrite ``src`` with h5py's high-level calls in the order of its schema."""
    compress = case == "compressed"
    art = read_artifact(src)
    with h5py.File(src, "r") as f:
        root = {k: f.attrs[k] for k in ROOT}
        assert sorted(f.attrs) == sorted(ROOT)
    with h5py.File(dst, "w") as f:
        if not header_last:
            for k, v in root.items():
                f.attrs[k] = v
        for name, (arr, _) in CASES[case].items():
            data = np.asarray(arr)
            if data.dtype.kind == "U":
                data = data.astype(h5py.string_dtype())
            kw = (
                {"compression": "gzip", "compression_opts": 4, "shuffle": True}
                if compress and data.size > 1024
                else {}
            )
            f.create_dataset(name, data=data, **kw).attrs["units"] = art.units[name]
        if header_last:
            for k, v in root.items():
                f.attrs[k] = v


@pytest.mark.parametrize("stage", ["fit", "ingest"])
@pytest.mark.parametrize("case", list(CASES))
def test_artifact_bytes_are_those_of_the_plain_calls_in_schema_order(tmp_path, case, stage):
    path = write_artifact(
        tmp_path / "a.h5",
        stage=stage,
        datasets=CASES[case],
        attrs={"a": 1},
        config=default_config(),
        command="x",
        created_utc="2020-01-01T00:00:00+00:00",
        compress=case == "compressed",
    )
    _high_level_copy(path, tmp_path / "b.h5", case, header_last=stage in HEADER_AFTER_ARRAYS)
    assert path.read_bytes() == (tmp_path / "b.h5").read_bytes()
    art = read_artifact(path)
    for name, (arr, units) in CASES[case].items():
        assert art.units[name] == units
        want = np.asarray(arr)
        assert art.datasets[name].shape == want.shape
        np.testing.assert_array_equal(art.datasets[name], want)
