"""Fuzzing the CSV reader: whatever the bytes, an InputError or a valid run, never a traceback."""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hstid.config import default_config
from hstid.errors import InputError
from hstid.io.checks import check_and_convert
from hstid.io.readers import read_runs

CONFIG = default_config().replace(ingest={"min_samples": 2})
HEADER = "t,p_return,p,i_p,i_m,n_p,n_m"

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-(10**6), 10**6).map(str),
    st.sampled_from(
        ["", "nan", "inf", "-inf", "NA", "1e400", "0x10", "1,5", " 3 ", '"7"', "∞", "\t", "--1"]
    ),
    st.text(max_size=6),
)
rows = st.lists(st.lists(cells, min_size=0, max_size=9), min_size=0, max_size=12)
headers = st.one_of(
    st.just(HEADER),
    st.lists(st.sampled_from(HEADER.split(",") + ["x", "", "t"]), max_size=9).map(",".join),
)


def _ingest_text(blob: bytes) -> None:
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "run_01.csv"
        path.write_bytes(blob)
        try:
            for raw in read_runs(path, CONFIG.ingest.columns):
                run = check_and_convert(raw, CONFIG)
                assert np.all(np.diff(run.t) > 0)
                assert all(np.all(np.isfinite(v)) for v in run.signals.values())
        except InputError as exc:
            assert "\n" not in str(exc)
            assert str(path) in str(exc)


@settings(
    max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True
)
@given(header=headers, body=rows)
def test_structured_garbage_never_escapes_as_a_traceback(header, body):
    text = header + "\n" + "\n".join(",".join(r) for r in body)
    _ingest_text(text.encode("utf-8", "replace"))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(blob=st.binary(max_size=400))
def test_arbitrary_bytes_never_escape_as_a_traceback(blob):
    _ingest_text(HEADER.encode() + b"\n" + blob)
