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

Every difference between the two is data here (fields of ``Personality``), not branches in the
autopilot code: parameter names and types, speeds, takeoff semantics, failsafe timeout, the
HEARTBEAT flags of each mode, the estimator message, STATUSTEXT wording, stream rates.

Results follow the real code paths: ArduPilot answers a refused mode change, arming or
takeoff with MAV_RESULT_FAILED (GCS_Common.cpp ``_set_mode_common``, arming, ``do_user_takeoff``)
and a DO_SET_MODE without the custom-mode flag with DENIED; PX4's commander answers refused
arming, mode changes and takeoff with TEMPORARILY_REJECTED. Unknown commands: UNSUPPORTED.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl_sim.fence import ARDUPILOT_FENCE, PX4_FENCE, FenceRules
from sitl_sim.mav import M
from sitl_sim.param_tables import load_table
from swarm_common.autopilot_limits import PLANT_PARAMS
from swarm_common.modes import ARDUCOPTER_MODES, PX4_MODES, px4_custom_mode

ACCEPTED = M.MAV_RESULT_ACCEPTED
TEMPORARILY_REJECTED = M.MAV_RESULT_TEMPORARILY_REJECTED
DENIED = M.MAV_RESULT_DENIED
UNSUPPORTED = M.MAV_RESULT_UNSUPPORTED
FAILED = M.MAV_RESULT_FAILED

FORCE_MAGIC = 21196  # MAV_CMD_COMPONENT_ARM_DISARM param2 that forces (dis)arming

# Velocity + yaw-rate type_mask: ignore position (1|2|4), accel (64|128|256) and yaw (1024)
TYPE_MASK_VEL_YAWRATE = 0b0000_0101_1100_0111  # 1479 = 0x05C7
TYPE_MASK_VEL_ONLY = TYPE_MASK_VEL_YAWRATE | 2048  # yaw rate ignored too: 3527


_INFO = M.MAV_SEVERITY_INFO
REAL32 = M.MAV_PARAM_TYPE_REAL32
INT8 = M.MAV_PARAM_TYPE_INT8
INT16 = M.MAV_PARAM_TYPE_INT16
INT32 = M.MAV_PARAM_TYPE_INT32


@dataclass(frozen=True)
class Personality:
    """What one autopilot does, as data (see the module docstring)."""

    name: str
    autopilot: int  # MAV_AUTOPILOT_*
    boot_mode: str
    modes: dict[str, int]  # name -> custom_mode
    px4_mode_scheme: bool  # DO_SET_MODE param2/param3 are PX4 main/sub modes (else the number)
    behaviour: dict[str, str]  # name -> behaviour
    mode_flags: dict[str, int]  # name -> HEARTBEAT base_mode flags (without SAFETY_ARMED)
    arm_modes: frozenset[str]
    takeoff_modes: frozenset[str]  # modes where NAV_TAKEOFF climbs in place (ArduCopter)
    takeoff_mode: str | None  # mode NAV_TAKEOFF switches to from any mode (PX4), else None
    takeoff_alt_amsl: bool  # NAV_TAKEOFF param7 is AMSL (PX4) rather than above home
    takeoff_alt_param: str | None  # the minimum / default takeoff height parameter (m)
    mission_mode: str  # AUTO (ArduCopter) / AUTO.MISSION (PX4)
    mission_home_item: bool  # mission item 0 is home (ArduPilot)
    mission_end_mode: str | None  # mode a mission that ends in the air switches to (PX4)
    mission_request_int: bool  # upload requests are MISSION_REQUEST_INT (PX4), else REQUEST
    mission_partial_upload: bool  # MISSION_WRITE_PARTIAL_LIST honoured (ArduPilot)
    # a mission's RTL item ends the mission and hands over to the RTL mode (PX4's navigator:
    # the mission reports COMPLETE as the return begins); else AUTO flies it as an item
    mission_rtl_hands_over: bool
    velocity_frames: frozenset[int]
    refuse: int  # result for a refused mode change / arm / takeoff
    bad_arm_param: int  # result for an ARM_DISARM param1 that is neither 0 nor 1
    set_mode_ack_command: int  # the command id of the COMMAND_ACK answering a SET_MODE
    data_streams: bool  # honours REQUEST_DATA_STREAM (ArduPilot) or ignores it (PX4)
    land_mode: str
    rtl_mode: str
    hold_mode: str  # where PX4's offboard failsafe / takeoff completion goes
    sysid_param: str
    setpoint_timeout_param: str  # s without setpoints before the failsafe
    speed_params: dict[str, tuple[str, float]]  # role -> (parameter, scale to m/s or rad/s)
    fence: FenceRules  # the geofence's parameters and reactions (sitl_sim.fence)
    params: dict[str, tuple[float, int]]  # name -> (default value, MAV_PARAM_TYPE)
    param_bytewise: bool  # integer params travel bytewise in the float (PX4), else C cast
    mavftp: bool  # serves MAVFTP with @PARAM/param.pck (ArduPilot 4.1+), else NAKs it
    estimator_message: str  # EKF_STATUS_REPORT (ArduPilot) / ESTIMATOR_STATUS (PX4)
    texts: dict[str, str]  # event -> STATUSTEXT format (the autopilot's wording where known)
    banner: tuple[tuple[int, str], ...]  # (severity, text) at boot and on DO_SEND_BANNER
    reboot_refuse: int  # result for PREFLIGHT_REBOOT_SHUTDOWN while armed
    calibration_refuse: int  # result for a calibration while armed
    # calibration -> its (severity, text)s on the ground (sitl_sim.maintenance); absent: unsupported
    calibration_texts: dict[str, tuple[tuple[int, str], ...]]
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
        if not math.isfinite(p2):
            return None
        if self.px4_mode_scheme:
            main = int(p2)
            sub = int(p3) if math.isfinite(p3) and main == 4 else 0  # only AUTO has sub modes
            return self.mode_from_custom(px4_custom_mode(main, sub))
        return self.mode_from_custom(int(p2))

    def speed(self, params: dict[str, float], role: str) -> float:
        """A speed (m/s; yaw: rad/s) from its parameter; 0 falls back to ``cruise``."""
        name, scale = self.speed_params[role]
        v = params[name] * scale
        if v <= 0.0 and role != "cruise":
            return self.speed(params, "cruise")
        return v


def _plant_params(personality: str) -> dict[str, tuple[float, int]]:
    """The multicopter plant's parameters (swarm_common.autopilot_limits), typed."""
    return {
        n: (v, getattr(M, f"MAV_PARAM_TYPE_{t}"))
        for n, (v, t, _) in PLANT_PARAMS[personality].items()
    }


_SIM_PARAMS = {
    "SIM_LOCKSTEP": (0.0, INT8),  # 1: this vehicle's client holds the clock (sitl_sim.core)
    "SIM_WIND_TYPE": (-1.0, INT8),
    "SIM_WIND_D1": (0.0, REAL32),
    "SIM_WIND_D2": (0.0, REAL32),
    "SIM_WIND_A1": (0.0, REAL32),
    "SIM_WIND_A2": (0.0, REAL32),
    "SIM_WIND_F1": (0.0, REAL32),
    "SIM_WIND_F2": (0.0, REAL32),
    "SIM_WIND_T1": (0.0, REAL32),
    "SIM_WIND_T2": (0.0, REAL32),
    "SIM_WIND_TLEN": (50.0, REAL32),
    "SIM_WIND_SEED": (0.0, INT32),
}

# streams every link gets besides the ones below (slow, both autopilots send them)
_COMMON = {"BATTERY_STATUS": 1.0, "MISSION_CURRENT": 1.0}
# ArduCopter: approximates SITL streams at MAVProxy's default stream-rate request (4 Hz)
_AP_STREAMS = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 2.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 4.0,
    "LOCAL_POSITION_NED": 4.0,
    "GLOBAL_POSITION_INT": 4.0,
    "GPS_RAW_INT": 2.0,
    "VFR_HUD": 4.0,
    "EKF_STATUS_REPORT": 2.0,
    "EXTENDED_SYS_STATE": 1.0,
    "RC_CHANNELS": 4.0,  # the RC_CHANNELS group (GCS_Common.cpp): 18 channels
    **_COMMON,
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
    "GPS_RAW_INT": 5.0,
    "VFR_HUD": 10.0,
    "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 5.0,
    "HOME_POSITION": 0.5,
    **_COMMON,
}
_PX4_NORMAL = {
    "HEARTBEAT": 1.0,
    "SYS_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "ATTITUDE": 15.0,
    "LOCAL_POSITION_NED": 1.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "VFR_HUD": 4.0,
    "ESTIMATOR_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "HOME_POSITION": 0.5,
    **_COMMON,
}

_F = M  # flag names below
_AP_MODES = ARDUCOPTER_MODES
_AP_GUIDED_FLAG = {"AUTO", "GUIDED", "LOITER", "RTL", "POSHOLD", "BRAKE"}  # GCS_Mavlink.cpp

ARDUPILOT = Personality(
    name="ardupilot",
    autopilot=M.MAV_AUTOPILOT_ARDUPILOTMEGA,
    boot_mode="STABILIZE",
    modes=_AP_MODES,
    px4_mode_scheme=False,
    behaviour={
        "STABILIZE": "hold",
        "ALT_HOLD": "hold",
        "AUTO": "mission",
        "GUIDED": "guided",
        "LOITER": "hold",
        "RTL": "rtl",
        "LAND": "land",
        "POSHOLD": "hold",
        "BRAKE": "hold",
    },
    mode_flags={
        m: _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
        | _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        | (_F.MAV_MODE_FLAG_GUIDED_ENABLED if m in _AP_GUIDED_FLAG else 0)
        for m in _AP_MODES
    },
    arm_modes=frozenset({"STABILIZE", "ALT_HOLD", "GUIDED", "LOITER", "POSHOLD"}),
    takeoff_modes=frozenset({"GUIDED", "LOITER", "ALT_HOLD", "POSHOLD"}),
    takeoff_mode=None,
    takeoff_alt_amsl=False,
    takeoff_alt_param=None,
    mission_mode="AUTO",
    mission_home_item=True,
    mission_end_mode=None,
    mission_request_int=False,  # MissionItemProtocol::queued_request_send: MISSION_REQUEST
    mission_partial_upload=True,
    mission_rtl_hands_over=False,  # ModeAuto::do_RTL: AUTO's own RTL sub-mode, done on landing
    velocity_frames=frozenset(
        {
            M.MAV_FRAME_LOCAL_NED,
            M.MAV_FRAME_LOCAL_OFFSET_NED,
            M.MAV_FRAME_BODY_NED,
            M.MAV_FRAME_BODY_OFFSET_NED,
        }
    ),
    refuse=FAILED,
    bad_arm_param=UNSUPPORTED,
    set_mode_ack_command=M.MAVLINK_MSG_ID_SET_MODE,
    data_streams=True,
    land_mode="LAND",
    rtl_mode="RTL",
    hold_mode="LOITER",
    sysid_param="SYSID_THISMAV",
    setpoint_timeout_param="GUID_TIMEOUT",
    speed_params={
        "climb": ("WPNAV_SPEED_UP", 0.01),
        "descent": ("WPNAV_SPEED_DN", 0.01),
        "land": ("LAND_SPEED", 0.01),
        "cruise": ("WPNAV_SPEED", 0.01),
        "rtl": ("RTL_SPEED", 0.01),
        "yaw": ("ATC_SLEW_YAW", math.radians(0.01)),
        "accept_radius": ("WPNAV_RADIUS", 0.01),
    },
    fence=ARDUPILOT_FENCE,
    params={
        **load_table("arducopter"),  # ArduCopter 4.5's defaults; the entries below on top
        "SYSID_THISMAV": (1.0, INT16),
        "FENCE_ENABLE": (0.0, INT8),  # the geofence: sitl_sim.fence
        **ARDUPILOT_FENCE.params,
        "GUID_TIMEOUT": (3.0, REAL32),  # s
        "WPNAV_SPEED": (1000.0, REAL32),  # cm/s (guided goto, AUTO, RTL if RTL_SPEED = 0)
        "WPNAV_SPEED_UP": (250.0, REAL32),  # cm/s takeoff climb
        "WPNAV_SPEED_DN": (150.0, REAL32),  # cm/s
        "WPNAV_RADIUS": (200.0, REAL32),  # cm, waypoint reached
        "LAND_SPEED": (50.0, INT16),  # cm/s
        "RTL_SPEED": (0.0, INT16),  # cm/s, 0 = WPNAV_SPEED
        "ATC_SLEW_YAW": (6000.0, REAL32),  # cdeg/s, yaw-angle targets
        # carried (read and written as ArduCopter's, not simulated): the motors' defaults,
        # AP_MotorsMulticopter.h AP_MOTORS_SPIN_*_DEFAULT, AP_MOTORS_THST_*_DEFAULT
        "MOT_SPIN_ARM": (0.10, REAL32),
        "MOT_SPIN_MIN": (0.15, REAL32),
        "MOT_SPIN_MAX": (0.95, REAL32),
        "MOT_THST_HOVER": (0.35, REAL32),
        "MOT_THST_EXPO": (0.65, REAL32),
        **_plant_params("ardupilot"),  # the multicopter's limits (docs/sitl.md)
        **_SIM_PARAMS,
    },
    param_bytewise=False,
    mavftp=True,
    estimator_message="EKF_STATUS_REPORT",
    texts={
        "arm_mode": "Arm: {mode} mode not armable",  # AP_Arming_Copter
        "mode_failed": "Mode change to {mode} failed: {reason}",  # Copter::mode_change_failed
        "takeoff_failed": "Takeoff failed: {reason}",
        "disarm_in_air": "Disarm: vehicle is flying",
        "mission_done": "Mission: {seq} complete",
        "reached": "Reached command #{seq}",  # AP_Mission / mode_auto.cpp
        "guided_timeout": "",
    },
    # GCS_Common.cpp send_banner: AP_FWVersion's fw_string ("ArduCopter V4.5.0 (<git hash>)"),
    # then the frame (AP_MotorsMatrix's "Frame: QUAD/X" for the default X quad)
    banner=((_INFO, "ArduCopter V4.5.0 (00000000)"), (_INFO, "Frame: QUAD/X")),
    reboot_refuse=FAILED,  # GCS_Common.cpp handle_preflight_reboot: refused while armed
    calibration_refuse=FAILED,  # _handle_command_preflight_calibration: "preflight" only
    calibration_texts={
        "gyro": (),
        "baro": ((_INFO, "Updating barometer calibration"),),  # GCS_Common.cpp
        "accel": ((_INFO, "Place vehicle level and press any key."),),  # AP_AccelCal
        "level": (),
        "accel_simple": (),
        "mag_cal": (),  # DO_START_MAG_CAL; MAG_CAL_PROGRESS waits for a turning vehicle
    },
    flight_sw_version=(4 << 24) | (5 << 16) | (0 << 8) | 255,
    stream_hz_api=_AP_STREAMS,
    stream_hz_gcs=_AP_STREAMS,
)


def _px4_cal(kind: str, done: bool) -> tuple[tuple[int, str], ...]:
    """PX4's calibration texts for ``kind``: started, then done or the pending sides."""
    started = (_INFO, f"[cal] calibration started: 2 {kind}")
    if done:
        return started, (_INFO, f"[cal] calibration done: {kind}")
    return started, (_INFO, "[cal] pending: back front left right up down")


_PX4_MODES = {name: px4_custom_mode(*ms) for name, ms in PX4_MODES.items()}
_PX4_AUTO_FLAG = {
    "AUTO.TAKEOFF",
    "AUTO.LOITER",
    "AUTO.MISSION",
    "AUTO.RTL",
    "AUTO.LAND",
    "OFFBOARD",
}

PX4 = Personality(
    name="px4",
    autopilot=M.MAV_AUTOPILOT_PX4,
    boot_mode="AUTO.LOITER",
    modes=_PX4_MODES,
    px4_mode_scheme=True,
    behaviour={
        "ALTCTL": "hold",
        "POSCTL": "hold",
        "AUTO.TAKEOFF": "takeoff",
        "AUTO.LOITER": "hold",
        "AUTO.MISSION": "mission",
        "AUTO.RTL": "rtl",
        "AUTO.LAND": "land",
        "OFFBOARD": "offboard",
    },
    mode_flags={  # commander.cpp: AUTO modes set AUTO|GUIDED, the others MANUAL_INPUT
        m: _F.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        | _F.MAV_MODE_FLAG_STABILIZE_ENABLED
        | _F.MAV_MODE_FLAG_GUIDED_ENABLED
        | (
            _F.MAV_MODE_FLAG_AUTO_ENABLED
            if m in _PX4_AUTO_FLAG
            else _F.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
        )
        for m in _PX4_MODES
    },
    arm_modes=frozenset(
        {"ALTCTL", "POSCTL", "AUTO.TAKEOFF", "AUTO.LOITER", "AUTO.MISSION", "OFFBOARD"}
    ),
    takeoff_modes=frozenset(),
    takeoff_mode="AUTO.TAKEOFF",
    takeoff_alt_amsl=True,
    takeoff_alt_param="MIS_TAKEOFF_ALT",
    mission_mode="AUTO.MISSION",
    mission_home_item=False,
    mission_end_mode="AUTO.LOITER",
    mission_request_int=True,  # mavlink_mission.cpp with its int mode
    mission_partial_upload=False,  # no MISSION_WRITE_PARTIAL_LIST handler in mavlink_mission.cpp
    mission_rtl_hands_over=True,
    velocity_frames=frozenset({M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED}),
    refuse=TEMPORARILY_REJECTED,
    bad_arm_param=DENIED,
    set_mode_ack_command=M.MAV_CMD_DO_SET_MODE,
    data_streams=False,
    land_mode="AUTO.LAND",
    rtl_mode="AUTO.RTL",
    hold_mode="AUTO.LOITER",
    sysid_param="MAV_SYS_ID",
    setpoint_timeout_param="COM_OF_LOSS_T",
    speed_params={
        "climb": ("MPC_TKO_SPEED", 1.0),
        "descent": ("MPC_Z_VEL_MAX_DN", 1.0),
        "land": ("MPC_LAND_SPEED", 1.0),
        "cruise": ("MPC_XY_CRUISE", 1.0),
        "rtl": ("MPC_XY_CRUISE", 1.0),
        "yaw": ("MPC_YAWRAUTO_MAX", math.radians(1.0)),
        "accept_radius": ("NAV_ACC_RAD", 1.0),
    },
    fence=PX4_FENCE,
    params={
        **load_table("px4"),  # PX4's multicopter defaults; the entries below on top
        "MAV_SYS_ID": (1.0, INT32),
        "GF_ACTION": (2.0, INT32),  # Hold on a breach (the fence: sitl_sim.fence)
        **PX4_FENCE.params,
        "MIS_TAKEOFF_ALT": (2.5, REAL32),  # m
        "MPC_TKO_SPEED": (1.5, REAL32),  # m/s
        "MPC_LAND_SPEED": (0.7, REAL32),  # m/s
        "MPC_Z_VEL_MAX_DN": (1.5, REAL32),  # m/s
        "MPC_XY_CRUISE": (5.0, REAL32),  # m/s (missions, RTL, goto)
        "MPC_YAWRAUTO_MAX": (60.0, REAL32),  # deg/s, yaw-angle targets
        "NAV_ACC_RAD": (2.0, REAL32),  # m, waypoint reached
        "COM_OF_LOSS_T": (1.0, REAL32),  # s
        **_plant_params("px4"),  # the multicopter's limits (docs/sitl.md)
        **_SIM_PARAMS,
    },
    param_bytewise=True,
    mavftp=False,  # PX4 serves its file system, not modelled: NAKed (no FTP bit)
    estimator_message="ESTIMATOR_STATUS",
    texts={
        "arm_mode": "Arming denied: {mode} not allowed",  # approximated (commander)
        "mode_failed": "Switching to {mode} is currently not possible",  # approximated
        "takeoff_failed": "Takeoff denied: {reason}",  # approximated
        "disarm_in_air": "Disarming denied: not landed",  # approximated
        "takeoff_min_alt": "Using minimum takeoff altitude: {alt:.2f} m",  # navigator/takeoff.cpp
        "mission_done": "Mission finished",
        "reached": "",
        "offboard_loss": "Failsafe activated: no offboard signal",  # approximated
        "calibration_armed": "Calibration denied: system armed",  # approximated
    },
    banner=(),  # no MAV_CMD_DO_SEND_BANNER in PX4's commander
    reboot_refuse=DENIED,  # commander: reboot only while disarmed
    calibration_refuse=DENIED,
    # commander/calibration_messages.h: CAL_QGC_STARTED_MSG "[cal] calibration started: 2 %s",
    # CAL_QGC_DONE_MSG "[cal] calibration done: %s"; accel and mag wait for the six
    # orientations ("pending"), as PX4 SITL standing still does
    calibration_texts={
        "gyro": _px4_cal("gyro", done=True),
        "baro": _px4_cal("baro", done=True),
        "level": _px4_cal("level", done=True),
        "accel": _px4_cal("accel", done=False),
        "mag": _px4_cal("mag", done=False),
    },
    flight_sw_version=(1 << 24) | (14 << 16) | (0 << 8) | 255,
    stream_hz_api=_PX4_ONBOARD,
    stream_hz_gcs=_PX4_NORMAL,
)

PERSONALITY = {"ardupilot": ARDUPILOT, "px4": PX4}
