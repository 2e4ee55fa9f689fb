"""A geofence breach end to end: the paper's swarm launched in lock-step (real processes,
MAVLink over UDP, Zenoh), each personality, every vehicle booted with a 2.3 m circle fence
around its launch point (ArduCopter FENCE_RADIUS, PX4 GF_MAX_HOR_DIST); in the first 4.5 s
only follower 3 travels that far (simulate: 2.3 m at 3.45 s; the leader's chord at 4.5 s is
2.245 m, followers 1 and 2 stay under 1.5 m). Its autopilot announces the breach and switches
to its action's mode (ArduCopter RTL, PX4 Hold); its agent sees the mode change, holds, and
records the breach; metrics.json and the summary line name the vehicle and where it crossed.
The three vehicles that stay inside are the control: nothing recorded, never out of velocity
control."""

from __future__ import annotations

import csv
import math

import pytest
from system_testlib import FAST_SETUP

from swarm_ctl import config, report
from swarm_ctl.launch import launch

pytestmark = pytest.mark.timeout(180)
RADIUS_M = 2.3
# ArduCopter: a circle fence only (FENCE_TYPE bit 1), RTL on a breach (FENCE_ACTION 1, the
# default), the margin below the radius as its pre-arm check wants; PX4: the maximum distance
# from home, Hold on a breach (GF_ACTION 2, the default)
FENCE = {
    "ardupilot": {"FENCE_ENABLE": 1, "FENCE_TYPE": 2, "FENCE_RADIUS": RADIUS_M,
                  "FENCE_MARGIN": 1.0},
    "px4": {"GF_MAX_HOR_DIST": RADIUS_M},
}  # fmt: skip
TEXT = {"ardupilot": "Circle fence breached",
        "px4": "Geofence: exceeding maximum distance to Home"}  # fmt: skip
ACTION_MODE = {"ardupilot": "RTL", "px4": "AUTO.LOITER"}


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_a_follower_crossing_its_fence_is_switched_out_and_its_agent_records_it(
    tmp_path, port_offset, personality
):
    fence = FENCE[personality]
    over = config.merge(FAST_SETUP, {"vehicle": {"params": fence, "personality": personality}})
    m = launch("paper", tmp_path, port_offset=port_offset, overrides=over, duration_s=4.5,
               figures=False, quiet=True)  # fmt: skip
    assert not m["failed"], m
    sc = config.load(tmp_path / "scenario.toml")
    assert dict(sc.vehicle.params) == fence  # the run's scenario carries the fence
    mode = ACTION_MODE[personality]
    (b,) = m["geofence_breaches"]
    assert b["agent"] == 3 and b["text"] == TEXT[personality] and b["mode"] == mode
    x0, y0, _ = sc.follower_initial[2]
    # where: the newest sample when the text came (the tick before the autopilot's check, which
    # runs at 25 Hz on ArduCopter: within a few cm at 0.7 m/s)
    assert RADIUS_M - 0.05 <= math.hypot(b["x_m"] - x0, b["y_m"] - y0) < RADIUS_M + 0.1
    assert 3.0 < b["t_s"] < 4.0
    assert m["agents"]["3"]["geofence_breaches"] == [{k: v for k, v in b.items() if k != "agent"}]
    assert m["agents"]["3"]["uncontrolled_ticks"] > 0  # it held: the autopilot flew RTL
    for i in ("0", "1", "2"):  # inside their fences: the control
        assert (
            m["agents"][i]["geofence_breaches"] == [] and m["agents"][i]["uncontrolled_ticks"] == 0
        )
    line = report.geofence_line(m)
    assert line.startswith("WARNING: geofence breached: UAV3 at (") and f"now {mode}" in line
    assert "geofence breached" in (tmp_path / "logs" / "agent3.log").read_text()
    with open(tmp_path / "sitl" / "plant.csv") as fh:  # the SITL's own record of the mode
        modes3 = {row["mode"] for row in csv.DictReader(fh) if row["vehicle"] == "3"}
    assert mode in modes3
