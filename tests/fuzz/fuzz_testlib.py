"""Hostile MAVLink frames for the fuzz tests: a seeded generator of the frame kinds both the
SITL and the vehicle-link fuzzers use (random bytes, truncated / bit-flipped / bad-CRC copies
of valid frames, unknown message ids with a correct checksum, out-of-range fields)."""

from __future__ import annotations

import math
import os
import random
import socket
import struct

from pymavlink.dialects.v20 import ardupilotmega as M
from pymavlink.generator.mavcrc import x25crc

NONFINITE = (math.nan, math.inf, -math.inf)
HUGE = (1e30, -1e30, 3.4e38)
VEL_YAWRATE = 1479


def private_loopback() -> str:
    """A loopback address of this process's own (127.a.b.c, never 127.0.0.1) that binds here.

    A UDP socket bound to 127.0.0.1:<port> receives whatever any process on the machine sends
    to that port; on a shared machine some do (a SITL still streaming to a client that has
    exited, at a port the kernel may hand to the next socket that asks for one). A socket bound
    to another 127/8 address receives only datagrams sent to that address, so tests whose
    counts must hold exactly (every frame the link drops is the attacker's) bind there."""
    rng = random.Random(os.getpid() ^ int.from_bytes(os.urandom(4)))
    for _ in range(20):
        host = f"127.{rng.randrange(1, 255)}.{rng.randrange(1, 255)}.{rng.randrange(2, 255)}"
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind((host, 0))
            except OSError:
                continue
        return host
    raise RuntimeError("no loopback address other than 127.0.0.1 binds here")


def unknown_id_frame(rng: random.Random, sysid: int, compid: int, seq: int) -> bytes:
    """A MAVLink 2 frame whose message id the dialect lacks, with the checksum a sender that
    knew the id would compute if its CRC_EXTRA were 0 (x25 over header[1:] + payload): the
    parser cannot check the CRC of an unknown id, so this reaches its unknown-id branch."""
    while True:
        msgid = rng.randrange(1, 1 << 24)
        if msgid not in M.mavlink_map:
            break
    payload = rng.randbytes(rng.randrange(1, 64))
    hdr = struct.pack(
        "<BBBBBBBHB",
        0xFD,
        len(payload),
        0,
        0,
        seq & 0xFF,
        sysid,
        compid,
        msgid & 0xFFFF,
        msgid >> 16,
    )
    crc = x25crc(hdr[1:] + payload).crc
    return hdr + payload + struct.pack("<H", crc)


def truncated(rng: random.Random, frame: bytes) -> bytes:
    return frame[: rng.randrange(1, len(frame))]


def bad_crc(rng: random.Random, frame: bytes) -> bytes:
    f = bytearray(frame)
    f[-1 - rng.randrange(2)] ^= rng.randrange(1, 256)
    return bytes(f)


def bit_flipped(rng: random.Random, frame: bytes) -> bytes:
    f = bytearray(frame)
    i = rng.randrange(len(f) * 8)
    f[i // 8] ^= 1 << (i % 8)
    return bytes(f)


def random_bytes(rng: random.Random) -> bytes:
    return rng.randbytes(rng.randrange(1, 281))


def base_messages(target: int) -> list:
    """Valid messages of many types, addressed to ``target`` where they have a target: each
    would command or query the vehicle if it arrived intact (used only mutated, or with a
    target that is not the vehicle)."""
    nan = math.nan
    return [
        M.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(
            target, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196, 0, 0, 0, 0, 0
        ),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_DO_SET_MODE, 0, 1, 9, 0, 0, 0, 0, 0),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_NAV_RETURN_TO_LAUNCH, 0, *[0] * 7),
        M.MAVLink_command_long_message(target, 1, M.MAV_CMD_NAV_TAKEOFF, 0, *[nan] * 7),
        M.MAVLink_command_int_message(target, 1, 1, M.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0, 0),
        M.MAVLink_set_mode_message(target, 1, 9),
        M.MAVLink_set_position_target_local_ned_message(
            0, target, 1, M.MAV_FRAME_BODY_NED, VEL_YAWRATE, 0, 0, 0, 4.0, 0, 0, 0, 0, 0, 0, 0.7
        ),
        M.MAVLink_param_set_message(target, 1, b"SIM_WIND_TYPE", 3.0, 9),
        M.MAVLink_param_set_message(target, 1, b"SIM_WIND_D1", 2.0, 9),
        M.MAVLink_param_request_read_message(target, 1, b"GUID_TIMEOUT", -1),
        M.MAVLink_param_request_list_message(target, 1),
        M.MAVLink_request_data_stream_message(target, 1, 0, 50, 1),
        M.MAVLink_timesync_message(0, 123456),
        M.MAVLink_ping_message(1, 2, 0, 0),
        M.MAVLink_statustext_message(4, b"hostile"),
        M.MAVLink_attitude_message(5, 0.1, 0.2, 0.3, 0, 0, 0),
        M.MAVLink_local_position_ned_message(5, 1, 2, -3, 0, 0, 0),
        M.MAVLink_manual_control_message(target, 100, 200, 500, 0, 0),
        M.MAVLink_rc_channels_override_message(target, 1, *[1500] * 8),
        M.MAVLink_mission_item_int_message(target, 1, 0, 3, 16, 0, 1, 0, 0, 0, 0, 0, 0, 5.0),
    ]


class Packer:
    """A hostile sender's codec (its own sysid/compid and sequence numbers)."""

    def __init__(self, sysid: int = 66, compid: int = 1) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)

    def pack(self, msg) -> bytes:
        buf = bytes(msg.pack(self.mav))
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf
