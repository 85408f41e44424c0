"""Two results tables compared within a tolerance: the reproducibility promise across machines.

On one machine a sweep's numbers are bit-identical run to run (same config, same seed). On another CPU, NumPy's
and libm's kernels round differently in the last bits; chaotic car dynamics and the optimisers carry those bits
into an episode or a fit, so a cell may move by an episode or two out of 100 (measured: one cell of the quickstart's
26 moved by 0.01 on another CPU). :func:`compare_tables` reads two ``results.md`` files (``geoadapt report``'s
output) and reports every numeric cell that differs by more than the tolerance, every cell whose words differ, and a
table that only one has or whose rows differ in number. Columns are matched by their header, so a table from a
newer report (with a column the older one lacks, such as ``seeds``) is compared on the columns both have, and each
column only one has is named once.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path

#: The default across-machine tolerance on a success rate or other number in a results table.
DEFAULT_TOLERANCE = 0.05
_NUMBER = re.compile(r"[-+]?(?:\d+\.\d*|\.\d+|\d+)(?:[eE][-+]?\d+)?")


@dataclass(frozen=True)
class Difference:
    """One disagreement: the table's heading, the row's key, and what differs."""

    table: str
    row: str
    what: str

    def __str__(self) -> str:
        return f"{self.table} | {self.row}: {self.what}"


@dataclass(frozen=True)
class Table:
    """One markdown table: its header cells and its rows of stripped cells."""

    header: list[str]
    rows: list[list[str]]


def read_headed_tables(text: str) -> dict[str, Table]:
    """Every markdown table of ``text`` under its nearest heading (``## ...``), with its header (the separator line
    dropped); a heading with several tables keys them ``heading (2)`` and so on."""
    tables: dict[str, Table] = {}
    heading, current, in_table = "", None, False
    for line in text.splitlines():
        if line.startswith("#"):
            heading, in_table = line.lstrip("#").strip(), False
            continue
        if not line.startswith("|"):
            in_table = False
            continue
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if not in_table:  # a header line starts a table; the separator follows it
            key, n = heading, 2
            while key in tables:
                key, n = f"{heading} ({n})", n + 1
            current, in_table = tables.setdefault(key, Table(cells, [])), True
            continue
        if all(set(c) <= set("-: ") for c in cells):
            continue
        assert current is not None
        current.rows.append(cells)
    return tables


def read_tables(text: str) -> dict[str, list[list[str]]]:
    """The rows of :func:`read_headed_tables`, header dropped."""
    return {name: table.rows for name, table in read_headed_tables(text).items()}


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in _NUMBER.findall(cell.replace(",", ""))]


def _text(cell: str) -> str:
    return _NUMBER.sub("#", cell.replace(",", ""))


def _columns(a: Table, b: Table) -> tuple[list[tuple[str, int, int]], list[str], list[str]]:
    """The columns to compare, as (name, index in ``a``, index in ``b``), matched by header; by position where a
    header repeats a name. Then the headers only ``a`` has and only ``b`` has."""
    if len(set(a.header)) < len(a.header) or len(set(b.header)) < len(b.header):
        return [(f"column {i + 1}", i, i) for i in range(min(len(a.header), len(b.header)))], [], []
    shared = [(name, i, b.header.index(name)) for i, name in enumerate(a.header) if name in b.header]
    return shared, [h for h in a.header if h not in b.header], [h for h in b.header if h not in a.header]


def _compare_rows(name: str, a: Table, b: Table, tolerance: float) -> list[Difference]:
    out: list[Difference] = []
    columns, only_a, only_b = _columns(a, b)
    out += [Difference(name, "-", f"column {h!r} only in the first") for h in only_a]
    out += [Difference(name, "-", f"column {h!r} only in the second") for h in only_b]
    if len(a.rows) != len(b.rows):
        return [*out, Difference(name, "-", f"{len(a.rows)} rows against {len(b.rows)}")]
    for row_a, row_b in zip(a.rows, b.rows, strict=True):
        row = row_a[0] if row_a else "-"
        for column, i, j in columns:
            x, y = (row_a[i] if i < len(row_a) else ""), (row_b[j] if j < len(row_b) else "")
            nx, ny = _numbers(x), _numbers(y)
            if _text(x) != _text(y) or len(nx) != len(ny):
                out.append(Difference(name, row, f"{column}: {x!r} against {y!r}"))
            elif any(abs(u - v) > tolerance + 1e-9 for u, v in zip(nx, ny, strict=True)):
                out.append(Difference(name, row, f"{column}: {x} against {y}"))
    return out


def compare_tables(a: str, b: str, tolerance: float = DEFAULT_TOLERANCE) -> list[Difference]:
    """The disagreements between two results documents' tables (module docstring), row by row in the order the
    report writes them, on the columns both tables have: a cell whose words differ, or a number that moved by more
    than ``tolerance``; and each column or table only one document has. Empty when they agree."""
    out: list[Difference] = []
    ta, tb = read_headed_tables(a), read_headed_tables(b)
    for name in sorted(set(ta) ^ set(tb)):
        out.append(Difference(name, "-", "table only in " + ("the first" if name in ta else "the second")))
    for name in (n for n in ta if n in tb):
        out += _compare_rows(name, ta[name], tb[name], tolerance)
    return out


def compare_files(a: Path, b: Path, tolerance: float = DEFAULT_TOLERANCE) -> list[Difference]:
    """:func:`compare_tables` of two files; ``FileNotFoundError``/``UnicodeDecodeError`` propagate."""
    return compare_tables(Path(a).read_text(), Path(b).read_text(), tolerance)
