"""Mode / arm / takeoff / land flows and COMMAND_ACK results of both personalities."""

from __future__ import annotations

import math

import pytest
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, px4_airborne, run_until

from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from sitl_sim.personality import px4_custom_mode

ACC = M.MAV_RESULT_ACCEPTED
FAILED = M.MAV_RESULT_FAILED
DENIED = M.MAV_RESULT_DENIED
TEMP = M.MAV_RESULT_TEMPORARILY_REJECTED
UNSUP = M.MAV_RESULT_UNSUPPORTED
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
SET_MODE = M.MAV_CMD_DO_SET_MODE
TAKEOFF = M.MAV_CMD_NAV_TAKEOFF
NAN = math.nan


def heartbeat(c: Client):
    c.core.vehicles[c.index].streams["api"].next_due["HEARTBEAT"] = 0
    return next(m for m in c.telemetry() if m.get_type() == "HEARTBEAT")


# ----------------------------------------------------------------------------- ArduPilot
def test_ardupilot_heartbeat_and_boot_mode():
    c = Client(SitlCore(lockstep_config(1)))
    hb = heartbeat(c)
    assert hb.autopilot == M.MAV_AUTOPILOT_ARDUPILOTMEGA and hb.type == M.MAV_TYPE_QUADROTOR
    assert hb.custom_mode == 0 and not hb.base_mode & M.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.base_mode & M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1


@pytest.mark.parametrize(
    ("mode", "number"),
    [
        ("STABILIZE", 0),
        ("ALT_HOLD", 2),
        ("GUIDED", 4),
        ("LOITER", 5),
        ("RTL", 6),
        ("LAND", 9),
        ("POSHOLD", 16),
        ("BRAKE", 17),
    ],
)
def test_ardupilot_mode_numbers(mode, number):
    c = Client(SitlCore(lockstep_config(1)))
    assert c.command(SET_MODE, 1, number)[0] == ACC
    assert c.core.vehicles[0].mode == mode and heartbeat(c).custom_mode == number


def test_ardupilot_arm_refused_in_brake_rtl_land_and_unknown_mode():
    c = Client(SitlCore(lockstep_config(1)))
    for number in (17, 6, 9):
        assert c.command(SET_MODE, 1, number)[0] == ACC
        assert c.command(ARM, 1)[0] == FAILED
    assert c.command(SET_MODE, 1, 99)[0] == FAILED  # no such mode
    assert c.command(SET_MODE, 0, 4)[0] == DENIED  # custom-mode flag not set
    assert c.command(SET_MODE, 129, 0)[0] == ACC  # 129 = custom | armed flag: bit test
    assert c.command(ARM, 1)[0] == ACC and heartbeat(c).base_mode & 128
    assert c.command(ARM, 0.5)[0] == UNSUP


def test_ardupilot_takeoff_requires_guided_armed_landed():
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == FAILED  # disarmed
    assert c.command(SET_MODE, 1, 4)[0] == ACC
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == FAILED  # still disarmed
    assert c.command(ARM, 1)[0] == ACC
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0)[0] == ACC
    v = core.vehicles[0]
    ticks = run_until(core, lambda: not v.takeoff_active)
    assert v.alt_m == 2.0 and v.mode == "GUIDED" and v.in_air
    assert ticks == pytest.approx(2.0 / 2.5 / 0.005, abs=1)  # WPNAV_SPEED_UP 250 cm/s
    assert c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 5.0)[0] == FAILED  # already flying


def test_ardupilot_velocity_setpoint_during_climb_ends_takeoff():
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    c.command(SET_MODE, 1, 4)
    c.command(ARM, 1)
    c.command(TAKEOFF, 0, 0, 0, 0, 0, 0, 10.0)
    for _ in range(20):
        core.advance()
    v = core.vehicles[0]
    c.setpoint(1.0)
    assert not v.takeoff_active and v.vel_ctrl
    alt = v.alt_m
    core.advance()
    assert v.alt_m == alt and v.velocity_controlled


def test_ardupilot_guided_timeout_stops_vehicle():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(1.0)
    v = core.vehicles[0]
    n = round(3.0 / 0.005)
    for _ in range(n):
        core.advance()
    assert v.vel_ctrl  # exactly 3 s: not yet
    core.advance()
    core.advance()
    assert not v.vel_ctrl and v.cmd == (0.0, 0.0) and v.counters["guided_timeout"] == 1
    x = core.state.pose[0, 0]
    core.advance()
    assert core.state.pose[0, 0] == x and v.mode == "GUIDED"


def test_ardupilot_disarm_in_air_refused_unless_forced_and_land_disarms():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    assert c.command(ARM, 0)[0] == FAILED
    assert c.command(M.MAV_CMD_NAV_LAND)[0] == ACC
    v = core.vehicles[0]
    run_until(core, lambda: not v.armed)
    assert v.alt_m == 0.0 and v.mode == "LAND"
    c = ardupilot_airborne(SitlCore(lockstep_config(1)))
    assert c.command(ARM, 0, 21196)[0] == ACC and not c.core.vehicles[0].armed


def test_ardupilot_set_mode_message_acks_with_id_11():
    c = Client(SitlCore(lockstep_config(1)))
    replies = c.send(M.MAVLink_set_mode_message(1, 1, 4))
    ack = replies[0]
    assert ack.get_type() == "COMMAND_ACK" and ack.command == 11 and ack.result == ACC
    assert ack.target_system == 255 and ack.target_component == 190
    assert c.core.vehicles[0].mode == "GUIDED"


def test_ardupilot_rtl_returns_home_and_lands():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    for _ in range(200):
        c.setpoint(2.0)
        core.advance()
    assert core.state.pose[0, 0] == pytest.approx(2.0)
    assert c.command(M.MAV_CMD_NAV_RETURN_TO_LAUNCH)[0] == ACC
    v = core.vehicles[0]
    run_until(core, lambda: not v.armed)
    assert core.state.pose[0, 0] == 0.0 and core.state.pose[0, 1] == 0.0


def test_unknown_command_unsupported_and_ack_targets_requester():
    c = Client(SitlCore(lockstep_config(1)), sysid=42)
    res, replies = c.command(31337)
    assert res == UNSUP and replies[0].target_system == 42


# ----------------------------------------------------------------------------- PX4
def test_px4_heartbeat_boots_in_hold():
    c = Client(SitlCore(lockstep_config(1, "px4")))
    hb = heartbeat(c)
    assert hb.autopilot == M.MAV_AUTOPILOT_PX4
    assert hb.custom_mode == (4 << 16) | (3 << 24) == px4_custom_mode(4, 3)


@pytest.mark.parametrize(
    ("main", "sub", "mode"),
    [
        (3, 0, "POSCTL"),
        (2, 0, "ALTCTL"),
        (4, 3, "AUTO.LOITER"),
        (4, 6, "AUTO.LAND"),
        (4, 5, "AUTO.RTL"),
        (4, 2, "AUTO.TAKEOFF"),
    ],
)
def test_px4_do_set_mode_main_sub(main, sub, mode):
    c = Client(SitlCore(lockstep_config(1, "px4")))
    assert c.command(SET_MODE, 129, main, sub)[0] == ACC
    assert c.core.vehicles[0].mode == mode
    assert heartbeat(c).custom_mode == (main << 16) | (sub << 24)


def test_px4_refusals_are_temporarily_rejected():
    c = Client(SitlCore(lockstep_config(1, "px4")))
    assert c.command(SET_MODE, 129, 6, 0)[0] == TEMP  # OFFBOARD without a setpoint stream
    assert c.command(SET_MODE, 129, 1, 0)[0] == TEMP  # MANUAL: no RC in SITL
    assert c.command(SET_MODE, 129, 4, 6)[0] == ACC
    assert c.command(ARM, 1)[0] == TEMP  # arming in AUTO.LAND
    assert c.command(ARM, 3)[0] == DENIED  # invalid param1


def test_px4_takeoff_nan_params_uses_mis_takeoff_alt_set_by_param_set():
    core = SitlCore(lockstep_config(1, "px4"))
    c = Client(core)
    value = 1.7  # not representable: the echo must be the exact REAL32
    r = c.send(M.MAVLink_param_set_message(1, 1, b"MIS_TAKEOFF_ALT", value, 9))
    pv = r[0]
    assert pv.get_type() == "PARAM_VALUE" and pv.param_id == "MIS_TAKEOFF_ALT"
    assert pv.param_value == float(__import__("numpy").float32(value)) and pv.param_type == 9
    assert c.command(ARM, 1)[0] == ACC
    assert c.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, NAN)[0] == ACC
    v = core.vehicles[0]
    assert v.mode == "AUTO.TAKEOFF"
    run_until(core, lambda: v.mode == "AUTO.LOITER")
    assert v.alt_m == pytest.approx(1.7, abs=1e-6) and v.in_air


def test_px4_takeoff_param7_is_amsl():
    core = SitlCore(lockstep_config(1, "px4"))
    c = Client(core)
    c.command(ARM, 1)
    assert c.command(TAKEOFF, NAN, NAN, NAN, NAN, NAN, NAN, 488.0 + 3.0)[0] == ACC
    v = core.vehicles[0]
    run_until(core, lambda: v.mode == "AUTO.LOITER")
    assert v.alt_m == pytest.approx(3.0)


def test_px4_offboard_needs_a_fresh_setpoint_and_loss_goes_to_hold():
    """PX4's offboard check: the newest setpoint younger than COM_OF_LOSS_T (1 s)."""
    core = SitlCore(lockstep_config(1, "px4"))
    c = px4_airborne(core)
    assert c.command(SET_MODE, 129, 6)[0] == TEMP  # no setpoint yet
    c.setpoint(1.0)
    for _ in range(201):  # 1.005 s: older than COM_OF_LOSS_T
        core.advance()
    assert c.command(SET_MODE, 129, 6)[0] == TEMP
    for _ in range(40):  # 5 Hz for 1 s: 40 ticks apart at 5 ms
        for _ in range(40):
            core.advance()
        c.setpoint(1.0)
    assert c.command(SET_MODE, 129, 6)[0] == ACC
    v = core.vehicles[0]
    assert v.velocity_controlled and v.cmd == (1.0, 0.0)
    n = round(1.0 / 0.005)
    for _ in range(n):
        core.advance()
    assert v.mode == "OFFBOARD"
    core.advance()
    core.advance()
    assert v.mode == "AUTO.LOITER" and v.counters["offboard_loss"] == 1


def test_px4_stop_offboard_like_mavsdk_and_land():
    core = SitlCore(lockstep_config(1, "px4"))
    c = px4_airborne(core)
    assert c.command(SET_MODE, 129, 4, 3)[0] == ACC
    assert c.command(ARM, 0)[0] == TEMP  # disarm in air refused
    assert c.command(M.MAV_CMD_NAV_LAND, NAN, NAN, NAN, NAN, NAN, NAN, NAN)[0] == ACC
    v = core.vehicles[0]
    run_until(core, lambda: not v.armed)
    assert v.alt_m == 0.0


def test_px4_set_mode_message_acks_as_do_set_mode():
    c = Client(SitlCore(lockstep_config(1, "px4")))
    replies = c.send(M.MAVLink_set_mode_message(1, 1, px4_custom_mode(3)))
    assert replies[0].command == M.MAV_CMD_DO_SET_MODE and replies[0].result == ACC
    assert c.core.vehicles[0].mode == "POSCTL"
