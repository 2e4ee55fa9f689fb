"""Codec: exact round trip, pinned layout, and no exception on any input (hypothesis)."""

from __future__ import annotations

import math
import struct
import sys
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transports.codec import (
    FLOAT_FIELDS,
    MAGIC,
    VERSION,
    WIRE_SIZE,
    DecodeStats,
    DropReason,
    Flags,
    StateMsg,
    decode,
    decode_or_reason,
    encode,
)

pytestmark = pytest.mark.timeout(60)

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
edge = st.sampled_from(
    [0.0, -0.0, sys.float_info.max, -sys.float_info.max, sys.float_info.min, 5e-324, -5e-324]
)
f64 = st.one_of(finite, edge)
msgs = st.builds(
    StateMsg,
    agent_id=st.integers(0, 2**32 - 1),
    tick=st.integers(0, 2**63 - 1),
    t_s=f64,
    x_m=f64,
    y_m=f64,
    theta_rad=f64,
    v_applied_m_s=f64,
    w_applied_rad_s=f64,
    v_nominal_m_s=f64,
    w_nominal_rad_s=f64,
    flags=st.integers(0, 0xFFFF),
)


def bits(msg: StateMsg) -> tuple:
    """The message with floats as their IEEE bit patterns (so -0.0 != 0.0)."""
    return (
        msg.agent_id,
        msg.tick,
        msg.flags,
        *(struct.pack("<d", getattr(msg, n)) for n in FLOAT_FIELDS),
    )


def with_crc(body: bytes) -> bytes:
    return body + struct.pack("<I", zlib.crc32(body))


def sample_msg() -> StateMsg:
    return StateMsg(3, 1234, 6.17, 1.5, -2.25, math.pi, 0.5, -0.125, 0.75, 0.0, Flags.GUARD)


@settings(max_examples=300, deadline=None)
@given(msgs)
def test_round_trip_bit_exact(msg: StateMsg) -> None:
    data = encode(msg)
    assert len(data) == WIRE_SIZE
    out = decode(data)
    assert out is not None and bits(out) == bits(msg)


def test_negative_zero_and_extremes_survive() -> None:
    m = StateMsg(0, 0, -0.0, sys.float_info.max, 5e-324, -0.0, flags=Flags.LEADER | Flags.HOLDING)
    out = decode(encode(m))
    assert out is not None and math.copysign(1.0, out.t_s) == -1.0
    assert bits(out) == bits(m)
    assert Flags(out.flags) == Flags.LEADER | Flags.HOLDING


def test_layout_pinned() -> None:
    """The wire layout is a contract with other processes: pin it byte for byte."""
    data = encode(sample_msg())
    assert data[:4] == MAGIC == b"SWST" and data[4] == VERSION == 1 and data[5] == 0
    assert struct.unpack_from("<HIq", data, 6) == (int(Flags.GUARD), 3, 1234)
    assert struct.unpack_from("<8d", data, 20) == (6.17, 1.5, -2.25, math.pi, 0.5, -0.125, 0.75, 0)
    assert struct.unpack_from("<I", data, 84)[0] == zlib.crc32(data[:84])
    assert WIRE_SIZE == 88


@settings(max_examples=500, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_raise(data: bytes) -> None:
    stats = DecodeStats()
    out = decode(data, stats)
    assert out is None or isinstance(out, StateMsg)
    assert stats.total() == (0 if out is not None else 1)


@settings(max_examples=200, deadline=None)
@given(msgs, st.integers(0, WIRE_SIZE - 1))
def test_truncated_is_dropped(msg: StateMsg, n: int) -> None:
    stats = DecodeStats()
    assert decode(encode(msg)[:n], stats) is None
    assert stats.total() == 1


@settings(max_examples=300, deadline=None)
@given(msgs, st.integers(0, WIRE_SIZE * 8 - 1))
def test_any_single_bit_flip_is_dropped(msg: StateMsg, bit: int) -> None:
    data = bytearray(encode(msg))
    data[bit // 8] ^= 1 << (bit % 8)
    reason = decode_or_reason(bytes(data))
    assert isinstance(reason, DropReason)
    if bit < 32:
        assert reason is DropReason.BAD_MAGIC
    elif bit < 40:
        assert reason is DropReason.BAD_VERSION
    else:
        assert reason is DropReason.BAD_CRC


@settings(max_examples=100, deadline=None)
@given(msgs, st.binary(min_size=1, max_size=16))
def test_extra_bytes_are_dropped(msg: StateMsg, extra: bytes) -> None:
    assert decode_or_reason(encode(msg) + extra) is DropReason.BAD_LENGTH


@pytest.mark.parametrize(
    ("data", "reason"),
    [
        (b"", DropReason.BAD_MAGIC),
        (b"SWS", DropReason.BAD_MAGIC),
        (b"SWST", DropReason.BAD_LENGTH),
        (b"XXXX" + bytes(84), DropReason.BAD_MAGIC),
        (b"SWST\x02" + bytes(83), DropReason.BAD_VERSION),
        (b"SWST\x01" + bytes(83), DropReason.BAD_CRC),
        (b"SWST\x01" + bytes(10), DropReason.BAD_LENGTH),
        ("SWST", DropReason.BAD_TYPE),
        (None, DropReason.BAD_TYPE),
        (12, DropReason.BAD_TYPE),
    ],
)
def test_bad_inputs_counted_by_reason(data: object, reason: DropReason) -> None:
    stats = DecodeStats()
    assert decode(data, stats) is None
    assert stats[reason] == 1 and stats.snapshot() == {str(reason): 1}


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("field", range(8))
def test_non_finite_with_valid_crc_is_dropped(value: float, field: int) -> None:
    floats = [0.0] * 8
    floats[field] = value
    body = struct.pack("<4sBxHIq8d", MAGIC, VERSION, 0, 1, 2, *floats)
    assert decode_or_reason(with_crc(body)) is DropReason.NON_FINITE


def test_negative_tick_with_valid_crc_is_dropped() -> None:
    body = struct.pack("<4sBxHIq8d", MAGIC, VERSION, 0, 1, -1, *([0.0] * 8))
    assert decode_or_reason(with_crc(body)) is DropReason.BAD_RANGE


def test_memoryview_and_bytearray_accepted() -> None:
    data = encode(sample_msg())
    assert decode(memoryview(data)) == sample_msg() == decode(bytearray(data))


@pytest.mark.parametrize(
    "bad",
    [
        {"agent_id": -1},
        {"agent_id": 2**32},
        {"tick": -1},
        {"flags": 1 << 16},
        {"x_m": math.nan},
        {"w_nominal_rad_s": math.inf},
    ],
)
def test_encode_refuses_what_cannot_decode(bad: dict) -> None:
    with pytest.raises(ValueError):
        encode(sample_msg().replace(**bad))


def test_fast_path_for_bytes_agrees_with_the_general_path():
    """bytes of the right size take decode's fast path; the same data as a bytearray takes
    the general one: every corruption must get the same verdict from both."""
    import random

    rng = random.Random(5)
    good = encode(StateMsg(3, 42, 0.21, 1.5, -2.0, 0.3, 0.4, -0.05, 0.5, 0.06, 2))
    cases = [good]
    for _ in range(300):
        b = bytearray(good)
        for _ in range(rng.randint(1, 3)):
            b[rng.randrange(len(b))] = rng.randrange(256)
        if rng.random() < 0.5:  # a valid CRC over corrupted fields (range, finiteness)
            b[84:] = zlib.crc32(bytes(b[:84])).to_bytes(4, "little")
        cases.append(bytes(b))
    verdicts = set()
    for c in cases:
        fast, general = decode_or_reason(c), decode_or_reason(bytearray(c))
        assert fast == general, c
        verdicts.add(fast if isinstance(fast, DropReason) else "ok")
    assert {"ok", DropReason.BAD_CRC, DropReason.BAD_MAGIC} <= verdicts
