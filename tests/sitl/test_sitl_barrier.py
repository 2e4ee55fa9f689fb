"""The start barrier: every vehicle starts velocity control in the same tick, deterministically."""

from __future__ import annotations

import numpy as np
from sitl_testlib import ardupilot_airborne, lockstep_config, px4_airborne, run_until

from sitl_sim.config import ConfigError, config_from_dict
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from swarm_common.wind import WindSpec


def test_barrier_holds_the_clock_until_every_vehicle_answers():
    core = SitlCore(lockstep_config(3, personality="ardupilot", wind=WindSpec(kind="paper"),
                                    start_barrier_s=2.0))  # fmt: skip
    clients = [ardupilot_airborne(core, i) for i in range(3)]
    run_until(core, core.at_barrier)
    assert core.tick == 400 and core.gated() == [0, 1, 2] and not core.released()
    poses = core.state.pose.copy()
    clients[0].setpoint(0.5)
    clients[2].setpoint(0.5)
    assert core.waiting() == [1] and not core.released()
    clients[1].setpoint(0.5)
    assert core.released()
    core.advance()
    # every vehicle started in the barrier tick: same wind index, moved from the held pose
    assert [v.last_k for v in core.vehicles] == [0, 0, 0]
    assert np.all(core.state.pose[:, 0] != poses[:, 0])
    # after the barrier the ordinary gate applies (all three are now velocity controlled)
    assert core.gated() == [0, 1, 2]


def test_barrier_includes_vehicles_not_yet_under_velocity_control():
    """A PX4 vehicle hovering in AUTO.LOITER is waited for; its OFFBOARD switch at the barrier
    tick followed by its stamped setpoint releases the tick."""
    core = SitlCore(lockstep_config(2, personality="px4", start_barrier_s=3.0))
    c0 = px4_airborne(core, 0)
    c1 = px4_airborne(core, 1)
    while not core.at_barrier():
        c0.setpoint(0.0, stamp=0)  # keep-alive stream, not stamped for a tick
        c1.setpoint(0.0, stamp=0)
        core.telemetry()
        core.advance()
    assert sorted(core.waiting()) == [0, 1]
    for c in (c0, c1):
        assert c.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0)[0] == M.MAV_RESULT_ACCEPTED
        c.setpoint(0.3)
    assert core.released()
    core.advance()
    assert [v.last_k for v in core.vehicles] == [0, 0]


def test_barrier_timeout_is_counted_and_config_is_checked():
    core = SitlCore(lockstep_config(1, start_barrier_s=0.01))
    run_until(core, core.at_barrier)
    core.advance(timed_out=True)
    assert core.counters["barrier_timeouts"] == 1 and not core.at_barrier()
    cfg = config_from_dict({"sitl": {"start_barrier_s": 4.0, "start_barrier_timeout_s": 9.0}})
    assert cfg.start_barrier_s == 4.0 and cfg.start_barrier_timeout_s == 9.0
    assert config_from_dict({"sitl": {"start_barrier_s": -1.0}}).start_barrier_s is None
    try:
        config_from_dict({"sitl": {"start_barrier_timeout_s": 0}})
    except ConfigError as exc:
        assert "start_barrier_timeout_s" in str(exc)
    else:
        raise AssertionError("expected a ConfigError")
