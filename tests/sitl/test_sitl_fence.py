"""The geofence below the socket (sitl_sim.fence): each personality's parameters and defaults,
a breach of the circle, altitude and uploaded fences, the configured action (mode in the
HEARTBEAT), the autopilot's STATUSTEXT and the SYS_STATUS geofence bit; negative controls
(fence off: the same flight, no action), and a fence that never triggers changes nothing."""

from __future__ import annotations

import math
import struct

import pytest
from sitl_testlib import Client, ardupilot_airborne, px4_offboard, run_until
from test_sitl_gcs import HOME, PINNED, upload

from sitl_sim.config import ConfigError, SitlConfig, VehicleConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from swarm_common.modes import ARDUCOPTER_MODES, PX4_MODES, px4_custom_mode

GEOFENCE = M.MAV_SYS_STATUS_GEOFENCE


def core_of(personality: str, params=(), **kw) -> SitlCore:
    vehicle = VehicleConfig(personality=personality, params=tuple(params))
    return SitlCore(SitlConfig(vehicles=(vehicle,), start_unix_s=1.7e9, **{**PINNED, **kw}))


def set_param(c: Client, name: str, value: float) -> None:
    v = c.core.vehicles[c.index]
    ptype = v.param_types[name]
    if v.p.param_bytewise and ptype != M.MAV_PARAM_TYPE_REAL32:
        value = struct.unpack("<f", struct.pack("<i", int(value)))[0]
    (echo,) = [m for m in c.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
               if m.get_type() == "PARAM_VALUE"]  # fmt: skip
    assert echo.param_id == name


def airborne(core: SitlCore, personality: str) -> Client:
    if personality == "ardupilot":
        return ardupilot_airborne(core, alt=5.0)
    return px4_offboard(core, alt=5.0)


def fly(c: Client, seconds: float, vx: float = 5.0, vz: float = 0.0) -> list:
    """Velocity setpoints (body frame, m/s forward, NED down) every tick for ``seconds``; every
    message the vehicle sent meanwhile."""
    core, got = c.core, []
    for _ in range(round(seconds / core.dt_s)):
        got += c.setpoint(vx, 0.0, vz)
        got += c.telemetry()
        core.advance()
    return got


def fly_until(c: Client, cond, max_s: float = 30.0, vx: float = 5.0, then_s: float = 1.2) -> list:
    """``fly`` until ``cond()``, then ``then_s`` hovering (a HEARTBEAT at 1 Hz shows the mode)."""
    core, got = c.core, []
    for _ in range(round(max_s / core.dt_s)):
        if cond():
            return got + fly(c, then_s, vx=0.0)
        got += c.setpoint(vx)
        got += c.telemetry()
        core.advance()
    raise AssertionError("condition not reached")


def texts(msgs: list) -> list[tuple[int, str]]:
    return [(m.severity, m.text) for m in msgs if m.get_type() == "STATUSTEXT"]


def modes(msgs: list) -> list[int]:
    out: list[int] = []
    for m in msgs:
        if m.get_type() == "HEARTBEAT" and (not out or out[-1] != m.custom_mode):
            out.append(m.custom_mode)
    return out


def sys_status(c: Client, into: list | None = None) -> tuple[bool, bool, bool]:
    """SYS_STATUS's geofence bits (present, enabled, healthy); the reply's other messages (a
    queued STATUSTEXT goes out before it) into ``into``."""
    replies = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYS_STATUS)[1]
    if into is not None:
        into.extend(replies)
    (m,) = [m for m in replies if m.get_type() == "SYS_STATUS"]
    return (bool(m.onboard_control_sensors_present & GEOFENCE),
            bool(m.onboard_control_sensors_enabled & GEOFENCE),
            bool(m.onboard_control_sensors_health & GEOFENCE))  # fmt: skip


def px4(name: str) -> int:
    return px4_custom_mode(*PX4_MODES[name])


def test_the_autopilots_own_defaults_are_the_parameters_defaults():
    ap = core_of("ardupilot").vehicles[0].params
    assert (ap["FENCE_ENABLE"], ap["FENCE_TYPE"], ap["FENCE_ACTION"]) == (0, 7, 1)
    assert (ap["FENCE_ALT_MAX"], ap["FENCE_RADIUS"], ap["FENCE_MARGIN"]) == (100, 300, 2)
    p = core_of("px4").vehicles[0].params
    assert (p["GF_ACTION"], p["GF_MAX_HOR_DIST"], p["GF_MAX_VER_DIST"]) == (2, 0, 0)
    assert p["COM_FAIL_ACT_T"] == 5


def test_ardupilot_circle_breach_rtl_statustext_health_and_cleared():
    core = core_of("ardupilot", [("FENCE_ENABLE", 1), ("FENCE_RADIUS", 30)])
    c = airborne(core, "ardupilot")
    v = core.vehicles[0]
    assert sys_status(c) == (True, True, True)
    got = fly_until(c, lambda: v.fence_breach_count, then_s=0.0)  # 5 m/s east
    assert sys_status(c, got) == (True, True, False)  # breached: unhealthy (MAVProxy says so)
    got += fly(c, 1.2, vx=0.0)
    assert (M.MAV_SEVERITY_NOTICE, "Circle fence breached") in texts(got)
    assert modes(got)[-1] == ARDUCOPTER_MODES["RTL"] and v.mode == "RTL"
    assert v.fence_breach_count == 1
    _t, x, y, alt, kinds = v.fence_last_breach
    assert 30.0 <= math.hypot(x, y) < 30.5 and alt == pytest.approx(5.0) and kinds == 2
    run_until(core, lambda: got.extend(c.telemetry()) or v.fence_breached == 0)
    assert (M.MAV_SEVERITY_NOTICE, "Fence breach cleared") in texts(got)
    assert sys_status(c) == (True, True, True)
    run_until(core, lambda: not v.armed)  # RTL lands at home and disarms
    assert math.hypot(*v.pose()[:2]) < 1.0


@pytest.mark.parametrize(
    ("action", "mode"),
    [(0, "GUIDED"), (1, "RTL"), (2, "LAND"), (3, "RTL"), (4, "BRAKE"), (5, "LAND"), (9, "RTL")],
)
def test_ardupilot_fence_action_values(action, mode):
    """Copter::fence_check: 0 report only, 1 RTL, 2 LAND, 3 SmartRTL -> RTL (no SmartRTL here),
    4 BRAKE, 5 SmartRTL -> LAND; any other value RTL (the switch's default)."""
    core = core_of("ardupilot", [("FENCE_ENABLE", 1), ("FENCE_RADIUS", 20),
                                 ("FENCE_ACTION", action)])  # fmt: skip
    c = airborne(core, "ardupilot")
    got = fly_until(c, lambda: core.vehicles[0].fence_breach_count)
    assert (M.MAV_SEVERITY_NOTICE, "Circle fence breached") in texts(got)
    assert core.vehicles[0].mode == mode
    assert modes(got)[-1] == ARDUCOPTER_MODES[mode]
    assert sys_status(c)[1] == (action != 0)  # report only: the fence is not "enabled"


@pytest.mark.parametrize("enable", [0, 1])
def test_ardupilot_fence_off_is_the_same_flight_negative_control(enable):
    """FENCE_ENABLE = 0: the vehicle flies through the radius, no text, GUIDED kept."""
    core = core_of("ardupilot", [("FENCE_ENABLE", enable), ("FENCE_RADIUS", 20)])
    c = airborne(core, "ardupilot")
    v = core.vehicles[0]
    got = fly_until(c, lambda: v.fence_breach_count or math.hypot(*v.pose()[:2]) > 25.0)
    if enable:
        assert v.mode == "RTL"
        return
    assert v.mode == "GUIDED" and not texts(got) and v.fence_breach_count == 0
    assert math.hypot(*v.pose()[:2]) > 25.0
    assert sys_status(c) == (True, False, True)  # FENCE_TYPE's fences present, not enabled


def test_ardupilot_max_altitude_and_give_up_land():
    core = core_of("ardupilot", [("FENCE_ENABLE", 1), ("FENCE_ALT_MAX", 8)])
    c = airborne(core, "ardupilot")
    got = fly(c, 3.0, vx=0.0, vz=-2.0)  # climb 2 m/s from 5 m
    assert (M.MAV_SEVERITY_NOTICE, "Max Alt fence breached") in texts(got)
    assert core.vehicles[0].mode == "RTL"
    # more than 100 m outside the fence (enabled out there): LAND instead of RTL
    core = core_of("ardupilot", [("FENCE_RADIUS", 30)])
    c = airborne(core, "ardupilot")
    v = core.vehicles[0]
    fly_until(c, lambda: v.pose()[0] > 135.0, max_s=60.0, vx=20.0, then_s=0.0)
    set_param(c, "FENCE_ENABLE", 1)
    fly(c, 0.1, vx=0.0)
    assert core.vehicles[0].mode == "LAND"


def square(half_m: float, cmd: int) -> list:
    """A square polygon of fence items around home, side 2 · half_m."""
    dlat = half_m / 111_320.0
    dlon = half_m / (111_320.0 * math.cos(math.radians(HOME[0])))
    corners = [(-1, -1), (-1, 1), (1, 1), (1, -1)]
    return [(M.MAV_FRAME_GLOBAL_INT, cmd, (4, 0, 0, 0), HOME[0] + a * dlat, HOME[1] + b * dlon, 0)
            for a, b in corners]  # fmt: skip


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_uploaded_polygon_fence_is_enforced(personality):
    params = [("FENCE_ENABLE", 1)] if personality == "ardupilot" else []
    core = core_of(personality, params)
    c = Client(core)
    assert sys_status(c)[0] == (personality == "ardupilot")  # PX4: no fence configured yet
    assert upload(c, square(15.0, 5001), 1) == M.MAV_MISSION_ACCEPTED
    assert sys_status(c) == (True, True, True)
    c = airborne(core, personality)
    got = fly(c, 5.0)
    v = core.vehicles[0]
    if personality == "ardupilot":
        assert (M.MAV_SEVERITY_NOTICE, "Polygon fence breached") in texts(got)
        assert v.mode == "RTL"
    else:  # GF_ACTION default 2: Hold
        said = texts(got)
        assert (M.MAV_SEVERITY_CRITICAL, "Geofence: approaching or outside geofence") in said
        assert (M.MAV_SEVERITY_CRITICAL, "Failsafe activated") in said
        assert v.mode == "AUTO.LOITER" and modes(got)[-1] == px4("AUTO.LOITER")
    assert 15.0 <= v.fence_last_breach[1] < 15.5


def test_exclusion_circle_and_px4_union_of_inclusions():
    core = core_of("px4")
    c = Client(core)
    # two overlapping inclusion squares (PX4: inside any one is inside; x -15 .. 15 and
    # 13 .. 43 m) and an exclusion circle 25 m east
    east = [(f, cmd, p, lat, lon + 28.0 / (111_320.0 * math.cos(math.radians(HOME[0]))), z)
            for f, cmd, p, lat, lon, z in square(15.0, 5001)]  # fmt: skip
    dlon = 25.0 / (111_320.0 * math.cos(math.radians(HOME[0])))
    circle = [(M.MAV_FRAME_GLOBAL_INT, 5004, (3, 0, 0, 0), HOME[0], HOME[1] + dlon, 0)]
    assert upload(c, square(15.0, 5001) + east + circle, 1) == M.MAV_MISSION_ACCEPTED
    assert len(core.vehicles[0].fence_zones()) == 3
    c = airborne(core, "px4")
    v = core.vehicles[0]
    fly_until(c, lambda: v.pose()[0] > 20.0, then_s=0.0)  # out of the first square, into the second
    assert v.mode == "OFFBOARD" and v.fence_breach_count == 0
    fly_until(c, lambda: v.fence_breach_count)  # into the exclusion circle (22 .. 28 m)
    assert v.mode == "AUTO.LOITER" and 22.0 <= v.fence_last_breach[1] < 22.2


@pytest.mark.parametrize(
    ("action", "first", "then"),
    [(1, "OFFBOARD", "OFFBOARD"), (2, "AUTO.LOITER", "AUTO.LOITER"),
     (3, "AUTO.LOITER", "AUTO.RTL"), (5, "AUTO.LOITER", "AUTO.LAND")],
)  # fmt: skip
def test_px4_gf_action_values_and_the_failsafe_delay(action, first, then):
    """Failsafe::fromGfActParam: 1 warning, 2 Hold, 3 Return, 5 Land; Return and Land wait
    COM_FAIL_ACT_T (5 s) in Hold first (FailsafeBase: the delayed Hold)."""
    core = core_of("px4", [("GF_MAX_HOR_DIST", 20), ("GF_ACTION", action)])
    c = airborne(core, "px4")
    v = core.vehicles[0]
    got = fly_until(c, lambda: v.fence_breach_count)
    said = texts(got)
    assert (M.MAV_SEVERITY_CRITICAL, "Geofence: exceeding maximum distance to Home") in said
    assert v.mode == first
    if action in (3, 5):
        assert (M.MAV_SEVERITY_CRITICAL, "Failsafe activated: entering Hold for 5 seconds") in said
    got = fly(c, 5.5, vx=0.0)
    assert v.mode == then and modes(got)[-1] == px4(then)


def test_px4_terminate_and_no_delay_and_none():
    core = core_of("px4", [("GF_MAX_HOR_DIST", 20), ("GF_ACTION", 4)])
    c = airborne(core, "px4")
    v = core.vehicles[0]
    fly_until(c, lambda: v.fence_breach_count, then_s=0.1)
    assert not v.armed and v.alt_m == 0.0  # motors off
    core = core_of("px4", [("GF_MAX_HOR_DIST", 20), ("GF_ACTION", 3), ("COM_FAIL_ACT_T", 0)])
    c = airborne(core, "px4")
    v = core.vehicles[0]
    fly_until(c, lambda: v.fence_breach_count, then_s=0.1)
    assert v.mode == "AUTO.RTL"  # no delay: straight to Return
    core = core_of("px4", [("GF_MAX_HOR_DIST", 20), ("GF_ACTION", 0)])  # negative control
    c = airborne(core, "px4")
    v = core.vehicles[0]
    got = fly_until(c, lambda: math.hypot(*v.pose()[:2]) > 25.0)
    assert v.mode == "OFFBOARD" and not texts(got) and v.fence_breach_count == 0
    assert sys_status(c) == (True, False, True)


def test_px4_max_vertical_distance_by_parameter_at_run_time():
    core = core_of("px4")
    c = airborne(core, "px4")
    set_param(c, "GF_MAX_VER_DIST", 7.0)
    got = fly(c, 2.0, vx=0.0, vz=-2.0)
    assert (M.MAV_SEVERITY_CRITICAL, "Geofence: exceeding maximum altitude above Home") in texts(
        got
    )
    assert core.vehicles[0].mode == "AUTO.LOITER"


def test_a_fence_that_never_triggers_changes_nothing():
    """The same flight with the fence off and with a fence never reached: identical poses."""
    poses = []
    for params in ([], [("FENCE_ENABLE", 1), ("FENCE_RADIUS", 1000)]):
        core = core_of("ardupilot", params)
        c = airborne(core, "ardupilot")
        trace = []
        for _ in range(400):
            c.setpoint(3.0, 0.0, 0.0, 0.2)
            core.advance()
            trace.append(core.vehicles[0].pose())
        poses.append(trace)
    assert poses[0] == poses[1]


def test_boot_parameters_from_the_configuration():
    core = core_of("ardupilot", [("FENCE_ENABLE", 1), ("FENCE_RADIUS", 42.5)])
    c = Client(core)
    (pv,) = [m for m in c.send(M.MAVLink_param_request_read_message(1, 1, b"FENCE_RADIUS", -1))
             if m.get_type() == "PARAM_VALUE"]  # fmt: skip
    assert pv.param_value == 42.5
    with pytest.raises(ConfigError, match=r"params\.GF_ACTION: not a ardupilot autopilot"):
        core_of("ardupilot", [("GF_ACTION", 1)])
    with pytest.raises(ConfigError, match=r"params\.FENCE_RADIUS"):
        core_of("ardupilot", [("FENCE_RADIUS", math.nan)])
