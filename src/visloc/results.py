"""What a command returns: JSON data plus the tables and lines a person reads.

Actions and studies return an :class:`Outcome`; the CLI renders it (``--json`` prints
``data``; otherwise the lines and tables), so no command formats output by hand.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any


@dataclass
class Table:
    """A titled table: column names and rows of values."""

    columns: list[str]
    rows: list[list[Any]]
    title: str | None = None

    @classmethod
    def of(
        cls, rows: list[dict[str, Any]], columns: list[str] | None = None, title: str | None = None
    ) -> Table:
        """A table from row dicts (columns: the given ones, else the first row's keys)."""
        names = columns or (list(rows[0]) if rows else [])
        return cls(names, [[row.get(c) for c in names] for row in rows], title)


@dataclass
class Outcome:
    """A command's result: its JSON ``data``, and what a person reads."""

    data: Any
    lines: list[str] = field(default_factory=list)
    tables: list[Table] = field(default_factory=list)
    #: Lines printed after the tables.
    notes: list[str] = field(default_factory=list)
    #: Where a report was written (printed on stderr when not --json).
    report: str | None = None
