"""The geofence over loopback UDP: a pymavlink client flies each personality (free-running
clock, multicopter frame, the fence from the configuration's boot parameters) through a 10 m
circle; the breach's STATUSTEXT, the action's mode in the HEARTBEAT and the SYS_STATUS
geofence bit arrive as real MAVLink bytes. With MAVProxy installed, MAVProxy on the GCS link
reports the same breach (its STATUSTEXT line, its own "fence breach" from SYS_STATUS, the
mode)."""

from __future__ import annotations

import math
import shutil
import socket
import subprocess
import threading
import time

import pytest
from polling import wait_until
from pymavlink import mavutil

from sitl_sim.config import SitlConfig, VehicleConfig
from sitl_sim.server import Sitl
from swarm_common.modes import ARDUCOPTER_MODES, PX4_MODES, px4_custom_mode

pytestmark = pytest.mark.timeout(120)
M = mavutil.mavlink
MAVPROXY = shutil.which("mavproxy.py")
FENCE = {
    "ardupilot": (("FENCE_ENABLE", 1.0), ("FENCE_RADIUS", 10.0)),  # FENCE_ACTION 1: RTL
    "px4": (("GF_MAX_HOR_DIST", 10.0), ("GF_ACTION", 3.0), ("COM_FAIL_ACT_T", 0.0)),  # Return
}
BREACH_TEXT = {"ardupilot": "Circle fence breached",
               "px4": "Geofence: exceeding maximum distance to Home"}  # fmt: skip
RTL = {"ardupilot": ARDUCOPTER_MODES["RTL"], "px4": px4_custom_mode(*PX4_MODES["AUTO.RTL"])}


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Flight:
    """A pymavlink client on vehicle 1's API link; every message it received, in order."""

    def __init__(self, conn) -> None:
        self.conn = conn
        self.got: list = []

    def pump(self, seconds: float, setpoint: float | None = None) -> None:
        """Read for ``seconds`` of wall time, streaming a body-frame forward velocity setpoint
        (m/s) at 20 Hz if ``setpoint`` is given."""
        end = time.monotonic() + seconds
        next_sp = 0.0
        while time.monotonic() < end:
            now = time.monotonic()
            if setpoint is not None and now >= next_sp:
                self.conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, M.MAV_FRAME_BODY_NED, 1479, 0, 0, 0, setpoint, 0, 0, 0, 0, 0, 0, 0
                )
                next_sp = now + 0.05
            m = self.conn.recv_match(blocking=True, timeout=0.01)
            if m is not None:
                self.got.append(m)

    def command(self, cmd: int, *p: float) -> int:
        n = len(self.got)
        for i in range(500):  # 10 s: a loaded machine
            if i % 50 == 0:  # resent every second, confirmation counting up, as GCSs do
                args = (*p, *([0.0] * (7 - len(p))))
                self.conn.mav.command_long_send(1, 1, cmd, i // 50, *args)
            self.pump(0.02)
            for m in self.got[n:]:
                if m.get_type() == "COMMAND_ACK" and m.command == cmd:
                    return m.result
        raise AssertionError(f"no COMMAND_ACK for {cmd}")

    def until(self, cond, timeout_s: float, setpoint: float | None = None) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if cond():
                return True
            self.pump(0.05, setpoint)
        return cond()

    def texts(self) -> list[str]:
        return [m.text for m in self.got if m.get_type() == "STATUSTEXT"]

    def mode(self) -> int | None:
        hbs = [m for m in self.got if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == 1]
        return hbs[-1].custom_mode if hbs else None

    def fence_health(self) -> list[bool]:
        return [bool(m.onboard_control_sensors_health & M.MAV_SYS_STATUS_GEOFENCE)
                for m in self.got if m.get_type() == "SYS_STATUS"]  # fmt: skip


def _fly_through_the_fence(personality: str, gcs_port: int, mavproxy_lines: list | None):
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=254, source_component=190)
    port = conn.port.getsockname()[1]
    vehicle = VehicleConfig(personality=personality, params=FENCE[personality])
    cfg = SitlConfig(vehicles=(vehicle,), api_local_port_base=0, api_remote_port_base=port,
                     gcs_local_port=0, gcs_remote_port=gcs_port, speed_factor=4.0)  # fmt: skip
    f = Flight(conn)
    with Sitl(cfg):
        assert conn.wait_heartbeat(timeout=10) is not None
        if mavproxy_lines is not None:  # MAVProxy has the vehicle before the flight starts
            assert wait_until(lambda: any("online system 1" in ln for ln in mavproxy_lines),
                              30, period_s=0.05), mavproxy_lines[-20:]  # fmt: skip
        if personality == "ardupilot":
            assert f.command(M.MAV_CMD_DO_SET_MODE, 1, ARDUCOPTER_MODES["GUIDED"]) == 0
            assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert f.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == 0
            f.pump(1.0)  # 3 m at 2.5 m/s, 4x real time
        else:
            nan = math.nan
            assert f.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1) == 0
            assert f.command(M.MAV_CMD_NAV_TAKEOFF, nan, nan, nan, nan, nan, nan, nan) == 0
            loiter = px4_custom_mode(*PX4_MODES["AUTO.LOITER"])
            assert f.until(lambda: f.mode() == loiter, 10)
            f.pump(0.5, setpoint=0.0)  # the stream PX4 wants before OFFBOARD
            assert f.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0) == 0
        assert f.until(lambda: BREACH_TEXT[personality] in f.texts(), 20, setpoint=5.0), f.texts()
        assert f.until(lambda: f.mode() == RTL[personality], 5), f.mode()
        assert f.until(lambda: False in f.fence_health(), 5)  # unhealthy while breached
        if mavproxy_lines is not None:
            for text in (BREACH_TEXT[personality], "fence breach", "RTL"):
                assert wait_until(lambda t=text: any(t in ln for ln in mavproxy_lines), 15,
                                  period_s=0.05), (text, mavproxy_lines[-30:])  # fmt: skip
    conn.close()
    return f


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_fence_breach_over_udp(personality):
    _fly_through_the_fence(personality, _free_port(), None)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed "
                    "(pip install pyserial && pip install --no-deps mavproxy)")  # fmt: skip
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_mavproxy_sees_the_fence_breach_and_the_mode(tmp_path, personality):
    gcs_port = _free_port()
    lines: list[str] = []
    proc = subprocess.Popen(
        [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}", f"--state-basedir={tmp_path}",
         f"--logfile={tmp_path / 'mp.tlog'}"],
        stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )  # fmt: skip
    threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in proc.stdout),
                     daemon=True).start()  # fmt: skip
    try:
        _fly_through_the_fence(personality, gcs_port, lines)
    finally:
        try:
            proc.stdin.write("exit\n")
            proc.stdin.flush()
            proc.wait(10)
        except (OSError, subprocess.TimeoutExpired):
            proc.kill()  # MAVProxy ignores SIGTERM while its threads run
            proc.wait(10)
