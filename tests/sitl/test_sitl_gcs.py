"""What a ground station expects (below the socket, then once on UDP): telemetry, STATUSTEXT,
typed parameters, MAVFTP NAK, PROTOCOL_VERSION, the mission microservice, AUTO flight."""

from __future__ import annotations

import itertools
import math
import struct
import time

import pytest
from pymavlink import mavutil
from pymavlink.generator.mavcrc import x25crc
from sitl_testlib import Client, run_until

from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from sitl_sim.server import Sitl

PERS = ["ardupilot", "px4"]
HOME = (47.397742, 8.545594, 488.0)  # these tests' origin (PX4 SITL's home), for both
PINNED = dict(zip(("home_lat_deg", "home_lon_deg", "home_alt_m"), HOME, strict=True))


def core_of(personality: str, **kw) -> SitlCore:
    cfg = SitlConfig.fleet(1, personality, start_unix_s=1.7e9, **{**PINNED, **kw})
    return SitlCore(cfg)


def stream_types(core: SitlCore, c: Client, seconds: float) -> dict[str, object]:
    got: dict[str, object] = {}
    for _ in range(round(seconds / core.dt_s)):
        for m in c.telemetry():
            got[m.get_type()] = m
        core.advance()
    return got


def takeoff(core: SitlCore, c: Client, personality: str, alt: float = 5.0) -> None:
    v = core.vehicles[c.index]
    if personality == "px4":
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, HOME[2] + alt)[0] == 0
    else:
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, alt)[0] == 0
    run_until(core, lambda: v.in_air and not v.takeoff_active)


@pytest.mark.parametrize("personality", PERS)
def test_default_streams_a_gcs_needs(personality):
    core = core_of(personality)
    c = Client(core)
    got = stream_types(core, c, 2.0)
    estimator = "EKF_STATUS_REPORT" if personality == "ardupilot" else "ESTIMATOR_STATUS"
    for name in ("GPS_RAW_INT", "GLOBAL_POSITION_INT", "VFR_HUD", "BATTERY_STATUS", estimator):
        assert name in got, name
    gps = got["GPS_RAW_INT"]
    assert gps.fix_type == 3 and gps.satellites_visible >= 6
    assert (gps.lat, gps.lon) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
    assert got["VFR_HUD"].heading == 90  # spawned facing east
    assert got["BATTERY_STATUS"].battery_remaining == 100
    if personality == "ardupilot":
        assert got[estimator].flags & M.EKF_PRED_POS_HORIZ_ABS  # DroneKit's is_armable
    assert got["SYS_STATUS"].onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK


def test_a_vehicle_faster_than_a_field_can_say_streams_on():
    """A diverged swarm without speed limits (unicycle frame, 1 km/s commanded) must not crash
    the SITL: GPS_RAW_INT.vel (uint16 cm/s) saturates at 655.34 m/s (a struct.error before)."""
    from sitl_testlib import ardupilot_airborne, lockstep_config

    core = SitlCore(lockstep_config(1, gcs_enabled=False))
    c = ardupilot_airborne(core)
    vels = []
    for _ in range(5):
        c.setpoint(1000.0)
        vels += [m.vel for m in c.telemetry() if m.get_type() == "GPS_RAW_INT"]
        core.advance()
    vels += [m.vel for m in stream_types(core, c, 1.0).values() if m.get_type() == "GPS_RAW_INT"]
    assert vels and vels[-1] == 65534


@pytest.mark.parametrize("personality", PERS)
def test_geofence_bit_follows_the_fence_parameter(personality):
    """SYS_STATUS's geofence bit as each autopilot reports it (sitl_sim.fence): ArduPilot's
    FENCE_TYPE fences are present by default, enabled with FENCE_ENABLE; PX4's fence is present
    once a limit is set (GF_MAX_HOR_DIST), enabled by GF_ACTION (default 2, Hold). Healthy
    (no breach), so MAVProxy reports no "fence breach"."""
    core = core_of(personality)
    c = Client(core)
    name = "FENCE_ENABLE" if personality == "ardupilot" else "GF_MAX_HOR_DIST"
    sys_status = M.MAVLINK_MSG_ID_SYS_STATUS

    def bits():
        msgs = c.command(M.MAV_CMD_REQUEST_MESSAGE, sys_status)[1]
        m = next(m for m in msgs if m.get_type() == "SYS_STATUS")
        return [bool(b & M.MAV_SYS_STATUS_GEOFENCE) for b in (m.onboard_control_sensors_present,
                m.onboard_control_sensors_enabled, m.onboard_control_sensors_health)]  # fmt: skip

    assert bits() == [personality == "ardupilot", False, True]
    ptype = core.vehicles[0].param_types[name]
    value = 1.0 if personality == "ardupilot" else 100.0  # enable / a 100 m circle
    c.send(M.MAVLink_param_set_message(1, 1, name.encode(), value, ptype))
    assert bits() == [True, True, True]  # on and healthy


@pytest.mark.parametrize("personality", PERS)
def test_parameters_carry_their_types_and_the_personalitys_names(personality):
    core = core_of(personality)
    c = Client(core)
    msgs = c.send(M.MAVLink_param_request_list_message(1, 1))
    params = {m.param_id: m for m in msgs}
    assert len(params) == msgs[0].param_count and len(params) >= 20
    assert sorted(m.param_index for m in msgs) == list(range(len(params)))
    names = {
        "ardupilot": ("WPNAV_SPEED", "WPNAV_SPEED_UP", "LAND_SPEED", "GUID_TIMEOUT",
                      "WPNAV_ACCEL", "PSC_JERK_XY", "ATC_INPUT_TC", "MOT_SPIN_MIN"),
        "px4": ("MIS_TAKEOFF_ALT", "MPC_XY_CRUISE", "MPC_LAND_SPEED", "COM_OF_LOSS_T",
                "MPC_XY_VEL_MAX", "MPC_ACC_HOR", "MPC_JERK_AUTO", "MC_YAWRATE_MAX"),
    }[personality]  # fmt: skip
    assert all(n in params for n in names)
    types = {m.param_type for m in msgs}
    assert M.MAV_PARAM_TYPE_REAL32 in types and len(types) >= 2  # not everything REAL32
    sysid = params["SYSID_THISMAV" if personality == "ardupilot" else "MAV_SYS_ID"]
    if personality == "px4":  # INT32 travels bytewise (PX4), decoded it is the sysid
        assert struct.unpack("<i", struct.pack("<f", sysid.param_value))[0] == 1
    else:  # ArduPilot casts to float
        assert sysid.param_value == 1.0 and sysid.param_type == M.MAV_PARAM_TYPE_INT16
        # a carried parameter (DroneKit's SITL tests read and write MOT_SPIN_MIN): its
        # ArduCopter default, and a PARAM_SET echoed with the exact value
        assert params["MOT_SPIN_MIN"].param_value == pytest.approx(0.15)
        (echo,) = c.send(M.MAVLink_param_set_message(1, 1, b"MOT_SPIN_MIN", 0.2, 9))
        f32 = struct.unpack("<f", struct.pack("<f", 0.2))[0]  # the exact REAL32 sent
        assert echo.param_id == "MOT_SPIN_MIN" and echo.param_value == f32


@pytest.mark.parametrize("personality", PERS)
def test_refusals_say_why_in_statustext(personality):
    core = core_of(personality)
    c = Client(core)
    mode = (6, 0) if personality == "ardupilot" else (4, 5)  # RTL / AUTO.RTL: not armable
    c.command(M.MAV_CMD_DO_SET_MODE, 1, *mode)
    result, msgs = c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)
    assert result == core.vehicles[0].p.refuse
    texts = [m.text for m in msgs if m.get_type() == "STATUSTEXT"]
    want = "Arm: RTL mode not armable" if personality == "ardupilot" else "AUTO.RTL not allowed"
    assert texts and want in texts[0]
    assert [m.get_type() for m in msgs][-1] == "COMMAND_ACK"  # the reason comes first
    got = stream_types(core, Client(core, link="gcs"), 0.05)  # ...and reaches the GCS link too
    assert "STATUSTEXT" in got


def test_px4_takeoff_below_home_climbs_to_mis_takeoff_alt_and_says_so():
    core = core_of("px4")
    c = Client(core)
    v = core.vehicles[0]
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
    result, msgs = c.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 6, HOME[2] - 5.0)
    assert result == 0
    texts = [m for m in msgs if m.get_type() == "STATUSTEXT"]
    assert texts[0].text == "Using minimum takeoff altitude: 2.50 m"
    assert texts[0].severity == M.MAV_SEVERITY_CRITICAL
    run_until(core, lambda: v.mode == "AUTO.LOITER")
    assert v.alt_m == pytest.approx(2.5)  # MIS_TAKEOFF_ALT, not 0.5 m


@pytest.mark.parametrize("personality", PERS)
def test_mavftp_and_protocol_version_are_answered_at_once(personality):
    """ArduPilot serves @PARAM/param.pck (the open is ACKed with its size); PX4's file system
    is not modelled: NAK FileNotFound, so a client falls back at once."""
    core = core_of(personality)
    c = Client(core)
    payload = struct.pack("<HBBBBBBI", 7, 0, 4, 16, 0, 0, 0, 0) + b"@PARAM/param.pck"
    msgs = c.send(
        M.MAVLink_file_transfer_protocol_message(0, 1, 1, list(payload.ljust(251, b"\0")))
    )
    (ftp,) = msgs
    seq, _, opcode, size, req = struct.unpack("<HBBBB", bytes(ftp.payload[:6]))
    if personality == "ardupilot":
        assert (seq, opcode, size, req) == (8, 128, 4, 4)  # ACK, the file's size
        assert struct.unpack_from("<I", bytes(ftp.payload), 12)[0] > 6000
    else:
        assert (seq, opcode, size, req, ftp.payload[12]) == (8, 129, 1, 4, 10)  # FileNotFound
    result, msgs = c.command(M.MAV_CMD_REQUEST_PROTOCOL_VERSION, 1)
    assert result == 0 and msgs[0].get_type() == "COMMAND_ACK" and len(msgs) == 2
    assert protocol_version(msgs[1]) == (200, 100, 200)


def protocol_version(msg) -> tuple[int, int, int]:
    """(version, min_version, max_version) of a PROTOCOL_VERSION frame: pymavlink 2.4.50 has
    no class for it, so check the id, the CRC (extra 217) and unpack the fields."""
    buf = bytes(msg.get_msgbuf())
    n = buf[1]
    assert buf[7] | buf[8] << 8 | buf[9] << 16 == 300
    crc = x25crc(buf[1 : 10 + n])
    crc.accumulate([217])
    assert crc.crc == struct.unpack_from("<H", buf, 10 + n)[0]
    return struct.unpack_from("<HHH", buf[10 : 10 + n].ljust(22, b"\0"))


@pytest.mark.parametrize("link", ["api", "gcs"])
@pytest.mark.parametrize("personality", PERS)
def test_request_message_protocol_version_is_answered(personality, link):
    """A QGroundControl-style connect asks with REQUEST_MESSAGE (512) for PROTOCOL_VERSION
    (300), on the GCS link as on the API link; both autopilots answer it."""
    c = Client(core_of(personality), link=link)
    result, msgs = c.command(M.MAV_CMD_REQUEST_MESSAGE, 300, *[math.nan] * 6)  # PX4: NaN
    assert result == M.MAV_RESULT_ACCEPTED
    (pv,) = [m for m in msgs if m.get_type() != "COMMAND_ACK"]  # pymavlink: UNKNOWN_300
    assert protocol_version(pv) == (200, 100, 200)


# ----------------------------------------------------------------------------- missions
def upload(c: Client, items: list, mtype: int = 0) -> int:
    """Upload (frame, command, params, lat, lon, alt) items as a GCS does; returns the ack."""
    replies = c.send(M.MAVLink_mission_count_message(c.target, 1, len(items), mtype))
    for seq, (frame, cmd, params, lat, lon, alt) in enumerate(items):
        (req,) = replies
        want = "MISSION_REQUEST_INT" if c.core.vehicles[c.index].p.mission_request_int else ""
        assert req.get_type() == (want or "MISSION_REQUEST") and req.seq == seq, req
        replies = c.send(
            M.MAVLink_mission_item_int_message(
                c.target, 1, seq, frame, cmd, 0, 1, *params, round(lat * 1e7), round(lon * 1e7),
                alt, mtype,
            )
        )  # fmt: skip
    (ack,) = replies
    assert ack.get_type() == "MISSION_ACK"
    return ack.type


def download(c: Client, mtype: int = 0) -> list:
    (count,) = c.send(M.MAVLink_mission_request_list_message(c.target, 1, mtype))
    items = []
    for seq in range(count.count):
        (item,) = c.send(M.MAVLink_mission_request_int_message(c.target, 1, seq, mtype))
        assert item.seq == seq and item.mission_type == mtype
        items.append(item)
    return items


def _wp(dn_m: float, de_m: float, alt: float, cmd: int = 16, p1: float = 0.0):
    lat = HOME[0] + dn_m / 111_320.0
    lon = HOME[1] + de_m / (111_320.0 * math.cos(math.radians(HOME[0])))
    return (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, cmd, (p1, 0, 0, 0), lat, lon, alt)


@pytest.mark.parametrize("personality", PERS)
def test_mission_fence_rally_upload_download_clear(personality):
    core = core_of(personality)
    c = Client(core)
    home_item = personality == "ardupilot"
    assert len(download(c)) == int(home_item)  # empty but complete (ArduPilot: home)
    assert download(c, 1) == [] and download(c, 2) == []
    mission = [_wp(0, 0, 10, cmd=22), _wp(20, 0, 10), _wp(0, 0, 0, cmd=20)]
    if home_item:
        mission = [_wp(0, 0, 0), *mission]  # a GCS sends home as item 0 to ArduPilot
    assert upload(c, mission) == M.MAV_MISSION_ACCEPTED
    got = download(c)
    assert [i.command for i in got] == [i[1] for i in mission]
    assert got[1 + home_item].x == round(mission[1 + home_item][3] * 1e7)
    fence = [(M.MAV_FRAME_GLOBAL_INT, 5003, (50, 0, 0, 0), HOME[0], HOME[1], 0)]
    rally = [_wp(5, 5, 15, cmd=5100)]
    assert upload(c, fence, 1) == M.MAV_MISSION_ACCEPTED
    assert upload(c, rally, 2) == M.MAV_MISSION_ACCEPTED
    assert [i.command for i in download(c, 1)] == [5003]
    assert [i.command for i in download(c, 2)] == [5100]
    (cur,) = c.send(M.MAVLink_mission_set_current_message(1, 1, 1 + home_item))
    assert cur.get_type() == "MISSION_CURRENT" and cur.seq == 1 + home_item
    (ack,) = c.send(M.MAVLink_mission_clear_all_message(1, 1, M.MAV_MISSION_TYPE_ALL))
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert len(download(c)) == int(home_item) and download(c, 1) == []
    # an item out of order ends the upload with INVALID_SEQUENCE
    c.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
    (bad,) = c.send(
        M.MAVLink_mission_item_int_message(1, 1, 1, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 5, 0)
    )
    assert bad.type == M.MAV_MISSION_INVALID_SEQUENCE


@pytest.mark.parametrize("personality", PERS)
def test_auto_flies_takeoff_waypoint_rtl(personality):
    core = core_of(personality)
    c = Client(core)
    v = core.vehicles[0]
    home_item = personality == "ardupilot"
    mission = [_wp(0, 0, 8, cmd=22), _wp(15, 0, 8), _wp(0, 0, 0, cmd=20)]
    if home_item:
        mission = [_wp(0, 0, 0), *mission]
    assert upload(c, mission) == M.MAV_MISSION_ACCEPTED
    if personality == "ardupilot":
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == 0  # arm in GUIDED, then AUTO
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 3)[0] == 0
    else:
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)[0] == 0  # AUTO.MISSION
    reached, max_north = [], 0.0
    for _ in range(round(60 / core.dt_s)):
        for m in c.telemetry():
            if m.get_type() == "MISSION_ITEM_REACHED":
                reached.append(m.seq)
        max_north = max(max_north, float(core.state.pose[0, 1]))
        core.advance()
        if not v.armed:
            reached += [m.seq for m in c.telemetry() if m.get_type() == "MISSION_ITEM_REACHED"]
            break
    assert not v.armed and v.alt_m == 0.0  # landed and disarmed ...
    assert math.hypot(*core.state.pose[0, :2]) < 0.5  # ... at home, after
    assert max_north > 13.0  # ... reaching the waypoint 15 m north
    assert reached == ([1, 2, 3] if home_item else [0, 1, 2])  # MISSION_ITEM_REACHED, in order


# ----------------------------------------------------------------------------- on UDP
@pytest.mark.timeout(60)
@pytest.mark.parametrize("personality", PERS)
def test_qgc_style_connect_every_request_answered_within_1s(personality):
    """A QGroundControl-like sequence on the GCS link: each request answered within 1 s of
    wall time, the parameter list complete, plan download (mission, fence, rally) complete."""
    gcs = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=255, source_component=190)
    port = gcs.port.getsockname()[1]
    cfg = SitlConfig.fleet(1, personality, api_local_port_base=0, api_remote_port_base=port + 1,
                           gcs_local_port=0, gcs_remote_port=port)  # fmt: skip
    sitl = Sitl(cfg).start()
    # QGC speaks MAVLink 2 (mavutil's default codec is MAVLink 1: no mission_type extension)
    gcs.mav = mav = M.MAVLink(gcs, srcSystem=255, srcComponent=190)
    mav.robust_parsing = True
    worst = 0.0

    def ask(send, want, cond=lambda m: True):
        nonlocal worst
        t0 = time.monotonic()
        send()
        while time.monotonic() - t0 < 1.0:
            m = gcs.recv_match(blocking=True, timeout=0.1)
            if m is not None and m.get_type() == want and cond(m):
                worst = max(worst, time.monotonic() - t0)
                return m
        raise AssertionError(f"no {want} within 1 s")

    try:
        assert gcs.wait_heartbeat(timeout=5)
        mav.heartbeat_send(6, 8, 0, 0, 0)
        cmd = M.MAV_CMD_REQUEST_MESSAGE
        ask(lambda: mav.command_long_send(1, 1, cmd, 0, 148, 0, 0, 0, 0, 0, 0), "AUTOPILOT_VERSION")
        ask(lambda: mav.command_long_send(1, 1, 519, 0, 1, 0, 0, 0, 0, 0, 0), "COMMAND_ACK",
            lambda m: m.command == 519 and m.result == 0)  # fmt: skip
        ask(lambda: mav.command_long_send(1, 1, cmd, 0, 242, 0, 0, 0, 0, 0, 0), "HOME_POSITION")
        ask(lambda: mav.timesync_send(0, 12345), "TIMESYNC", lambda m: m.ts1 == 12345)
        ftp = list(struct.pack("<HBBBBBBI", 1, 0, 4, 0, 0, 0, 0, 0).ljust(251, b"\0"))
        ask(lambda: mav.file_transfer_protocol_send(0, 1, 1, ftp), "FILE_TRANSFER_PROTOCOL")
        first = ask(lambda: mav.param_request_list_send(1, 1), "PARAM_VALUE")
        seen = {first.param_index}
        t0 = time.monotonic()
        while len(seen) < first.param_count and time.monotonic() - t0 < 1.0:
            m = gcs.recv_match(type="PARAM_VALUE", blocking=True, timeout=0.1)
            if m is not None:
                seen.add(m.param_index)
        assert len(seen) == first.param_count
        for mtype in (0, 1, 2):
            count = ask(lambda mtype=mtype: mav.mission_request_list_send(1, 1, mtype),
                        "MISSION_COUNT", lambda m, mtype=mtype: m.mission_type == mtype)  # fmt: skip
            for seq in range(count.count):
                ask(lambda seq=seq, mtype=mtype: mav.mission_request_int_send(1, 1, seq, mtype),
                    "MISSION_ITEM_INT", lambda m, seq=seq: m.seq == seq)  # fmt: skip
            mav.mission_ack_send(1, 1, 0, mtype)
            assert count.count == (1 if mtype == 0 and personality == "ardupilot" else 0)
        assert worst < 1.0
    finally:
        sitl.stop()
        gcs.close()


@pytest.mark.parametrize(
    ("personality", "accel", "jerk"),
    [
        ("ardupilot", 2.5, 1.0),
        ("px4", 3.0, 4.0),
    ],  # WPNAV_ACCEL, WPNAV_JERK; MPC_ACC_HOR, _JERK_AUTO
)
def test_missions_shape_with_the_autonomous_modes_limits(personality, accel, jerk):
    """A 40 m mission leg ramps at the autonomous modes' acceleration and jerk (ArduCopter's
    S-curve parameters WPNAV_ACCEL / WPNAV_JERK, PX4's FlightTaskAuto MPC_ACC_HOR /
    MPC_JERK_AUTO), not the velocity setpoints' (PSC_JERK_XY 5; PX4's tilt limit, no jerk)."""
    core = core_of(personality)
    c = Client(core)
    v = core.vehicles[0]
    mission = [_wp(0, 0, 5, cmd=22), _wp(40, 0, 5), _wp(0, 0, 0, cmd=20)]
    if personality == "ardupilot":
        mission = [_wp(0, 0, 0), *mission]
    assert upload(c, mission) == M.MAV_MISSION_ACCEPTED
    if personality == "ardupilot":
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)[0] == 0
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 3)[0] == 0
    else:
        assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == 0
        assert c.command(M.MAV_CMD_DO_SET_MODE, 1, 4, 4)[0] == 0
    vn = []
    for _ in range(round(15 / core.dt_s)):
        c.telemetry()
        core.advance()
        if v.alt_m >= 5.0 - 1e-9 and v.behaviour == "mission":
            vn.append(v.mc_vel[1])
    dt = core.dt_s
    acc = [(b - a) / dt for a, b in itertools.pairwise(vn)]
    dacc = [(b - a) / dt for a, b in itertools.pairwise(acc)]
    assert max(acc) == pytest.approx(accel, abs=1e-6) and max(dacc) <= jerk + 1e-6
    assert max(dacc) == pytest.approx(jerk, rel=1e-3)  # premise: the jerk limit acted
