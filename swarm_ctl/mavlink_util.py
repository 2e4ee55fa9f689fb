"""Small MAVLink helpers of the vehicle link: the codec module, names, autopilot mode numbers.

The dialect is chosen here, once, by importing its module: ``pymavlink.dialects.v20.
ardupilotmega`` (MAVLink 2; a superset of ``common``, so it decodes PX4's messages too and
ArduPilot's own ones). Nothing here reads or sets pymavlink's ``MAVLINK_DIALECT`` /
``MAVLINK20`` environment variables, and importing this module has no side effects.
"""

from __future__ import annotations

import struct
import time

from pymavlink.dialects.v20 import ardupilotmega as M

from swarm_common.modes import ARDUCOPTER_MODES, PX4_MODES, px4_custom_mode

__all__ = [
    "ARDUCOPTER_MODES",
    "PX4_MODES",
    "M",
    "command_name",
    "float32",
    "mode_name",
    "px4_custom_mode",
    "result_name",
    "signing_timestamp_now",
    "split_serial_url",
]

SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink 2 signing timestamps: 10 µs units since 2015-01-01


def mode_name(autopilot: str, custom_mode: int) -> str:
    """Human-readable mode of a HEARTBEAT custom_mode ("GUIDED", "AUTO.LOITER", or the number)."""
    if autopilot == "px4":
        for name, (main, sub) in PX4_MODES.items():
            if px4_custom_mode(main, sub) == custom_mode:
                return name
    else:
        for name, num in ARDUCOPTER_MODES.items():
            if num == custom_mode:
                return name
    return str(custom_mode)


def command_name(command: int) -> str:
    """ "MAV_CMD_COMPONENT_ARM_DISARM" for 400; the number as text if unknown."""
    entry = M.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    """ "MAV_RESULT_FAILED" for 4; the number as text if unknown."""
    entry = M.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def float32(x: float) -> float:
    """``x`` rounded to IEEE float32, as MAVLink carries it."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def signing_timestamp_now() -> int:
    """The current MAVLink 2 signing timestamp (10 µs units since 2015-01-01)."""
    return int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


_URL_PREFIXES = ("udpin:", "udpout:", "udp:", "udpbcast:", "tcp:", "tcpin:", "uds:", "unix:")


def split_serial_url(url: str, default_baud: int = 57600) -> tuple[str, int]:
    """MAVProxy-style serial "DEVICE,BAUD" -> (device, baud); other URLs pass unchanged."""
    if url.startswith(_URL_PREFIXES) or "," not in url:
        return url, default_baud
    device, _, baud = url.rpartition(",")
    try:
        return device, int(baud)
    except ValueError:
        raise ValueError(
            f"connection string {url!r}: baud rate {baud!r} is not an integer"
        ) from None
