"""Autopilot personalities: what ArduCopter and PX4 do with modes, arming and commands.

Modes are kept internally by name; each personality maps them to and from the HEARTBEAT
``custom_mode`` and to a *behaviour* the vehicle executes:

- ``hold``      hover in place (position hold; no planar motion, no wind drift)
- ``guided``    ArduCopter GUIDED: takeoff, then velocity control while setpoints arrive
- ``offboard``  PX4 OFFBOARD: velocity control from the setpoint stream
- ``takeoff``   PX4 AUTO.TAKEOFF: climb to MIS_TAKEOFF_ALT, then AUTO.LOITER
- ``land``      descend at the land speed, disarm on touchdown
- ``rtl``       fly straight to the launch point at the RTL speed, then land

ArduCopter custom_mode is the mode number (STABILIZE 0, ALT_HOLD 2, GUIDED 4, LOITER 5,
RTL 6, LAND 9, POSHOLD 16, BRAKE 17). PX4 custom_mode packs main mode in bits 16-23 and sub
mode in bits 24-31 (px4_custom_mode.h): POSCTL (3,0), ALTCTL (2,0), OFFBOARD (6,0),
AUTO.TAKEOFF (4,2), AUTO.LOITER "Hold" (4,3), AUTO.RTL (4,5), AUTO.LAND (4,6).

Results follow the real code paths: ArduPilot answers a refused mode change, arming or
takeoff with MAV_RESULT_FAILED (GCS_Common.cpp ``_set_mode_common``, arming, ``do_user_takeoff``)
and a DO_SET_MODE without the custom-mode flag with DENIED; PX4's commander answers refused
arming, mode changes and takeoff with TEMPORARILY_REJECTED. Unknown commands: UNSUPPORTED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_sim.mav import M

ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming

# Velocity + yaw-rate type_mask: ignore position (1|2|4), accel (64|128|256) and yaw (1024)
TYPE_MASK_VEL_YAWRATE = 0b0000_0101_1100_0111  # 1479 = 0x05C7
TYPE_MASK_VEL_ONLY = TYPE_MASK_VEL_YAWRATE | 2048  # yaw rate ignored too: 3527


@dataclass(frozen=True)
class Personality:
    name: str
    autopilot: int  # MAV_AUTOPILOT_*
    boot_mode: str
    modes: dict[str, int]  # name -> custom_mode
    behaviour: dict[str, str]  # name -> behaviour
    arm_modes: frozenset[str]
    takeoff_modes: frozenset[str]
    velocity_frames: frozenset[int]
    refuse: int  # result for a refused mode change / arm / takeoff
    land_mode: str
    rtl_mode: str
    hold_mode: str  # where PX4's offboard failsafe / takeoff completion goes
    params: dict[str, float]  # default parameter values
    flight_sw_version: int
    stream_hz_api: dict[str, float]
    stream_hz_gcs: dict[str, float]

    def custom_mode(self, mode: str) -> int:
        return self.modes[mode]

    def mode_from_custom(self, custom_mode: int) -> str | None:
        for name, cm in self.modes.items():
            if cm == custom_mode:
                return name
        return None

    def mode_from_command(self, p2: float, p3: float) -> str | None:
        """DO_SET_MODE param2 (custom mode / PX4 main mode) and param3 (PX4 sub mode)."""
        if self.name == "px4":
            main = int(p2) if math.isfinite(p2) else 0
            sub = int(p3) if math.isfinite(p3) else 0
            if main != 4:
                sub = 0  # only AUTO has sub modes
            return self.mode_from_custom(px4_custom_mode(main, sub))
        if not math.isfinite(p2):
            return None
        return self.mode_from_custom(int(p2))


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4 custom_mode: main mode in bits 16-23, sub mode in bits 24-31."""
    return (main & 0xFF) << 16 | (sub & 0xFF) << 24


_SIM_WIND_DEFAULTS = {
    "SIM_WIND_TYPE": -1.0,
    "SIM_WIND_D1": 0.0,
    "SIM_WIND_D2": 0.0,
    "SIM_WIND_A1": 0.0,
    "SIM_WIND_A2": 0.0,
    "SIM_WIND_F1": 0.0,
    "SIM_WIND_F2": 0.0,
    "SIM_WIND_T1": 0.0,
    "SIM_WIND_T2": 0.0,
    "SIM_WIND_TLEN": 50.0,
    "SIM_WIND_SEED": 0.0,
}

# ArduCopter: approximates SITL streams at MAVProxy's default stream-rate request (4 Hz)
_AP_STREAMS = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 2.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 4.0,
    "LOCAL_POSITION_NED": 4.0,
    "GLOBAL_POSITION_INT": 4.0,
    "EXTENDED_SYS_STATE": 1.0,
}
# PX4 mavlink_main.cpp configure_streams_to_default: ONBOARD mode (the 14540 API link in
# multi-vehicle SITL) and NORMAL mode (the 14550 GCS link)
_PX4_ONBOARD = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 100.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 50.0,
    "EXTENDED_SYS_STATE": 5.0,
    "HOME_POSITION": 0.5,
}
_PX4_NORMAL = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 15.0,
    "LOCAL_POSITION_NED": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 0.5,
}

ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    boot_mode="STABILIZE",
    modes={
        "STABILIZE": 0,
        "ALT_HOLD": 2,
        "GUIDED": 4,
        "LOITER": 5,
        "RTL": 6,
        "LAND": 9,
        "POSHOLD": 16,
        "BRAKE": 17,
    },
    behaviour={
        "STABILIZE": "hold",
        "ALT_HOLD": "hold",
        "GUIDED": "guided",
        "LOITER": "hold",
        "RTL": "rtl",
        "LAND": "land",
        "POSHOLD": "hold",
        "BRAKE": "hold",
    },
    arm_modes=frozenset({"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD"}),
    takeoff_modes=frozenset({"GUIDED", "LOITER", "ALT_HOLD", "POSHOLD"}),
    velocity_frames=frozenset(
        {
            M.MAV_FRAME_LOCAL_NED,
            M.MAV_FRAME_LOCAL_OFFSET_NED,
            M.MAV_FRAME_BODY_NED,
            M.MAV_FRAME_BODY_OFFSET_NED,
        }
    ),
    refuse=FAILED,
    land_mode="LAND",
    rtl_mode="RTL",
    hold_mode="LOITER",
    params={
        "SYSID_THISMAV": 1.0,
        "GUID_TIMEOUT": 3.0,  # s
        "WPNAV_SPEED_UP": 250.0,  # cm/s takeoff climb
        "LAND_SPEED": 50.0,  # cm/s
        "RTL_SPEED": 0.0,  # cm/s, 0 = WPNAV_SPEED
        "WPNAV_SPEED": 500.0,  # cm/s
        **_SIM_WIND_DEFAULTS,
    },
    flight_sw_version=(4 << 24) | (5 << 16) | (0 << 8) | 255,
    stream_hz_api=_AP_STREAMS,
    stream_hz_gcs=_AP_STREAMS,
)

PX4 = Personality(
    name="px4",
    autopilot=M.MAV_AUTOPILOT_PX4,
    boot_mode="AUTO.LOITER",
    modes={
        "ALTCTL": px4_custom_mode(2),
        "POSCTL": px4_custom_mode(3),
        "AUTO.TAKEOFF": px4_custom_mode(4, 2),
        "AUTO.LOITER": px4_custom_mode(4, 3),
        "AUTO.RTL": px4_custom_mode(4, 5),
        "AUTO.LAND": px4_custom_mode(4, 6),
        "OFFBOARD": px4_custom_mode(6),
    },
    behaviour={
        "ALTCTL": "hold",
        "POSCTL": "hold",
        "AUTO.TAKEOFF": "takeoff",
        "AUTO.LOITER": "hold",
        "AUTO.RTL": "rtl",
        "AUTO.LAND": "land",
        "OFFBOARD": "offboard",
    },
    arm_modes=frozenset({"ALTCTL", "POSCTL", "AUTO.TAKEOFF", "AUTO.LOITER", "OFFBOARD"}),
    takeoff_modes=frozenset(),  # PX4's NAV_TAKEOFF switches to AUTO.TAKEOFF from any mode
    velocity_frames=frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED}),
    refuse=TEMPORARILY_REJECTED,
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    hold_mode="AUTO.LOITER",
    params={
        "MAV_SYS_ID": 1.0,
        "MIS_TAKEOFF_ALT": 2.5,  # m
        "MPC_TKO_SPEED": 1.5,  # m/s
        "MPC_LAND_SPEED": 0.7,  # m/s
        "MPC_XY_CRUISE": 5.0,  # m/s (RTL speed)
        "COM_OF_LOSS_T": 1.0,  # s
        **_SIM_WIND_DEFAULTS,
    },
    flight_sw_version=(1 << 24) | (14 << 16) | (0 << 8) | 255,
    stream_hz_api=_PX4_ONBOARD,
    stream_hz_gcs=_PX4_NORMAL,
)

PERSONALITY = {"ardupilot": ARDUPILOT, "px4": PX4}
