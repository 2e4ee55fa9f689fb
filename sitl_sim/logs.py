"""Simulator logs: one MAVProxy-format .tlog per vehicle and link, and a plant-state CSV.

One file per vehicle *and link* (``vehicle<sysid>.tlog``: the API link; ``gcs_vehicle<sysid>.tlog``:
that vehicle's traffic on the shared GCS link), because each link numbers its frames with its
own sequence counter: a file mixing two links makes ``mavloss.py`` count the jumps as loss.

.tlog (as MAVProxy writes it, read by ``pymavlink.mavutil.mavlink_connection(path)``): for
every frame sent or received, an 8-byte big-endian unsigned timestamp in microseconds since
the Unix epoch, then the raw frame. ``tlog_timestamps = "wall"`` stamps with the wall clock
(MAVProxy's behaviour: what a free-running SITL should write); ``"sim"`` with start time +
simulated time (reproducible files: the launcher's lock-step runs use it). Convention in
lock-step: the "sim" stamps are simulated time, so they run ahead of the wall clock when the
agents are faster than real time and behind it when they are slower; a tool that replays the
file at its stamps replays simulated time.

plant.csv: one row per vehicle per tick, written when the tick is integrated: the true state
at tick n (before the step), the command and achieved velocity of the step and the wind of
tick n; floats are ``repr`` (round-trip exact).

Buffering: records are collected in memory and written as whole records (never a partial
one) by ``flush()``, which the simulator calls at most every ``LOG_FLUSH_S`` of wall time and
whenever its clock waits (a write per file per tick cost more than the tick's physics). So a
``kill -9`` leaves complete records, missing at most the last ``LOG_FLUSH_S``, and a reader
tailing plant.csv (the launcher, the live view) sees it grow at least that often.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

_TS = struct.Struct(">Q")
LOG_FLUSH_S = 0.2  # wall time between the simulator's log writes (see the module docstring)
_BUF_MAX = 1 << 18  # a buffer this full is written at once, whatever the time
_BUF_ROWS = 4096  # rows queued unformatted at most (128 ticks of 32 vehicles)

PLANT_COLUMNS = (
    "tick",
    "t_s",
    "vehicle",
    "sysid",
    "mode",
    "armed",
    "x_m",
    "y_m",
    "theta_rad",
    "alt_m",
    "v_cmd_m_s",
    "w_cmd_rad_s",
    "v_m_s",
    "w_rad_s",
    "d1_m_s",
    "d2_rad_s",
    "wind_k",
)


class TlogWriter:
    """Append frames to a .tlog file."""

    def __init__(self, path: str | Path, clock=None) -> None:
        self.path = Path(path)
        self._fh = self.path.open("wb", buffering=0)  # whole records only, by flush()
        self._buf = bytearray()
        self._clock = clock  # callable -> µs since epoch, or None for wall time

    def write(self, raw: bytes) -> None:
        """Buffer one frame with its timestamp (written by ``flush``)."""
        ts = self._clock() if self._clock is not None else time.time_ns() // 1000
        buf = self._buf
        buf += _TS.pack(ts)
        buf += raw
        if len(buf) > _BUF_MAX:
            self.flush()

    def write_many(self, frames: list[bytes]) -> None:
        """Buffer frames sent together (one timestamp for all: a tick's telemetry)."""
        ts = _TS.pack(self._clock() if self._clock is not None else time.time_ns() // 1000)
        buf = self._buf
        for raw in frames:
            buf += ts
            buf += raw
        if len(buf) > _BUF_MAX:
            self.flush()

    def flush(self) -> None:
        """Write the buffered records (whole records: one write call)."""
        if self._buf and not self._fh.closed:
            self._fh.write(self._buf)
            self._buf.clear()

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()


class LinkTlogs:
    """The .tlog files of one vehicle, one per link: ``write(link, raw)``."""

    def __init__(self, paths: dict[str, Path], clock=None) -> None:
        self.files = {link: TlogWriter(path, clock) for link, path in paths.items()}

    def write(self, link: str, raw: bytes) -> None:
        f = self.files.get(link)
        if f is not None:
            f.write(raw)

    def write_many(self, link: str, frames: list[bytes]) -> None:
        f = self.files.get(link)
        if f is not None:
            f.write_many(frames)

    def flush(self) -> None:
        for f in self.files.values():
            f.flush()

    def close(self) -> None:
        for f in self.files.values():
            f.close()


class PlantLog:
    """The plant CSV: header, then ``write_rows`` once per tick."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self._fh = self.path.open("wb", buffering=0)  # whole lines only, by flush()
        self._fh.write((",".join(PLANT_COLUMNS) + "\n").encode("ascii"))
        self._parts: list[str] = []
        self._size = 0
        self._pending: list[list[tuple]] = []  # ticks' rows not formatted yet

    # tick, t_s, vehicle, sysid, mode, armed, then 10 floats (repr: round-trip exact), wind_k
    _ROW = "%d,%r,%d,%d,%s,%d," + ",".join(["%r"] * 10) + ",%d\n"

    def write_rows(self, rows: list[tuple], flush: bool = True) -> None:
        """One tick's rows (PLANT_COLUMNS order), as whole lines; ``flush=False`` leaves them
        queued until ``format_pending()`` or ``flush()`` (the simulator formats them once the
        tick's telemetry is out, off the lock-step tick's critical path)."""
        self._pending.append(rows)
        if flush or len(self._pending) * len(rows) > _BUF_ROWS:
            self.flush()

    def format_pending(self) -> None:
        """Format the queued rows into the write buffer (floats with repr: ~1 µs each)."""
        if not self._pending:
            return
        fmt = self._ROW
        text = "".join([fmt % row for rows in self._pending for row in rows])
        self._pending.clear()
        self._parts.append(text)
        self._size += len(text)
        if self._size > _BUF_MAX:
            self.flush()

    def flush(self) -> None:
        """Write the buffered lines (one write call)."""
        self.format_pending()
        if self._parts and not self._fh.closed:
            self._fh.write("".join(self._parts).encode("ascii"))
            self._parts.clear()
            self._size = 0

    def close(self) -> None:
        if not self._fh.closed:
            self.flush()
            self._fh.close()
