"""COMMAND_ACK handling, connection and receive-path robustness against a scripted fake peer
(a pymavlink codec on a 127.0.0.1 UDP socket: no SITL involved)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from link_testlib import FakeAutopilot
from pymavlink.dialects.v20 import ardupilotmega as M

from swarm_common.frames import ned_to_paper
from swarm_ctl.mavlink_util import float32
from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink

pytestmark = pytest.mark.timeout(20)
ARM = M.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED, FAILED = M.MAV_RESULT_ACCEPTED, M.MAV_RESULT_FAILED


def _link(fake: FakeAutopilot, **kw) -> MavlinkVehicleLink:
    kw.setdefault("ack_timeout_s", 0.2)
    kw.setdefault("retries", 2)
    link = MavlinkVehicleLink(fake.url(), **kw)
    link.connect(timeout_s=3.0)
    return link


def test_acks_for_other_commands_systems_or_requesters_are_ignored():
    def handler(fake, m):
        if m.command != ARM:
            return
        fake.ack(M.MAV_CMD_DO_SET_MODE, ACCEPTED)  # another command
        fake.ack(ARM, ACCEPTED, src=(2, 1))  # another system
        fake.ack(ARM, ACCEPTED, src=(1, 154))  # another component of the vehicle
        fake.ack(ARM, ACCEPTED, target=(99, 1))  # addressed to another requester
        fake.ack(ARM, FAILED)  # the one that counts

    with FakeAutopilot(handler) as fake, _link(fake) as link:
        with pytest.raises(LinkError) as exc:
            link.arm()
        stats = link.stats
    assert str(exc.value) == "MAV_CMD_COMPONENT_ARM_DISARM refused by sysid 1: MAV_RESULT_FAILED"
    assert stats["wrong_system"] >= 1 and stats["other_component"] >= 1
    assert stats["ack_not_for_us"] == 1 and stats["retries"] == 0


def test_dropped_ack_is_retried_with_confirmation_incremented():
    def handler(fake, m):
        if m.command == ARM and m.confirmation >= 1:
            fake.ack(ARM, ACCEPTED)

    with FakeAutopilot(handler) as fake, _link(fake) as link:
        link.arm()
        assert [c.confirmation for c in fake.commands(ARM)] == [0, 1]
        assert link.stats["retries"] == 1


def test_no_ack_raises_after_all_retries():
    with FakeAutopilot() as fake, _link(fake, retries=2) as link:
        with pytest.raises(
            LinkError,
            match=r"MAV_CMD_COMPONENT_ARM_DISARM: no COMMAND_ACK from sysid 1 after 3 attempts",
        ):
            link.arm()
        assert [c.confirmation for c in fake.commands(ARM)] == [0, 1, 2]


def test_in_progress_waits_for_the_final_ack_without_resending():
    def handler(fake, m):
        if m.command == ARM:
            fake.ack(ARM, M.MAV_RESULT_IN_PROGRESS)
            fake.ack(ARM, M.MAV_RESULT_IN_PROGRESS, delay_s=0.3)  # longer than ack_timeout_s
            fake.ack(ARM, ACCEPTED, delay_s=0.6)

    with FakeAutopilot(handler) as fake, _link(fake) as link:
        link.arm()
        assert len(fake.commands(ARM)) == 1
        assert link.stats["ack_MAV_RESULT_IN_PROGRESS"] == 2


def test_statustext_is_quoted_in_the_refusal():
    def handler(fake, m):
        if m.command == ARM:
            fake.send(M.MAVLink_statustext_message(2, b"PreArm: Need 3D Fix"))
            fake.ack(ARM, M.MAV_RESULT_TEMPORARILY_REJECTED)

    with (
        FakeAutopilot(handler) as fake,
        _link(fake) as link,
        pytest.raises(
            LinkError,
            match=r"MAV_RESULT_TEMPORARILY_REJECTED \(autopilot said: 'PreArm: Need 3D Fix'\)",
        ),
    ):
        link.arm()


def test_param_set_needs_the_exact_float32_echo():
    def handler(fake, m):
        if m.get_type() == "PARAM_SET":
            value = m.param_value if m.param_id == "MIS_TAKEOFF_ALT" else 2.5  # refuses others
            fake.send(M.MAVLink_param_value_message(m.param_id.encode(), value, 9, 2, 0))

    px4 = ((1, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4),)
    with FakeAutopilot(handler, px4) as fake, _link(fake) as link:
        link.set_param("MIS_TAKEOFF_ALT", 1.1)  # 1.1 is not a float32: the echo is float32(1.1)
        with pytest.raises(LinkError, match="PARAM_SET MPC_TKO_SPEED = 3 refused by sysid 1"):
            link.set_param("MPC_TKO_SPEED", 3.0)


def test_connect_ignores_gcs_and_other_systems_and_detects_the_autopilot():
    sources = (
        (255, 190, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID),  # a ground station
        (1, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_ARDUPILOTMEGA),
        (2, 1, M.MAV_TYPE_QUADROTOR, M.MAV_AUTOPILOT_PX4),
    )
    with FakeAutopilot(None, sources) as fake, _link(fake, target_system=2) as link:
        info = link.autopilot
        assert (info.autopilot, info.sysid, info.compid) == ("px4", 2, 1)
        assert link.stats["ignored_heartbeats"] >= 1 or link.stats["wrong_system"] >= 1


def test_connect_times_out_without_an_autopilot():
    sources = ((255, 190, M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID),)
    with FakeAutopilot(None, sources) as fake:
        link = MavlinkVehicleLink(fake.url())
        with link, pytest.raises(LinkError, match="no autopilot HEARTBEAT"):
            link.connect(timeout_s=0.3)
        assert link.stats["ignored_heartbeats"] >= 1


def _pair(fake, t_ms, north, east, z, yaw, src=(1, 1)):
    fake.send(M.MAVLink_attitude_message(t_ms, 0.0, 0.0, yaw, 0.0, 0.0, 0.0), src)
    fake.send(M.MAVLink_local_position_ned_message(t_ms, north, east, z, 0.0, 0.0, 0.0), src)


def test_samples_are_frames_ned_to_paper_of_the_float32_telemetry():
    rng = np.random.default_rng(4)
    values = [
        (t, *rng.uniform(-500, 500, 2), -rng.uniform(0, 50), rng.uniform(-math.pi, math.pi))
        for t in range(10, 410, 10)
    ]
    values.append((500, 0.1, 0.2, -1.0, math.pi))  # yaw = π: θ = −π/2
    got = []
    with FakeAutopilot() as fake, _link(fake) as link:
        for v in values:  # one at a time: next_sample returns the newest complete sample
            _pair(fake, *v)
            s = link.next_sample(got[-1].time_boot_ms if got else None, timeout_s=2.0)
            assert s is not None
            got.append(s)
    for s, (t, north, east, z, yaw) in zip(got, values, strict=True):
        x, y, th = ned_to_paper(float32(north), float32(east), float32(yaw))
        assert (s.time_boot_ms, s.x_m, s.y_m, s.theta_rad, s.alt_m) == (t, x, y, th, -float32(z))


def test_telemetry_is_kept_while_waiting_for_an_ack():
    def handler(fake, m):
        if m.command == ARM:
            _pair(fake, 1000, 3.0, 4.0, -2.0, 0.5)
            fake.ack(ARM, ACCEPTED, delay_s=0.05)

    with FakeAutopilot(handler) as fake, _link(fake) as link:
        link.arm()
        s = link.latest_sample()
        assert s is not None and (s.time_boot_ms, s.x_m, s.y_m, s.alt_m) == (1000, 4.0, 3.0, 2.0)


def test_bad_frames_and_other_systems_are_ignored_and_counted():
    with FakeAutopilot() as fake, _link(fake) as link:
        good = M.MAVLink_attitude_message(7, 0, 0, 0.1, 0, 0, 0).pack(fake.codec((1, 1)))
        corrupt = bytearray(good)
        corrupt[-1] ^= 0xFF  # bad CRC
        fake.send(b"\x00\x01garbage\xfe\x05")
        fake.send(bytes(corrupt))
        _pair(fake, 900, 9.0, 9.0, -9.0, 0.0, src=(2, 1))  # another vehicle
        _pair(fake, 800, 1.0, 2.0, -1.0, 0.0, src=(1, 1))
        s = link.next_sample(None, timeout_s=2.0)
        assert s is not None and (s.time_boot_ms, s.x_m, s.y_m) == (800, 2.0, 1.0)
        assert link.stats["bad_data"] >= 2 and link.stats["wrong_system"] >= 2


def test_unpaired_stamps_make_no_sample_unless_tolerated():
    with FakeAutopilot() as fake:
        for tol, expect in ((0, None), (20, 1000)):
            with _link(fake, pair_tolerance_ms=tol) as link:
                fake.send(M.MAVLink_attitude_message(990, 0, 0, 0.0, 0, 0, 0))
                fake.send(M.MAVLink_local_position_ned_message(1000, 1.0, 2.0, -1.0, 0, 0, 0))
                s = link.next_sample(None, timeout_s=0.3)
                assert (s.time_boot_ms if s else None) == expect


def test_close_is_idempotent_and_later_calls_raise():
    with FakeAutopilot() as fake:
        link = _link(fake)
        link.close()
        link.close()
        with pytest.raises(LinkError, match="closed"):
            link.arm()
