"""The multicopter's limits are each autopilot's own parameters (swarm_common.autopilot_limits):
defaults from the autopilots' sources (docs/sitl.md), the scenario's limits written into them,
and PARAM_SET over real UDP changing what the vehicle flies from the next tick."""

from __future__ import annotations

import itertools
import math

import pytest
from sitl_testlib import UdpVehicle

from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.personality import PERSONALITY
from swarm_common.autopilot_limits import (
    GRAVITY_M_S2,
    LIMIT_RULES,
    PLANT_PARAMS,
    params_for_limits,
    resolve_limits,
)
from swarm_common.vehicle import VehicleLimits

pytestmark = pytest.mark.timeout(120)


def test_the_defaults_give_each_autopilots_limits():
    ap = resolve_limits("ardupilot", VehicleLimits())
    assert ap.velocity_lag_s == 0.15  # ATC_INPUT_TC
    assert math.isinf(ap.max_yaw_rate_rad_s)  # ATC_RATE_Y_MAX = 0: no limit
    assert math.isinf(ap.max_speed_m_s)  # no parameter limits a GUIDED velocity setpoint
    px4 = resolve_limits("px4", VehicleLimits())
    assert px4.max_speed_m_s == 12.0  # MPC_XY_VEL_MAX
    assert px4.velocity_lag_s == pytest.approx((1 + 0.2) / 1.8)  # MPC_XY_VEL_D_ACC, _P_ACC
    assert px4.max_yaw_rate_rad_s == pytest.approx(math.radians(200.0))  # MC_YAWRATE_MAX
    if hasattr(VehicleLimits(), "max_accel_m_s2"):
        assert ap.max_accel_m_s2 == pytest.approx(2.5)  # WPNAV_ACCEL 250 cm/s/s
        assert ap.max_jerk_m_s3 == 5.0  # PSC_JERK_XY
        assert px4.max_accel_m_s2 == pytest.approx(GRAVITY_M_S2)  # tan(MPC_TILTMAX_AIR 45°)


def test_every_rule_names_a_parameter_of_its_personality_with_the_sources_type():
    for name, rules in LIMIT_RULES.items():
        p = PERSONALITY[name]
        for r in rules:
            for param in r.params:
                assert param in PLANT_PARAMS[name] and param in p.params
    for name, table in PLANT_PARAMS.items():
        for param, (default, _, _) in table.items():
            assert PERSONALITY[name].params[param][0] == default


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_scenario_limits_show_up_as_the_parameters_and_round_trip(personality):
    given = VehicleLimits(max_speed_m_s=5.0, max_yaw_rate_rad_s=1.5, velocity_lag_s=0.6)
    cfg = SitlConfig.fleet(1, personality, frame="multicopter", limits=given)
    v = SitlCore(cfg).vehicles[0]
    lim = v.limits
    assert lim.velocity_lag_s == pytest.approx(0.6) and lim.max_yaw_rate_rad_s == pytest.approx(1.5)
    assert lim.max_speed_m_s == pytest.approx(5.0)
    expect = params_for_limits(personality, given)
    assert all(v.params[n] == x for n, x in expect.items())
    if personality == "px4":
        assert v.params["MPC_XY_VEL_MAX"] == 5.0
        assert v.params["MC_YAWRATE_MAX"] == pytest.approx(math.degrees(1.5))
        assert v.params["MPC_XY_VEL_P_ACC"] == pytest.approx(1.2 / 0.6)
    else:
        assert v.params["ATC_INPUT_TC"] == 0.6
        assert v.params["ATC_RATE_Y_MAX"] == pytest.approx(math.degrees(1.5))
    # the unicycle (the paper's plant) keeps the scenario's limits, parameters at defaults
    u = SitlCore(SitlConfig.fleet(1, personality, frame="unicycle", limits=given)).vehicles[0]
    assert u.limits == given
    assert all(u.params[n] == d for n, (d, _, _) in PLANT_PARAMS[personality].items())


def _first_order_tau(samples, dt, v_final):
    """Time (s) the velocity first reaches 63.2 % of ``v_final``."""
    for k, v in enumerate(samples):
        if v >= (1 - math.exp(-1)) * v_final:
            return k * dt
    return math.inf


def test_param_set_max_speed_over_udp_caps_the_velocity_step():
    """PX4: MPC_XY_VEL_MAX 12 -> 1.5 m/s by PARAM_SET (echoed exactly); a 0 -> 3 m/s north
    step then approaches 1.5 m/s, where the same step before the PARAM_SET passed 2.5 m/s."""
    with UdpVehicle("px4", frame="multicopter", dt_s=0.005) as uv:
        uv.airborne()
        before = [m.vx for m, *_ in uv.steps(600, vn=3.0)]  # 3 s
        uv.steps(400)  # back to rest
        assert uv.param_set("MPC_XY_VEL_MAX", 1.5) == 1.5
        after = [m.vx for m, *_ in uv.steps(600, vn=3.0)]
    assert max(before) > 2.5  # negative control: no 1.5 m/s limit before
    assert max(after) <= 1.5 + 1e-6  # the cap: the lag approaches it from below
    assert after[-1] == pytest.approx(1.5 * (1 - math.exp(-3.0 / (1.2 / 1.8))), abs=2e-3)


def test_param_set_velocity_loop_gain_over_udp_changes_the_lag():
    """PX4: MPC_XY_VEL_P_ACC 1.8 -> 4.8 (τ = (1 + D)/P: 0.667 -> 0.25 s); the measured 63 %
    rise time of a 0 -> 1 m/s step follows (the tilt limit, 9.8 m/s², does not bind)."""
    dt = 0.005
    with UdpVehicle("px4", frame="multicopter", dt_s=dt) as uv:
        uv.airborne()
        first = [m.vx for m, *_ in uv.steps(600, vn=1.0)]
        uv.steps(600)
        uv.param_set("MPC_XY_VEL_P_ACC", 4.8)
        second = [m.vx for m, *_ in uv.steps(600, vn=1.0)]
    # the setpoint answering tick k acts on step k (sample k+1): one tick of offset
    for samples, tau in ((first, 1.2 / 1.8), (second, 0.25)):
        assert _first_order_tau(samples, dt, 1.0) == pytest.approx(tau + dt, abs=2 * dt)


def _ramp(samples, dt):
    """(the steepest velocity slope m/s², the largest change of slope per s m/s³) of vx."""
    acc = [(b - a) / dt for a, b in itertools.pairwise(samples)]
    jerk = [(b - a) / dt for a, b in itertools.pairwise(acc)]
    return max(acc), max(jerk)


def test_param_set_acceleration_and_jerk_limits_over_udp_change_the_ramp():
    """ArduPilot: a 0 -> 3 m/s north step ramps at WPNAV_ACCEL (250 cm/s/s: 2.5 m/s²) with
    the acceleration growing at PSC_JERK_XY (5 m/s³); after PARAM_SET WPNAV_ACCEL 100 and
    PSC_JERK_XY 2 (echoed exactly) the same step ramps at 1 m/s², its slope growing at 2."""
    dt = 0.005
    with UdpVehicle("ardupilot", frame="multicopter", dt_s=dt) as uv:
        uv.airborne()
        uv.steps(200)
        before = [m.vx for m, *_ in uv.steps(800, vn=3.0)]
        uv.steps(1200)  # back to rest
        assert uv.param_set("WPNAV_ACCEL", 100.0) == 100.0
        assert uv.param_set("PSC_JERK_XY", 2.0) == 2.0
        after = [m.vx for m, *_ in uv.steps(1400, vn=3.0)]
    # LOCAL_POSITION_NED.vx is a float32: slopes to 1e-3, their changes to ~1 %
    acc0, jerk0 = _ramp(before, dt)
    acc1, jerk1 = _ramp(after, dt)
    assert acc0 == pytest.approx(2.5, abs=0.02) and acc1 == pytest.approx(1.0, abs=0.02)
    assert jerk0 == pytest.approx(5.0, rel=0.1) and jerk1 == pytest.approx(2.0, rel=0.1)
    assert before[-1] == pytest.approx(3.0, abs=0.01) and after[-1] == pytest.approx(3.0, abs=0.05)
