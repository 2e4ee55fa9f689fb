"""The link against the SITL's real refusals, MAVLink 2 signing and the udpout direction."""

from __future__ import annotations

import socket
import time

import pytest
from link_testlib import T, sitl_and_link

from sitl_sim.config import SitlConfig
from sitl_sim.server import Sitl
from swarm_ctl.mavlink_util import M
from swarm_ctl.vehicle_link import LinkError, MavlinkVehicleLink

pytestmark = pytest.mark.timeout(20)
KEY = bytes(range(32))


def test_ardupilot_refuses_arming_in_brake():
    with sitl_and_link("ardupilot") as (_, link):
        link.connect(timeout_s=5.0)
        link.set_mode("BRAKE")  # ArduCopter cannot arm in BRAKE
        with pytest.raises(LinkError) as exc:
            link.arm()
        assert link.stats["retries"] == 0
    msg = str(exc.value)  # the SITL's STATUSTEXT reaches the error, as ArduCopter's does
    assert msg.startswith("MAV_CMD_COMPONENT_ARM_DISARM refused by sysid 1: MAV_RESULT_FAILED")
    assert "Arm: BRAKE mode not armable" in msg


def test_ardupilot_refuses_takeoff_while_disarmed():
    with sitl_and_link("ardupilot") as (_, link):
        link.connect(timeout_s=5.0)
        link.set_mode("GUIDED")
        with pytest.raises(
            LinkError, match="MAV_CMD_NAV_TAKEOFF refused by sysid 1: MAV_RESULT_FAILED"
        ):
            link.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.0)


def test_px4_refuses_offboard_without_a_setpoint_stream():
    with sitl_and_link("px4") as (_, link):
        link.connect(timeout_s=5.0)
        with pytest.raises(
            LinkError,
            match="MAV_CMD_DO_SET_MODE refused by sysid 1: MAV_RESULT_TEMPORARILY_REJECTED",
        ):
            link.set_mode("OFFBOARD")


def test_signed_link_flies_a_signed_sitl():
    with sitl_and_link("px4", signing_key=KEY, link_kw={"signing_key": KEY}) as (sitl, link):
        link.connect(timeout_s=5.0)
        link.request_streams(50.0)
        link.prepare(0.5, timeout_s=10.0)
        assert link.autopilot.armed and link.autopilot.mode == "AUTO.LOITER"
        veh = sitl.core.stats()["vehicles"][0]
    assert veh.get("rx_unsigned", 0) == 0 and veh.get("rx_bad_signature", 0) == 0
    assert link.stats["bad_signature"] == 0 and link.stats["ack_MAV_RESULT_ACCEPTED"] >= 6


def test_wrong_signing_key_fails_to_connect_with_a_clear_error():
    kw = {"signing_key": b"\x07" * 32}
    with sitl_and_link("ardupilot", signing_key=KEY, link_kw=kw) as (sitl, link):
        with pytest.raises(LinkError, match="failed the signature check: wrong signing key"):
            link.connect(timeout_s=1.5)
        assert sitl.core.stats()["vehicles"][0].get("rx_bad_signature", 0) >= 1  # our heartbeats


def test_unsigned_link_commands_are_ignored_by_a_signed_sitl():
    kw = {"ack_timeout_s": 0.2, "retries": 1}
    with sitl_and_link("ardupilot", signing_key=KEY, link_kw=kw) as (sitl, link):
        link.connect(timeout_s=5.0)  # unsigned receivers accept signed frames unverified
        with pytest.raises(LinkError, match="MAV_CMD_SET_MESSAGE_INTERVAL: no COMMAND_ACK"):
            link.request_streams(50.0)
        # both attempts reached the SITL and were refused (its thread may count them later)
        deadline = time.monotonic() + 10.0
        while sitl.core.stats()["vehicles"][0].get("rx_unsigned", 0) < 2:
            assert time.monotonic() < deadline, sitl.core.stats()["vehicles"][0]
            time.sleep(0.01)  # polling the SITL thread's counter


def test_udpout_link_becomes_the_vehicles_peer():
    """The vehicle sends to a port nobody reads until our first datagram (its peer rule)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sink:
        sink.bind(("127.0.0.1", 0))
        cfg = SitlConfig.fleet(
            1,
            "ardupilot",
            dt_s=T,
            api_local_port_base=0,
            api_remote_port_base=sink.getsockname()[1],
            gcs_enabled=False,
            clock="lockstep",
        )
        sitl = Sitl(cfg).start()
        try:
            host, port = sitl.api_address(0)
            with MavlinkVehicleLink(f"udpout:{host}:{port}", ack_timeout_s=0.5) as link:
                assert link.connect(timeout_s=5.0).autopilot == "ardupilot"
                link.request_streams(100.0)
                s = link.next_sample(None, timeout_s=2.0)
                assert s is not None and s.alt_m == 0.0
        finally:
            sitl.stop()


def test_sitl_resumes_wall_clock_pace_right_after_hold():
    """Regression (found with this link, fixed in sitl_sim 1d92871): a vehicle leaving
    velocity control mid-tick (hold, land) made Sitl._loop wait the whole
    lockstep_timeout_s for a setpoint nobody owed any more."""
    with sitl_and_link("ardupilot", lockstep_timeout_s=1.0) as (_, link):
        link.connect(timeout_s=5.0)
        link.request_streams(200.0)
        link.prepare(0.5, timeout_s=10.0)
        s = link.next_sample(None, 2.0)
        for _ in range(5):
            link.send_velocity(0.5, 0.0, s.time_boot_ms)
            s = link.next_sample(s.time_boot_ms, 2.0)
        link.hold()
        t0 = time.monotonic()
        nxt = link.next_sample(s.time_boot_ms, 2.0)
        assert nxt is not None and time.monotonic() - t0 < 0.25
