"""Autopilot flight-mode numbers, shared by the SITL (which reports them) and the vehicle link
(which asks for them): one table per autopilot, so the two sides cannot drift apart.

ArduCopter: HEARTBEAT custom_mode is the mode number (ArduCopter/mode.h). PX4: custom_mode
packs the main mode in bits 16-23 and the sub mode in bits 24-31 (px4_custom_mode.h)."""

from __future__ import annotations

ARDUCOPTER_MODES: dict[str, int] = {
    "STABILIZE": 0,
    "ALT_HOLD": 2,
    "AUTO": 3,
    "GUIDED": 4,
    "LOITER": 5,
    "RTL": 6,
    "LAND": 9,
    "POSHOLD": 16,
    "BRAKE": 17,
}

# PX4 (main, sub) modes
PX4_MODES: dict[str, tuple[int, int]] = {
    "ALTCTL": (2, 0),
    "POSCTL": (3, 0),
    "AUTO.TAKEOFF": (4, 2),
    "AUTO.LOITER": (4, 3),
    "AUTO.MISSION": (4, 4),
    "AUTO.RTL": (4, 5),
    "AUTO.LAND": (4, 6),
    "OFFBOARD": (6, 0),
}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 HEARTBEAT custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24
