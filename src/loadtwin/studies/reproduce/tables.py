"""Result tables: built from computed numbers, printed as Markdown, parsed back for the tests.

A :class:`Table` has an id (``T2``, ``Y1``, ...), a title, column headers, rows of cells (numbers
are formatted by the column's format, None prints ``—``) and the number of leading *label*
columns (the row names: payload, source, condition, ...). :meth:`Table.markdown` is exactly
what the commands print and what ``docs/results.md`` embeds; :func:`parse_tables` reads the
tables of a Markdown text back (id, headers, rows) so that a test can compare a fresh quick run
with the committed document: same tables, same columns, same row labels.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

HEADING = re.compile(r"^#{2,6}\s+Table\s+(?P<id>[A-Za-z]+\d+[a-z]?)\.\s+(?P<title>.*)$")


def fmt(v: Any, spec: str = "") -> str:
    """One cell: None / NaN → '—', ±inf → '∞' / '−∞', numbers with ``spec``, else str."""
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int | float):
        x = float(v)
        if math.isnan(x):
            return "—"
        if math.isinf(x):
            return "∞" if x > 0 else "−∞"
        s = format(v, spec) if spec else f"{x:g}"
        return s.replace("-", "−") if s.startswith("-") else s
    return str(v)


@dataclass
class Table:
    """A result table (module docstring).

    Attributes:
        id: Short id, e.g. ``"T2"`` (the heading is ``### Table T2. <title>``).
        title: One line.
        columns: (header, format spec) per column.
        rows: Cells (raw values; formatted on output).
        labels: Leading label columns.
        notes: Lines printed under the table.
    """

    id: str
    title: str
    columns: Sequence[tuple[str, str]]
    rows: list[list[Any]] = field(default_factory=list)
    labels: int = 1
    notes: list[str] = field(default_factory=list)

    def add(self, *cells: Any) -> None:
        if len(cells) != len(self.columns):
            raise ValueError(f"table {self.id}: {len(cells)} cells for {len(self.columns)} columns")
        self.rows.append(list(cells))

    @property
    def headers(self) -> list[str]:
        return [h for h, _ in self.columns]

    def cells(self) -> list[list[str]]:
        return [
            [fmt(v, spec) for v, (_, spec) in zip(r, self.columns, strict=True)] for r in self.rows
        ]

    def row_labels(self) -> list[tuple[str, ...]]:
        return [tuple(c[: self.labels]) for c in self.cells()]

    def markdown(self, notes: bool = True) -> str:
        head = f"### Table {self.id}. {self.title}"
        align = ["---" if i < self.labels else "---:" for i in range(len(self.columns))]
        lines = [head, "", "| " + " | ".join(self.headers) + " |", "|" + "|".join(align) + "|"]
        lines += ["| " + " | ".join(c) + " |" for c in self.cells()]
        if notes and self.notes:
            lines += ["", *self.notes]
        return "\n".join(lines)

    def value(self, col: str, *labels: str) -> Any:
        """The raw cell of column ``col`` in the row whose label cells start with ``labels``."""
        j = self.headers.index(col)
        for r, lab in zip(self.rows, self.row_labels(), strict=True):
            if lab[: len(labels)] == tuple(labels):
                return r[j]
        raise KeyError(f"table {self.id}: no row {labels}")


@dataclass
class ParsedTable:
    """A table read back from Markdown."""

    id: str
    title: str
    headers: list[str]
    rows: list[list[str]]


def _split(line: str) -> list[str]:
    return [c.strip() for c in line.strip().strip("|").split("|")]


def parse_tables(text: str) -> list[ParsedTable]:
    """Every ``### Table <id>. <title>`` followed by a Markdown table, in order."""
    out: list[ParsedTable] = []
    lines = text.splitlines()
    i = 0
    while i < len(lines):
        m = HEADING.match(lines[i].strip())
        if not m:
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not lines[j].strip():
            j += 1
        if j + 1 >= len(lines) or not lines[j].startswith("|"):
            i = j
            continue
        headers = _split(lines[j])
        rows = []
        k = j + 2
        while k < len(lines) and lines[k].startswith("|"):
            rows.append(_split(lines[k]))
            k += 1
        out.append(ParsedTable(m.group("id"), m.group("title").strip(), headers, rows))
        i = k
    return out


def render(tables: Sequence[Table]) -> str:
    """All tables, as the commands print them."""
    return "\n\n".join(t.markdown() for t in tables) + "\n"
