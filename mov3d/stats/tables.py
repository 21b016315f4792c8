"""Tables the CLI prints (stats, demos info), built in one place: a title, column names, rows."""

from __future__ import annotations

from collections.abc import Iterable, Sequence


def rich_table(title: str, columns: Sequence[str], rows: Iterable[Sequence], numeric: Sequence[str] | None = None):
    """A ``rich.table.Table``: the ``numeric`` columns (default: every column but the first) right-aligned;
    cells shown as text (no markup), never truncated (``overflow="fold"``)."""
    from rich.table import Table
    from rich.text import Text

    right = set(columns[1:] if numeric is None else numeric)
    t = Table(title=title)
    for col in columns:
        t.add_column(col, justify="right" if col in right else "left", overflow="fold")
    for row in rows:
        t.add_row(*(Text(str(v)) for v in row))
    return t
