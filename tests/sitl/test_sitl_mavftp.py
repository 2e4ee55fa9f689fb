"""MAVFTP (sitl_sim.mavftp): the server below the socket, ArduPilot's @PARAM/param.pck decoded
by pymavlink's own reader, and pymavlink's MAVFTP client over real UDP; the FTP capability
bit only where MAVFTP is served."""

from __future__ import annotations

import socket
import struct
import time

import pytest
from pymavlink.mavftp import MAVFTP
from sitl_testlib import Client

from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore
from sitl_sim.mav import M
from sitl_sim.mavftp import ACK, BURST_READ, LIST, NAK, OPEN_RO, READ, FtpServer, param_pck
from sitl_sim.server import Sitl

HDR = struct.Struct("<HBBBBBBI")


def req(op: int, data: bytes = b"", session: int = 0, offset: int = 0, size: int | None = None):
    n = len(data) if size is None else size
    return HDR.pack(9, session, op, n, 0, 0, 0, offset) + data


def parse(p: bytes):
    seq, session, op, size, req_op, burst, _, offset = HDR.unpack_from(p)
    return seq, session, op, req_op, burst, offset, p[12 : 12 + size]


def server() -> FtpServer:
    files = {"@PARAM/param.pck": bytes(range(256)) * 3, "@SYS/a.txt": b"hello"}
    return FtpServer(files.get, lambda: sorted(files))


def test_list_open_read_burst_and_eof():
    ftp = server()
    (root,) = ftp.handle(req(LIST, b"/\0"))
    assert parse(root)[2] == ACK and parse(root)[6] == b"D@PARAM\0D@SYS\0"
    (sub,) = ftp.handle(req(LIST, b"@SYS\0"))
    assert parse(sub)[6] == b"Fa.txt\t5\0"
    (eof,) = ftp.handle(req(LIST, b"@SYS\0", offset=1))
    assert parse(eof)[2] == NAK and parse(eof)[6] == bytes([6])  # EOF past the last entry
    (missing,) = ftp.handle(req(OPEN_RO, b"nope\0"))
    assert parse(missing)[6] == bytes([10])  # FileNotFound
    (opened,) = ftp.handle(req(OPEN_RO, b"/@PARAM/param.pck\0"))
    seq, session, op, req_op, *_, data = parse(opened)
    assert (seq, op, req_op, struct.unpack("<I", data)[0]) == (10, ACK, OPEN_RO, 768)
    (chunk,) = ftp.handle(req(READ, session=session, offset=700, size=100))
    assert parse(chunk)[5] == 700 and parse(chunk)[6] == (bytes(range(256)) * 3)[700:]
    burst = [parse(p) for p in ftp.handle(req(BURST_READ, session=session, size=200))]
    assert b"".join(b[6] for b in burst) == bytes(range(256)) * 3
    assert [b[4] for b in burst] == [0, 0, 0, 1]  # burst_complete on the last
    (past,) = ftp.handle(req(READ, session=session, offset=768, size=10))
    assert parse(past)[6] == bytes([6])


def test_bad_requests_are_answered_or_dropped_never_raised():
    ftp = server()
    assert ftp.handle(b"\x01\x02") is None  # too short: dropped
    (bad_session,) = ftp.handle(req(READ, session=3, size=10))
    assert parse(bad_session)[6] == bytes([4])  # InvalidSession
    (write,) = ftp.handle(req(6, b"x\0"))  # CreateFile
    assert parse(write)[6] == bytes([9])  # FileProtected
    (unknown,) = ftp.handle(req(200))
    assert parse(unknown)[6] == bytes([7])  # UnknownCommand
    for session in range(4):  # the client's session ids (MAVProxy reuses its own)
        ftp.handle(req(OPEN_RO, b"@SYS/a.txt\0", session=session))
    (again,) = ftp.handle(req(OPEN_RO, b"@SYS/a.txt\0", session=0))
    assert parse(again)[2] == ACK  # the same session opens anew
    (full,) = ftp.handle(req(OPEN_RO, b"@SYS/a.txt\0", session=4))
    assert parse(full)[6] == bytes([5])  # NoSessionsAvailable
    (garbled,) = ftp.handle(req(OPEN_RO, b"\xff\xfe\0", size=255))
    assert parse(garbled)[2] == NAK


def test_param_pck_decodes_with_pymavlinks_reader_values_types_and_defaults():
    rows = [("ATC_RAT_RLL_P", 0.135, 9, 0.1), ("ATC_RAT_RLL_I", 0.2, 9, 0.1),
            ("FS_GCS_ENABLE", 1, 2, 0), ("SYSID_THISMAV", 3, 4, 1), ("STAT_RUNTIME", 70000, 6, 0)]  # fmt: skip
    pdata = MAVFTP.ftp_param_decode(param_pck(rows))
    got = {n.decode(): (v, t) for n, v, t in pdata.params}
    assert got["ATC_RAT_RLL_I"][0] == pytest.approx(0.2) and got["FS_GCS_ENABLE"] == (1, 1)
    assert got["SYSID_THISMAV"] == (3, 2) and got["STAT_RUNTIME"] == (70000, 3)
    assert {n.decode(): v for n, v, _ in pdata.defaults}["SYSID_THISMAV"] == 1
    assert (
        MAVFTP.ftp_param_decode(param_pck((n, v, t, None) for n, v, t, _ in rows)).defaults is None
    )


def test_ardupilot_serves_its_parameters_and_sets_the_ftp_bit_px4_does_not():
    core = SitlCore(SitlConfig.fleet(2, "ardupilot", start_unix_s=1.7e9))
    v = core.vehicles[0]
    v.params["MOT_SPIN_MIN"] = 0.2
    pdata = MAVFTP.ftp_param_decode(v._ftp_file("@PARAM/param.pck?withdefaults=1"))
    got = {n.decode(): val for n, val, _ in pdata.params}
    assert set(got) == set(v.params) and got["MOT_SPIN_MIN"] == pytest.approx(0.2)
    assert {n.decode(): d for n, d, _ in pdata.defaults}["MOT_SPIN_MIN"] == pytest.approx(0.15)
    for personality, served in (("ardupilot", True), ("px4", False)):
        c = Client(SitlCore(SitlConfig.fleet(1, personality, start_unix_s=1.7e9)))
        (ver,) = [m for m in c.command(M.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1)[1]
                  if m.get_type() == "AUTOPILOT_VERSION"]  # fmt: skip
        assert bool(ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_FTP) == served
        assert ver.capabilities & M.MAV_PROTOCOL_CAPABILITY_MISSION_FLOAT  # DroneKit's test


@pytest.mark.timeout(60)
def test_pymavlinks_mavftp_client_downloads_param_pck_over_udp(tmp_path):
    """Real UDP: pymavlink's MAVFTP client (what MAVProxy's ftp module is built on) lists the
    directories and downloads @PARAM/param.pck with defaults from a running sitl-sim."""
    from pymavlink import mavutil

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = SitlConfig.fleet(1, "ardupilot", api_local_port_base=0, api_remote_port_base=port,
                           gcs_enabled=False)  # fmt: skip
    with Sitl(cfg) as sitl:
        m = mavutil.mavlink_connection(f"udpin:127.0.0.1:{port}", source_system=255)
        try:
            assert m.wait_heartbeat(timeout=10) is not None
            ftp = MAVFTP(m, 1, 1)
            listing = ftp.cmd_list(["/"])
            assert listing.error_code == 0
            local = tmp_path / "param.pck"
            t0 = time.monotonic()
            assert ftp.cmd_get(["@PARAM/param.pck?withdefaults=1", str(local)]).error_code == 0
            assert ftp.process_ftp_reply("OpenFileRO", timeout=20).error_code == 0
            took = time.monotonic() - t0
        finally:
            m.close()
        v = sitl.core.vehicles[0]
        pdata = MAVFTP.ftp_param_decode(local.read_bytes())
        assert len(pdata.params) == len(v.params) and len(pdata.defaults) == len(v.params)
        assert took < 10.0, took
        assert v.counters["ftp_replies"] > 10  # premise: it came over MAVFTP, in bursts
