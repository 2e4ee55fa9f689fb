"""Frame "rotorpy": one rigid-body quadrotor (rotorpy's Multirotor + SE3Control) flown over real
MAVLink UDP in lock-step through a velocity step and a yaw-rate step, with the same
personality and guidance as the multicopter frame (swarm_common.rotorpy_plant)."""

from __future__ import annotations

import math

import pytest
from sitl_testlib import UdpVehicle

pytestmark = pytest.mark.timeout(300)
DT = 0.005


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_rotorpy_vehicle_flies_a_velocity_step_and_a_yaw_rate_step(personality):
    pytest.importorskip("rotorpy", reason="frame 'rotorpy' needs the extra swarm-ctl[rotorpy]")
    with UdpVehicle(personality, frame="rotorpy", dt_s=DT) as uv:
        uv.airborne()
        hold = uv.steps(200)  # 1 s at rest after the climb
        step = uv.steps(600, vn=2.0)  # 0 -> 2 m/s north for 3 s
        turn = uv.steps(400, vn=0.0, yaw_rate=-0.5)  # 0.5 rad/s counter-clockwise (NED cw +)
    assert all(abs(m.vx) < 0.05 for m, *_ in hold[100:]), [m.vx for m, *_ in hold]
    vx = [m.vx for m, *_ in step]
    assert vx[-1] == pytest.approx(2.0, abs=0.05)  # SE3 tracks the integrated reference
    t0 = step[0][0].time_boot_ms  # the tick the first step setpoint answers
    first = next(m for m, *_ in step if m.vx >= 2.0 * (1 - math.exp(-1)))
    rise = (first.time_boot_ms - t0) / 1000.0
    assert 0.1 < rise < 0.6, (rise, vx[:200:10])  # neither instant nor sluggish
    assert max(abs(m.vy) for m, *_ in step) < 0.05  # no sideways excursion
    assert max(vx) < 2.0 * 1.35  # SE3's overshoot on a ramp reference stays bounded
    rates = [r for _, _, r in turn if math.isfinite(r)]
    assert rates[-1] == pytest.approx(-0.5, abs=0.02)  # ATTITUDE.yawspeed, cw positive
    assert abs(turn[-1][0].z + 0.5) < 1e-3  # altitude held by the SITL at 0.5 m


def test_rotorpy_frame_without_the_extra_is_one_line_naming_it(monkeypatch):
    import sys

    from sitl_sim.config import ConfigError, SitlConfig, validate

    for name in [n for n in sys.modules if n == "rotorpy" or n.startswith("rotorpy.")]:
        monkeypatch.delitem(sys.modules, name)
    monkeypatch.setitem(sys.modules, "rotorpy", None)  # as if not installed
    monkeypatch.delitem(sys.modules, "swarm_common.rotorpy_plant", raising=False)
    with pytest.raises(ConfigError, match=r"pip install 'swarm-ctl\[rotorpy\]'"):
        validate(SitlConfig.fleet(1, "ardupilot", frame="rotorpy"))
