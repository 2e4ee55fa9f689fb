"""The multicopter frame (the default of plain sitl-sim): what ArduCopter GUIDED / PX4 OFFBOARD
give a client, below the socket. The unicycle frame stays the paper's exact plant
(tests/sitl/test_sitl_lockstep.py, tests/sitl/test_sitl_udp.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from sitl_testlib import Client, run_until

from sitl_sim import multicopter as mc
from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from swarm_common import multicopter as plant
from swarm_common.wind import WindSpec

LOCAL, BODY, LOCAL_OFFSET, BODY_OFFSET = 1, 8, 7, 9
VEL = 0b0000_1101_1100_0111  # velocity only (yaw, yaw rate ignored): 3527
VEL_YAWRATE = 0b0000_0101_1100_0111  # 1479
POS = 0b0000_1101_1111_1000  # position only: 3576
POS_YAW = 0b0000_1001_1111_1000  # position + yaw: 2552
HOME = (47.397742, 8.545594, 488.0)


def airborne(personality="ardupilot", heading=0.0, wind=None, alt=5.0):
    cfg = SitlConfig.fleet(1, personality, poses=[(0.0, 0.0, heading)], start_unix_s=1.7e9,
                           wind=wind)  # fmt: skip
    core = SitlCore(cfg)
    c = Client(core)
    v = core.vehicles[0]
    if personality == "ardupilot":
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)[0] == 0
    else:
        v.params["MIS_TAKEOFF_ALT"] = alt
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)[0] == 0
    run_until(core, lambda: v.in_air and not v.takeoff_active and v.alt_m >= alt - 1e-6)
    if personality == "px4":  # stream, then OFFBOARD (PX4's rule)
        for _ in range(100):
            c.setpoint(0.0, frame=LOCAL, mask=VEL)
            core.advance()
        assert c.command(M.MAV_CMD_DO_SET_MODE, 129, 6)[0] == 0
    return core, c, v


def fly(core, c, seconds, **sp):
    """Stream one setpoint at 20 Hz for ``seconds`` of simulated time."""
    every = round(0.05 / core.dt_s)
    for k in range(round(seconds / core.dt_s)):
        if k % every == 0:
            c.setpoint(**sp)
        core.telemetry()
        core.advance()


def xy(core):
    x, y, th = core.state.pose[0].tolist()
    return x, y, th


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
@pytest.mark.parametrize("heading", [0.0, 2.0, -2.5])
def test_local_ned_velocity_moves_north_whatever_the_heading(personality, heading):
    core, c, v = airborne(personality, heading)
    x0, y0, th0 = xy(core)
    fly(core, c, 3.0, vx=2.0, frame=LOCAL, mask=VEL)
    x, y, th = xy(core)
    # the personality's limits (ArduCopter: τ 0.15 s, 2.5 m/s², 5 m/s³; PX4: τ 0.667 s) from
    # rest, stepped by the plant itself: the SITL adds nothing but the frame
    st, _ = _run_plant(v.mc_params, (0.0, 2.0), (0.0, 0.0), 3.0)
    assert y - y0 == pytest.approx(st.pose[0, 1], abs=0.02) and abs(x - x0) < 1e-9
    assert th == pytest.approx(th0)  # yaw held (yaw and yaw rate ignored)


def test_body_velocity_forward_and_sideways_and_yaw_rate():
    core, c, _ = airborne("ardupilot", heading=0.0)  # facing east
    fly(core, c, 3.0, vx=0.0, vy=1.0, frame=BODY, mask=VEL)  # right of east = south
    x, y, _ = xy(core)
    assert y < -2.0 and abs(x) < 1e-9
    fly(core, c, 2.0, vx=0.0, frame=BODY, mask=VEL_YAWRATE, yaw_rate=0.5)  # cw 0.5 rad/s
    assert xy(core)[2] == pytest.approx(-1.0, abs=1e-6)  # paper θ: ccw, so −0.5 · 2 s


def test_position_targets_absolute_offset_and_yaw():
    core, c, v = airborne("ardupilot")
    c.send(M.MAVLink_set_position_target_local_ned_message(
        core.stamp_ms, 1, 1, LOCAL, POS_YAW, 10.0, -4.0, -8.0, 0, 0, 0, 0, 0, 0, math.pi, 0))  # fmt: skip
    run_until(core, lambda: math.hypot(xy(core)[0] + 4.0, xy(core)[1] - 10.0) < 0.05, 8000)
    run_until(core, lambda: abs(v.alt_m - 8.0) < 0.01, 4000)  # z = −8 m: 8 m up
    assert abs(math.remainder(xy(core)[2] - (math.pi / 2 - math.pi), 2 * math.pi)) < 1e-3
    x0, y0, _ = xy(core)
    c.send(M.MAVLink_set_position_target_local_ned_message(
        core.stamp_ms, 1, 1, BODY_OFFSET, POS, 3.0, 0.0, 0.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    run_until(core, lambda: math.hypot(xy(core)[0] - x0, xy(core)[1] - y0 + 3.0) < 0.05, 8000)
    # facing south (yaw π): 3 m "forward" is 3 m south


def test_global_int_goto_speed_and_condition_yaw():
    core, c, v = airborne("ardupilot")
    lat = HOME[0] + 20.0 / 111_320.0
    c.send(M.MAVLink_set_position_target_global_int_message(
        core.stamp_ms, 1, 1, M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, POS, round(lat * 1e7),
        round(HOME[1] * 1e7), 5.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
    assert c.command(M.MAV_CMD_DO_CHANGE_SPEED, 1, 2.0, -1)[0] == 0
    speeds = []
    for _ in range(round(4.0 / core.dt_s)):
        core.telemetry()
        core.advance()
        speeds.append(math.hypot(*v.mc_vel))
    assert max(speeds) == pytest.approx(2.0, abs=0.01)  # DO_CHANGE_SPEED caps the cruise
    run_until(core, lambda: abs(xy(core)[1] - 20.0) < 0.05, 8000)
    assert c.command(M.MAV_CMD_CONDITION_YAW, 90.0, 30.0, 1, 0)[0] == 0  # face east
    run_until(core, lambda: abs(xy(core)[2]) < 1e-3, 4000)


def test_setpoint_masks_and_frames_that_are_refused():
    _, c, v = airborne("px4")
    before = dict(v.counters)
    c.setpoint(1.0, frame=LOCAL, mask=0b0000_1101_1100_0110)  # x position alone: partial
    c.setpoint(1.0, frame=LOCAL, mask=0b0000_1101_1111_1111)  # neither position nor velocity
    c.setpoint(1.0, frame=LOCAL_OFFSET, mask=VEL)  # PX4: no LOCAL_OFFSET_NED
    d = {k: v.counters[k] - before.get(k, 0) for k in v.counters}
    assert d.get("sp_unsupported_mask") == 2 and d.get("sp_bad_frame") == 1


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_wind_is_air_velocity_with_negative_control(personality):
    """A 4 m/s east wind: with the vehicle holding a velocity of 0 it drifts east at
    τ/τ_d · 4 m/s (a proportional velocity loop); still air: no drift at all."""
    wind = WindSpec(kind="constant", mean=(4.0, 0.0))  # channels: (east, north) m/s
    drift = {}
    for name, w in (("wind", wind), ("still", None)):
        core, c, v = airborne(personality, wind=w)
        x0, y0, _ = xy(core)
        fly(core, c, 4.0, vx=0.0, frame=LOCAL, mask=VEL)
        drift[name] = (xy(core)[0] - x0, xy(core)[1] - y0)
    lag, tau_d = v.limits.velocity_lag_s, plant.DRAG_TIME_S
    assert drift["wind"][0] > 0.8 * 4.0 * lag / tau_d * 4.0  # east, at ~0.4 m/s
    assert abs(drift["wind"][1]) < 1e-9
    assert drift["still"] == (0.0, 0.0)


def _run_plant(p, v_des, wind, seconds, dt=0.005, w=0.0, n=1):
    st = plant.initial_state(np.zeros((n, 3)))
    traj = []
    for _ in range(round(seconds / dt)):
        st = plant.step(st, np.broadcast_to(v_des, (n, 2)), np.full(n, w),
                        np.broadcast_to(wind, (n, 2)), dt, p)  # fmt: skip
        traj.append(st.vel[0].copy())
    return st, np.array(traj)


@pytest.mark.parametrize("lag", [0.1, 0.3, 1.0])
def test_plant_step_response_is_the_exact_first_order_lag(lag):
    """V(t) = v_des (1 − e^(−t/τ)) at every tick, to rounding; the position is its sum."""
    p = plant.MulticopterParams(velocity_lag_s=lag)
    dt = 0.005
    st, traj = _run_plant(p, (2.0, -1.0), (0.0, 0.0), 2.0, dt)
    t = dt * np.arange(1, traj.shape[0] + 1)
    expect = np.outer(1.0 - np.exp(-t / lag), [2.0, -1.0])
    assert np.max(np.abs(traj - expect)) < 1e-12
    assert st.pose[0, :2] == pytest.approx(dt * traj.sum(axis=0), abs=1e-12)


def test_plant_steady_wind_offset_is_lag_over_drag_time():
    """Still command, steady air velocity w: the ground velocity settles at (τ/τ_d) w."""
    p = plant.MulticopterParams(velocity_lag_s=0.6, drag_time_s=3.0)
    _, traj = _run_plant(p, (0.0, 0.0), (4.0, -2.0), 10.0)
    np.testing.assert_allclose(traj[-1], (0.6 / 3.0) * np.array([4.0, -2.0]), atol=1e-9)


def test_plant_acceleration_limit_ramps_then_the_lag_takes_over():
    """a_max = 1 m/s² on a 3 m/s step: V = a_max t while the lag asks for more (its initial
    demand is 3/τ = 10 m/s²), then the exact lag from where the ramp meets it."""
    p = plant.MulticopterParams(velocity_lag_s=0.3, max_accel_m_s2=1.0)
    dt = 0.005
    _, traj = _run_plant(p, (3.0, 0.0), (0.0, 0.0), 6.0, dt)
    t = dt * np.arange(1, traj.shape[0] + 1)
    ramp = t < 2.5  # the lag's demand (3 − V)/τ ≥ 1 while V ≤ 2.7, i.e. t ≤ 2.7 s
    np.testing.assert_allclose(traj[ramp, 0], t[ramp], atol=1e-9)
    assert np.all(np.diff(traj[:, 0]) <= 1.0 * dt + 1e-12)  # never faster than a_max
    assert traj[-1, 0] == pytest.approx(3.0, abs=1e-3) and np.all(traj[:, 1] == 0.0)
    free, _ = _run_plant(plant.MulticopterParams(velocity_lag_s=0.3), (3.0, 0.0), (0, 0), 0.5)
    assert free.vel[0, 0] > 2.4 > 0.6 > traj[99, 0]  # premise: the limit changed the response


def test_plant_jerk_limit_ramps_the_acceleration():
    """j_max = 2 m/s³: the acceleration grows by at most j_max T per tick from rest."""
    p = plant.MulticopterParams(velocity_lag_s=0.3, max_jerk_m_s3=2.0)
    dt = 0.005
    _, traj = _run_plant(p, (3.0, 0.0), (0.0, 0.0), 3.0, dt)
    acc = np.diff(np.concatenate([[0.0], traj[:, 0]])) / dt
    assert np.all(np.abs(np.diff(np.concatenate([[0.0], acc]))) <= 2.0 * dt + 1e-9)
    t = dt * np.arange(1, 41)
    np.testing.assert_allclose(acc[:40], 2.0 * t, atol=1e-9)  # a = j t while the lag wants more


def test_plant_speed_and_yaw_rate_limits():
    p = plant.MulticopterParams(max_speed_m_s=5.0, max_yaw_rate_rad_s=1.5)
    st, traj = _run_plant(p, (6.0, 8.0), (0.0, 0.0), 5.0, w=-4.0)
    assert np.hypot(*traj[-1]) == pytest.approx(5.0, abs=1e-6)  # 10 m/s asked, 5 flown
    np.testing.assert_allclose(traj[-1], (3.0, 4.0), atol=1e-6)  # direction kept
    assert st.pose[0, 2] == pytest.approx(-1.5 * 5.0)


def test_plant_rows_are_independent_and_body_to_world_follows_ned_yaw():
    """A batch steps each vehicle as it would alone (bit for bit); a body-forward speed at
    heading θ flies along θ."""
    p = plant.MulticopterParams(velocity_lag_s=0.2, max_accel_m_s2=2.0)
    rng = np.random.default_rng(1)
    st = plant.MulticopterState(rng.normal(size=(5, 3)), rng.normal(size=(5, 2)),
                                rng.normal(size=(5, 2)))  # fmt: skip
    v, w, wind = rng.normal(size=(5, 2)), rng.normal(size=5), rng.normal(size=(5, 2))
    both = plant.step(st, v, w, wind, 0.005, p)
    for i in range(5):
        one = plant.step(plant.MulticopterState(st.pose[i:i + 1], st.vel[i:i + 1],
                                                st.acc[i:i + 1]),
                         v[i:i + 1], w[i:i + 1], wind[i:i + 1], 0.005, p)  # fmt: skip
        assert (one.pose == both.pose[i]).all() and (one.vel == both.vel[i]).all()
    th = np.array([0.0, np.pi / 2, 2.5])
    np.testing.assert_allclose(plant.body_to_world(np.full(3, 2.0), th),
                               2.0 * np.stack([np.cos(th), np.sin(th)], axis=1), atol=1e-15)  # fmt: skip


def test_stopping_speed_is_the_braking_distance_inverted():
    """v²/(2a) + v (a/j + τ) = d at v = stopping_speed(d, a, j, τ); no limit without a."""
    for d, a, j, tau in ((15.0, 2.5, 5.0, 0.15), (2.0, 9.8, math.inf, 0.667), (0.0, 1.0, 1.0, 0)):
        v = mc.stopping_speed(d, a, j, tau)
        assert v * v / (2 * a) + v * (a / j + tau) == pytest.approx(d, abs=1e-12)
    assert mc.stopping_speed(3.0, math.inf, 5.0, 0.3) == math.inf


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_a_position_target_is_reached_without_overshoot(personality):
    """A target 15 m north with each autopilot's limits (ArduCopter 2.5 m/s², 5 m/s³, cruise
    WPNAV_SPEED 10 m/s: the braking fits, the overshoot is centimetres; it was 8 m, and rang,
    with the proportional position loop alone). PX4 (τ 0.667 s, cruise 5 m/s) ends on the
    position loop's own damping, ζ = 1/(2 √(K_POS τ)) = 0.61: ~5 % of the last 5 m."""
    core, c, _ = airborne(personality)
    north = []
    for k in range(round(20.0 / core.dt_s)):
        if k % 10 == 0:  # streamed at 20 Hz, as OFFBOARD wants
            c.send(M.MAVLink_set_position_target_local_ned_message(
                core.stamp_ms, 1, 1, LOCAL, POS, 15.0, 0.0, -5.0, 0, 0, 0, 0, 0, 0, 0, 0))  # fmt: skip
        core.telemetry()
        core.advance()
        north.append(xy(core)[1])
    overshoot = {"ardupilot": 0.05, "px4": 1.0}[personality]
    assert max(north) < 15.0 + overshoot and north[-1] == pytest.approx(15.0, abs=0.02)


def test_plant_jerk_limit_settles_without_overshoot():
    """ArduCopter's defaults (τ 0.15 s, 2.5 m/s², 5 m/s³) on a 2 m/s step: the acceleration
    ramps at j, holds a_max, and ramps back to zero in time: V never passes 2 m/s (it
    overshot by 12 % when the jerk limit only clipped the lag's demand), jerk never above j."""
    p = plant.MulticopterParams(velocity_lag_s=0.15, max_accel_m_s2=2.5, max_jerk_m_s3=5.0)
    dt = 0.005
    _, traj = _run_plant(p, (0.0, 2.0), (0.0, 0.0), 4.0, dt)
    v = traj[:, 1]
    acc = np.diff(np.concatenate([[0.0], v])) / dt
    assert v.max() <= 2.0 + 1e-9 and v[-1] == pytest.approx(2.0, abs=1e-9)
    assert np.abs(np.diff(np.concatenate([[0.0], acc]))).max() <= 5.0 * dt + 1e-9
    assert acc.max() == pytest.approx(2.5, abs=1e-9)  # premise: both limits were reached
