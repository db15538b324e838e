"""How a logger's table is laid out: the cell separator and the decimal mark of a CSV, the
line of the header and the unit rows under it, read from ``[ingest]`` or found in the file.

A European Excel export separates cells by ``;`` and writes decimal commas; an MS5050 export
(§5.1) puts metadata lines above the header; many exports put a unit row (``s,bar,bar,A,A,
rpm,rpm``) under it. Each is read through an ``[ingest]`` key (:class:`FileLayout`); a key
left out is found in the file where the file leaves no doubt, and where it does, or where the
file contradicts a key that is set, :class:`~hstid.errors.InputError` says what the file holds
and which key (and CLI flag) reads it.

Only text is looked at here (the first lines of a CSV, the first rows of a workbook as text);
parsing the numbers is the readers' job.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from ..config import CHANNELS
from ..errors import InputError

__all__ = ["FileLayout", "CsvLayout", "resolve_csv_layout", "resolve_rows", "split_lines"]

#: The separators a CSV's cells may have, in the order a tie is broken.
SEPARATORS = (",", ";", "\t")
#: Lines at the top of a file searched for the header when ``header_row`` is left out.
HEADER_SEARCH_LINES = 64
#: Data lines looked at to find the decimal mark and the separator's consistency.
SAMPLE_LINES = 50

_NAMES = {",": "','", ";": "';'", "\t": "a tab"}
_TOML = {",": '","', ";": '";"', "\t": '"\\t"', ".": '"."'}
_FLAG = {",": "','", ";": "';'", "\t": "tab", ".": "'.'"}

_DECIMAL_COMMA = re.compile(r"^[+-]?(\d+,\d*|,\d+)([eE][+-]?\d+)?$")
_DECIMAL_POINT = re.compile(r"^[+-]?(\d+\.\d*|\.\d+)([eE][+-]?\d+)?$")
_NUMBER = re.compile(r"^[+-]?(\d+[.,]?\d*|[.,]\d+)([eE][+-]?\d+)?$|^[+-]?(nan|inf)$", re.I)
#: A unit as a unit row writes it: letters, °, µ, %, /, ·, ^, -, digits for powers, in
#: brackets or not ("s", "[bar]", "(mA)", "1/min", "min^-1", "°C").
_UNIT = re.compile(r"^[\[(]?\s*[A-Za-z°µ%][A-Za-z0-9°µ%/·*^\-²³ ]{0,11}\s*[\])]?$|^1/min$")


@dataclass(frozen=True)
class FileLayout:
    """The layout keys of ``[ingest]``; None (or "auto") for each one found in the file.

    Attributes
    ----------
    separator : {",", ";", "\\t"} or None
    decimal : {".", ","} or None
    header_row : int or None
        0-based line (CSV) or row (workbook) of the header.
    unit_rows : int or None
        Lines right under the header that hold units.
    units : tuple of (str, str, str)
        (header, canonical name, unit) of each column as ``[ingest.columns]`` and
        ``[ingest.column_units]`` give them: a unit row saying otherwise (ms for s, mA for A)
        is refused. Empty: not checked.
    """

    separator: str | None = None
    decimal: str | None = None
    header_row: int | None = None
    unit_rows: int | None = None
    units: tuple[tuple[str, str, str], ...] = ()

    @classmethod
    def of(cls, ingest) -> FileLayout:
        """The layout keys of an :class:`~hstid.config.IngestConfig` ("auto" read as None)."""
        columns, units = ingest.columns, ingest.column_units
        return cls(
            separator=_auto(ingest.separator),
            decimal=_auto(ingest.decimal),
            header_row=ingest.header_row,
            unit_rows=ingest.unit_rows,
            units=tuple((getattr(columns, c), c, getattr(units, c)) for c in CHANNELS),
        )

    @property
    def detected(self) -> bool:
        """Every key left to the file (the compiled parser may try the canonical form)."""
        return (self.separator, self.decimal, self.header_row, self.unit_rows) == (None,) * 4


def _auto(value: str | None) -> str | None:
    return None if value in (None, "auto") else value


@dataclass(frozen=True)
class CsvLayout:
    """A CSV's layout, resolved: what a parser needs, and the notices to show.

    Attributes
    ----------
    separator, decimal : str
    header_row : int
        0-based line of the header.
    skipped : tuple of int
        0-based lines to skip: those above the header and the unit rows.
    notes : tuple of str
        What was found in the file and acted on (lines skipped), one line each.
    """

    separator: str = ","
    decimal: str = "."
    header_row: int = 0
    skipped: tuple[int, ...] = ()
    notes: tuple[str, ...] = ()

    @property
    def canonical(self) -> bool:
        """Comma-separated, decimal points, the header first, no unit row: read as ever."""
        return self.separator == "," and self.decimal == "." and not self.skipped

    @property
    def first_data_line(self) -> int:
        """0-based line from which data lines are counted (the header and the skipped lines
        are above it)."""
        return max([self.header_row, *self.skipped]) + 1


def split_lines(text: bytes, limit: int) -> list[str]:
    """The first ``limit`` lines of ``text`` (split as the readers count lines: at ``\\r\\n``,
    ``\\r`` or ``\\n``), decoded as UTF-8 with a BOM dropped and undecodable bytes replaced."""
    lines = re.split(rb"\r\n|\r|\n", text, maxsplit=limit)[:limit]
    out = [line.decode("utf-8", errors="replace") for line in lines]
    if out and out[0].startswith("\ufeff"):
        out[0] = out[0][1:]
    return out


def _cells(line: str, sep: str) -> list[str]:
    return [c.strip().strip('"').strip() for c in line.split(sep)]


def resolve_csv_layout(
    source: object, lines: Sequence[str], expected: Sequence[str], layout: FileLayout
) -> CsvLayout:
    """The layout of a CSV whose first lines are ``lines`` and whose header must hold the
    names ``expected``: each key of ``layout`` that is set, the others found in the file.

    Raises
    ------
    InputError
        The file contradicts a key that is set (its header is found with another separator or
        on another line, its numbers use the other decimal mark), or leaves a key in doubt
        (a header line with several separators, numbers with both decimal marks).
    """
    found = _find_header(lines, expected, layout.header_row, layout.separator)
    if found is None and (layout.header_row is not None or layout.separator is not None):
        elsewhere = _find_header(lines, expected, None, None)
        if elsewhere is not None:
            raise _contradiction(source, lines, elsewhere, layout)
    if found is None:
        row = layout.header_row or 0
        sep = layout.separator or _guess_separator(source, lines, row)
    else:
        row, sep = found
    notes = []
    if layout.header_row is None and row > 0:
        notes.append(
            f"{source}: the header is on line {row + 1}; the {_lines(row)} above it skipped "
            f"([ingest] header_row = {row})"
        )
    if layout.header_row is not None and row >= len(lines):
        raise InputError(
            f"{source}: [ingest] header_row = {row} is past the end of the file's first {len(lines)} lines"
        )
    units = _unit_lines(source, lines, row, sep, layout.unit_rows, notes)
    if units:
        cells = [_cells(line, sep) for line in lines]
        _check_units(source, cells, row, units[0], layout, "line")
    first = max([row, *units]) + 1
    decimal = _decimal(source, lines[first : first + SAMPLE_LINES], sep, layout, row)
    return CsvLayout(sep, decimal, row, (*range(row), *units), tuple(notes))


#: Spellings of the units ``[ingest.column_units]`` takes as a unit row writes them (lower
#: case, without brackets), and the families a column's unit is chosen in.
_UNIT_SPELLINGS = {"s": "s", "sec": "s", "ms": "ms", "a": "A", "ma": "mA"}
_UNIT_FAMILIES = ({"s", "ms"}, {"A", "mA"})


def _check_units(
    source: object,
    rows: Sequence[Sequence[str]],
    row: int,
    line: int,
    layout: FileLayout,
    word: str,
) -> None:
    """Refuse a unit row that gives a column another unit of its family than
    ``[ingest.column_units]`` does (ms where it says s, mA where it says A). ``rows``: the
    file's first lines as cells; ``row``: the header's; ``line``: the unit row's."""
    if max(row, line) >= len(rows):
        return
    configured = {h: (c, u) for h, c, u in layout.units}
    for h, cell in zip(rows[row], rows[line]):
        if h not in configured:
            continue
        canonical, unit = configured[h]
        said = _UNIT_SPELLINGS.get(cell.strip("[]() ").lower())
        if said and said != unit and any({said, unit} <= f for f in _UNIT_FAMILIES):
            raise InputError(
                f"{source}: the unit row ({word} {line + 1}) gives column {h!r} in {cell!r}, "
                f'[ingest.column_units] in {unit!r}; set [ingest.column_units] {canonical} = "{said}"'
            )


def _lines(n: int) -> str:
    return "line" if n == 1 else f"{n} lines"


def _find_header(
    lines: Sequence[str], expected: Sequence[str], row: int | None, sep: str | None
) -> tuple[int, str] | None:
    """(line, separator) of the first line holding every name of ``expected`` as a cell."""
    rows = [row] if row is not None else range(min(len(lines), HEADER_SEARCH_LINES))
    want = set(expected)
    for r in rows:
        if r >= len(lines):
            continue
        for s in [sep] if sep is not None else SEPARATORS:
            if want <= set(_cells(lines[r], s)):
                return r, s
    return None


def _contradiction(
    source: object, lines: Sequence[str], found: tuple[int, str], layout: FileLayout
) -> Exception:
    """The error for a header found only with another separator or on another line."""
    row, sep = found
    what, keys, flags = [], [], []
    if layout.separator is not None and sep != layout.separator:
        what.append(f"the header is separated by {_NAMES[sep]}")
        keys.append(f"separator = {_TOML[sep]}")
        flags.append(f"--separator {_FLAG[sep]}")
        data = [line for line in lines[row + 1 : row + 1 + SAMPLE_LINES] if line.strip()]
        if sep != "," and layout.decimal != "," and _marks(data, sep)[0]:
            what.append("the numbers use decimal commas")
            keys.append('decimal = ","')
            flags.append("--decimal ','")
    if layout.header_row is not None and row != layout.header_row:
        what.append(f"the header is on line {row + 1}")
        keys.append(f"header_row = {row}")
        flags.append(f"--header-row {row}")
    return InputError(
        f"{source}: {' and '.join(what)}; set [ingest] {' and '.join(keys)} or pass {' '.join(flags)}"
    )


def _guess_separator(source: object, lines: Sequence[str], row: int) -> str:
    """The separator of a header that does not hold the expected names: the one it has; of
    several, the one every sampled data line has as often; none at all: ","."""
    header = lines[row] if row < len(lines) else ""
    present = [s for s in SEPARATORS if s in header]
    if len(present) <= 1:
        return present[0] if present else ","
    data = [line for line in lines[row + 1 : row + 1 + SAMPLE_LINES] if line.strip()]
    steady = [s for s in present if data and all(d.count(s) == header.count(s) for d in data)]
    if len(steady) == 1:
        return steady[0]
    counts = " and ".join(f"{_NAMES[s]} {_times(header.count(s))}" for s in present)
    keys = " or ".join(f"separator = {_TOML[s]}" for s in present)
    flags = " or ".join(f"--separator {_FLAG[s]}" for s in present)
    raise InputError(
        f"{source}: cannot tell the separator: the header (line {row + 1}) holds {counts}, and "
        f"neither gives the expected columns; set [ingest] {keys}, or pass {flags}"
    )


def _times(n: int) -> str:
    return "once" if n == 1 else f"{n} times"


def _unit_lines(
    source: object,
    lines: Sequence[str],
    row: int,
    sep: str,
    unit_rows: int | None,
    notes: list[str],
    word: str = "line",
) -> tuple[int, ...]:
    """0-based lines of the unit rows under the header ``row``: ``unit_rows`` of them, or,
    left out, the first line under it if it looks like units (a notice then says so)."""
    if unit_rows is not None:
        return tuple(range(row + 1, row + 1 + unit_rows))
    below = next((k for k in range(row + 1, len(lines)) if lines[k].strip()), None)
    if below is None or not looks_like_units(_cells(lines[below], sep)):
        return ()
    shown = sep.join(_cells(lines[below], sep))[:60]
    notes.append(
        f"{source}: {word} {below + 1} ({shown}) read as a unit row and skipped ([ingest] unit_rows = 1)"
    )
    return (below,)


def looks_like_units(cells: Sequence[str]) -> bool:
    """Whether the cells of a row under the header are units: no number among them, and
    every non-empty cell a unit's short name."""
    filled = [c for c in cells if c]
    return bool(filled) and all(not _NUMBER.match(c) and _UNIT.match(c) for c in filled)


def _marks(data: Sequence[str], sep: str) -> tuple[str | None, str | None]:
    """The first cell of ``data`` written with a decimal comma, and the first with a point."""
    comma = point = None
    for line in data:
        for c in _cells(line, sep):
            if comma is None and _DECIMAL_COMMA.match(c):
                comma = c
            elif point is None and _DECIMAL_POINT.match(c):
                point = c
        if comma is not None and point is not None:
            break
    return comma, point


def _decimal(source: object, data: Sequence[str], sep: str, layout: FileLayout, row: int) -> str:
    """The decimal mark: the one set, checked against the numbers of the sampled data lines
    ``data``; left out, the one they use (a point if none shows)."""
    if sep == ",":
        if layout.decimal == ",":
            raise InputError(
                f"{source}: the header is separated by ',', which cannot also mark decimals; "
                'set [ingest] separator = ";" (or "\\t") as the file has it, or decimal = "."'
            )
        return "."
    comma, point = _marks([d for d in data if d.strip()], sep)
    shown = _NAMES[sep]
    if layout.decimal is None and comma is not None and point is not None:
        raise InputError(
            f"{source}: the numbers under the header (line {row + 1}) use both decimal commas "
            f'({comma!r}) and points ({point!r}); set [ingest] decimal = "," or "." '
            "or pass --decimal ',' or '.'"
        )
    if layout.decimal == "." and comma is not None and point is None:
        raise InputError(
            f"{source}: the header is separated by {shown} and the numbers use decimal commas "
            f'({comma!r}); set [ingest] separator = {_TOML[sep]} and decimal = "," '
            f"or pass --separator {_FLAG[sep]} --decimal ','"
        )
    if layout.decimal == "," and point is not None and comma is None:
        raise InputError(
            f"{source}: the numbers use decimal points ({point!r}), not commas; "
            "set [ingest] decimal = \".\" or pass --decimal '.'"
        )
    if layout.decimal is not None:
        return layout.decimal
    return "," if comma is not None else "."


def resolve_rows(
    source: object, rows: Sequence[Sequence[str]], expected: Sequence[str], layout: FileLayout
) -> tuple[int, tuple[int, ...], tuple[str, ...]]:
    """The header row and the rows to skip of a workbook sheet whose first rows, as text, are
    ``rows``: (0-based header row, 0-based rows skipped above and under it, notices). Same
    rules as :func:`resolve_csv_layout` without a separator or decimal mark."""
    lines = ["\t".join(r) for r in rows]
    found = _find_header(lines, expected, layout.header_row, "\t")
    if found is None and layout.header_row is not None:
        elsewhere = _find_header(lines, expected, None, "\t")
        if elsewhere is not None:
            raise _contradiction(source, lines, elsewhere, layout)
    row = found[0] if found is not None else (layout.header_row or 0)
    notes: list[str] = []
    if layout.header_row is None and row > 0:
        notes.append(
            f"{source}: the header is in row {row + 1}; the {row} row{'s' if row > 1 else ''} "
            f"above it skipped ([ingest] header_row = {row})"
        )
    units = _unit_lines(source, lines, row, "\t", layout.unit_rows, notes, "row")
    if units:
        _check_units(source, rows, row, units[0], layout, "row")
    return row, (*range(row), *units), tuple(notes)
