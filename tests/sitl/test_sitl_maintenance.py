"""Below the socket: what DroneKit's SITL suite and ground stations ask of a vehicle on the
ground (sitl_sim.maintenance), the full parameter table, each personality's SITL home, the
mission protocol's empty and partial uploads and PX4's OFFBOARD signal rule."""

from __future__ import annotations

import math

import pytest
from sitl_testlib import Client, ardupilot_airborne, px4_airborne, run_until
from test_sitl_gcs import download, upload

from sitl_sim import param_tables
from sitl_sim.config import SITL_HOME, SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M

PERS = ["ardupilot", "px4"]
OK = M.MAV_RESULT_ACCEPTED


def core_of(personality: str, **kw) -> SitlCore:
    return SitlCore(SitlConfig.fleet(1, personality, start_unix_s=1.7e9, **kw))


def texts(msgs) -> list[str]:
    return [m.text for m in msgs if m.get_type() == "STATUSTEXT"]


def first(c: Client, core: SitlCore, name: str, seconds: float = 2.0):
    for _ in range(round(seconds / core.dt_s)):
        for m in c.telemetry():
            if m.get_type() == name:
                return m
        core.advance()
    raise AssertionError(f"no {name} in {seconds} s")


# ----------------------------------------------------------------------------- parameters
def test_arducopter_has_its_full_default_table_under_its_own_entries():
    v = core_of("ardupilot").vehicles[0]
    assert len(v.params) > 990  # ArduCopter 4.5: ~1000 (premise: the table was loaded)
    assert v.params["FS_GCS_ENABLE"] == 0 and v.params["FS_EKF_THRESH"] == pytest.approx(0.8)
    assert v.param_types["FS_GCS_ENABLE"] == M.MAV_PARAM_TYPE_INT8
    assert v.params["MOT_SPIN_MIN"] == pytest.approx(0.15)
    # the personality's own typed entries win over the table's inferred types
    assert v.param_types["LAND_SPEED"] == M.MAV_PARAM_TYPE_INT16
    assert "FS_GCS_ENABLE" not in core_of("px4").vehicles[0].params


def test_px4_has_its_multicopter_table_and_no_fixed_wing_parameters():
    v = core_of("px4").vehicles[0]
    assert len(v.params) > 1200  # premise: the table was loaded
    assert v.params["COM_DISARM_LAND"] == pytest.approx(2.0)
    assert v.param_types["EKF2_HGT_REF"] == M.MAV_PARAM_TYPE_INT32
    assert not [n for n in v.params if n.startswith(("FW_", "VT_", "RO_", "UUV_"))]
    assert v.params["NAV_ACC_RAD"] == 2.0  # the personality's own entry wins (docs/sitl.md)


def test_a_full_table_downloads_and_sets_like_any_parameter():
    core = core_of("ardupilot")
    c = Client(core)
    values = c.send(M.MAVLink_param_request_list_message(1, 1))
    assert len(values) == len(core.vehicles[0].params)
    assert len({m.param_index for m in values}) == len(values)
    (echo,) = c.send(M.MAVLink_param_set_message(1, 1, b"FS_EKF_THRESH", 1.0, 9))
    assert echo.param_id == "FS_EKF_THRESH" and echo.param_value == 1.0


def test_a_malformed_table_row_is_named(tmp_path, monkeypatch):
    (tmp_path / "bad.tsv").write_text("# comment\nGOOD\tREAL32\t1\nBAD ROW\n")
    monkeypatch.setattr(param_tables, "DATA_DIR", tmp_path)
    with pytest.raises(ValueError, match=r"bad\.tsv:3"):
        param_tables.load_table.__wrapped__("bad")


# ----------------------------------------------------------------------------- home
@pytest.mark.parametrize("personality", PERS)
def test_each_personality_boots_at_its_own_sitl_home(personality):
    core = core_of(personality)
    c = Client(core)
    lat, lon, alt = SITL_HOME[personality]
    gps = first(c, core, "GPS_RAW_INT")
    assert (gps.lat, gps.lon) == (round(lat * 1e7), round(lon * 1e7))
    (home,) = [
        m for m in c.command(M.MAV_CMD_GET_HOME_POSITION)[1] if m.get_type() != "COMMAND_ACK"
    ]
    assert (home.latitude, home.altitude) == (round(lat * 1e7), round(alt * 1000))
    pinned = core_of(personality, home_lat_deg=10.0, home_lon_deg=20.0, home_alt_m=5.0)
    assert pinned.vehicles[0].origin == (10.0, 20.0, 5.0)


def test_set_home_moves_home_position_and_mission_item_0():
    core = core_of("ardupilot")
    c = Client(core)
    res, msgs = c.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, -35.0, 149.0, 600.0, target=0)
    assert res == OK
    home = next(m for m in msgs if m.get_type() == "HOME_POSITION")
    assert (home.latitude, home.longitude, home.altitude) == (-350000000, 1490000000, 600000)
    item0 = download(c)[0]
    assert (item0.x, item0.y, item0.z) == (-350000000, 1490000000, 600.0)
    assert (
        c.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, -34.0, 149.0, 600.0)[0] == M.MAV_RESULT_FAILED
    )
    assert (
        c.command(M.MAV_CMD_DO_SET_HOME, 0, 0, 0, 0, math.nan, 149.0, 1.0)[0] == M.MAV_RESULT_FAILED
    )
    assert c.command(M.MAV_CMD_DO_SET_HOME, 1)[0] == OK  # here
    assert core.vehicles[0].launch_xy == pytest.approx(core.vehicles[0].pose()[:2])


# ----------------------------------------------------------------------------- reboot
@pytest.mark.parametrize("personality", PERS)
def test_reboot_comes_back_as_after_a_power_cycle(personality):
    core = core_of(personality)
    c = Client(core)
    v = core.vehicles[0]
    name = "MOT_SPIN_MIN" if personality == "ardupilot" else "MPC_XY_CRUISE"
    c.send(M.MAVLink_param_set_message(1, 1, name.encode(), 0.2, 9))
    c.send(M.MAVLink_mission_count_message(1, 1, 0, 0))
    airborne = ardupilot_airborne if personality == "ardupilot" else px4_airborne
    airborne(core)
    refused = M.MAV_RESULT_FAILED if personality == "ardupilot" else M.MAV_RESULT_DENIED
    assert c.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0] == refused  # armed
    c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 21196)
    assert c.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 2)[0] == M.MAV_RESULT_UNSUPPORTED
    before = first(c, core, "ATTITUDE").time_boot_ms
    assert before > 400  # premise: time had passed since boot
    assert c.command(M.MAV_CMD_PREFLIGHT_REBOOT_SHUTDOWN, 1)[0] == OK
    core.advance()
    after = first(c, core, "ATTITUDE").time_boot_ms
    assert after < 100 and not v.armed and v.mode == v.p.boot_mode
    assert v.params[name] == pytest.approx(0.2)  # parameters kept
    assert v.counters["reboots"] == 1


# ----------------------------------------------------------------------------- calibration
CALS = {  # PREFLIGHT_CALIBRATION params for each kind
    "gyro": (1, 0, 0, 0, 0),
    "baro": (0, 0, 1, 0, 0),
    "accel": (0, 0, 0, 0, 1),
    "level": (0, 0, 0, 0, 2),
    "accel_simple": (0, 0, 0, 0, 4),
}


@pytest.mark.parametrize("personality", PERS)
@pytest.mark.parametrize("kind", sorted(CALS))
def test_calibrations_on_the_ground_answer_as_the_autopilot(personality, kind):
    core = core_of(personality)
    c = Client(core)
    res, msgs = c.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, *CALS[kind])
    if personality == "px4" and kind == "accel_simple":
        assert res == M.MAV_RESULT_UNSUPPORTED
        return
    assert res == OK
    assert texts(msgs) == [t for _, t in core.vehicles[0].p.calibration_texts[kind]]


def test_calibration_texts_are_the_autopilots():
    core = core_of("px4")
    _, msgs = Client(core).command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 1)
    assert texts(msgs) == ["[cal] calibration started: 2 gyro", "[cal] calibration done: gyro"]
    _, msgs = Client(core_of("ardupilot")).command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 0, 0, 0, 0, 1)
    assert texts(msgs) == ["Place vehicle level and press any key."]


@pytest.mark.parametrize("personality", PERS)
def test_calibration_is_refused_in_flight_and_nonsense_is_unsupported(personality):
    core = core_of(personality)
    c = Client(core)
    assert c.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 1, 0, 1)[0] == M.MAV_RESULT_UNSUPPORTED
    nan = math.nan
    assert c.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, nan, nan)[0] == M.MAV_RESULT_UNSUPPORTED
    (ardupilot_airborne if personality == "ardupilot" else px4_airborne)(core)
    assert c.command(M.MAV_CMD_PREFLIGHT_CALIBRATION, 1)[0] == core.vehicles[0].p.calibration_refuse
    mag = c.command(M.MAV_CMD_DO_START_MAG_CAL, 0, 1, 1)[0]
    assert mag == (M.MAV_RESULT_FAILED if personality == "ardupilot" else M.MAV_RESULT_UNSUPPORTED)


def test_banner_is_arducopters_and_px4_has_none():
    res, msgs = Client(core_of("ardupilot")).command(M.MAV_CMD_DO_SEND_BANNER)
    assert res == OK and texts(msgs)[0].startswith("ArduCopter V4.5.0")
    assert Client(core_of("px4")).command(M.MAV_CMD_DO_SEND_BANNER)[0] == M.MAV_RESULT_UNSUPPORTED


# ----------------------------------------------------------------------------- RC
def override(c: Client, chans: dict[int, int], sysid: int = 255) -> None:
    vals = [chans.get(ch, 0xFFFF if ch <= 8 else 0) for ch in range(1, 19)]
    c.mav.srcSystem = sysid
    c.send(M.MAVLink_rc_channels_override_message(1, 1, *vals))
    c.mav.srcSystem = 255


def test_rc_channels_has_18_channels_and_follows_overrides():
    core = core_of("ardupilot")
    c = Client(core)
    rc = first(c, core, "RC_CHANNELS")
    raw = [getattr(rc, f"chan{i}_raw") for i in range(1, 19)]
    assert rc.chancount == 16 and raw[:4] == [1500, 1500, 1000, 1500] and raw[16:] == [0, 0]
    override(c, {3: 55, 10: 1200})
    override(c, {3: 1700}, sysid=42)  # not the GCS (SYSID_MYGCS 255): ignored, counted
    rc = first(c, core, "RC_CHANNELS")
    assert (rc.chan3_raw, rc.chan10_raw) == (55, 1200)
    assert core.vehicles[0].counters["rc_override_foreign"] == 1
    override(c, {3: 0})  # 0 releases channels 1-8
    assert first(c, core, "RC_CHANNELS").chan3_raw == 1000
    core.vehicles[0].params["RC_OVERRIDE_TIME"] = 0.5
    override(c, {1: 1100})
    run_until(core, lambda: core.vehicles[0].rc_values()[0] == 1500, 400)  # timed out


# ----------------------------------------------------------------------------- missions
def test_ardupilot_requests_upload_items_with_mission_request_and_px4_with_int():
    for personality, want in (("ardupilot", "MISSION_REQUEST"), ("px4", "MISSION_REQUEST_INT")):
        c = Client(core_of(personality))
        (req,) = c.send(M.MAVLink_mission_count_message(1, 1, 2, 0))
        assert req.get_type() == want and req.seq == 0


@pytest.mark.parametrize("personality", PERS)
def test_an_empty_upload_is_acknowledged_at_once_and_clears(personality):
    c = Client(core_of(personality))
    wp = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, (0, 0, 0, 0), 47.4, 8.5, 10)
    assert upload(c, [wp, wp]) == M.MAV_MISSION_ACCEPTED
    (ack,) = c.send(M.MAVLink_mission_count_message(1, 1, 0, 0))
    assert ack.get_type() == "MISSION_ACK" and ack.type == M.MAV_MISSION_ACCEPTED
    assert len(download(c)) == int(personality == "ardupilot")  # ArduPilot: home only


def test_a_partial_upload_replaces_items_on_ardupilot_only():
    c = Client(core_of("ardupilot"))
    wps = [
        (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, (0, 0, 0, 0), -35.36, 149.16, z)
        for z in (0, 10, 20, 30)
    ]
    assert upload(c, wps) == M.MAV_MISSION_ACCEPTED
    (req,) = c.send(M.MAVLink_mission_write_partial_list_message(1, 1, 2, 2, 0))
    assert req.get_type() == "MISSION_REQUEST" and req.seq == 2
    (ack,) = c.send(
        M.MAVLink_mission_item_int_message(1, 1, 2, 6, 16, 0, 1, 0, 0, 0, 0, 0, 0, 99.0, 0)
    )
    assert ack.type == M.MAV_MISSION_ACCEPTED
    assert [i.z for i in download(c)[1:]] == [10, 99, 30]
    text, bad = c.send(M.MAVLink_mission_write_partial_list_message(1, 1, 3, 9, 0))
    assert text.text == "Flight plan update rejected"
    assert bad.get_type() == "MISSION_ACK" and bad.type == M.MAV_MISSION_ERROR
    px4 = Client(core_of("px4"))
    assert px4.send(M.MAVLink_mission_write_partial_list_message(1, 1, 0, 0, 0)) == []


# ----------------------------------------------------------------------------- OFFBOARD
def test_px4_offboard_from_the_ground_with_one_fresh_setpoint():
    """MAVSDK's offboard_velocity_body.py: arm, one zero setpoint, start at once; PX4's
    offboard check wants only a setpoint younger than COM_OF_LOSS_T. Negative control: a
    setpoint older than that is refused."""
    core = core_of("px4")
    c = Client(core)
    v = core.vehicles[0]
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == OK
    c.setpoint(0.0)
    for _ in range(round(1.2 / core.dt_s)):  # 1.2 s > COM_OF_LOSS_T = 1 s
        core.advance()
    assert c.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0)[0] == M.MAV_RESULT_TEMPORARILY_REJECTED
    c.setpoint(0.0)
    assert c.command(M.MAV_CMD_DO_SET_MODE, 129, 6, 0)[0] == OK
    for _ in range(round(3.0 / core.dt_s)):  # climb on vz = -1 from the ground
        c.setpoint(0.0, vz=-1.0)
        core.advance()
    assert v.mode == "OFFBOARD" and v.in_air and v.alt_m > 1.5


@pytest.mark.parametrize("personality", PERS)
def test_every_completed_item_is_reported_reached_do_commands_too(personality):
    """MAVSDK's mission example: waypoint, DO_CHANGE_SPEED after each, then RTL; MAVSDK
    reports the mission finished (3/3) when the item before the RTL (a DO command) is
    reached, so DO commands must be reported as the autopilots do."""
    core = core_of(personality)
    c = Client(core)
    v = core.vehicles[0]
    lat, lon, _ = SITL_HOME[personality]
    wp = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, (0, 2, 0, 0), lat + 10 / 111_320, lon, 5)
    speed = (M.MAV_FRAME_MISSION, 178, (1, 3, -1, 0), 0, 0, 0)
    rtl = (M.MAV_FRAME_MISSION, 20, (0, 0, 0, 0), 0, 0, 0)
    mission = [wp, speed, rtl]
    home = personality == "ardupilot"
    if home:
        mission = [(M.MAV_FRAME_GLOBAL, 16, (0, 0, 0, 0), lat, lon, 0), *mission]
        c.command(M.MAV_CMD_DO_SET_MODE, 1, 4)
    assert upload(c, mission) == M.MAV_MISSION_ACCEPTED
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == OK
    assert c.command(M.MAV_CMD_MISSION_START)[0] == OK
    reached: list[int] = []
    for _ in range(round(40 / core.dt_s)):
        reached += [m.seq for m in c.telemetry() if m.get_type() == "MISSION_ITEM_REACHED"]
        core.advance()
        if not v.armed:
            break
    assert reached[:2] == [home + 0, home + 1]  # the waypoint, then the DO command


def test_px4_reposition_climbs_to_its_altitude_even_mid_takeoff():
    """MAVSDK's goto.py: takeoff, then goto_location (DO_REPOSITION) 20 m above home one second
    into the climb; PX4 holds at the new point and height. The hold mode flew the point but
    kept the height it had (1.5 m)."""
    core = core_of("px4")
    c = Client(core)
    v = core.vehicles[0]
    lat, lon, alt = SITL_HOME["px4"]
    assert c.command(M.MAV_CMD_COMPONENT_ARM_DISARM, 1)[0] == OK
    assert c.command(M.MAV_CMD_NAV_TAKEOFF, *[math.nan] * 7)[0] == OK
    for _ in range(round(1.0 / core.dt_s)):
        core.advance()
    assert 0.5 < v.alt_m < 2.5  # premise: mid-climb
    res = c.command(M.MAV_CMD_DO_REPOSITION, -1, 1, 0, math.nan, lat + 20 / 111_320, lon, alt + 20)
    assert res[0] == OK
    run_until(core, lambda: v.alt_m > 19.5, round(60 / core.dt_s))
    assert v.mode == "AUTO.LOITER" and v.pose()[1] > 15.0


@pytest.mark.parametrize("personality", PERS)
def test_mission_current_counts_the_mission_without_home_and_says_0_before_it_starts(personality):
    core = core_of(personality)
    c = Client(core)
    lat, lon, _ = SITL_HOME[personality]
    wp = (M.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, 16, (0, 0, 0, 0), lat, lon, 10)
    home = personality == "ardupilot"
    assert upload(c, [wp] * (2 + home)) == M.MAV_MISSION_ACCEPTED  # ArduPilot: home first
    cur = first(c, core, "MISSION_CURRENT")
    assert (cur.seq, cur.total, cur.mission_state) == (0, 2, M.MISSION_STATE_NOT_STARTED)
    (cur,) = c.send(M.MAVLink_mission_set_current_message(1, 1, 1 + home))
    assert (cur.seq, cur.total) == (1 + home, 2)  # pointed at: that item
