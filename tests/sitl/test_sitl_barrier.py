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


def test_waiting_vehicles_get_the_barrier_sample_again():
    """A sample lost at the barrier must not stall the swarm: the core re-packs the current
    tick's LOCAL_POSITION_NED and ATTITUDE for the vehicles that still owe an answer."""
    core = SitlCore(lockstep_config(2, personality="ardupilot", start_barrier_s=1.0))
    clients = [ardupilot_airborne(core, i) for i in range(2)]
    assert core.resend_to_waiting() == []  # not at the barrier yet
    run_until(core, core.at_barrier)
    clients[0].setpoint(0.2)
    again = core.resend_to_waiting()
    assert [i for i, _ in again] == [1]
    msgs = clients[1].decode(again[0][1])
    assert sorted(m.get_type() for m in msgs) == ["ATTITUDE", "LOCAL_POSITION_NED"]
    assert {m.time_boot_ms for m in msgs} == {1000}
    clients[1].setpoint(0.2)
    assert core.resend_to_waiting() == [] and core.counters["barrier_resends"] == 1


def test_the_server_resends_the_barrier_sample_until_answered():
    """Over UDP: a client that never answers sees the barrier tick's sample more than once."""
    import socket
    import time

    from pymavlink import mavutil

    from sitl_sim.server import BARRIER_RESEND_S, Sitl

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.2)
        cfg = lockstep_config(1, gcs_enabled=False, api_local_port_base=0,
                              api_remote_port_base=sock.getsockname()[1], start_barrier_s=1.0,
                              start_barrier_timeout_s=30.0)  # fmt: skip
        sitl = Sitl(cfg).start()
        mav = mavutil.mavlink.MAVLink(None)
        mav.robust_parsing = True
        seen = 0
        try:
            end = time.monotonic() + 20 * BARRIER_RESEND_S + 10.0
            while seen < 3 and time.monotonic() < end:
                try:
                    data = sock.recv(65535)
                except TimeoutError:
                    continue
                for m in mav.parse_buffer(data) or []:
                    if m.get_type() == "LOCAL_POSITION_NED" and m.time_boot_ms == 1000:
                        seen += 1
            resends = sitl.core.counters["barrier_resends"]
        finally:
            sitl.stop()
    assert seen >= 3 and resends >= 2
