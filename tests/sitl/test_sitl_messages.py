"""Setpoint masks and frames, streams and rates, requests, and malformed input."""

from __future__ import annotations

import math
from collections import Counter

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, px4_offboard

from sitl_sim.core import SitlCore
from sitl_sim.mav import M

ACC = M.MAV_RESULT_ACCEPTED
F_LOCAL, F_BODY, F_BODY_OFF = M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_NED, 9


# ----------------------------------------------------------------------------- setpoints
def test_local_ned_velocity_projected_on_heading():
    core = SitlCore(lockstep_config(1))  # heading east: theta = 0, yaw = pi/2
    c = ardupilot_airborne(core)
    c.setpoint(vx=1.0, vy=2.0, frame=F_LOCAL)  # 1 north, 2 east -> forward 2, lateral dropped
    v = core.vehicles[0]
    assert v.cmd[0] == pytest.approx(2.0, abs=1e-12)


def test_velocity_only_mask_means_zero_yaw_rate():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(1.0, yaw_rate=0.7, mask=1479 | 2048)
    assert core.vehicles[0].cmd == (1.0, 0.0)
    c.setpoint(1.0, yaw_rate=0.5)
    assert core.vehicles[0].cmd == (1.0, -0.5)  # w = -yaw_rate


@pytest.mark.parametrize("mask", [0b110111111000, 0b0000_1100_0000_0111, 1479 & ~1024, 1479 & ~64])
def test_position_accel_and_yaw_masks_dropped(mask):
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(1.0, mask=mask)
    v = core.vehicles[0]
    assert v.counters["sp_unsupported_mask"] == 1 and v.cmd == (0.0, 0.0)


def test_frames_per_personality():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(1.5, frame=F_BODY_OFF)
    assert core.vehicles[0].cmd[0] == 1.5  # ArduPilot accepts BODY_OFFSET_NED
    c.setpoint(1.0, frame=M.MAV_FRAME_GLOBAL_RELATIVE_ALT)
    assert core.vehicles[0].counters["sp_bad_frame"] == 1
    core = SitlCore(lockstep_config(1, "px4"))
    c = px4_offboard(core)
    c.setpoint(1.5, frame=F_BODY_OFF)  # PX4: not a supported frame
    assert core.vehicles[0].counters["sp_bad_frame"] == 1 and core.vehicles[0].cmd[0] == 0.0
    c.setpoint(1.5, frame=F_LOCAL)
    assert core.vehicles[0].cmd[0] == pytest.approx(0.0, abs=1e-12)  # north while facing east


def test_nonfinite_setpoint_dropped():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(math.nan)
    assert core.vehicles[0].counters["sp_nonfinite"] == 1


def test_setpoint_for_another_system_dropped():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    c.setpoint(1.0, target=7)
    assert core.vehicles[0].counters["rx_wrong_target"] == 1 and core.vehicles[0].cmd[0] == 0.0


# ----------------------------------------------------------------------------- streams
def _count_over(core, c, seconds):
    counts: Counter = Counter()
    for _ in range(round(seconds / core.dt_s)):
        counts.update(m.get_type() for m in c.telemetry())
        core.advance()
    return counts


@pytest.mark.parametrize(
    ("personality", "expected"),
    [
        ("ardupilot", {"HEARTBEAT": 2, "ATTITUDE": 8, "LOCAL_POSITION_NED": 8}),
        (
            "px4",
            {
                "HEARTBEAT": 2,
                "ATTITUDE": 200,
                "LOCAL_POSITION_NED": 60,
                "GLOBAL_POSITION_INT": 100,
                "SYSTEM_TIME": 2,
            },
        ),
    ],
)
def test_default_rates_on_simulated_time(personality, expected):
    core = SitlCore(lockstep_config(1, personality))
    counts = _count_over(core, Client(core), 2.0)
    for name, n in expected.items():
        assert abs(counts[name] - n) <= 1, (name, counts)


def test_set_message_interval_disable_and_default():
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    lpn = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 5000)[0] == ACC
    assert _count_over(core, c, 1.0)["LOCAL_POSITION_NED"] == 200
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, -1)[0] == ACC
    assert _count_over(core, c, 1.0)["LOCAL_POSITION_NED"] == 0
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 0)[0] == ACC
    assert _count_over(core, c, 1.0)["LOCAL_POSITION_NED"] == 4
    assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 9999, 1000)[0] == M.MAV_RESULT_FAILED
    _, replies = c.command(M.MAV_CMD_GET_MESSAGE_INTERVAL, lpn)
    assert replies[1].get_type() == "MESSAGE_INTERVAL" and replies[1].interval_us == 250000


def test_gcs_link_has_its_own_rates_and_routes_by_sysid():
    core = SitlCore(lockstep_config(2, "px4"))
    g = Client(core, link="gcs")
    counts = _count_over(core, g, 1.0)
    assert counts["ATTITUDE"] == 2 * 15 and counts["LOCAL_POSITION_NED"] == 2
    g.target = 2
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == ACC
    assert [v.armed for v in core.vehicles] == [False, True]
    assert g.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=9)[0] is None
    assert core.counters["gcs_rx_wrong_target"] == 1


def test_request_message_home_version_and_timesync_system_time():
    core = SitlCore(lockstep_config(1, "px4"))
    c = Client(core)
    for _ in range(10):
        core.advance()
    res, r = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_HOME_POSITION)
    assert res == ACC and r[1].get_type() == "HOME_POSITION" and r[1].latitude == 473977420
    res, r = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
    assert r[1].get_type() == "AUTOPILOT_VERSION"
    assert r[1].capabilities & M.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert c.command(M.MAV_CMD_REQUEST_MESSAGE, 4242)[0] == M.MAV_RESULT_FAILED
    r = c.send(M.MAVLink_timesync_message(0, 123))
    assert r[0].tc1 == 50_000_000 and r[0].ts1 == 123  # 10 ticks = 50 ms of sim time, in ns
    res, r = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_SYSTEM_TIME)
    assert r[1].time_boot_ms == 50 and r[1].time_unix_usec == 1_700_000_000_000_000 + 50_000


def test_command_int_and_global_position_heading():
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    r = c.send(
        M.MAVLink_command_int_message(1, 1, 0, M.MAV_CMD_DO_SET_MODE, 0, 0, 1, 4, 0, 0, 0, 0, 0)
    )
    assert r[0].result == ACC and core.vehicles[0].mode == "GUIDED"
    _, r = c.command(M.MAV_CMD_REQUEST_MESSAGE, M.MAVLINK_MSG_ID_GLOBAL_POSITION_INT)
    assert r[1].hdg == 9000  # facing east


def test_param_list_and_read():
    c = Client(SitlCore(lockstep_config(1)))
    values = c.send(M.MAVLink_param_request_list_message(1, 1))
    names = [v.param_id for v in values]
    assert "GUID_TIMEOUT" in names and "SIM_WIND_TYPE" in names
    assert all(v.param_count == len(values) for v in values)
    r = c.send(M.MAVLink_param_request_read_message(1, 1, b"GUID_TIMEOUT", -1))
    assert r[0].param_value == 3.0
    assert c.send(M.MAVLink_param_request_read_message(1, 1, b"NOPE", -1)) == []


# ----------------------------------------------------------------------------- malformed
def _frame(c: Client):
    return c.pack(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))


def test_truncated_bad_crc_unknown_id_garbage_counted():
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    good = _frame(c)
    assert c.send_raw(good[:-3]) == []
    bad = bytearray(_frame(c))
    bad[-1] ^= 0xFF
    assert c.send_raw(bytes(bad)) == []
    unknown = bytearray(c.pack(M.MAVLink_heartbeat_message(6, 8, 0, 0, 0, 3)))
    unknown[7:10] = (0x42, 0x42, 0x00)  # msgid 16962: not in the dialect
    assert c.send_raw(bytes(unknown)) == []
    assert c.send_raw(b"\x00\x01hello") == []
    cnt = core.vehicles[0].counters
    assert cnt["rx_truncated"] == 1 and cnt["rx_bad_crc"] == 1
    assert cnt["rx_unknown_id"] == 1 and cnt["rx_malformed"] >= 1
    assert not core.vehicles[0].armed
    # the parser is clean again: a good frame still works
    assert c.send_raw(_frame(c))[0].result == ACC


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_never_raise(data):
    """Garbage is dropped by the parser and counted; it never reaches a handler that fails
    (handle_message swallows handler exceptions, so a failing handler shows only as a count),
    never changes the vehicle, and leaves the parser able to read the next good frame."""
    core = SitlCore(lockstep_config(1))
    before = core.state.pose.copy()
    core.handle(0, data)
    core.handle_gcs(data)
    cnt = core.vehicles[0].counters
    assert cnt["rx_handler_error"] == 0
    assert not core.vehicles[0].armed
    core.telemetry()
    core.advance()
    assert np.array_equal(core.state.pose, before)
    assert Client(core).send_raw(_frame(Client(core)))[0].result == ACC


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 60), st.integers(0, 255))
def test_bit_flipped_frames_never_raise(pos, flip):
    core = SitlCore(lockstep_config(1))
    c = Client(core)
    f = bytearray(_frame(c))
    f[pos % len(f)] ^= flip
    core.handle(0, bytes(f))
    assert core.vehicles[0].counters["rx_handler_error"] == 0
    assert np.isfinite(core.state.pose).all()


def test_a_fleet_sends_its_slow_streams_one_vehicle_a_tick_after_another():
    """Vehicle i's slow streams (SYS_STATUS, GPS_RAW_INT, ...) are due i ticks after vehicle
    0's, each still at its rate, while LOCAL_POSITION_NED and ATTITUDE stay on the same ticks
    for the whole fleet (the lock-step sample), also at a rate requested below the tick's."""
    n = 4
    core = SitlCore(lockstep_config(n))
    clients = [Client(core, i) for i in range(n)]
    lpn = M.MAVLINK_MSG_ID_LOCAL_POSITION_NED
    for c in clients:  # the sample at 50 Hz: every 4th tick, the same ticks for every vehicle
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, lpn, 20000)[0] == ACC
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, 30, 20000)[0] == ACC  # ATTITUDE
    seen: dict[tuple[int, str], list[int]] = {}
    for _ in range(400):  # 2 s
        api, _ = core.telemetry()
        for i, frames in enumerate(api):
            for m in clients[i].decode(frames):
                seen.setdefault((i, m.get_type()), []).append(core.tick)
        core.advance()
    for name, period in (("SYS_STATUS", 100), ("GPS_RAW_INT", 100), ("VFR_HUD", 50)):
        first = [seen[(i, name)][0] % period for i in range(n)]
        assert first == [(first[0] + i) % period for i in range(n)], (name, first)
        assert all(len(seen[(i, name)]) in (400 // period, 400 // period + 1) for i in range(n))
    for name in ("LOCAL_POSITION_NED", "ATTITUDE"):
        ticks = [seen[(i, name)] for i in range(n)]
        assert all(t == ticks[0] for t in ticks) and len(ticks[0]) == 100, name
