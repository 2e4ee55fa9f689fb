"""MAVSDK (4.1) uploads and starts a mission on 4 vehicles of one plain sitl-sim at once, in
both personalities (offboard velocity: tests/sitl/test_sitl_clients.py)."""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


@pytest.mark.timeout(100)
@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_mavsdk_mission_upload_and_start_on_four_vehicles(personality):
    if importlib.util.find_spec("mavsdk") is None:
        pytest.skip("mavsdk not installed (pip install mavsdk)")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{HERE}"}
    proc = subprocess.run(
        [sys.executable, str(HERE / "sitl_mavsdk_mission.py"), personality],
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # MAVSDK logs its connections on stderr: the reason if one did not come up. (Full run 60
    # of 2026-12-23 failed with connected 0: the script then probed its ports and released
    # them, and a port taken meanwhile gives MAVSDK a BIND_ERROR it waits out silently;
    # mavsdk_listen.listen now binds and checks every port before the SITL starts.)
    assert res["connected"] == 4 and res["uploaded"] == 4 and res["started"] == 4, (
        res,
        proc.stderr[-3000:],
    )
    assert res["finished"], res  # MAVSDK's is_mission_finished, from MISSION_CURRENT/REACHED
    # every vehicle flew its own mission: out to the waypoint 12 m north (1 m acceptance)
    assert all(n > 10.5 for n in res["max_north_m"]), res
    assert all(len(r) >= 2 for r in res["reached"]), res  # MISSION_ITEM_REACHED sent
    mission_mode = "AUTO" if personality == "ardupilot" else "AUTO.LOITER"  # PX4: then Hold
    assert res["modes"] == [mission_mode] * 4
