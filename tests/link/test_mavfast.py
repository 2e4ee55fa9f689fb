"""swarm_common.mavfast against pymavlink's own encoder and decoder: random field values, both
directions, unsigned and signed; malformed, unknown, replayed and wrongly signed frames are
left to pymavlink (decode stops in front of them)."""

from __future__ import annotations

import copy
import random
import struct

import pytest
from pymavlink.dialects.v20 import ardupilotmega as M

from swarm_common import mavfast
from swarm_common.keys import harden_signing

NAMES = (
    "LOCAL_POSITION_NED",
    "ATTITUDE",
    "HEARTBEAT",
    "COMMAND_ACK",
    "SET_POSITION_TARGET_LOCAL_NED",
)
KEY = bytes(range(32))
_RANGES = {"B": (0, 255), "b": (-128, 127), "H": (0, 65535), "h": (-32768, 32767),
           "I": (0, 2**32 - 1), "i": (-(2**31), 2**31 - 1)}  # fmt: skip


def _random_values(sp: mavfast.MessageSpec, rng: random.Random) -> tuple:
    """Random values in pymavlink's field order; a third of them 0 (payload truncation)."""
    wire_codes = sp.struct.format.lstrip("<")
    by_name = {}
    for name, code in zip(sp.cls.ordered_fieldnames, wire_codes, strict=True):
        if rng.random() < 0.33:
            by_name[name] = 0.0 if code in "fd" else 0
        elif code == "f":
            by_name[name] = struct.unpack("<f", struct.pack("<f", rng.uniform(-1e4, 1e4)))[0]
        else:
            lo, hi = _RANGES[code]
            by_name[name] = rng.randint(lo, hi)
    return tuple(by_name[n] for n in sp.fieldnames)


def _mav(signed: bool, sysid: int = 7, compid: int = 1, ts: int = 1_000_000) -> M.MAVLink:
    mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
    mav.robust_parsing = True
    if signed:
        mav.signing.secret_key = KEY
        mav.signing.link_id = 3
        mav.signing.timestamp = ts
        mav.signing.sign_outgoing = True
        harden_signing(mav)
    return mav


class _Sink:
    def __init__(self):
        self.frames = []

    def write(self, b):
        self.frames.append(bytes(b))


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_encode_gives_pymavlinks_bytes(name, signed):
    rng = random.Random(f"{name}{signed}")
    sp = mavfast.spec(name)
    mav = _mav(signed)
    sink = _Sink()
    mav.file = sink
    sig = copy.copy(mav.signing) if signed else None
    for i in range(200):
        values = _random_values(sp, rng)
        seq = mav.seq
        mav.send(sp.cls(*values))
        ours = mavfast.encode(sp, values, seq, 7, 1, sig)
        assert ours == sink.frames[-1], f"{name} frame {i}: {values}"
    if signed:
        assert sig.timestamp == mav.signing.timestamp  # advanced once per frame, as pymavlink


@pytest.mark.parametrize("signed", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_decode_gives_pymavlinks_fields(name, signed):
    rng = random.Random(f"d{name}{signed}")
    sp = mavfast.spec(name)
    table = mavfast.specs(*NAMES)
    tx = _mav(signed, sysid=11, compid=1)
    ref_rx, fast_rx = _mav(signed, sysid=200), _mav(signed, sysid=200)
    for _ in range(200):
        values = _random_values(sp, rng)
        frame = sp.cls(*values).pack(tx)
        tx.seq = (tx.seq + 1) % 256
        (ref,) = ref_rx.parse_buffer(frame)
        check = fast_rx.check_signature if signed else None
        msgs, used = mavfast.decode(frame, table, check)
        assert used == len(frame) and len(msgs) == 1
        (m,) = msgs
        assert m.get_type() == ref.get_type() == name
        assert m.get_srcSystem() == 11 and m.get_srcComponent() == 1
        assert m.get_seq() == ref.get_seq() and m.get_signed() == ref._signed == signed
        for f in sp.fieldnames:
            assert getattr(m, f) == getattr(ref, f), f
        assert m.to_dict() == ref.to_dict()
    if signed:  # the same signing state as pymavlink's after the same frames
        assert fast_rx.signing.stream_timestamps == ref_rx.signing.stream_timestamps
        assert fast_rx.signing.timestamp == ref_rx.signing.timestamp


def _frame(name, mav, **kw):
    sp = mavfast.spec(name)
    values = tuple(kw.get(f, 0) for f in sp.fieldnames)
    buf = sp.cls(*values).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def test_decode_takes_a_datagram_of_several_frames_and_stops_at_the_first_other_one():
    table = mavfast.specs("LOCAL_POSITION_NED", "ATTITUDE")
    tx = _mav(False)
    lpn = _frame("LOCAL_POSITION_NED", tx, time_boot_ms=5, x=1.5, y=-2.0, z=-3.0)
    att = _frame("ATTITUDE", tx, time_boot_ms=5, yaw=0.25)
    hb = _frame("HEARTBEAT", tx, type=2, autopilot=3, mavlink_version=3)
    msgs, used = mavfast.decode(lpn + att, table)
    assert [m.get_type() for m in msgs] == ["LOCAL_POSITION_NED", "ATTITUDE"]
    assert used == len(lpn) + len(att) and msgs[0].x == 1.5 and msgs[1].yaw == 0.25
    # a type not in the table: the rest is pymavlink's
    msgs, used = mavfast.decode(lpn + hb + att, table)
    assert len(msgs) == 1 and used == len(lpn)
    rest = _mav(False, sysid=200).parse_buffer((lpn + hb + att)[used:])
    assert [m.get_type() for m in rest] == ["HEARTBEAT", "ATTITUDE"]


def test_frames_of_skipped_types_are_checked_and_skipped_unread():
    """A table with ``skip_all_but``: valid frames of the other types come back as SKIPPED
    (no message built) and decoding goes on after them; a skipped type with a bad CRC stops
    decoding like any malformed frame (pymavlink then drops and counts it)."""
    table = {**mavfast.skip_all_but({"ATTITUDE"}), **mavfast.specs("ATTITUDE")}
    assert mavfast.spec("ATTITUDE").id in table and len(table) > 200
    tx = _mav(False)
    att = _frame("ATTITUDE", tx, time_boot_ms=5, yaw=0.25)
    sys_status = _frame("SYS_STATUS", tx)
    gps = _frame("GPS_RAW_INT", tx, time_usec=7, fix_type=3)
    text = M.MAVLink_statustext_message(6, b"hello").pack(tx)  # a string: never fast-decoded
    msgs, used = mavfast.decode(sys_status + att + gps + text, table)
    assert msgs[0] is mavfast.SKIPPED and msgs[2] is mavfast.SKIPPED
    assert msgs[1].get_type() == "ATTITUDE" and msgs[1].yaw == 0.25
    assert used == len(sys_status) + len(att) + len(gps) + len(text)  # STATUSTEXT: skipped too
    bad = bytearray(gps)
    bad[-1] ^= 0xFF
    msgs, used = mavfast.decode(att + bytes(bad) + att, table)
    assert len(msgs) == 1 and used == len(att)  # the bad frame and what follows: pymavlink's
    # the vehicle link skips only what its dispatch never reads
    from swarm_ctl.link import wire
    from swarm_ctl.link.telemetry import DISPATCHED

    skipped = {sp.name for sp in wire._FAST_RX.values() if isinstance(sp, mavfast.SkipSpec)}
    assert not skipped & DISPATCHED and {"SYS_STATUS", "GPS_RAW_INT", "VFR_HUD"} <= skipped


@pytest.mark.parametrize(
    "damage",
    ["crc", "truncated", "magic", "incompat", "length_long", "garbage_prefix"],
)
def test_malformed_frames_are_left_to_pymavlink_which_drops_them(damage):
    table = mavfast.specs("LOCAL_POSITION_NED", "ATTITUDE")
    tx = _mav(False)
    good = _frame("ATTITUDE", tx, time_boot_ms=9, yaw=1.0)
    bad = bytearray(_frame("LOCAL_POSITION_NED", tx, time_boot_ms=9, x=2.0, y=1.0, z=-1.0))
    if damage == "crc":
        bad[12] ^= 0x40
    elif damage == "truncated":
        bad = bad[:-3]
    elif damage == "magic":
        bad[0] = 0xFE
    elif damage == "incompat":
        bad[2] = 0x02
    elif damage == "length_long":
        bad[1] += 5  # says more payload than the datagram holds
    else:
        bad = bytearray(b"\x00\x13") + bad
    data = good + bytes(bad)
    msgs, used = mavfast.decode(data, table)
    assert [m.get_type() for m in msgs] == ["ATTITUDE"] and used == len(good)
    ref = [m.get_type() for m in _mav(False, sysid=200).parse_buffer(data[used:]) or []]
    if damage == "garbage_prefix":  # pymavlink counts the junk and resynchronises
        assert ref == ["BAD_DATA", "LOCAL_POSITION_NED"]
    else:  # pymavlink drops it too
        assert "LOCAL_POSITION_NED" not in ref
    # negative control: the undamaged frame is decoded
    ok = _frame("LOCAL_POSITION_NED", _mav(False), time_boot_ms=9, x=2.0, y=1.0, z=-1.0)
    assert len(mavfast.decode(ok, table)[0]) == 1


def test_signing_checks_are_pymavlinks_replay_unsigned_and_wrong_key_stop_decoding():
    table = mavfast.specs("LOCAL_POSITION_NED")
    tx = _mav(True)
    rx = _mav(True, sysid=200)
    frame = _frame("LOCAL_POSITION_NED", tx, time_boot_ms=1, x=1.0)
    msgs, used = mavfast.decode(frame, table, rx.check_signature)
    assert len(msgs) == 1 and msgs[0].get_signed() and used == len(frame)
    # the same bytes again: a replay (timestamp not newer), refused
    assert mavfast.decode(frame, table, rx.check_signature) == ([], 0)
    (bad,) = rx.parse_buffer(frame)
    assert bad.get_type() == "BAD_DATA" and "signature" in bad.reason.lower()
    # unsigned with signing on
    plain = _frame("LOCAL_POSITION_NED", _mav(False), time_boot_ms=2, x=1.0)
    assert mavfast.decode(plain, table, rx.check_signature) == ([], 0)
    # another key: refused, and the stream's timestamp is not moved by it (hardened)
    other = _mav(True, ts=10**12)
    other.signing.secret_key = bytes(32)
    forged = _frame("LOCAL_POSITION_NED", other, time_boot_ms=3, x=1.0)
    before = dict(rx.signing.stream_timestamps)
    assert mavfast.decode(forged, table, rx.check_signature) == ([], 0)
    assert rx.signing.stream_timestamps == before
    # and the genuine sender's next frame still passes
    nxt = _frame("LOCAL_POSITION_NED", tx, time_boot_ms=4, x=1.0)
    assert len(mavfast.decode(nxt, table, rx.check_signature)[0]) == 1
    # without a key at the receiver, signatures are not looked at (as pymavlink)
    assert len(mavfast.decode(nxt, table, None)[0]) == 1


def test_crc_fallback_matches_fastcrc():
    rng = random.Random(1)
    for _ in range(200):
        data = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 80)))
        assert mavfast._crc16_py(data) == mavfast.crc16(data)
