"""Text tables for the terminal (cut into blocks of whole columns to fit it) and their CSV."""

from __future__ import annotations

import csv
from collections.abc import Sequence
from pathlib import Path


class TextTable(str):
    """A rendered text table (``format_table``'s result) that can render itself again to fit
    a terminal: ``table.fit(width)``."""

    args: tuple[str, Sequence[str], Sequence[Sequence[str]]] = ("", (), ())

    def fit(self, width: int | None) -> str:
        """The same table no wider than ``width`` characters."""
        title, header, rows = self.args
        return format_table(title, header, rows, width=width)


def format_table(
    title: str, header: Sequence[str], rows: Sequence[Sequence[str]], width: int | None = None
) -> TextTable:
    """A text table (tabulate) no wider than ``width`` characters (None: as wide as it is).

    A table wider than that is cut into blocks of whole columns, each repeating the first
    (label) column, as pandas prints a wide frame: no cell is wrapped or truncated. The full
    table always goes to the CSV beside it."""
    table = TextTable(_render_table(title, header, rows, width))
    table.args = (title, header, rows)
    return table


def _render_table(title, header, rows, width) -> str:
    from swarm_ctl.extras import require

    tabulate = require("sweep", "tabulate").tabulate

    def render(cols: list[int]) -> str:
        return tabulate(
            [[r[c] for c in cols] for r in rows],
            headers=[header[c] for c in cols],
            tablefmt="simple",
            disable_numparse=True,
        )

    full = render(list(range(len(header))))
    if width is None or max(len(ln) for ln in full.splitlines()) <= width:
        return f"{title}\n{full}"
    blocks, cur = [], [0]
    for c in range(1, len(header)):
        if max(len(ln) for ln in render([*cur, c]).splitlines()) > width and len(cur) > 1:
            blocks.append(cur)
            cur = [0]
        cur.append(c)
    blocks.append(cur)
    return "\n\n".join([title, *(render(b) for b in blocks)])


def terminal_width() -> int:
    """The terminal's width in characters (COLUMNS, else the tty's, else 100)."""
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence]) -> None:
    """Write rows as CSV."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)
