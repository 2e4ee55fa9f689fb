"""Crash-safe CSV logs: whole lines only, so a killed process leaves a readable file.

Rows are buffered in memory and written with one ``os.write`` of complete lines on an
unbuffered descriptor; a ``kill -9`` therefore loses at most the rows not yet flushed, never
half a row. ``read_csv`` ignores a trailing line without its newline, whatever wrote it.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import cast

import numpy as np


class CsvLog:
    """Append-only CSV with a header; floats written with ``repr`` (round-trip exact)."""

    def __init__(
        self,
        path: str | Path,
        columns: Sequence[str],
        flush_every: int = 64,
        append: bool = False,
        fmt: str | None = None,
    ) -> None:
        """Create (truncate) the file, or with ``append`` continue an existing one (a restarted
        process): the header is written only to an empty file, and a last line left without its
        newline by a killed writer is terminated first so that it cannot merge with new rows.
        ``fmt``: a %-format of one row (e.g. "%d,%r,%s"), faster than the generic formatting;
        floats must be formatted with %r to stay round-trip exact."""
        self.fmt = fmt
        self.path = Path(path)
        self.columns = tuple(columns)
        self.flush_every = flush_every
        flags = os.O_WRONLY | os.O_CREAT | (os.O_APPEND if append else os.O_TRUNC)
        self._fd: int | None = os.open(self.path, flags, 0o644)
        self._buf: list[str] = []
        size = os.fstat(self._fd).st_size
        if size == 0:
            self._write(",".join(self.columns) + "\n")
        else:
            with open(self.path, "rb") as fh:
                fh.seek(size - 1)
                if fh.read(1) != b"\n":
                    self._write("\n")

    def _write(self, text: str) -> None:
        data = text.encode()
        while data:
            n = os.write(cast(int, self._fd), data)  # callers write only while it is open
            data = data[n:]

    def row(self, values: Sequence) -> None:
        """Queue one row (len(values) == len(columns))."""
        if self.fmt is not None:
            self._buf.append(self.fmt % tuple(values))
        else:
            self._buf.append(",".join(repr(v) if isinstance(v, float) else str(v) for v in values))
        if len(self._buf) >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        """Write the queued rows as whole lines."""
        if self._buf and self._fd is not None:
            self._write("\n".join(self._buf) + "\n")
            self._buf.clear()

    def close(self) -> None:
        """Flush and close; idempotent."""
        if self._fd is not None:
            self.flush()
            os.close(self._fd)
            self._fd = None

    def __enter__(self) -> CsvLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_csv(path: str | Path) -> tuple[list[str], np.ndarray]:
    """(columns, float array) of a CSV written by CsvLog or the SITL's plant log.

    A last line without its newline (a writer killed mid-line) is ignored; non-numeric cells
    become NaN.
    """
    text = Path(path).read_text()
    lines = text.split("\n")
    complete = lines[:-1]  # the part after the last newline is incomplete (or empty)
    if not complete:
        return [], np.empty((0, 0))
    cols = complete[0].split(",")
    rows = []
    for ln in complete[1:]:
        if not ln:
            continue
        cells = ln.split(",")
        if len(cells) != len(cols):
            continue
        rows.append([_num(c) for c in cells])
    return cols, np.array(rows, dtype=float).reshape(len(rows), len(cols))


def _num(cell: str) -> float:
    try:
        return float(cell)
    except ValueError:
        return float("nan")
