"""Two results tables compared within a tolerance: the reproducibility promise across machines.

On one machine a sweep's numbers are bit-identical run to run (same config, same seed). On another CPU, NumPy's
and libm's kernels round differently in the last bits; chaotic car dynamics and the optimisers carry those bits
into an episode or a fit, so a cell may move by an episode or two out of 100 (measured: one cell of the quickstart's
26 moved by 0.01 on another CPU). :func:`compare_tables` reads two ``results.md`` files (``geoadapt report``'s
output) and reports every numeric cell that differs by more than the tolerance, every cell whose words differ, and a
table that only one has or whose rows differ in number.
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


def read_tables(text: str) -> dict[str, list[list[str]]]:
    """Every markdown table of ``text`` under its nearest heading (``## ...``), as rows of stripped cells (the
    header and separator lines dropped); a heading with several tables keys them ``heading (2)`` and so on."""
    tables: dict[str, list[list[str]]] = {}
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
            current, in_table = tables.setdefault(key, []), True
            continue
        if all(set(c) <= set("-: ") for c in cells):
            continue
        assert current is not None
        current.append(cells)
    return tables


def _numbers(cell: str) -> list[float]:
    return [float(x) for x in _NUMBER.findall(cell.replace(",", ""))]


def _text(cell: str) -> str:
    return _NUMBER.sub("#", cell.replace(",", ""))


def compare_tables(a: str, b: str, tolerance: float = DEFAULT_TOLERANCE) -> list[Difference]:
    """The disagreements between two results documents' tables (module docstring), row by row in the order the
    report writes them: a cell whose words differ, or a number that moved by more than ``tolerance``. Empty when
    they agree."""
    out: list[Difference] = []
    ta, tb = read_tables(a), read_tables(b)
    for name in sorted(set(ta) ^ set(tb)):
        out.append(Difference(name, "-", "table only in " + ("the first" if name in ta else "the second")))
    for name in (n for n in ta if n in tb):
        if len(ta[name]) != len(tb[name]):
            out.append(Difference(name, "-", f"{len(ta[name])} rows against {len(tb[name])}"))
            continue
        for row_a, row_b in zip(ta[name], tb[name], strict=True):
            row = row_a[0] if row_a else "-"
            for i, (x, y) in enumerate(zip(row_a, row_b, strict=False)):
                nx, ny = _numbers(x), _numbers(y)
                if _text(x) != _text(y) or len(nx) != len(ny):
                    out.append(Difference(name, row, f"column {i + 1}: {x!r} against {y!r}"))
                elif any(abs(u - v) > tolerance + 1e-9 for u, v in zip(nx, ny, strict=True)):
                    out.append(Difference(name, row, f"column {i + 1}: {x} against {y}"))
    return out


def compare_files(a: Path, b: Path, tolerance: float = DEFAULT_TOLERANCE) -> list[Difference]:
    """:func:`compare_tables` of two files; ``FileNotFoundError``/``UnicodeDecodeError`` propagate."""
    return compare_tables(Path(a).read_text(), Path(b).read_text(), tolerance)
