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
tick n; floats are ``repr`` (round-trip exact). Both files are flushed every tick, so a
``kill -9`` leaves complete records up to the last line.
"""

from __future__ import annotations

import struct
import time
from pathlib import Path

_TS = struct.Struct(">Q")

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
        self._fh = self.path.open("wb")
        self._clock = clock  # callable -> µs since epoch, or None for wall time

    def write(self, raw: bytes) -> None:
        ts = self._clock() if self._clock is not None else time.time_ns() // 1000
        self._fh.write(_TS.pack(ts) + raw)

    def flush(self) -> None:
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()


class LinkTlogs:
    """The .tlog files of one vehicle, one per link: ``write(link, raw)``."""

    def __init__(self, paths: dict[str, Path], clock=None) -> None:
        self.files = {link: TlogWriter(path, clock) for link, path in paths.items()}

    def write(self, link: str, raw: bytes) -> None:
        f = self.files.get(link)
        if f is not None:
            f.write(raw)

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
        self._fh = self.path.open("w", encoding="ascii", newline="")
        self._fh.write(",".join(PLANT_COLUMNS) + "\n")
        self._fh.flush()

    # tick, t_s, vehicle, sysid, mode, armed, then 10 floats (repr: round-trip exact), wind_k
    _ROW = "%d,%r,%d,%d,%s,%d," + ",".join(["%r"] * 10) + ",%d\n"

    def write_rows(self, rows: list[tuple]) -> None:
        """One tick's rows (PLANT_COLUMNS order), written and flushed as whole lines."""
        fmt = self._ROW
        self._fh.write("".join([fmt % row for row in rows]))
        self._fh.flush()

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.flush()
            self._fh.close()
