"""The SITL's per-tick fast paths give the numbers and bytes of the plain paths they replace."""

from __future__ import annotations

import numpy as np
from sitl_testlib import lockstep_config

from sitl_sim.core import SitlCore
from swarm_common.frames import paper_to_ned
from swarm_common.vehicle import VehicleState


def test_fleet_ned_equals_paper_to_ned_per_vehicle():
    """SitlCore.ned() (one numpy pass per tick) == paper_to_ned and increment / T, exactly,
    for headings far outside (−π, π] too (θ is unwrapped)."""
    rng = np.random.default_rng(7)
    core = SitlCore(lockstep_config(9))
    pose = np.column_stack(
        [rng.uniform(-50, 50, 9), rng.uniform(-50, 50, 9), rng.uniform(-40, 40, 9)]
    )
    pose[0, 2] = np.pi / 2.0 - np.pi  # yaw exactly at the wrap boundary
    inc = rng.normal(0, 0.01, (9, 3))
    core.state = VehicleState(pose=pose, vel=np.zeros((9, 2)))
    core.last_increment = inc
    core.tick += 1  # a new tick: ned() recomputes
    ned, vel = core.ned()
    for i in range(9):
        assert ned[i] == paper_to_ned(*pose[i].tolist())
        dt = core.dt_s
        assert vel[i] == (inc[i, 1] / dt, inc[i, 0] / dt, -inc[i, 2] / dt)
