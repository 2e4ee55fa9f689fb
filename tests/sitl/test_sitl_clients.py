"""Independent clients and the wall-clock side of the loop (real time, setup pace, timeouts)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from pymavlink import mavutil

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
M = mavutil.mavlink


@pytest.mark.timeout(90)
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_mavsdk_flies_the_sitl(personality):
    if importlib.util.find_spec("mavsdk") is None:
        pytest.skip("mavsdk not installed (pip install mavsdk)")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{HERE}"}
    proc = subprocess.run(
        [sys.executable, str(HERE / "sitl_mavsdk_flight.py"), personality],
        env=env,
        capture_output=True,
        text=True,
        timeout=80,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    assert res["connected"] and res["climbed"] and res["in_air"] and res["turned"]
    assert res["accepted"] > 5 and res["east_m"] > 0.05
    assert res["mode_after_stop"] == ("AUTO.LOITER" if personality == "px4" else "BRAKE")


def _run(cfg: SitlConfig) -> tuple[Sitl, float]:
    sitl = Sitl(cfg)
    t0 = time.monotonic()
    sitl.run()  # returns at max_ticks
    return sitl, time.monotonic() - t0


def _quiet(**kw) -> SitlConfig:
    import socket

    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return SitlConfig.fleet(
        1, api_local_port_base=0, api_remote_port_base=port, gcs_enabled=False, **kw
    )


@pytest.mark.timeout(30)
def test_realtime_speed_factor_and_setup_pace():
    """The ticks keep the S x real-time pace, never faster. Two runs of the same 200 ticks
    (1 s simulated), at 4x and at the set-up pace 1x (lock-step, nobody gated): the 4x run
    must be well faster (0.75 s nominally). A busy machine slows both runs alike (the same
    ticks, the same work), so the difference, not an absolute wall time, is asserted."""
    _, wall4 = _run(_quiet(clock="realtime", speed_factor=4.0, max_ticks=200))
    assert wall4 > 0.2  # 0.25 s at 4x
    _, wall1 = _run(_quiet(clock="lockstep", max_ticks=200))  # nobody gated: wall pace
    assert wall1 > 0.95  # 1 s at 1x
    assert wall4 < wall1 - 0.4, (wall4, wall1)


@pytest.mark.timeout(30)
def test_lockstep_timeout_over_udp_is_counted():
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = conn.port.getsockname()[1]
    cfg = SitlConfig.fleet(
        1,
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
        clock="lockstep",
        lockstep_timeout_s=0.05,
        lockstep_drop_after=0,
    )
    sitl = Sitl(cfg).start()
    try:
        assert conn.wait_heartbeat(timeout=5)
        for command, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, 0.2))):
            p = [*p, *([0.0] * (7 - len(p)))]
            conn.mav.command_long_send(1, 1, command, 0, *p)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack.result == 0
        while True:
            m = conn.recv_match(type="GLOBAL_POSITION_INT", blocking=True, timeout=5)
            if m.relative_alt >= 200:
                break
        conn.mav.set_position_target_local_ned_send(
            0, 1, 1, 8, 1479, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.0
        )  # then silence
        core = sitl.core
        end = time.monotonic() + 5
        while core.counters["lockstep_timeouts"] < 3 and time.monotonic() < end:
            conn.recv_match(blocking=True, timeout=0.1)  # wait on the socket, not a sleep
        assert core.counters["lockstep_timeouts"] >= 3
    finally:
        sitl.stop()
        conn.close()


@pytest.mark.timeout(30)
def test_leaving_velocity_control_mid_tick_resumes_wall_pace():
    """A vehicle switched to BRAKE while gated must not make the tick wait for a setpoint."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = conn.port.getsockname()[1]
    cfg = SitlConfig.fleet(
        1,
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
        clock="lockstep",
        lockstep_timeout_s=2.0,
    )
    sitl = Sitl(cfg).start()
    try:
        assert conn.wait_heartbeat(timeout=5)
        conn.mav.command_long_send(1, 1, 511, 0, 32, 5000, 0, 0, 0, 0, 0)
        for command, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, 0.2))):
            p = [*p, *([0.0] * (7 - len(p)))]
            conn.mav.command_long_send(1, 1, command, 0, *p)
        while True:
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
            if m.z <= -0.2 + 1e-6:
                break
        for _ in range(5):  # lock-step: answer the newest tick
            conn.mav.set_position_target_local_ned_send(
                m.time_boot_ms, 1, 1, 8, 1479, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.0
            )
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert sitl.core.gated() == [0]
        t0 = time.monotonic()
        conn.mav.command_long_send(1, 1, 176, 0, 1, 17, 0, 0, 0, 0, 0)  # BRAKE, no setpoint
        stamp = m.time_boot_ms
        while m.time_boot_ms <= stamp + 5:
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        assert time.monotonic() - t0 < 0.5
        assert sitl.core.counters["lockstep_timeouts"] == 0
    finally:
        sitl.stop()
        conn.close()
