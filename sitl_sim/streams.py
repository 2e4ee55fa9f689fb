"""Message streams on simulated time: what each link streams, at which interval.

``Streams`` keeps one link's message intervals in integer microseconds of simulated time;
SET_MESSAGE_INTERVAL and REQUEST_DATA_STREAM change them. The personality gives the default
rates (sitl_sim.personality).
"""

from __future__ import annotations

from sitl_sim.mav import MAVLINK_MSG_ID_PROTOCOL_VERSION, M

STREAMABLE = (
    "HEARTBEAT",
    "SYS_STATUS",
    "SYSTEM_TIME",
    "ATTITUDE",
    "LOCAL_POSITION_NED",
    "GLOBAL_POSITION_INT",
    "GPS_RAW_INT",
    "VFR_HUD",
    "BATTERY_STATUS",
    "EKF_STATUS_REPORT",
    "ESTIMATOR_STATUS",
    "MISSION_CURRENT",
    "EXTENDED_SYS_STATE",
    "HOME_POSITION",
    "POSITION_TARGET_LOCAL_NED",
    "RC_CHANNELS",
)
# what REQUEST_MESSAGE / SET_MESSAGE_INTERVAL can name (streams, plus one-shot messages)
ID_TO_NAME = {getattr(M, f"MAVLINK_MSG_ID_{n}"): n for n in (*STREAMABLE, "AUTOPILOT_VERSION")}
ID_TO_NAME[MAVLINK_MSG_ID_PROTOCOL_VERSION] = "PROTOCOL_VERSION"
# REQUEST_DATA_STREAM groups (ArduPilot's GCS_Common.cpp grouping) -> our streams
DATA_STREAMS = {
    M.MAV_DATA_STREAM_EXTENDED_STATUS: (
        "SYS_STATUS",
        "GPS_RAW_INT",
        "MISSION_CURRENT",
        "EXTENDED_SYS_STATE",
    ),
    M.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    M.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    M.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    M.MAV_DATA_STREAM_EXTRA3: ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT"),
    M.MAV_DATA_STREAM_RC_CHANNELS: ("RC_CHANNELS",),
}
ALL_DATA_STREAMS = tuple(n for g in DATA_STREAMS.values() for n in g)


class Streams:
    """Per-link message intervals on simulated time (integer microseconds).

    Every stream is due on the grid of its interval (t = 0, iv, 2 iv, ...), whenever it was
    requested: two streams at the same rate carry the same time_boot_ms, so a client can pair
    LOCAL_POSITION_NED and ATTITUDE of one instant whatever the order its requests arrived in.

    ``phase_us`` shifts the grid of every stream not in ``in_phase`` (t = phase, phase + iv,
    ...): vehicle i of a fleet sends its slow streams i ticks after vehicle 0, as vehicles
    that booted at different times do, instead of every vehicle's SYS_STATUS, GPS_RAW_INT, ...
    at the same tick (a burst every 0.5 s that cost a real-time tick its deadline)."""

    def __init__(self, hz: dict[str, float], phase_us: int = 0,
                 in_phase: frozenset[str] = frozenset()) -> None:  # fmt: skip
        self.default = {n: round(1e6 / r) for n, r in hz.items()}
        self.interval = dict(self.default)
        self._phase_us, self._in_phase = int(phase_us), in_phase
        self.next_due = {n: self._offset(n, iv) for n, iv in self.interval.items()}
        self.next_any = min(self.next_due.values(), default=0)  # earliest next_due of any

    def _offset(self, name: str, iv: int) -> int:
        """The phase of stream ``name``'s grid at interval ``iv`` (0 <= phase < iv)."""
        if iv <= 0 or name in self._in_phase:
            return 0
        return self._phase_us % iv

    def set(self, name: str, interval_us: int, now_us: int) -> None:
        """MAVLink semantics: -1 disable, 0 default rate, > 0 interval in µs."""
        if interval_us == 0:
            iv = self.default.get(name, 0)
        elif interval_us < 0:
            iv = 0
        else:
            iv = interval_us
        self.interval[name] = iv
        ph = self._offset(name, iv)
        # the next grid point, now included
        due = now_us if iv <= 0 else ph + -(-(now_us - ph) // iv) * iv
        self.next_due[name] = due
        self.next_any = min(self.next_any, due)

    def get(self, name: str) -> int:
        return self.interval.get(name, 0)

    def due(self, now_us: int) -> list[str]:
        if now_us < self.next_any:
            return []
        out = []
        nxt_any = None
        next_due = self.next_due
        for name, iv in self.interval.items():
            if iv <= 0:
                continue
            if now_us >= next_due[name]:
                out.append(name)
                nxt = next_due[name] + iv
                if nxt <= now_us:  # a gap in the calls: the next grid point after now
                    ph = self._offset(name, iv)
                    nxt = ph + ((now_us - ph) // iv + 1) * iv
                next_due[name] = nxt
            if nxt_any is None or next_due[name] < nxt_any:
                nxt_any = next_due[name]
        self.next_any = nxt_any if nxt_any is not None else 1 << 62
        return out
