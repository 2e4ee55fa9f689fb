"""MAVSDK (an independent client) flies the SITL: arm, takeoff, offboard velocity, stop.

Run as a script (the test starts it in a subprocess so MAVSDK's threads die with it):
``python sitl_mavsdk_flight.py ardupilot|px4``; prints one JSON line with the results.
"""

from __future__ import annotations

import json
import sys
import time

from mavsdk.plugins.action import Action
from mavsdk.plugins.offboard import Offboard, VelocityBodyYawspeed
from mavsdk.plugins.telemetry import Telemetry
from mavsdk_listen import listen

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl


def wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)  # polling MAVSDK's cached telemetry: there is no event to wait on
    return False


def main(personality: str) -> dict:
    port, (m,) = listen(1)  # MAVSDK holds its port before the SITL starts sending to it
    cfg = SitlConfig.fleet(
        1,
        personality,
        clock="free",
        api_local_port_base=0,
        api_remote_port_base=port,
        gcs_enabled=False,
    )
    sitl = Sitl(cfg).start()
    out: dict = {}
    try:
        system = m.first_autopilot(10.0)
        out["connected"] = system is not None
        act, tel, off = Action(system), Telemetry(system), Offboard(system)
        act.set_takeoff_altitude(1.0)
        act.arm()
        act.takeoff()
        out["climbed"] = wait(lambda: tel.position().relative_altitude_m > 0.95)
        # MAVSDK's in_air comes from EXTENDED_SYS_STATE (1 Hz): its cached value can still be
        # the pre-takeoff ON_GROUND when the altitude arrives, so wait for it like the altitude
        out["in_air"] = wait(lambda: bool(tel.in_air()), 5.0)
        off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 20.0))
        time.sleep(0.3)  # a setpoint younger than COM_OF_LOSS_T before switching (PX4)
        off.start()
        h0 = tel.heading().heading_deg
        out["turned"] = wait(lambda: abs(tel.heading().heading_deg - h0) > 10.0)
        off.stop()
        v = sitl.core.vehicles[0]
        out["mode_after_stop"] = v.mode
        out["east_m"] = float(sitl.core.state.pose[0, 0])
        out["accepted"] = v.counters["sp_accepted"]
    finally:
        sitl.stop()
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1])), flush=True)
