"""Fast MAVLink 2 encode/decode of a few fixed-size messages, byte-for-byte as pymavlink.

pymavlink's generic path costs tens of µs per message (a parser state machine per byte
run, a message object with a dozen attributes, header objects); a control tick handles a few
messages of a few known types. This module does just those: one ``struct`` unpack of the
header, the CRC (``fastcrc``, as pymavlink uses it, or the same CRC-16/MCRF4XX in Python), one
``struct`` unpack of the payload, and a small named tuple with pymavlink's field names and the
``get_type()`` / ``get_srcSystem()`` / ``get_srcComponent()`` / ``get_seq()`` accessors. The
message layouts (wire order, CRC extra, sizes) are read from pymavlink's own dialect classes,
never written out here.

It is a fast path, not a second parser: ``decode`` takes frames from the front of a datagram
only while each one is complete, of a known type, well formed, CRC-correct and (with signing
on) signed with a verified signature — the verification is the caller's own pymavlink
``MAVLink.check_signature`` (with ``swarm_common.keys.harden_signing``: a failed check leaves
no trace), so the timestamp and replay rules are pymavlink's. It stops at the first frame that
is anything else and returns where; the caller hands the rest of the datagram to pymavlink,
which drops and counts malformed frames exactly as before. ``encode`` produces the bytes
pymavlink's ``MAVLink.send`` would (MAVLink 2, trailing zeros of the payload stripped, signed
when a signing state is given, whose timestamp it advances as pymavlink does).

Shared by the agent's vehicle link and the SITL (``swarm_common`` imports neither).
Tested against pymavlink's encoder and decoder in ``tests/link/test_mavfast.py``.
"""

from __future__ import annotations

import hashlib
import operator
import struct
from collections import namedtuple
from collections.abc import Callable, Collection, Mapping
from typing import TYPE_CHECKING, Any, cast

from pymavlink.dialects.v20 import ardupilotmega as _M

_mcrf4xx: Callable[[bytes, int], int] | None
try:  # the CRC pymavlink itself uses when it is installed (it is, with pymavlink 2.4.50)
    from fastcrc.crc16 import mcrf4xx as _mcrf4xx
except Exception:  # pragma: no cover - exercised only without fastcrc
    _mcrf4xx = None

__all__ = ["SKIPPED", "MessageSpec", "SkipSpec", "crc16", "decode", "encode", "skip_all_but",
           "spec", "specs"]  # fmt: skip

MAGIC_V2 = 0xFD
IFLAG_SIGNED = 0x01
HEADER_LEN = 10  # magic .. msgid (3 bytes)
SIGNATURE_LEN = 13  # link id, 6-byte timestamp, 6-byte signature
_HEADER = struct.Struct("<BBBBBBBHB")


def _crc16_py(data: bytes, crc: int = 0xFFFF) -> int:
    for b in data:
        tmp = b ^ (crc & 0xFF)
        tmp = (tmp ^ (tmp << 4)) & 0xFF
        crc = (crc >> 8) ^ (tmp << 8) ^ (tmp << 3) ^ (tmp >> 4)
    return crc & 0xFFFF


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/MCRF4XX (MAVLink's X.25 checksum) of ``data``, continuing from ``crc``."""
    if _mcrf4xx is not None:
        return _mcrf4xx(bytes(data), crc)
    return _crc16_py(data, crc)


class _Accessors:
    """pymavlink's message accessors, for the named tuples below."""

    __slots__ = ()
    msgname = ""
    id = -1
    if TYPE_CHECKING:  # what the named tuple it is mixed into provides
        _fields: tuple[str, ...]

        def __getitem__(self, i: Any) -> Any: ...

    def get_type(self) -> str:
        return self.msgname

    def get_msgId(self) -> int:
        return self.id

    def get_srcSystem(self) -> int:
        return self[-4]

    def get_srcComponent(self) -> int:
        return self[-3]

    def get_seq(self) -> int:
        return self[-2]

    def get_signed(self) -> bool:
        """Whether the frame's signature was verified (pymavlink's ``_signed``)."""
        return self[-1]

    def to_dict(self) -> dict[str, Any]:
        d = {"mavpackettype": self.msgname}
        d.update(zip(self._fields[:-4], self[:-4], strict=True))
        return d


def _getter(idx: list[int]) -> Callable[[tuple], tuple]:
    """items idx of a tuple, as a tuple (itemgetter returns a bare item for one index)."""
    if len(idx) == 1:
        i = idx[0]
        return lambda t: (t[i],)
    return operator.itemgetter(*idx)


class MessageSpec:
    """The wire layout of one message type, from its pymavlink class."""

    def __init__(self, cls: Any) -> None:  # a pymavlink message class (untyped)
        if sum(cls.lengths) != len(cls.lengths) or "s" in cls.unpacker.format:
            raise ValueError(f"{cls.msgname}: arrays and strings are not supported here")
        self.cls = cls
        self.id: int = cls.id
        self.name: str = cls.msgname
        self.fieldnames: tuple[str, ...] = tuple(cls.fieldnames)
        self.crc_extra: int = cls.crc_extra
        self.extra = bytes([cls.crc_extra])
        self.struct: struct.Struct = cls.unpacker
        self.size: int = cls.unpacker.size
        # wire order -> field order (pymavlink sorts the fields by type size on the wire)
        self.to_fields = _getter(list(cls.orders))
        self.to_wire = _getter([cls.fieldnames.index(n) for n in cls.ordered_fieldnames])
        # a class named and shaped at run time (mypy types literal namedtuple definitions only)
        base = namedtuple(  # type: ignore[misc]
            f"Fast_{cls.msgname}",
            (*cls.fieldnames, "mav_src_system", "mav_src_component", "mav_seq", "mav_signed"),
        )
        self.message = type(base.__name__, (_Accessors, base), {
            "__slots__": (), "msgname": cls.msgname, "id": cls.id,
        })  # fmt: skip


_SPECS: dict[int, MessageSpec] = {}


def spec(name: str) -> MessageSpec:
    """The (cached) spec of message ``name`` ("LOCAL_POSITION_NED", ...)."""
    cls = _M.mavlink_map[getattr(_M, f"MAVLINK_MSG_ID_{name}")]
    s = _SPECS.get(cls.id)
    if s is None:
        s = _SPECS[cls.id] = MessageSpec(cls)
    return s


def specs(*names: str) -> dict[int, MessageSpec]:
    """{msgid: spec} for the message names, the table ``decode`` takes."""
    return {s.id: s for s in map(spec, names)}


class SkipSpec:
    """A message type the receiver does not read: ``decode`` checks such a frame like any
    other (complete, CRC, signature) and returns ``SKIPPED`` for it instead of a message."""

    def __init__(self, cls: Any) -> None:  # a pymavlink message class (untyped)
        self.id: int = cls.id
        self.name: str = cls.msgname
        self.extra = bytes([cls.crc_extra])


SKIPPED = object()  # what ``decode`` returns for a frame of a ``SkipSpec`` type


def skip_all_but(names: Collection[str]) -> dict[int, SkipSpec]:
    """{msgid: SkipSpec} of every message of the dialect not in ``names``: merged into a
    ``decode`` table, the frames a receiver would only drop are checked and skipped without
    being unpacked (pymavlink's parse of a message it then ignores costs tens of µs)."""
    return {i: SkipSpec(c) for i, c in _M.mavlink_map.items() if c.msgname not in names}


def decode(
    data: bytes,
    table: Mapping[int, MessageSpec | SkipSpec],
    check_signature: Callable[[bytearray, int, int], bool] | None = None,
) -> tuple[list, int]:
    """Decode frames from the front of ``data`` (one datagram) while they are of types in
    ``table`` and valid; returns (messages, offset of the first byte not consumed). A valid
    frame of a ``SkipSpec`` type gives ``SKIPPED`` in place of a message.

    ``check_signature(msgbuf, sysid, compid)``: the receiver's signing check (pymavlink's
    ``MAVLink.check_signature``) when signing is on; then an unsigned frame, or one that fails
    the check, stops decoding (pymavlink then rejects and counts it). None: signing off,
    signatures are not looked at (as pymavlink without a key).
    """
    if not isinstance(data, bytes):
        data = bytes(data)
    out = []
    n = len(data)
    off = 0
    unpack_header = _HEADER.unpack_from
    crc = _mcrf4xx if _mcrf4xx is not None else _crc16_py
    while n - off >= HEADER_LEN + 2:
        magic, plen, incompat, _compat, seq, sysid, compid, idlo, idhi = unpack_header(data, off)
        if magic != MAGIC_V2 or incompat & ~IFLAG_SIGNED:
            break
        sp = table.get(idlo | (idhi << 16))
        if sp is None:
            break
        signed = incompat & IFLAG_SIGNED
        pend = off + HEADER_LEN + plen
        end = pend + 2 + (SIGNATURE_LEN if signed else 0)
        if end > n:
            break
        if crc(sp.extra, crc(data[off + 1 : pend], 0xFFFF)) != data[pend] | (data[pend + 1] << 8):
            break
        verified = False
        if check_signature is not None:
            if not signed or not check_signature(bytearray(data[off:end]), sysid, compid):
                break
            verified = True
        if sp.__class__ is SkipSpec:
            out.append(SKIPPED)
            off = end
            continue
        sp = cast(MessageSpec, sp)  # not a SkipSpec (above)
        payload = data[off + HEADER_LEN : pend]
        if plen != sp.size:
            payload = payload[: sp.size] if plen > sp.size else payload + bytes(sp.size - plen)
        values = sp.to_fields(sp.struct.unpack(payload))
        out.append(sp.message(*values, sysid, compid, seq, verified))
        off = end
    return out, off


def encode(
    sp: MessageSpec,
    values: tuple,
    seq: int,
    sysid: int,
    compid: int,
    signing: Any = None,
) -> bytes:
    """The MAVLink 2 frame of message ``sp`` with ``values`` in pymavlink's field order
    (``sp.fieldnames``), as pymavlink's ``MAVLink.send`` would write it.

    ``signing``: a pymavlink ``MAVLinkSigning`` (``secret_key``, ``link_id``, ``timestamp``)
    to sign with — its timestamp is advanced by one, as pymavlink does; None: unsigned. The
    caller advances its own sequence number.
    """
    payload = sp.struct.pack(*sp.to_wire(values))
    stripped = payload.rstrip(b"\x00")
    if len(stripped) != len(payload):
        payload = stripped or payload[:1]
    incompat = IFLAG_SIGNED if signing is not None else 0
    head = _HEADER.pack(
        MAGIC_V2, len(payload), incompat, 0, seq, sysid, compid, sp.id & 0xFFFF, sp.id >> 16
    )
    body = head + payload
    crc = crc16(sp.extra, crc16(body[1:]))
    frame = body + bytes((crc & 0xFF, crc >> 8))
    if signing is None:
        return frame
    ts = signing.timestamp
    frame += bytes((signing.link_id & 0xFF,)) + (ts & 0xFFFFFFFFFFFF).to_bytes(6, "little")
    frame += hashlib.sha256(signing.secret_key + frame).digest()[:6]
    signing.timestamp = ts + 1
    return frame
