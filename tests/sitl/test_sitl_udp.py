"""Loopback UDP: a pymavlink client flies each personality in lock-step, like an agent.

The client connects exactly as an agent does (``udpin`` on the port the vehicle sends to),
arms, takes off, switches to velocity control and answers every tick's telemetry with a
velocity + yaw-rate setpoint stamped with that tick's time_boot_ms. The received float32
positions and headings must equal the model's prediction (swarm_common.vehicle.step from the
initial pose) to the last float32 digit; with wind on, the prediction that includes the wind
matches and the one without it misses (the negative control).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from pymavlink import mavutil

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl
from swarm_common.frames import paper_to_ned
from swarm_common.vehicle import initial_state, step
from swarm_common.wind import Wind, WindSpec

pytestmark = pytest.mark.timeout(60)
M = mavutil.mavlink
V_CMD, YAW_RATE = 1.0, 0.3  # forward m/s, MAVLink yaw rate rad/s (cw)
POSE0 = (2.0, -1.0, 0.4)
T = 0.005


def _ack(conn, command, timeout=5.0):
    while True:
        m = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=timeout)
        assert m is not None, f"no COMMAND_ACK for {command}"
        if m.command == command:
            return m.result


def _cmd(conn, command, *p):
    p = [*p, *([0.0] * (7 - len(p)))]
    conn.mav.command_long_send(1, 1, command, 0, *p)
    return _ack(conn, command)


def _setpoint(conn, stamp):
    conn.mav.set_position_target_local_ned_send(
        stamp, 1, 1, M.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, V_CMD, 0, 0, 0, 0, 0, 0, YAW_RATE
    )


def _fly(personality, wind):
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = conn.port.getsockname()[1]
    cfg = SitlConfig.fleet(
        1,
        personality,
        poses=[POSE0],
        wind=wind,
        dt_s=T,
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
        lockstep_timeout_s=2.0,
        clock="lockstep",
        frame="unicycle",
    )
    sitl = Sitl(cfg).start()
    try:
        assert conn.wait_heartbeat(timeout=5) is not None
        for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
            assert _cmd(conn, M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 5000) == 0
        if personality == "ardupilot":
            assert _cmd(conn, M.MAV_CMD_DO_SET_MODE, 1, 4) == 0
            assert _cmd(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert _cmd(conn, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0.5) == 0
        else:
            conn.mav.param_set_send(1, 1, b"MIS_TAKEOFF_ALT", 0.5, 9)
            pv = conn.recv_match(type="PARAM_VALUE", blocking=True, timeout=5)
            assert pv.param_id == "MIS_TAKEOFF_ALT" and pv.param_value == 0.5
            assert _cmd(conn, M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            nan = math.nan
            assert _cmd(conn, M.MAV_CMD_NAV_TAKEOFF, *([nan] * 7)) == 0
        while True:  # climb (wall-clock pace: nobody is under velocity control yet)
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            if m.z <= -0.5 + 1e-6:
                break
        if personality == "px4":
            for _ in range(40):  # stream setpoints before asking for OFFBOARD
                m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
                _setpoint(conn, m.time_boot_ms)
            conn.mav.command_long_send(1, 1, M.MAV_CMD_DO_SET_MODE, 0, 129, 6, 0, 0, 0, 0, 0)
        # lock-step control loop
        records = {}
        att = {}
        acked = personality == "ardupilot"
        while len(records) < 300:
            m = conn.recv_match(
                type=["LOCAL_POSITION_NED", "ATTITUDE", "COMMAND_ACK"], blocking=True, timeout=5
            )
            assert m is not None
            if m.get_type() == "COMMAND_ACK":
                assert m.result == 0
                acked = True
            elif m.get_type() == "ATTITUDE":
                att[m.time_boot_ms] = m.yaw
            else:
                records[m.time_boot_ms] = (m.x, m.y, att.get(m.time_boot_ms))
                _setpoint(conn, m.time_boot_ms)
        assert acked
    finally:
        sitl.stop()
        conn.close()
    assert sitl.error is None
    loop = sitl.stats()["loop"]  # the lock-step ticks the client released were measured
    assert (
        loop["released_ticks"] >= 250
        and 0 < loop["turnaround_us_mean"] <= loop["turnaround_us_max"]
    )
    return sitl.core, records


def _predict(records, wind):
    """Model prediction for every recorded tick, assuming control starts at epoch e."""
    stamps = sorted(records)
    north0, east0, _ = paper_to_ned(*POSE0)
    moved = [s for s in stamps if records[s][:2] != (np.float32(north0), np.float32(east0))]
    first_moved = moved[0]
    e = round(first_moved / (T * 1000)) - 1  # the tick integrated first under control
    w = Wind.build(wind, 1, T, ids=(0,))
    state = initial_state(np.array([POSE0]))
    u = np.array([[float(np.float32(V_CMD)), -float(np.float32(YAW_RATE))]])
    out = {}
    n = e
    for s in (s for s in stamps if s >= first_moved):
        target = round(s / (T * 1000))
        while n < target:
            state = step(state, u, w.at(n - e), T)
            n += 1
        out[s] = state.pose[0].copy()
    return out


def _matches(records, pred):
    for s, pose in pred.items():
        north, east, yaw = paper_to_ned(*pose)
        x, y, att_yaw = records[s]
        if not (np.float32(x) == np.float32(north) and np.float32(y) == np.float32(east)):
            return False
        if att_yaw is not None and np.float32(att_yaw) != np.float32(yaw):
            return False
    return True


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_udp_lockstep_flight_matches_model_exactly(personality):
    core, records = _fly(personality, WindSpec(kind="none"))
    pred = _predict(records, WindSpec(kind="none"))
    assert len(pred) > 200
    assert _matches(records, pred)
    assert core.counters["lockstep_timeouts"] == 0


def test_udp_lockstep_wind_applied_with_negative_control():
    wind = WindSpec(kind="paper")
    _, records = _fly("ardupilot", wind)
    assert _matches(records, _predict(records, wind))  # the wind reached the plant ...
    calm = _predict(records, WindSpec(kind="none"))
    last = max(calm)
    north, east, _ = paper_to_ned(*calm[last])
    x, y, _ = records[last]
    assert math.hypot(x - north, y - east) > 0.3  # ... and without it the model misses
    assert not _matches(records, calm)


def test_per_vehicle_remote_host_overrides_the_fleets():
    """A vehicle's own ``api_remote_host`` is where its telemetry goes before any client
    spoke: vehicle 1 sends to the client on 127.0.0.1 (its own host) although the fleet's host
    is 127.0.0.2 (nobody listens there; the datagrams stay on loopback). Negative control:
    vehicle 0, without a host of its own, sends to the fleet's host, so its heartbeats never
    reach the client although it listens on vehicle 0's port too."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = conn.port.getsockname()[1]
    base = SitlConfig.fleet(
        2, api_local_port_base=0, gcs_enabled=False, api_remote_host="127.0.0.2"
    )
    v0, v1 = base.vehicles
    cfg = replace(
        base,
        vehicles=(
            replace(v0, api_remote_port=port),
            replace(v1, api_remote_port=port, api_remote_host="127.0.0.1"),
        ),
    )
    sitl = Sitl(cfg).start()
    try:
        assert sitl.api_peers == [("127.0.0.2", port), ("127.0.0.1", port)]
        seen: set[int] = set()
        # free-running clock (4x): a HEARTBEAT per vehicle per simulated second; wait for 3
        # of vehicle 1's (a vehicle-0 heartbeat would have arrived between them)
        n = 0
        while n < 3:
            m = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=5)
            assert m is not None, "no HEARTBEAT from vehicle 1 at its own remote host"
            seen.add(m.get_srcSystem())
            n += m.get_srcSystem() == 2
        assert seen == {2}
    finally:
        sitl.stop()
        conn.close()


def test_bundle_never_splits_a_frame_and_keeps_order():
    from sitl_sim.server import _bundle

    frames = [bytes([i]) * n for i, n in enumerate([600, 500, 400, 1500, 10, 20, 1390])]
    out = _bundle(frames, limit=1400)
    assert b"".join(out) == b"".join(frames)
    assert [len(d) for d in out] == [1100, 400, 1500, 30, 1390]  # 1500: one frame alone


def test_a_ticks_sample_arrives_in_one_datagram():
    """LOCAL_POSITION_NED and ATTITUDE of a tick, both due at 200 Hz, reach the client in one
    datagram (one wake-up of the agent per tick, not one per message)."""
    import socket

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(5.0)
    cfg = SitlConfig.fleet(
        1,
        api_local_port_base=0,
        api_remote_port_base=sock.getsockname()[1],
        gcs_enabled=False,
        clock="lockstep",
        frame="unicycle",
    )
    sitl = Sitl(cfg).start()
    mav = M.MAVLink(None, srcSystem=255, srcComponent=190)
    rx = M.MAVLink(None)
    rx.robust_parsing = True
    try:
        target = sitl.api_address(0)
        for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
            m = M.MAVLink_command_long_message(
                1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0, msg_id, 5000, 0, 0, 0, 0, 0
            )
            sock.sendto(m.pack(mav), target)
            mav.seq = (mav.seq + 1) % 256
        both = 0
        for _ in range(400):  # the free-running clock: 200 ticks per second
            types = [m.get_type() for m in rx.parse_buffer(sock.recv(65535)) or []]
            if "LOCAL_POSITION_NED" in types or "ATTITUDE" in types:
                assert "LOCAL_POSITION_NED" in types and "ATTITUDE" in types, types
                both += 1
                if both == 20:
                    break
        assert both == 20
    finally:
        sitl.stop()
        sock.close()
