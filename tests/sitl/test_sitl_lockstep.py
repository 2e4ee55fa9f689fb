"""Lock-step gate, plant parity with swarm_common.vehicle.step, wind epoch and wind at run time."""

from __future__ import annotations

import numpy as np
import pytest
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, px4_offboard

from sitl_sim.core import SitlCore
from sitl_sim.mav import M, stamp_ms
from swarm_common.vehicle import initial_state, step
from swarm_common.wind import Wind, WindSpec

PAPER = WindSpec(kind="paper")


def _fly(core, client, commands):
    """Lock-step loop like an agent: read telemetry, answer with the stamp, advance."""
    seen = []
    for v, w in commands:
        tel = client.telemetry()
        seen.append(tel)
        client.setpoint(v, yaw_rate=-w)
        assert core.released()
        core.advance()
    return seen


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.parametrize("wind", [WindSpec(kind="none"), PAPER])
def test_plant_matches_vehicle_step_bit_for_bit(personality, wind):
    core = SitlCore(lockstep_config(1, personality, wind=wind))
    c = ardupilot_airborne(core) if personality == "ardupilot" else px4_offboard(core)
    v0 = core.vehicles[0]
    for msg_id in (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, M.MAVLINK_MSG_ID_ATTITUDE):
        assert c.command(M.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 5000)[0] == 0
    pose0 = core.state.pose.copy()
    rng = np.random.default_rng(1)
    cmds = [(float(a), float(b)) for a, b in rng.uniform(-1, 1, size=(50, 2))]
    _fly(core, c, cmds)
    # the model's prediction from the wire values (float32 v and yaw rate)
    ref = initial_state(pose0)
    wref = Wind.build(wind, 1, core.dt_s, ids=(0,))
    for k, (v, w) in enumerate(cmds):
        u = np.array([[float(np.float32(v)), -float(np.float32(-w))]])
        ref = step(ref, u, wref.at(k), core.dt_s)
    assert np.array_equal(core.state.pose, ref.pose)
    assert v0.epoch_tick is not None
    # telemetry carries the float32 of that state with the tick's stamp
    tel = {m.get_type(): m for m in c.telemetry()}
    lpn = tel["LOCAL_POSITION_NED"]
    assert lpn.time_boot_ms == core.stamp_ms
    assert np.float32(lpn.x) == np.float32(ref.pose[0, 1])
    assert np.float32(lpn.y) == np.float32(ref.pose[0, 0])


def test_disturbance_applied_and_negative_control():
    """Same commands with and without wind: the paper's wind moves the vehicle visibly."""
    finals = {}
    winds = {
        "none": WindSpec(kind="none"),
        "const": WindSpec(kind="constant", mean=(0.5, 0.0)),
        "paper": PAPER,
    }
    for name, wind in winds.items():
        core = SitlCore(lockstep_config(1, wind=wind))
        c = ardupilot_airborne(core)
        _fly(core, c, [(1.0, 0.0)] * 200)
        finals[name] = core.state.pose[0].copy()
    # negative control: no wind, exactly the commanded 1 m/s for 1 s
    assert abs(finals["none"][0] - 1.0) < 1e-9 and finals["none"][2] == 0.0
    # d1 = 0.5 m/s along the heading: 0.5 m further
    assert abs(finals["const"][0] - 1.5) < 1e-9
    # the paper's d2 ≈ 2 rad/s turns the vehicle (heading ≈ 2 rad after 1 s)
    assert finals["paper"][2] > 1.5


def test_no_drift_before_control_and_epoch_starts_at_first_setpoint():
    core = SitlCore(lockstep_config(1, wind=PAPER))
    c = ardupilot_airborne(core)
    pose_hover = core.state.pose.copy()
    for _ in range(100):  # hovering in GUIDED with wind: no drift
        core.telemetry()
        core.advance()
    assert np.array_equal(core.state.pose, pose_hover)
    n0 = core.tick
    c.setpoint(0.0)
    core.advance()
    v = core.vehicles[0]
    assert v.epoch_tick == n0 and v.last_k == 0


def test_wind_epoch_boot():
    core = SitlCore(lockstep_config(1, wind=PAPER, wind_epoch="boot"))
    c = ardupilot_airborne(core)
    n0 = core.tick
    c.setpoint(0.0)
    core.advance()
    assert core.vehicles[0].last_k == n0 > 0


def test_gate_waits_for_every_vehicle_and_counts_stale_stamps():
    core = SitlCore(lockstep_config(3))
    clients = [ardupilot_airborne(core, i) for i in range(3)]
    assert core.gated() == []  # hovering after takeoff: nobody gated yet
    for cl in clients:
        cl.setpoint(0.5)
    assert core.gated() == [0, 1, 2] and core.released()
    core.advance()
    clients[0].setpoint(0.5)
    clients[1].setpoint(0.5, stamp=core.stamp_ms - 5)  # stale stamp: command only
    assert core.waiting() == [1, 2] and not core.released()
    assert core.vehicles[1].counters["sp_stale_stamp"] == 1
    assert core.vehicles[1].cmd == (0.5, 0.0)
    clients[1].setpoint(0.5)
    clients[2].setpoint(0.5)
    assert core.released()


def test_timeout_counts_and_drop_after():
    core = SitlCore(lockstep_config(1, lockstep_drop_after=3))
    c = ardupilot_airborne(core)
    c.setpoint(1.0)
    core.advance()
    for _ in range(3):
        assert core.gated() == [0]
        core.advance(timed_out=True)
    assert core.counters["lockstep_timeouts"] == 3
    assert core.vehicles[0].counters["lockstep_missed"] == 3
    assert core.gated() == []  # no longer waited for ...
    c.setpoint(1.0, stamp=0)
    assert core.gated() == [0]  # ... until it sends again


def test_stamp_is_rounded_tick_time():
    assert stamp_ms(3, 0.005) == 15
    core = SitlCore(lockstep_config(1))
    for _ in range(7):
        core.advance()
    assert core.stamp_ms == 35 and core.t_us == 35_000


def test_param_set_wind_at_run_time():
    core = SitlCore(lockstep_config(1))
    c = ardupilot_airborne(core)
    for name, value in (("SIM_WIND_TYPE", 3.0), ("SIM_WIND_D1", 0.5), ("SIM_WIND_D2", 0.25)):
        r = c.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, 9))
        assert r[0].get_type() == "PARAM_VALUE" and r[0].param_value == value
    c.setpoint(0.0)
    core.advance()
    v = core.vehicles[0]
    assert np.allclose(core.last_increment[0], [0.5 * 0.005, 0.0, 0.25 * 0.005])
    assert v.wind.spec.kind == "constant"
    c.send(M.MAVLink_param_set_message(1, 1, b"SIM_WIND_TYPE", -1.0, 9))
    assert v.wind.spec.kind == "none"  # back to the scenario's wind


def test_velocity_lag_and_limits_per_vehicle():
    from sitl_sim.config import SitlConfig, VehicleConfig
    from swarm_common.vehicle import VehicleLimits

    lim = VehicleLimits(max_speed_m_s=0.5, velocity_lag_s=0.1)
    cfg = SitlConfig(
        vehicles=(
            VehicleConfig(frame="unicycle"),
            VehicleConfig(pose=(5.0, 0.0, 0.0), limits=lim, frame="unicycle"),
        ),
        start_unix_s=0.0,
    )
    core = SitlCore(cfg)
    cl = [ardupilot_airborne(core, i) for i in range(2)]
    for _ in range(20):
        for c in cl:
            c.setpoint(2.0)
        core.advance()
    vel = core.state.vel
    assert vel[0, 0] == 2.0
    assert 0.0 < vel[1, 0] < 0.5


def test_other_tick_setpoint_in_hover_does_not_gate_until_applied():
    core = SitlCore(lockstep_config(1, "px4"))
    c = Client(core)
    c.setpoint(1.0)  # PX4 in Hold, disarmed: stored for the OFFBOARD stream check only
    assert core.gated() == [] and core.vehicles[0].counters["sp_not_applied"] == 1
