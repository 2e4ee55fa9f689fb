"""DroneKit's canonical script (dronekit2) against a plain SITL with its defaults.

connect(wait_ready=True), is_armable, GUIDED, arm, simple_takeoff(10), send_ned_velocity north
2 m/s for 3 s (DroneKit's recipe: the message once a second), simple_goto, RTL, LAND. The
vehicle spawns facing ``heading_rad`` (paper frame) to show that north means north.

Run as a script (the test starts it in a subprocess so DroneKit's threads die with it):
``python sitl_dronekit_flight.py ardupilot|px4 HEADING_RAD``; prints one JSON line.
"""

from __future__ import annotations

import json
import math
import socket
import sys
import time

from dronekit import LocationGlobalRelative, VehicleMode, connect
from pymavlink import mavutil

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl


def wait(cond, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)  # polling DroneKit's cached state: there is no event to wait on
    return False


def send_ned_velocity(vehicle, vx, vy, vz, duration_s):
    """DroneKit's guide, verbatim in substance: velocity in LOCAL_NED, once a second."""
    msg = vehicle.message_factory.set_position_target_local_ned_encode(
        0, 0, 0, mavutil.mavlink.MAV_FRAME_LOCAL_NED, 0b0000111111000111,
        0, 0, 0, vx, vy, vz, 0, 0, 0, 0, 0,
    )  # fmt: skip
    for _ in range(duration_s):
        vehicle.send_mavlink(msg)
        time.sleep(1)


def main(personality: str, heading_rad: float) -> dict:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    cfg = SitlConfig.fleet(
        1,
        personality,
        poses=[(0.0, 0.0, heading_rad)],
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
    )
    sitl = Sitl(cfg).start()
    out: dict = {}
    v = None
    try:
        t0 = time.monotonic()
        v = connect(f"udpin:127.0.0.1:{port}", wait_ready=True, timeout=30, heartbeat_timeout=30)
        out["connect_s"] = round(time.monotonic() - t0, 2)
        out["heading"] = v.heading
        out["groundspeed"] = v.groundspeed
        out["armable"] = wait(lambda: v.is_armable, 10)
        v.parameters["LAND_SPEED"] = 250  # cm/s, so that the landing fits a test
        v.mode = VehicleMode("GUIDED")
        out["guided"] = wait(lambda: v.mode.name == "GUIDED", 5)
        v.armed = True
        out["armed"] = wait(lambda: v.armed, 5)
        v.simple_takeoff(10)
        out["climbed"] = wait(lambda: v.location.global_relative_frame.alt >= 9.5, 20)
        n0 = v.location.local_frame.north or 0.0
        e0 = v.location.local_frame.east or 0.0
        t_sim0 = sitl.core.t_us
        send_ned_velocity(v, 2, 0, 0, 3)
        out["velocity_sim_s"] = (sitl.core.t_us - t_sim0) / 1e6  # 3 s unless the host lags
        out["north_m"] = round((v.location.local_frame.north or 0.0) - n0, 2)
        out["east_m"] = round((v.location.local_frame.east or 0.0) - e0, 2)
        here = v.location.global_relative_frame
        target = LocationGlobalRelative(here.lat - 10.0 / 111_320.0, here.lon, 10)  # 10 m south
        v.simple_goto(target)
        out["goto"] = wait(
            lambda: abs(v.location.global_relative_frame.lat - target.lat) * 111_320.0 < 1.0, 20
        )
        v.mode = VehicleMode("RTL")
        out["rtl"] = wait(lambda: v.mode.name == "RTL", 5)

        def home_dist():
            lf = v.location.local_frame
            return math.hypot(lf.north or 0.0, lf.east or 0.0)

        out["returned"] = wait(lambda: home_dist() < 1.0, 20)
        v.mode = VehicleMode("LAND")
        out["landed"] = wait(lambda: not v.armed, 20)
        out["stats"] = sitl.core.stats()["vehicles"][0]
    finally:
        if v is not None:
            v.close()
        sitl.stop()
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1], float(sys.argv[2]))), flush=True)
