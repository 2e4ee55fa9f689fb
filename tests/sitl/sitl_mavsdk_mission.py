"""MAVSDK uploads and starts a mission on 4 vehicles of one plain SITL at once.

Run as a script (the test starts it in a subprocess so MAVSDK's threads die with it):
``python sitl_mavsdk_mission.py ardupilot|px4``; prints one JSON line with the results.
"""

from __future__ import annotations

import json
import math
import sys
import time

from mavsdk.plugins.action import Action
from mavsdk.plugins.mission import Mission, MissionItem, MissionPlan
from mavsdk_listen import listen

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl

N = 4


def wait(cond, timeout=10.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.05)  # polling MAVSDK's cached state: there is no event to wait on
    return False


def item(home: tuple[float, float, float], dn_m: float, de_m: float, alt: float) -> MissionItem:
    """A fly-through waypoint dn_m north and de_m east of ``home`` (lat, lon deg, alt m)."""
    lat = home[0] + dn_m / 111_320.0
    lon = home[1] + de_m / (111_320.0 * math.cos(math.radians(home[0])))
    return MissionItem(
        latitude_deg=lat,
        longitude_deg=lon,
        relative_altitude_m=alt,
        speed_m_s=5.0,
        is_fly_through=True,
        acceptance_radius_m=1.0,
    )


def main(personality: str) -> dict:
    base, stations = listen(N)
    # the SITL's own sockets bind ephemeral ports (api_local_port_base=0): never one MAVSDK holds
    cfg = SitlConfig.fleet(
        N, personality, api_local_port_base=0, api_remote_port_base=base, gcs_enabled=False
    )
    sitl = Sitl(cfg).start()
    out: dict = {"uploaded": 0, "started": 0}
    keep = []
    try:
        missions = []
        for i, m in enumerate(stations):
            system = m.first_autopilot(10.0)
            if system is None:
                out["connected"] = i
                return out
            act, mis = Action(system), Mission(system)
            keep.append((m, system, act, mis))
            east = 5.0 * i  # vehicle i spawns 5 m east of vehicle 0
            home = cfg.home()
            legs = ((0.0, east), (12.0, east), (0.0, east))
            plan = MissionPlan([item(home, dn, de, 5.0) for dn, de in legs])
            mis.set_return_to_launch_after_mission(False)
            mis.upload_mission(plan)
            out["uploaded"] += 1
            missions.append(mis)
        out["connected"] = N
        for _, _, act, _ in keep:
            if personality == "ardupilot":
                act.set_takeoff_altitude(5.0)
                act.arm()
                act.takeoff()  # ArduCopter starts a mission from the air (or from GUIDED)
            else:
                act.arm()
        if personality == "ardupilot":
            vs = sitl.core.vehicles
            wait(lambda: all(v.alt_m > 4.5 for v in vs), 20)
        for _, _, _, mis in keep:
            mis.start_mission()
            out["started"] += 1
        vs = sitl.core.vehicles
        far = [0.0] * N
        start = time.monotonic()

        def all_done():
            for k in range(N):
                far[k] = max(far[k], float(sitl.core.state.pose[k, 1]))
            return all(mis.is_mission_finished() for mis in missions)

        out["finished"] = wait(all_done, 40)
        out["mission_s"] = round(time.monotonic() - start, 1)
        out["max_north_m"] = [round(f, 2) for f in far]
        out["modes"] = [v.mode for v in vs]
        out["reached"] = [list(v._reached) for v in vs]
    finally:
        sitl.stop()
    return out


if __name__ == "__main__":
    print(json.dumps(main(sys.argv[1])), flush=True)
