"""The compiled fixed-decimal CSV writer gives the bytes of ``%``-formatting (negative zero
written without its sign, as ``%`` writes ``-0.0 + 0.0``); its sheet rows hold the same text."""

from __future__ import annotations

import numpy as np
import pytest

from hstid.io.fixed_csv import MAX_SHEET_ROW, fixed_decimal_csv, fixed_decimal_sheet_rows

DECIMALS = (3, 2, 2, 4, 4, 0, 1)


def _percent(table: np.ndarray, decimals, header: str = "") -> bytes:
    row = ",".join(f"%.{d}f" for d in decimals) + "\n"
    head = header + "\n" if header else ""
    return (head + "".join(row % tuple(r) for r in table)).encode("ascii")


def _rounded(rng, n: int) -> np.ndarray:
    t = rng.standard_normal((n, len(DECIMALS))) * np.array([100, 3, 300, 1, 1, 2000, 1500])
    t[rng.random(t.shape) < 0.02] = 0.0
    return np.column_stack([np.round(t[:, j], d) for j, d in enumerate(DECIMALS)])


def test_rounded_values_give_the_bytes_of_percent_formatting():
    rng = np.random.default_rng(4)
    table = _rounded(rng, 20_000)
    assert np.any(np.signbit(table) & (table == 0.0))  # negative zeros among them
    assert fixed_decimal_csv(table, DECIMALS, "t,a,b,c,d,e,f") == _percent(
        table + 0.0, DECIMALS, "t,a,b,c,d,e,f"
    )


def test_signs_as_percent_formatting_writes_them():
    table = np.array([[-0.0, -0.001, 0.004, -12.5, 7.0, -3.0, 999999.0]])
    decimals = (2, 2, 2, 0, 0, 0, 1)
    assert fixed_decimal_csv(table, decimals) == _percent(table + 0.0, decimals)
    assert fixed_decimal_csv(table, decimals).startswith(b"0.00,-0.00,0.00,")


def test_an_empty_table_is_the_header_alone():
    assert fixed_decimal_csv(np.empty((0, 2)), (1, 2), "a,b") == b"a,b\n"


def test_sheet_rows_hold_the_csv_s_fields_numbered_from_the_first_row():
    rng = np.random.default_rng(5)
    table = _rounded(rng, 3_000)
    lines = fixed_decimal_csv(table, DECIMALS).decode().splitlines()
    expected = "".join(
        f'<row r="{k}">' + "".join(f"<c><v>{f}</v></c>" for f in line.split(",")) + "</row>"
        for k, line in enumerate(lines, start=MAX_SHEET_ROW - len(lines) + 1)
    )
    first = MAX_SHEET_ROW - len(lines) + 1
    assert fixed_decimal_sheet_rows(table, DECIMALS, first_row=first).decode() == expected
    assert fixed_decimal_sheet_rows(table[:0], DECIMALS) == b""


@pytest.mark.parametrize(("first_row", "n"), [(0, 1), (MAX_SHEET_ROW, 2)])
def test_sheet_rows_outside_a_sheet_are_refused(first_row, n):
    with pytest.raises(ValueError, match="do not fit a sheet's rows"):
        fixed_decimal_sheet_rows(np.zeros((n, 2)), (1, 1), first_row=first_row)


@pytest.mark.parametrize(
    ("table", "decimals", "fragment"),
    [
        (np.zeros((3, 2)), (1,), "must be (n, 1)"),
        (np.zeros((3, 2)), (1, 12), "decimals must lie"),
        (np.array([[1.0, np.nan]]), (1, 1), "finite"),
        (np.array([[1.0, 2e6]]), (1, 1), "below"),
    ],
)
def test_tables_it_cannot_write_are_refused(table, decimals, fragment):
    with pytest.raises(ValueError, match=fragment.replace("(", r"\(").replace(")", r"\)")):
        fixed_decimal_csv(table, decimals)
