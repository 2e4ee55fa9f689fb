"""The vehicle-link contract, for both autopilots and over both links: real UDP against the
SITL server, and the socket-free in-process link to the same SITL core (``backend``).

connect → detect → request_streams(200) → prepare (hover at altitude, no planar motion) →
begin_velocity_control → ~200 lock-step ticks (next_sample / send_velocity with the sample's
stamp) checked against a float64 recomputation of the unicycle from the samples themselves
(within float32 rounding) → hold (no motion) → land (disarmed on the ground). With wind on,
the disturbance shows up in exactly the model's input channels, and the calm model misses.
"""

from __future__ import annotations

import collections
import itertools
import math

import numpy as np
import pytest
from link_testlib import BACKENDS, T, angle_diff, predict, sitl_and_link

from swarm_common.frames import wire_pose
from swarm_common.wind import WindSpec
from swarm_ctl.vehicle_link import MavlinkVehicleLink, VehicleLink

pytestmark = pytest.mark.timeout(30)


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param


POSE0 = (2.0, -1.0, 0.4)  # paper frame: x east, y north, θ ccw from east
ALT_M = 1.0
TICKS = 200
POS_TOL_M = 1e-6  # 2 × half a float32 ulp for |x| < 4 m is 4.8e-7; a 0.1 % speed error gives 7e-6
ANG_TOL_RAD = 5e-7  # 2 × half a float32 ulp of yaw near π is 2.4e-7
LAND_SPEED = {"ardupilot": ("LAND_SPEED", 300.0), "px4": ("MPC_LAND_SPEED", 3.0)}


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_contract_every_declared_member(personality, backend):
    """Every member of ``VehicleLink`` on both links, the ones the agent sets or probes
    included: ``retries`` settable (the agent raises it for a big fleet), ``autopilot`` None
    until ``connect`` identifies the vehicle, ``set_param`` confirmed by its echo (a refusal
    or silence raises), ``stats`` a Counter, ``control_lost`` None before velocity control."""
    with sitl_and_link(personality, backend=backend, poses=[POSE0],
                       link_kw={"retries": 1}) as (_, link):  # fmt: skip
        assert isinstance(link, VehicleLink)
        assert link.autopilot is None and link.retries == 1
        link.retries = 4
        assert link.retries == 4
        info = link.connect(timeout_s=5.0)
        assert link.autopilot is info and info.autopilot == personality
        assert link.velocity_mode() == ("GUIDED" if personality == "ardupilot" else "OFFBOARD")
        link.set_param(*LAND_SPEED[personality])
        assert link.control_lost() is None
        assert isinstance(link.stats, collections.Counter)


def _command(k: int) -> tuple[float, float]:
    """A command that changes every tick: a wrong stamp-to-tick pairing would show."""
    return 1.0 + 0.5 * math.sin(0.05 * k), 0.3 * math.cos(0.03 * k) - 0.1


def _fly(link: MavlinkVehicleLink, personality: str):
    info = link.connect(timeout_s=5.0)
    assert (info.autopilot, info.sysid, info.compid) == (personality, 1, 1)
    assert not info.armed
    link.request_streams(200.0)
    link.set_param(*LAND_SPEED[personality])  # a quick landing keeps the suite short
    link.prepare(ALT_M, timeout_s=10.0)
    hover = link.next_sample(None, timeout_s=2.0)
    assert hover is not None and abs(hover.alt_m - ALT_M) <= 0.3
    assert link.autopilot.armed
    assert link.autopilot.mode == ("GUIDED" if personality == "ardupilot" else "AUTO.LOITER")
    # did not move in the plane: the exact float32 image of the initial pose
    assert (hover.x_m, hover.y_m, hover.theta_rad) == tuple(wire_pose(np.array([POSE0]))[0])
    link.begin_velocity_control()
    records = []
    s = link.next_sample(None, timeout_s=2.0)
    for k in range(TICKS):
        v, w = _command(k)
        link.send_velocity(v, w, s.time_boot_ms)
        records.append((s, v, w))
        s = link.next_sample(s.time_boot_ms, timeout_s=2.0)
        assert s is not None, f"no sample after tick {k}"
    records.append((s, None, None))
    link.hold()
    held = [link.next_sample(None, 2.0)]
    held.append(link.next_sample(held[0].time_boot_ms + 50, 2.0))  # 50 ms later, wall clock
    link.land(timeout_s=10.0)
    ground = link.next_sample(None, 2.0)
    return records, held, ground


def _residuals(records, d1=0.0, d2=0.0):
    """(pairs checked, max position error, max heading error) from the first tick that moved."""
    pairs = list(itertools.pairwise(records))
    start = next(
        i for i, (a, b) in enumerate(pairs) if (a[0].x_m, a[0].y_m) != (b[0].x_m, b[0].y_m)
    )
    worst_p = worst_a = 0.0
    n = 0
    for (a, v, w), (b, _, _) in pairs[start:]:
        assert b.time_boot_ms - a.time_boot_ms == round(T * 1000)  # one tick, no skipped tick
        x, y, th = predict(a.x_m, a.y_m, a.theta_rad, v, w, d1, d2)
        worst_p = max(worst_p, abs(x - b.x_m), abs(y - b.y_m))
        worst_a = max(worst_a, abs(angle_diff(th, b.theta_rad)))
        n += 1
    return n, worst_p, worst_a


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_contract_flight_follows_the_unicycle(personality, backend):
    with sitl_and_link(personality, backend=backend, poses=[POSE0]) as (sitl, link):
        records, held, ground = _fly(link, personality)
        stats = sitl.core.stats()
    n, err_p, err_a = _residuals(records)
    assert n >= TICKS - 2
    assert err_p <= POS_TOL_M and err_a <= ANG_TOL_RAD, (err_p, err_a)
    # the vehicle moved, as commanded (about 1 m in 1 s)
    first, last = records[0][0], records[-1][0]
    assert math.hypot(last.x_m - first.x_m, last.y_m - first.y_m) > 0.8
    # hold: hovering in place
    assert (held[0].x_m, held[0].y_m) == (held[1].x_m, held[1].y_m) == (last.x_m, last.y_m)
    assert held[1].time_boot_ms > held[0].time_boot_ms
    # land: disarmed on the ground
    assert not link.autopilot.armed and ground.alt_m == 0.0
    assert stats["fleet"].get("lockstep_timeouts", 0) == 0
    veh = stats["vehicles"][0]
    assert veh.get("sp_stale_stamp", 0) <= 1  # at most the first, before the vehicle is gated
    assert link.stats["bad_data"] == 0 and link.stats["wrong_system"] == 0
    assert link.stats["ack_MAV_RESULT_ACCEPTED"] == link.stats["commands"]
    # the control loop's telemetry went through the fast decoder (swarm_common.mavfast), and
    # the autopilot's other streams (SYS_STATUS, GPS_RAW_INT, ...: 1-5 Hz) were skipped unread
    assert link.stats["fast_decoded"] >= 2 * TICKS
    assert link.stats["skipped"] >= TICKS * personality_slow_hz(personality) * 0.005


def personality_slow_hz(personality: str) -> float:
    """Messages per second of the personality's default API streams that the link skips."""
    from sitl_sim.personality import PERSONALITY
    from swarm_ctl.link.telemetry import DISPATCHED

    return sum(hz for n, hz in PERSONALITY[personality].stream_hz_api.items()
               if n not in DISPATCHED)  # fmt: skip


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_contract_wind_is_visible_with_negative_control(personality, backend):
    d1, d2 = 0.2, -0.1  # m/s along the heading, rad/s on the yaw rate
    wind = WindSpec(kind="constant", mean=(d1, d2))
    with sitl_and_link(personality, backend=backend, poses=[POSE0], wind=wind) as (_, link):
        records, _, _ = _fly(link, personality)
    n, err_p, err_a = _residuals(records, d1, d2)
    assert n >= TICKS - 2
    assert err_p <= POS_TOL_M and err_a <= ANG_TOL_RAD  # the wind reached the plant ...
    _, calm_p, calm_a = _residuals(records)
    assert calm_p > 100 * POS_TOL_M and calm_a > 100 * ANG_TOL_RAD  # ... the calm model misses


def test_px4_ground_offboard_order_climbs_in_offboard_then_flies(backend):
    """The issue's ground-start order: stream setpoints, OFFBOARD, arm, climb with vz."""
    with sitl_and_link("px4", backend=backend, poses=[POSE0]) as (sitl, link):
        link.connect(timeout_s=5.0)
        link.request_streams(200.0)
        link.prepare(ALT_M, timeout_s=10.0, px4_ground_offboard=True)
        hover = link.latest_sample()
        assert link.autopilot.mode == "OFFBOARD" and link.autopilot.armed
        assert abs(hover.alt_m - ALT_M) <= 1e-3
        assert (hover.x_m, hover.y_m, hover.theta_rad) == tuple(wire_pose(np.array([POSE0]))[0])
        link.begin_velocity_control()
        records = []
        s = link.next_sample(None, timeout_s=2.0)
        for k in range(50):
            v, w = _command(k)
            link.send_velocity(v, w, s.time_boot_ms)
            records.append((s, v, w))
            s = link.next_sample(s.time_boot_ms, timeout_s=2.0)
        records.append((s, None, None))
        link.hold()
        link.land()
        veh = sitl.core.stats()["vehicles"][0]
    n, err_p, err_a = _residuals(records)
    assert n >= 49 and err_p <= POS_TOL_M and err_a <= ANG_TOL_RAD
    assert veh.get("offboard_loss", 0) == 0


@pytest.mark.parametrize("personality", ["ardupilot", "px4"])
def test_contract_reported_setpoint_is_the_one_flown(personality, backend):
    """POSITION_TARGET_LOCAL_NED at the control rate (``request_streams(targets=True)``):
    ``flown_commands`` pairs each sample with the setpoint the autopilot flew over the step
    that ended there, as ArduPilot and PX4 report it (local NED, turned back to the body
    here): while hovering none (no velocity setpoint flown); under velocity control the
    command sent one tick before (float32), for one sample and for a run of them (the ones a
    late agent skips), oldest first."""
    with sitl_and_link(personality, backend=backend, poses=[POSE0]) as (_, link):
        link.connect(timeout_s=5.0)
        link.request_streams(200.0, targets=True)
        link.prepare(ALT_M, timeout_s=10.0)
        hover = link.next_sample(None, timeout_s=2.0)
        before = link.next_sample(hover.time_boot_ms, timeout_s=2.0)
        # the setup clock runs on its own: one sample or more since (full run 86: two)
        hovered = link.flown_commands(hover.time_boot_ms, before)
        assert hovered[-1][0] is before and all(flown is None for _, flown in hovered)
        stamps = [smp.time_boot_ms for smp, _ in hovered]
        assert stamps == sorted(set(stamps)) and stamps[0] > hover.time_boot_ms
        link.begin_velocity_control()
        s = link.next_sample(None, timeout_s=2.0)
        sent, samples, pairs = [], [], []
        for k in range(60):
            v, w = _command(k)
            link.send_velocity(v, w, s.time_boot_ms)
            sent.append((v, w))
            nxt = link.next_sample(s.time_boot_ms, timeout_s=2.0)
            samples.append(nxt)
            pairs.append(link.flown_commands(s.time_boot_ms, nxt))
            s = nxt
        run = link.flown_commands(samples[39].time_boot_ms, s)  # the last 20 at once
        link.hold()
    assert link.stats["targets"] >= 60
    for k, got in enumerate(pairs):
        (smp, flown), *more = got
        assert smp is samples[k] and not more and flown is not None
        assert abs(flown[0] - sent[k][0]) < 1e-6 and abs(flown[1] - sent[k][1]) < 1e-6
    assert run == [p[0] for p in pairs[40:]]
