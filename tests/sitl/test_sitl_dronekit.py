"""DroneKit (dronekit2, the maintained DroneKit-Python) flies plain sitl-sim with its defaults:
the canonical script of DroneKit's guide, on real UDP, from a spawn heading that is not north
(so "north" has to mean north in the multicopter frame)."""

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
def test_dronekit_canonical_script_ardupilot():
    if importlib.util.find_spec("dronekit") is None:
        pytest.skip("dronekit2 not installed (pip install dronekit2)")
    env = {**os.environ, "PYTHONPATH": f"{ROOT}{os.pathsep}{HERE}"}
    proc = subprocess.run(
        [sys.executable, str(HERE / "sitl_dronekit_flight.py"), "ardupilot", "2.0"],
        env=env,
        capture_output=True,
        text=True,
        timeout=90,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    # connect(wait_ready=True) needs GPS_RAW_INT, the parameters, ATTITUDE and a mode; the
    # issue's SITL timed out here after 30 s
    assert res["connect_s"] < 15 and res["heading"] is not None and res["groundspeed"] == 0.0
    assert res["armable"], res  # GPS 3D fix + EKF_STATUS_REPORT pred. horizontal position
    assert res["guided"] and res["armed"] and res["climbed"], res
    # send_ned_velocity(2, 0, 0) for 3 s from a vehicle facing 335 deg: ~6 m north (less the
    # velocity loop's 0.3 s lag: 5.4 m), nothing east; the SITL moved 0 m. The recipe
    # times itself on the wall clock: on a host too loaded to keep real time the simulator
    # flies fewer simulated seconds, so compare with the simulated time it flew
    assert res["heading"] == 335
    t = res["velocity_sim_s"]
    assert t > 1.0, res  # premise: the clock ran (the froze at ~2 % of real time)
    assert 2.0 * (t - 0.3) - 0.8 < res["north_m"] < 2.0 * t + 0.3, res
    assert abs(res["east_m"]) < 0.3, res
    assert res["goto"] and res["rtl"] and res["returned"] and res["landed"], res
    assert res["stats"]["sp_accepted"] == 3  # premise: the recipe's three messages flew it
