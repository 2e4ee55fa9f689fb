"""MAVProxy (an independent, widely used GCS) against the SITL's shared GCS link, unchanged:
it detects every vehicle by sysid, and its mode commands reach the vehicle it has selected."""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time

import pytest
from polling import wait_until
from pymavlink import mavutil
from sitl_testlib import lockstep_config

from sitl_sim.server import Sitl

pytestmark = pytest.mark.timeout(90)

MAVPROXY = shutil.which("mavproxy.py")


def wait_for(cond, timeout_s: float) -> bool:
    return wait_until(cond, timeout_s, period_s=0.05)  # another program's effect


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed "
                    "(pip install pyserial && pip install --no-deps mavproxy)")  # fmt: skip
def test_mavproxy_sees_every_vehicle_and_commands_the_selected_one(tmp_path):
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:  # a free port for the GCS side
        s.bind(("127.0.0.1", 0))
        gcs_port = s.getsockname()[1]
    cfg = lockstep_config(2, clock="realtime", api_local_port_base=0, gcs_local_port=0,
                          gcs_remote_port=gcs_port, api_remote_port_base=gcs_port + 1)  # fmt: skip
    lines: list[str] = []
    with Sitl(cfg) as sitl:
        v1, v2 = sitl.core.vehicles
        proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}", f"--state-basedir={tmp_path}",
             f"--logfile={tmp_path / 'mp.tlog'}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in proc.stdout),
                         daemon=True).start()  # fmt: skip

        def say(cmd: str) -> None:
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        try:
            assert wait_for(lambda: any("Detected vehicle 2:1" in ln for ln in lines), 30), lines
            assert wait_for(lambda: any("online system 1" in ln for ln in lines), 10)
            say("mode GUIDED")  # the selected vehicle: sysid 1
            assert wait_for(lambda: v1.mode == "GUIDED", 15), lines[-10:]
            say("vehicle 2")
            say("mode LOITER")
            assert wait_for(lambda: v2.mode == "LOITER", 15), lines[-10:]
            assert v1.mode == "GUIDED"  # untouched by the command for vehicle 2
        finally:
            try:
                say("exit")
                proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()  # MAVProxy ignores SIGTERM while its threads run
                proc.wait(10)
    assert any("DO_SET_MODE: ACCEPTED" in ln for ln in lines)
    log = mavutil.mavlink_connection(str(tmp_path / "mp.tlog"))
    seen = set()
    while (m := log.recv_match(type="HEARTBEAT")) is not None:
        seen.add(m.get_srcSystem())
    assert {1, 2} <= seen


def _wpl(path, personality: str) -> None:
    """A QGC WPL 110 file (MAVProxy's `wp load`): takeoff 5 m, 10 m north, RTL; for ArduPilot
    with home first (it keeps home as item 0; PX4 would fly it as a waypoint)."""
    from sitl_sim.config import SITL_HOME

    lat, lon, alt = SITL_HOME[personality]  # where each autopilot's SITL boots
    rows = [
        (0, 0, 3, 22, 0, 0.0, 0.0, 5.0),
        (1, 0, 3, 16, 0, lat + 10.0 / 111_320.0, lon, 5.0),
        (2, 0, 3, 20, 0, 0.0, 0.0, 0.0),
    ]
    if personality == "ardupilot":
        rows = [(0, 1, 0, 16, 0, lat, lon, alt)] + [(i + 1, *r[1:]) for i, r in enumerate(rows)]
    text = "QGC WPL 110\n" + "".join(
        f"{i}\t{cur}\t{frame}\t{cmd}\t{p1}\t0\t0\t0\t{la:.7f}\t{lo:.7f}\t{alt}\t1\n"
        for i, cur, frame, cmd, p1, la, lo, alt in rows
    )
    path.write_text(text)


@pytest.mark.skipif(MAVPROXY is None, reason="MAVProxy not installed "
                    "(pip install pyserial && pip install --no-deps mavproxy)")  # fmt: skip
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_mavproxy_params_missions_and_flight_against_plain_sitl(tmp_path, personality):
    """Plain sitl-sim defaults (free-running clock, multicopter frame) but for the clock's
    pace, 4x real time as ArduPilot SITL users run it (--speedup): `param fetch` reads
    ArduPilot's @PARAM/param.pck over MAVFTP and falls back from PX4's NAK at once, `wp load` / `wp list` use the mission protocol, and MAVProxy's
    mode / arm / takeoff / AUTO fly the uploaded mission home to a landing."""
    from sitl_sim.config import SitlConfig

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        gcs_port = s.getsockname()[1]
    cfg = SitlConfig.fleet(1, personality, api_local_port_base=0, gcs_local_port=0,
                           gcs_remote_port=gcs_port, api_remote_port_base=gcs_port + 1,
                           speed_factor=4.0)  # fmt: skip
    wpl = tmp_path / "mission.txt"
    _wpl(wpl, personality)
    lines: list[str] = []
    with Sitl(cfg) as sitl:
        v = sitl.core.vehicles[0]
        proc = subprocess.Popen(
            [MAVPROXY, f"--master=udpin:127.0.0.1:{gcs_port}", f"--state-basedir={tmp_path}",
             f"--logfile={tmp_path / 'mp.tlog'}"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
        )  # fmt: skip
        threading.Thread(target=lambda: lines.extend(ln.rstrip() for ln in proc.stdout),
                         daemon=True).start()  # fmt: skip

        def say(cmd: str) -> None:
            proc.stdin.write(cmd + "\n")
            proc.stdin.flush()

        def saw(text: str) -> bool:
            return any(text in ln for ln in lines)

        try:
            assert wait_for(lambda: saw("online system 1"), 30), lines[-20:]
            assert not saw("fence breach")
            t0 = time.monotonic()
            say("param fetch")
            assert wait_for(lambda: saw("Received") and saw("parameters"), 20), lines[-20:]
            fetch_s = time.monotonic() - t0
            assert fetch_s < 5.0, (fetch_s, lines[-20:])  # the issue: 8.5 s of FTP timeouts
            say(f"wp load {wpl}")
            assert wait_for(lambda: len(v.missions[0]) == 3, 15), lines[-20:]  # home apart
            say("wp list")
            n_wire = 4 if personality == "ardupilot" else 3  # ArduPilot lists home as item 0
            assert wait_for(lambda: saw(f"Saved {n_wire} waypoints"), 15), lines[-20:]
            if personality == "ardupilot":
                say("param set LAND_SPEED 250")  # cm/s: a landing that fits a test
                say("mode GUIDED")
                assert wait_for(lambda: v.mode == "GUIDED", 10), lines[-10:]
                say("arm throttle")
                assert wait_for(lambda: v.armed, 10), lines[-10:]
                say("takeoff 5")
                assert wait_for(lambda: v.alt_m > 4.9, 15), lines[-10:]
                say("mode AUTO")
            else:
                say("arm throttle")
                assert wait_for(lambda: v.armed, 10), lines[-10:]
                say("takeoff 5")  # MAVProxy sends 5 as param7: below home AMSL on PX4
                assert wait_for(lambda: v.alt_m > 2.4 and v.mode == "AUTO.LOITER", 15), lines
                assert saw("Using minimum takeoff altitude: 2.50 m")
                # MAVProxy 1.8.75's `mode MISSION` hands pymavlink 2.4.50 a (base, main, sub)
                # tuple and fails before sending (their bug, with any PX4): send DO_SET_MODE
                say("long DO_SET_MODE 29 4 4")
            north = []
            assert wait_for(lambda: north.append(float(sitl.core.state.pose[0, 1])) or
                            not v.armed, 40), "\n".join(lines[-25:])  # fmt: skip
            # it reached the waypoint 10 m north (within WPNAV_RADIUS / NAV_ACC_RAD 2 m, and
            # samples at the wall clock's pace can miss the last centimetres), then came home
            assert max(north) > 7.5
            assert abs(float(sitl.core.state.pose[0, 1])) < 1.0
        finally:
            try:
                say("exit")
                proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                proc.kill()
                proc.wait(10)
    if personality == "ardupilot":  # it read @PARAM/param.pck over MAVFTP (sitl_sim.mavftp)
        assert v.counters["ftp_replies"] >= 1 and v.counters["ftp_nak"] == 0
    else:
        assert v.counters["ftp_nak"] >= 1  # premise: MAVProxy tried MAVFTP first
