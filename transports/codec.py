"""Versioned binary codec for the neighbour state message.

Wire layout, version 1 (little-endian, 88 bytes)::

    offset size field
    0      4    magic  b"SWST"
    4      1    version (1)
    5      1    reserved, written as 0, ignored on decode
    6      2    flags (u16, see ``Flags``)
    8      4    agent_id (u32)
    12     8    tick (i64, >= 0): the SITL tick index the state belongs to
    20     64   8 x float64: t_s, x_m, y_m, theta_rad, v_applied_m_s, w_applied_rad_s,
                v_nominal_m_s, w_nominal_rad_s
    84     4    CRC32 (zlib.crc32) of bytes 0..83

Floats travel as float64 without rounding, so a decoded message is bit-identical to the one
encoded (the parity tests rely on it, -0.0 included). ``decode`` never raises: any bad input is
counted by reason in a ``DecodeStats`` and dropped (``None``).
"""

from __future__ import annotations

import enum
import math
import struct
import threading
import zlib
from dataclasses import dataclass, fields

MAGIC = b"SWST"
VERSION = 1

_BODY = struct.Struct("<4sBxHIq8d")
_CRC = struct.Struct("<I")
WIRE_SIZE = _BODY.size + _CRC.size  # 88 bytes

_U16_MAX = 0xFFFF
_U32_MAX = 0xFFFF_FFFF
_I64_MAX = 2**63 - 1


class Flags(enum.IntFlag):
    """Bit field carried in ``StateMsg.flags``."""

    NONE = 0
    LEADER = 1 << 0  # the sender is the leader (agent 0 in the paper's scenario)
    HOLDING = 1 << 1  # the sender holds position: no path to the leader
    GUARD = 1 << 2  # a numerical guard fired in the sender's controller this tick
    NO_CONTROL = 1 << 3  # the sender's vehicle left velocity control (failsafe, operator)


@dataclass(frozen=True, slots=True)
class StateMsg:
    """One agent's state for one tick, as exchanged with its out-neighbours.

    Paper frame: x east, y north (m), theta counter-clockwise from east (rad, not wrapped).
    ``v_applied_m_s``/``w_applied_rad_s`` are the last command actually sent to the vehicle;
    ``v_nominal_m_s``/``w_nominal_rad_s`` the last nominal consensus command u* (before the
    disturbance compensation).
    """

    agent_id: int
    tick: int
    t_s: float
    x_m: float
    y_m: float
    theta_rad: float
    v_applied_m_s: float = 0.0
    w_applied_rad_s: float = 0.0
    v_nominal_m_s: float = 0.0
    w_nominal_rad_s: float = 0.0
    flags: int = 0

    def replace(self, **changes: object) -> StateMsg:
        """A copy with some fields changed (``dataclasses.replace`` without the import)."""
        values = {f.name: getattr(self, f.name) for f in fields(self)}
        values.update(changes)
        return StateMsg(**values)


FLOAT_FIELDS: tuple[str, ...] = (
    "t_s",
    "x_m",
    "y_m",
    "theta_rad",
    "v_applied_m_s",
    "w_applied_rad_s",
    "v_nominal_m_s",
    "w_nominal_rad_s",
)


class DropReason(enum.StrEnum):
    """Why an incoming message was dropped (codec reasons and transport reasons)."""

    # codec
    BAD_TYPE = "bad_type"  # not bytes-like
    BAD_LENGTH = "bad_length"
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_CRC = "bad_crc"
    NON_FINITE = "non_finite"  # NaN or inf in a float field
    BAD_RANGE = "bad_range"  # an integer field out of range (negative tick)
    # transport
    BAD_KEY = "bad_key"  # the sample's key is not the expected concrete key
    ID_MISMATCH = "id_mismatch"  # payload agent_id differs from the id in its key
    NOT_NEIGHBOUR = "not_neighbour"  # from an agent that is not an in-neighbour
    STALE = "stale"  # tick older than the newest stored for that neighbour
    FUTURE = "future"  # tick implausibly far ahead of the receiver's own clock (forged)


class DecodeStats:
    """Thread-safe drop counters by ``DropReason`` (callbacks run on many threads)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._counts: dict[DropReason, int] = {}

    def count(self, reason: DropReason) -> None:
        """Count one drop for ``reason``."""
        with self._lock:
            self._counts[reason] = self._counts.get(reason, 0) + 1

    def snapshot(self) -> dict[str, int]:
        """A copy of the counters, keyed by the reason's string value."""
        with self._lock:
            return {str(r): n for r, n in self._counts.items()}

    def total(self) -> int:
        """Total drops over all reasons."""
        with self._lock:
            return sum(self._counts.values())

    def __getitem__(self, reason: DropReason | str) -> int:
        with self._lock:
            return self._counts.get(DropReason(reason), 0)


def encode(msg: StateMsg) -> bytes:
    """Encode ``msg`` into the 88-byte version-1 wire format.

    Raises ``ValueError`` for a message that could not be decoded again (out-of-range integers,
    non-finite floats): a sender bug is reported at the sender, not silently dropped downstream.
    """
    if not 0 <= msg.agent_id <= _U32_MAX:
        raise ValueError(f"agent_id {msg.agent_id} out of range 0..{_U32_MAX}")
    if not 0 <= msg.tick <= _I64_MAX:
        raise ValueError(f"tick {msg.tick} out of range 0..{_I64_MAX}")
    if not 0 <= msg.flags <= _U16_MAX:
        raise ValueError(f"flags {msg.flags} out of range 0..{_U16_MAX}")
    values = (
        float(msg.t_s),
        float(msg.x_m),
        float(msg.y_m),
        float(msg.theta_rad),
        float(msg.v_applied_m_s),
        float(msg.w_applied_rad_s),
        float(msg.v_nominal_m_s),
        float(msg.w_nominal_rad_s),
    )  # FLOAT_FIELDS, spelled out: this runs every tick
    if not all(map(math.isfinite, values)):
        for name, value in zip(FLOAT_FIELDS, values, strict=True):
            if not math.isfinite(value):
                raise ValueError(f"{name} = {value} is not finite")
    body = _BODY.pack(MAGIC, VERSION, int(msg.flags), msg.agent_id, msg.tick, *values)
    return body + _CRC.pack(zlib.crc32(body))


_HEAD = MAGIC + bytes((VERSION,))
_FINITE = math.isfinite


def decode_or_reason(data: object) -> StateMsg | DropReason:
    """Decode ``data``; return the message or the reason it is dropped. Never raises."""
    if type(data) is bytes and len(data) == WIRE_SIZE and data[:5] == _HEAD:
        # the common case, checked in the same order as below (CRC, range, finiteness)
        if zlib.crc32(data[: _BODY.size]) != _CRC.unpack_from(data, _BODY.size)[0]:
            return DropReason.BAD_CRC
        _m, _v, flags, agent_id, tick, t, x, y, th, va, wa, vn, wn = _BODY.unpack_from(data)
        if tick < 0:
            return DropReason.BAD_RANGE
        if not (
            _FINITE(t) and _FINITE(x) and _FINITE(y) and _FINITE(th) and _FINITE(va)
            and _FINITE(wa) and _FINITE(vn) and _FINITE(wn)
        ):  # fmt: skip
            return DropReason.NON_FINITE
        return StateMsg(agent_id, tick, t, x, y, th, va, wa, vn, wn, flags)
    if not isinstance(data, bytes | bytearray | memoryview):
        return DropReason.BAD_TYPE
    try:
        raw = bytes(data)
    except Exception:  # a memoryview of an exotic buffer: still never raise
        return DropReason.BAD_TYPE
    # Magic and version are checked before the length so that a future version with another
    # size is reported as a version problem, not as garbage.
    if len(raw) < 4 or raw[:4] != MAGIC:
        return DropReason.BAD_MAGIC
    if len(raw) < 5 or raw[4] != VERSION:
        return DropReason.BAD_VERSION if len(raw) >= 5 else DropReason.BAD_LENGTH
    if len(raw) != WIRE_SIZE:
        return DropReason.BAD_LENGTH
    body = raw[: _BODY.size]
    (crc,) = _CRC.unpack_from(raw, _BODY.size)
    if zlib.crc32(body) != crc:
        return DropReason.BAD_CRC
    _magic, _version, flags, agent_id, tick, *values = _BODY.unpack(body)
    if tick < 0:
        # Only reachable by a sender that computes a valid CRC over a negative tick.
        return DropReason.BAD_RANGE
    if not all(math.isfinite(v) for v in values):
        return DropReason.NON_FINITE
    # *values: the 8 floats between tick and flags (_BODY), a count mypy cannot see
    return StateMsg(agent_id, tick, *values, flags=flags)  # type: ignore[misc]


def decode(data: object, stats: DecodeStats | None = None) -> StateMsg | None:
    """Decode ``data``; on a bad input count the reason in ``stats`` and return ``None``."""
    result = decode_or_reason(data)
    if isinstance(result, DropReason):
        if stats is not None:
            stats.count(result)
        return None
    return result
