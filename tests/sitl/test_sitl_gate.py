"""The UDP loop's incremental gate (sitl_sim.core.GateTracker) answers as the core does.

A seeded random walk of client actions on a 4-vehicle fleet (three lock-step clients, one plain
one, a start barrier): arming, take-off, GUIDED, stamped and stale setpoints, SIM_LOCKSTEP on
and off, LAND, disarming, traffic on the shared GCS link, and clock ticks with and without
answers. After every datagram the tracker is told which vehicle it reached (``update(i)``, or
``reset()`` for the GCS link and after a tick), as the UDP loop does, and must equal
``released()``, ``paced()``, ``bool(gated())`` and ``bool(waiting())``. Negative control: a
tracker that is only reset per tick (never updated per datagram) disagrees somewhere.
"""

from __future__ import annotations

import random
from dataclasses import replace

import pytest
from sitl_testlib import Client, lockstep_config

from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M


def _fleet() -> SitlCore:
    base = lockstep_config(4, "ardupilot", start_barrier_s=0.5, start_barrier_timeout_s=1.0)
    vehicles = list(base.vehicles)
    vehicles[3] = replace(vehicles[3], lockstep=False)  # a plain client's vehicle
    cfg: SitlConfig = replace(base, vehicles=tuple(vehicles))
    return SitlCore(cfg)


def _agree(core: SitlCore, gate) -> bool:
    return (
        gate.released == core.released()
        and gate.paced == core.paced()
        and (gate.n_gated > 0) == bool(core.gated())
        and (gate.n_waiting > 0) == bool(core.waiting())
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_gate_tracker_matches_the_core(seed):
    rng = random.Random(seed)
    core = _fleet()
    clients = [Client(core, i) for i in range(4)]
    gcs = Client(core, 0, link="gcs", sysid=254)
    gate = core.gate()
    lazy = core.gate()  # the negative control: reset per tick only
    disagreed = 0
    released_seen = 0
    flying_gated = 0  # gated by velocity control (not the barrier)
    for _ in range(1500):
        i = rng.randrange(4)
        c = clients[i]
        r = rng.random()
        if r < 0.30:
            core.telemetry()
            core.advance(timed_out=not gate.released and gate.n_gated > 0)
            gate.reset()
            lazy.reset()
        elif r < 0.60:
            c.setpoint(rng.uniform(-1, 1), yaw_rate=rng.uniform(-0.5, 0.5))
        elif r < 0.65:
            c.setpoint(0.5, stamp=core.stamp_ms + 5)  # a stale stamp
        elif r < 0.72:
            c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)  # GUIDED
        elif r < 0.79:
            c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
        elif r < 0.85:
            c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 0.2)
        elif r < 0.89:
            value = float(rng.random() < 0.7)
            c.send(M.MAVLink_param_set_message(i + 1, 1, b"SIM_LOCKSTEP", value, 9))
        elif r < 0.92:
            c.command(M.MAV_CMD_DO_SET_MODE, 1, 9)  # LAND
        elif r < 0.95:
            c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)  # forced disarm
        else:  # the shared GCS link: any vehicle (here: all of them)
            gcs.command(M.MAV_CMD_DO_SET_MODE, 1, 4, target=0)
            gate.reset()
            continue
        if r >= 0.30:
            gate.update(i)
        assert _agree(core, gate), f"tick {core.tick}, vehicle {i}, action {r:.2f}"
        disagreed += not _agree(core, lazy)
        released_seen += gate.released
        flying_gated += gate.n_gated > 0 and not gate.at_barrier
    assert released_seen > 0 and flying_gated > 0  # the walk reached gated, released ticks
    assert disagreed > 0  # negative control: without update(i) the answers go stale
