"""MAVProxy (an independent, widely used GCS) against the SITL's shared GCS link, unchanged:
it detects every vehicle by sysid, and its mode commands reach the vehicle it has selected."""

from __future__ import annotations

import shutil
import socket
import subprocess
import threading
import time

import pytest
from pymavlink import mavutil
from sitl_testlib import lockstep_config

from sitl_sim.server import Sitl

pytestmark = pytest.mark.timeout(90)

MAVPROXY = shutil.which("mavproxy.py")


def wait_for(cond, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)  # another program's effect: no event to wait on
    return cond()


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
