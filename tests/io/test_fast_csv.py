"""The compiled CSV parser (hstid.io._fast_csv): the same values as pandas' reader, bit for
bit, on the files it accepts, and on every other file the pandas path with its messages."""

from __future__ import annotations

import gzip
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from hstid.config import CHANNELS, default_config
from hstid.errors import InputError
from hstid.io._fast_csv import parse_numeric_csv
from hstid.io.checks import check_and_convert
from hstid.io.readers import _pandas_csv, read_runs

HEADER = ",".join(CHANNELS)
DATASETS = Path(__file__).resolve().parents[2] / "datasets" / "virtual-840"
CONFIG = default_config().replace(ingest={"min_samples": 2})


def _bits(x) -> np.ndarray:
    return np.asarray(x, dtype=np.float64).view(np.int64)


def _pandas_column(path: Path) -> np.ndarray:
    return _pandas_csv(path, dtype=np.float64)["x"].to_numpy()


def _random_numbers(rng: np.random.Generator, n: int) -> list[str]:
    """Decimal strings of every shape pandas reads as a number: signs, leading zeros, 0 to 18
    digits either side of the point, exponents up to ±30."""
    out = []
    for _ in range(n):
        whole = "".join(rng.choice(list("0123456789"), rng.integers(1, 10)))
        if rng.random() < 0.2:
            whole = "0" * int(rng.integers(1, 4)) + whole
        frac = "".join(rng.choice(list("0123456789"), rng.integers(0, 10)))
        s = str(rng.choice(["", "-", "+"], p=[0.6, 0.3, 0.1])) + whole
        if frac or rng.random() < 0.1:
            s += "." + frac
        if rng.random() < 0.3:
            s += (
                str(rng.choice(["e", "E"]))
                + str(rng.choice(["", "-", "+"]))
                + str(int(rng.integers(0, 31))).zfill(int(rng.integers(1, 4)))
            )
        out.append(s)
    return out


def _in_fast_bounds(s: str) -> bool:
    """What the fast path promises to accept: at most 15 digits, decimal exponent within ±22."""
    mantissa, _, exp = s.lower().partition("e")
    whole, _, frac = mantissa.lstrip("+-").partition(".")
    total = (int(exp) if exp else 0) - len(frac)
    return len(whole) + len(frac) <= 15 and abs(total) <= 22 and len(exp.lstrip("+-")) <= 3


def test_random_decimal_strings_parse_bit_for_bit_like_pandas(tmp_path):
    rng = np.random.default_rng(2)
    numbers = _random_numbers(rng, 20000)
    path = tmp_path / "numbers.csv"
    path.write_text("x\n" + "\n".join(numbers) + "\n")
    expected = _pandas_column(path)
    accepted = 0
    for s, want in zip(numbers, expected):
        got = parse_numeric_csv(f"x\n{s}\n".encode(), ["x"])
        if _in_fast_bounds(s):
            assert got is not None, s
        if got is not None:
            accepted += 1
            assert _bits(got["x"])[0] == _bits(want), (s, got["x"][0], want)
    assert accepted > 10000
    # The whole file at once: the same bits.
    inside = [s for s in numbers if _in_fast_bounds(s)]
    text = ("x\n" + "\n".join(inside) + "\n").encode()
    (tmp_path / "inside.csv").write_bytes(text)
    got = parse_numeric_csv(text, ["x"])
    assert got is not None
    np.testing.assert_array_equal(_bits(got["x"]), _bits(_pandas_column(tmp_path / "inside.csv")))


def test_a_large_crlf_file_matches_pandas(tmp_path):
    rng = np.random.default_rng(3)
    n = 40000
    cols = [np.round(rng.uniform(-500, 500, n), int(k)) for k in rng.integers(0, 6, len(CHANNELS))]
    lines = [HEADER] + [",".join(repr(float(c[i])) for c in cols) for i in range(n)]
    data = ("\r\n".join(lines) + "\r\n").encode()
    path = tmp_path / "big.csv"
    path.write_bytes(data)
    got = parse_numeric_csv(data, list(CHANNELS))
    want = _pandas_csv(path, dtype=np.float64)
    assert got is not None
    for c in CHANNELS:
        np.testing.assert_array_equal(_bits(got[c]), _bits(want[c].to_numpy()))


@pytest.mark.parametrize("path", sorted(DATASETS.glob("run_*.csv.gz")), ids=lambda p: p.name)
def test_bundled_runs_read_bit_for_bit_like_pandas(path):
    parsed = parse_numeric_csv(gzip.decompress(path.read_bytes()), list(CHANNELS))
    assert parsed is not None, "the bundled runs are in the plain form"
    want = _pandas_csv(path, dtype=np.float64)
    (fast,) = read_runs(path, compiled=True)
    (slow,) = read_runs(path, compiled=False)
    for c in CHANNELS:
        np.testing.assert_array_equal(_bits(parsed[c]), _bits(want[c].to_numpy()))
        np.testing.assert_array_equal(_bits(fast.columns[c]), _bits(slow.columns[c]))
    assert (fast.name, fast.row_offset, fast.file_format, fast.n_rows) == (
        slow.name,
        slow.row_offset,
        slow.file_format,
        slow.n_rows,
    )


ROWS = [
    "0.000,26.44,92.87,0.4214,0.5616,1371,607",
    "0.001,26.66,92.64,0.4240,0.2632,1371,607",
    "0.002,26.50,92.70,0.4230,0.2640,1371,607",
]
BODY = "\n".join(ROWS) + "\n"

#: name -> (file bytes, does the fast path take it?)
VARIANTS = {
    "canonical": (HEADER + "\n" + BODY, True),
    "crlf": (HEADER + "\r\n" + BODY.replace("\n", "\r\n"), True),
    "no final newline": (HEADER + "\n" + BODY.rstrip("\n"), True),
    "columns in another order": (
        "p,t,p_return,i_p,i_m,n_p,n_m\n"
        + "\n".join(",".join([r.split(",")[2], *r.split(",")[:2], *r.split(",")[3:]]) for r in ROWS)
        + "\n",
        True,
    ),
    "signs, exponents, bare point": (
        HEADER + "\n" + "0.000,+26.4,9.287E1,4214e-4,0.5616,1371.,6.07e+2\n" + ROWS[1] + "\n",
        True,
    ),
    "blank line": (HEADER + "\n" + ROWS[0] + "\n\n" + "\n".join(ROWS[1:]) + "\n", False),
    "blank line at the end": (HEADER + "\n" + BODY + "\n", False),
    "spaces only line": (HEADER + "\n" + ROWS[0] + "\n  \n" + "\n".join(ROWS[1:]) + "\n", False),
    "quoted cell": (
        HEADER + "\n" + ROWS[0].replace("26.44", '"26.44"') + "\n" + "\n".join(ROWS[1:]) + "\n",
        False,
    ),
    "space in a cell": (
        HEADER + "\n" + ROWS[0].replace("26.44", " 26.44") + "\n" + "\n".join(ROWS[1:]) + "\n",
        False,
    ),
    "empty cell": (
        HEADER + "\n" + ROWS[0] + "\n" + ROWS[1].replace("92.64", "") + "\n" + ROWS[2] + "\n",
        False,
    ),
    "nan cell": (
        HEADER + "\n" + ROWS[0] + "\n" + ROWS[1].replace("92.64", "nan") + "\n" + ROWS[2] + "\n",
        False,
    ),
    "text cell": (
        HEADER + "\n" + ROWS[0] + "\n" + ROWS[1].replace("92.64", "9x") + "\n" + ROWS[2] + "\n",
        False,
    ),
    "decimal comma": (
        HEADER.replace(",", ";") + "\n" + BODY.replace(",", ";").replace(".", ","),
        False,
    ),
    "extra cell": (HEADER + "\n" + ROWS[0] + ",1\n" + "\n".join(ROWS[1:]) + "\n", False),
    "missing cell": (
        HEADER + "\n" + ROWS[0] + "\n" + ROWS[1].rsplit(",", 1)[0] + "\n" + ROWS[2] + "\n",
        False,
    ),
    "extra column": (HEADER + ",x\n" + "\n".join(r + ",1" for r in ROWS) + "\n", False),
    "missing column": (
        HEADER.rsplit(",", 1)[0] + "\n" + "\n".join(r.rsplit(",", 1)[0] for r in ROWS) + "\n",
        False,
    ),
    "repeated column": (HEADER.replace("n_m", "n_p") + "\n" + BODY, False),
    "spaces in the header": (HEADER.replace(",", ", ") + "\n" + BODY, False),
    "quoted header": (",".join(f'"{h}"' for h in HEADER.split(",")) + "\n" + BODY, False),
    "byte order mark": ("\ufeff" + HEADER + "\n" + BODY, False),
    "lone carriage returns": (HEADER + "\r" + BODY.replace("\n", "\r"), False),
    "16 digits": (
        HEADER
        + "\n"
        + ROWS[0].replace("26.44", "26.44000000000001")
        + "\n"
        + "\n".join(ROWS[1:])
        + "\n",
        False,
    ),
    "exponent 23": (
        HEADER + "\n" + ROWS[0].replace("26.44", "2644e-25") + "\n" + "\n".join(ROWS[1:]) + "\n",
        False,
    ),
    "time not increasing": (HEADER + "\n" + ROWS[0] + "\n" + ROWS[0] + "\n" + ROWS[2] + "\n", True),
    "out of range": (
        HEADER + "\n" + ROWS[0] + "\n" + ROWS[1].replace("92.64", "9264") + "\n" + ROWS[2] + "\n",
        True,
    ),
    "header only": (HEADER + "\n", False),
    "empty": ("", False),
    "one line, no newline": (HEADER, False),
}


def _outcome(path: Path, compiled: bool):
    """The columns read and checked, or the message of the error."""
    try:
        (raw,) = read_runs(path, CONFIG.ingest.columns, compiled=compiled)
        run = check_and_convert(raw, CONFIG)
    except InputError as exc:
        return str(exc)
    return {"t": _bits(run.t).tolist(), **{k: _bits(v).tolist() for k, v in run.signals.items()}}


@pytest.mark.parametrize("suffix", [".csv", ".csv.gz"])
@pytest.mark.parametrize("name", list(VARIANTS))
def test_every_file_reads_and_fails_as_with_pandas(tmp_path, name, suffix):
    text, fast = VARIANTS[name]
    data = text.encode("utf-8")
    path = tmp_path / f"run_01{suffix}"
    path.write_bytes(gzip.compress(data) if suffix == ".csv.gz" else data)
    assert (parse_numeric_csv(data, list(CHANNELS)) is not None) == fast
    assert _outcome(path, compiled=True) == _outcome(path, compiled=False)


def test_mapped_header_and_corrupt_gzip(tmp_path):
    names = dict(
        t="Time [s]",
        p_return="P2 [bar]",
        p="P1 [bar]",
        i_p="I1 [A]",
        i_m="I2 [A]",
        n_p="n1 [rpm]",
        n_m="n2 [rpm]",
    )
    cfg = CONFIG.replace(ingest={"columns": names})
    path = tmp_path / "ms5050.csv"
    path.write_text(",".join(names.values()) + "\n" + BODY)
    (fast,) = read_runs(path, cfg.ingest.columns, compiled=True)
    (slow,) = read_runs(path, cfg.ingest.columns, compiled=False)
    assert list(fast.columns) == list(slow.columns) == list(CHANNELS)
    for c in CHANNELS:
        np.testing.assert_array_equal(_bits(fast.columns[c]), _bits(slow.columns[c]))
    gz = tmp_path / "run_02.csv.gz"
    gz.write_bytes(gzip.compress((HEADER + "\n" + BODY * 50).encode())[:-30])
    assert _outcome(gz, compiled=True) == _outcome(gz, compiled=False)
    assert "truncated or corrupt" in _outcome(gz, compiled=True)


numbers = st.one_of(
    st.floats(allow_nan=False, allow_infinity=False, width=32).map(lambda x: f"{x:.6g}"),
    st.integers(-(10**6), 10**6).map(str),
    st.decimals(places=4, allow_nan=False, allow_infinity=False).map(str),
)
odd = st.sampled_from(
    [
        "",
        "nan",
        "1e400",
        "1.",
        "+.5",
        "-0",
        "0.0001",
        "1e-5",
        "12345678901234567",
        " 3",
        '"7"',
        "1,5",
        "\r",
        "\t",
    ]
)
# Mostly rows the fast path takes, some with one odd cell or the wrong number of cells.
cells = st.one_of(numbers, numbers, numbers, numbers, numbers, numbers, numbers, numbers, odd)
rows = st.lists(
    st.one_of(st.lists(numbers, min_size=7, max_size=7), st.lists(cells, min_size=6, max_size=8)),
    min_size=0,
    max_size=12,
)


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)
@given(body=rows, crlf=st.booleans(), final_newline=st.booleans())
def test_fuzz_compiled_and_pandas_paths_agree(tmp_path, body, crlf, final_newline):
    eol = "\r\n" if crlf else "\n"
    text = HEADER + eol + eol.join(",".join(r) for r in body) + (eol if final_newline else "")
    path = tmp_path / "run_01.csv"
    path.write_text(text, newline="")
    assert _outcome(path, compiled=True) == _outcome(path, compiled=False)


def test_a_second_process_loads_the_compiled_parser_from_the_cache():
    code = (
        "from hstid.io import _fast_csv as f\n"
        "assert f.parse_numeric_csv(b'x\\n1.5\\n', ['x'])['x'][0] == 1.5\n"
        "print(len(f._parse_rows.stats.cache_hits), len(f._parse_rows.stats.cache_misses))\n"
    )
    runs = [
        subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    assert runs[1] == ["1", "0"], runs


@settings(
    max_examples=300,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
    derandomize=True,
)
@given(blob=st.binary(max_size=300), digits=st.booleans())
def test_fuzz_arbitrary_bytes_after_the_header(tmp_path, blob, digits):
    if digits:  # bytes the parser's digit and separator paths see often
        blob = bytes(b"0123456789.,-+eE\r\n"[b % 18] for b in blob)
    path = tmp_path / "run_01.csv"
    path.write_bytes(HEADER.encode() + b"\n" + blob)
    assert _outcome(path, compiled=True) == _outcome(path, compiled=False)
