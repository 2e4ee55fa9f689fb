"""The clock: free-running by default (a plain client never stalls it), lock-step as a contract
a vehicle's client opts into, and both kinds of client on one simulator."""

from __future__ import annotations

import time

import pytest
from pymavlink import mavutil
from sitl_testlib import ardupilot_airborne, lockstep_config

from sitl_sim.config import SitlConfig, VehicleConfig, config_from_dict
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from sitl_sim.server import Sitl


def test_default_clock_is_free_running_and_nobody_is_gated():
    cfg = SitlConfig()
    assert cfg.clock == "free" and not SitlCore(cfg).lockstep
    core = SitlCore(SitlConfig.fleet(1, start_unix_s=1.7e9))
    c = ardupilot_airborne(core)
    c.setpoint(1.0)  # a plain client flying by velocity
    v = core.vehicles[0]
    assert v.velocity_controlled and not v.gated and core.gated() == []
    assert not core.released() and core.paced()  # the wall clock paces it, nobody holds it


def test_lockstep_opt_in_per_vehicle_and_both_kinds_at_once():
    """Vehicle 0's client opted in (an agent), vehicle 1's did not (e.g. MAVSDK): only vehicle 0
    holds the clock; vehicle 1 being armed keeps the ticks on the wall-clock pace."""
    cfg = SitlConfig(
        vehicles=(VehicleConfig(lockstep=True), VehicleConfig(pose=(5.0, 0.0, 0.0))),
        start_unix_s=1.7e9,
    )
    core = SitlCore(cfg)
    agent, plain = ardupilot_airborne(core, 0), ardupilot_airborne(core, 1)
    agent.setpoint(1.0)
    plain.setpoint(1.0, stamp=0)  # a plain client's stamp means nothing
    assert core.gated() == [0]
    assert core.released()  # vehicle 0 answered the current tick; vehicle 1 is not waited for
    assert core.paced()
    core.telemetry()
    core.advance()
    assert not core.released()  # the next tick waits for vehicle 0 only
    assert core.waiting() == [0]


def test_sim_lockstep_parameter_opts_in_at_run_time():
    core = SitlCore(SitlConfig.fleet(1, start_unix_s=1.7e9))
    c = ardupilot_airborne(core)
    c.setpoint(1.0)
    assert core.gated() == []
    replies = c.send(M.MAVLink_param_set_message(1, 1, b"SIM_LOCKSTEP", 1.0, 9))
    assert replies[0].param_id == "SIM_LOCKSTEP" and replies[0].param_value == 1.0
    c.setpoint(1.0)
    assert core.gated() == [0] and core.released() and not core.paced()
    c.send(M.MAVLink_param_set_message(1, 1, b"SIM_LOCKSTEP", 0.0, 9))
    assert core.gated() == []


def test_lockstep_clock_opts_every_vehicle_in_and_toml_per_vehicle_flag():
    core = SitlCore(lockstep_config(2))
    assert all(v.lockstep for v in core.vehicles)
    cfg = config_from_dict({"sitl": {"vehicle": [{"lockstep": True}, {}]}})
    assert [v.opted_into_lockstep(cfg.clock) for v in cfg.vehicles] == [True, False]
    with pytest.raises(ValueError, match=r"sitl.vehicle\[0\].lockstep = 'yes': expected true"):
        config_from_dict({"sitl": {"vehicle": [{"lockstep": "yes"}]}})


@pytest.mark.timeout(30)
def test_plain_client_streaming_velocity_does_not_stall_the_clock():
    """The issue's freeze: a pymavlink script streaming velocity at 20 Hz once held the default
    clock at ~2 % of real time. Free-running, simulated time keeps up with the wall clock."""
    conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255)
    port = conn.port.getsockname()[1]
    cfg = SitlConfig.fleet(1, api_local_port_base=0, api_remote_port_base=port, gcs_enabled=False)
    sitl = Sitl(cfg).start()
    try:
        assert conn.wait_heartbeat(timeout=5)
        for command, p in ((176, (1, 4)), (400, (1,)), (22, (0, 0, 0, 0, 0, 0, 0.2))):
            p = [*p, *([0.0] * (7 - len(p)))]
            conn.mav.command_long_send(1, 1, command, 0, *p)
            ack = conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=5)
            assert ack is not None and ack.result == 0
        m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        while m.z > -0.2 + 1e-6:
            m = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=5)
        t0_sim, t0_wall = m.time_boot_ms, time.monotonic()
        next_send = t0_wall
        while time.monotonic() - t0_wall < 1.5:
            if time.monotonic() >= next_send:  # 20 Hz, stamped with nothing in particular
                conn.mav.set_position_target_local_ned_send(
                    0, 1, 1, 8, 1479, 0, 0, 0, 1.0, 0, 0, 0, 0, 0, 0, 0.0
                )
                next_send += 0.05
            got = conn.recv_match(type="LOCAL_POSITION_NED", blocking=True, timeout=0.05)
            m = got or m
        wall_s = time.monotonic() - t0_wall
        sim_s = (m.time_boot_ms - t0_sim) / 1000.0
        assert sitl.core.vehicles[0].velocity_controlled  # premise: flown by velocity
        # was 0.02 x; about 1 x here, ~0.5 x at load 20 on 2 cores (the loop resyncs when late)
        assert sim_s > 0.2 * wall_s, (sim_s, wall_s)
        assert sitl.core.counters["lockstep_timeouts"] == 0
    finally:
        sitl.stop()
        conn.close()
