"""Constants and value types shared by the vehicle link's parts."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, TypeAlias

from swarm_ctl.mavlink_util import (
    M,
    mode_name,
)

Message: TypeAlias = Any  # a pymavlink message (pymavlink has no type information)
TYPE_MASK_VEL_YAWRATE = 0x05C7  # 1479: ignore position, acceleration and yaw; use vel + yaw rate
DEFAULT_SOURCE_SYSTEM = 245  # MAVSDK's default GCS sysid; agents should use agent_source_system
MAV_COMP_ID_ONBOARD_COMPUTER = 191
HEARTBEAT_PERIOD_S = 1.0
KEEPALIVE_PERIOD_S = 0.05  # 20 Hz, as MAVSDK's offboard plugin resends setpoints
KEEPALIVE_MIN_SENT = 10  # setpoints streamed (0.5 s at 20 Hz) before OFFBOARD is requested
GROUND_OFFBOARD_CLIMB_M_S = 1.0  # px4_ground_offboard climb rate
IN_PROGRESS_TIMEOUT_S = 10.0  # how long an IN_PROGRESS ack keeps us waiting for the final one
AUX_STREAMS_HZ = {"HEARTBEAT": 4.0, "EXTENDED_SYS_STATE": 4.0}  # best effort
_NOT_AUTOPILOT_TYPES = frozenset(
    {
        M.MAV_TYPE_GCS,
        M.MAV_TYPE_ONBOARD_CONTROLLER,
        M.MAV_TYPE_GIMBAL,
        M.MAV_TYPE_ADSB,
        M.MAV_TYPE_CAMERA,
        M.MAV_TYPE_ANTENNA_TRACKER,
    }
)
_AUTOPILOTS = {M.MAV_AUTOPILOT_ARDUPILOTMEGA: "ardupilot", M.MAV_AUTOPILOT_PX4: "px4"}
_MAX_READS_PER_DRAIN = 2000
RECENT_SAMPLES = 64  # samples (and reported setpoints) kept for flown_commands: 0.32 s at 200 Hz


class LinkError(RuntimeError):
    """A vehicle-link operation failed; the message names the command and result/timeout."""


@dataclass(frozen=True)
class AutopilotInfo:
    """The connected autopilot, as its latest HEARTBEAT shows it."""

    autopilot: str  # "ardupilot" | "px4"
    sysid: int
    compid: int
    custom_mode: int
    armed: bool

    @property
    def mode(self) -> str:
        """Mode name ("GUIDED", "AUTO.LOITER", ...) or the custom_mode number as text."""
        return mode_name(self.autopilot, self.custom_mode)


@dataclass(frozen=True)
class VehicleSample:
    """One control-rate state of the vehicle, in the PAPER frame.

    time_boot_ms: the autopilot's LOCAL_POSITION_NED stamp (== ATTITUDE's in lock-step);
    x_m east, y_m north, theta_rad ccw from east (wrapped to (−π, π]) via
    ``frames.ned_to_paper(LOCAL_POSITION_NED.x, .y, ATTITUDE.yaw)``; alt_m = −z (m up);
    received_s: ``time.monotonic()`` when the completing message was read.
    """

    time_boot_ms: int
    x_m: float
    y_m: float
    theta_rad: float
    alt_m: float
    received_s: float
