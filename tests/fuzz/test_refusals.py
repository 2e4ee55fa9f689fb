"""Commands a real autopilot refuses, and setpoints it refuses or saturates, for both
personalities: only what tests/sitl did not already cover (arming in BRAKE/RTL/LAND and in
AUTO.LAND, takeoff while disarmed on ArduPilot, NaN setpoints on ArduPilot, unknown commands
and SET_MODE acks are in tests/sitl/test_sitl_personalities.py and test_sitl_messages.py).

Sources checked (PX4-Autopilot src/modules/commander/Commander.cpp, handle_command):
ARM_DISARM rounds param1 and refuses values other than 0 / 1, force is
``lroundf(param2) == 21196``; NAV_TAKEOFF is a mode-intention change, accepted while disarmed
(arming is a separate command). ArduPilot GCS_MAVLink ``handle_command_component_arm_disarm``:
``is_equal(param1, 1)`` arms, ``is_zero(param1)`` disarms, anything else UNSUPPORTED, force is
``is_equal(param2, magic_force_arm_value)``: float comparisons, so NaN or ±inf simply match
nothing and the command is answered, never dropped.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, px4_offboard

from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from swarm_common.vehicle import VehicleLimits

pytestmark = pytest.mark.timeout(30)

ACC, FAILED, DENIED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED, M.MAV_RESULT_DENIED
TEMP, UNSUP = M.MAV_RESULT_TEMPORARILY_REJECTED, M.MAV_RESULT_UNSUPPORTED
ARM, SET_MODE, TAKEOFF = 400, 176, 22
INF = math.inf
AIRBORNE = {"ardupilot": ardupilot_airborne, "px4": px4_offboard}


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.parametrize("bad", [math.nan, INF, -INF])
def test_nonfinite_command_params_are_answered(personality, bad):
    """Regression: int(±inf) raised inside the handler: no COMMAND_ACK at all, the client
    retried and then reported a silent vehicle."""
    core = SitlCore(lockstep_config(1, personality))
    c = AIRBORNE[personality](core)
    mode = core.vehicles[0].mode
    refuse = TEMP if personality == "px4" else FAILED
    assert c.command(ARM, bad)[0] == (DENIED if personality == "px4" else UNSUP)
    assert c.command(ARM, 0, bad)[0] == refuse  # disarm in the air, not forced
    assert c.command(SET_MODE, bad, 4)[0] == DENIED
    assert c.command(SET_MODE, 129, bad, bad)[0] == refuse
    for cmd in (511, 510, 512):  # SET / GET_MESSAGE_INTERVAL, REQUEST_MESSAGE
        assert c.command(cmd, bad, 1000)[0] == FAILED
    assert c.command(511, 32, bad)[0] == FAILED
    v = core.vehicles[0]
    assert v.counters["rx_handler_error"] == 0 and v.armed and v.in_air and v.mode == mode


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.parametrize("field", ["vx", "vy", "vz", "yaw_rate"])
def test_nonfinite_setpoint_refused_and_counted(personality, field):
    core = SitlCore(lockstep_config(1, personality))
    c = AIRBORNE[personality](core)
    c.setpoint(0.5)
    v = core.vehicles[0]
    before = v.cmd, v.cmd_climb
    for bad in (math.nan, INF, -INF):
        c.setpoint(**{"vx": 0.5, field: bad})
    assert v.counters["sp_nonfinite"] == 3 and (v.cmd, v.cmd_climb) == before


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_velocity_beyond_limits_is_saturated_in_the_plant(personality):
    lim = VehicleLimits(max_speed_m_s=2.0, max_yaw_rate_rad_s=0.5)
    core = SitlCore(lockstep_config(1, personality, limits=lim))
    c = AIRBORNE[personality](core)
    dt = core.dt_s
    for v_cmd, yaw_rate, v_exp, w_exp in ((50.0, 3.0, 2.0, -0.5), (-1e30, -1e30, -2.0, 0.5)):
        c.setpoint(v_cmd, yaw_rate=yaw_rate)
        theta = core.state.pose[0, 2]
        core.advance()
        f32 = np.float32  # the wire carries float32
        assert core.vehicles[0].cmd == (float(f32(v_cmd)), -float(f32(yaw_rate)))  # as sent ...
        assert tuple(core.state.vel[0]) == (v_exp, w_exp)  # ... and flown saturated
        inc = core.last_increment[0]
        assert np.allclose(
            inc,
            [v_exp * dt * math.cos(theta), v_exp * dt * math.sin(theta), w_exp * dt],
            rtol=0,
            atol=1e-15,
        )


def test_px4_takeoff_while_disarmed_is_accepted_but_does_not_climb():
    core = SitlCore(lockstep_config(1, "px4"))
    c = Client(core)
    nan = math.nan
    assert c.command(TAKEOFF, nan, nan, nan, nan, nan, nan, nan)[0] == ACC
    for _ in range(200):
        core.advance()
    v = core.vehicles[0]
    assert v.mode == "AUTO.TAKEOFF" and not v.armed and v.alt_m == 0.0


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_late_stale_setpoint_cannot_override_the_ticks_answer(personality):
    """Regression: a setpoint of an earlier tick (a replayed or delayed frame) arriving after
    the tick's answer replaced the command the plant integrated."""
    core = SitlCore(lockstep_config(1, personality))
    c = AIRBORNE[personality](core)
    c.setpoint(1.0)
    core.advance()
    c.setpoint(1.5)  # the answer of this tick
    assert core.released()
    c.setpoint(-3.0, stamp=core.stamp_ms - 5)  # late, from the previous tick
    c.setpoint(-3.0, stamp=core.stamp_ms + 5)  # from a tick that has not come
    v = core.vehicles[0]
    assert v.cmd == (1.5, 0.0) and v.counters["sp_late_stale"] == 2
    core.advance()
    assert core.state.vel[0, 0] == 1.5
    c.setpoint(-0.5, stamp=core.stamp_ms - 5)  # before this tick's answer: as before, applied
    assert v.cmd == (-0.5, 0.0) and v.counters["sp_stale_stamp"] >= 1
