"""MAVLink 2 codec glue over pymavlink (one datagram in -> accepted messages out).

pymavlink's dialect is imported as a module (never through the MAVLINK_DIALECT environment
variable). ``Channel`` is one MAVLink channel of one vehicle: its own sequence numbers, its own
parser and, when a key is configured, MAVLink 2 signing.

Signing pitfall handled here: pymavlink's ``allow_unsigned_callback`` is consulted not only
for unsigned frames but also for frames whose signature is *wrong*; returning True for an
"allowed unsigned" id therefore lets a forged signed frame through. ``Channel.parse`` rejects
any frame that carries the signed flag but did not verify, whatever the callback said.
Second pitfall: pymavlink records a frame's signing timestamp before it checks the signature,
so one forged frame with a far-future timestamp would lock the genuine sender out; every
signing ``Channel`` is hardened with ``swarm_common.keys.harden_signing``.

``Channel.last_authenticated`` counts the messages of the latest datagram whose signature
verified (with signing off: every accepted message). The UDP loop lets only such a datagram
change a link's peer address, so an unsigned sender cannot divert the replies and telemetry.

Fast paths (``swarm_common.mavfast``, byte-for-byte pymavlink's encoding): ``Channel.parse``
first decodes the per-tick message, SET_POSITION_TARGET_LOCAL_NED, from the front of a
datagram while its frames are complete, CRC-correct and (signing on) verified by this
channel's own hardened pymavlink ``check_signature``; whatever is left (any other message, a
malformed, unsigned or wrongly signed frame) goes through pymavlink exactly as before, which
drops and counts it. ``Channel.pack_fast`` encodes the lock-step sample (LOCAL_POSITION_NED,
ATTITUDE) from its field values, signed when the channel signs.
"""

from __future__ import annotations

import math
import struct
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, ClassVar, TypeAlias

from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from swarm_common import mavfast
from swarm_common.keys import harden_signing

M = mavlink2  # short alias used by the rest of the package
Message: TypeAlias = Any  # a pymavlink message (pymavlink has no type information)
EARTH_RADIUS_M = 6378137.0  # WGS-84 equatorial radius: the flat-earth local <-> global map
SIGNING_EPOCH_UNIX_S = 1420070400  # MAVLink signing timestamps count 10 µs since 2015-01-01


MAVLINK_MSG_ID_PROTOCOL_VERSION = 300


class ProtocolVersionMessage(mavlink2.MAVLink_message):
    """PROTOCOL_VERSION (id 300), which pymavlink 2.4.50's dialects lack; the fields and
    CRC extra (217, from the message definition) are MAVLink's."""

    id = MAVLINK_MSG_ID_PROTOCOL_VERSION
    msgname = "PROTOCOL_VERSION"
    fieldnames: ClassVar[list[str]] = [
        "version", "min_version", "max_version", "spec_version_hash", "library_version_hash"
    ]  # fmt: skip
    crc_extra = 217
    unpacker = struct.Struct("<HHH8B8B")

    def __init__(self, version: int, min_version: int, max_version: int) -> None:
        M.MAVLink_message.__init__(self, self.id, self.msgname)
        self._fieldnames = self.fieldnames
        self._instance_field, self._instance_offset = None, -1
        self.version, self.min_version, self.max_version = version, min_version, max_version
        self.spec_version_hash = [0] * 8
        self.library_version_hash = [0] * 8

    def pack(self, mav, force_mavlink1: bool = False) -> bytes:
        body = self.unpacker.pack(
            self.version, self.min_version, self.max_version,
            *self.spec_version_hash, *self.library_version_hash,
        )  # fmt: skip
        return self._pack(mav, self.crc_extra, body, force_mavlink1=force_mavlink1)


def message_id(name: str) -> int | None:
    """MAVLink message id for a name such as "HEARTBEAT", or None."""
    if name.upper() == "PROTOCOL_VERSION":
        return MAVLINK_MSG_ID_PROTOCOL_VERSION
    return getattr(M, f"MAVLINK_MSG_ID_{name.upper()}", None)


def signing_timestamp_now() -> int:
    """The current MAVLink signing timestamp (10 µs units since 2015-01-01)."""
    return int(max(time.time() - SIGNING_EPOCH_UNIX_S, 0.0) * 100_000)


# decoded on the fast path: the message every lock-step tick brings (one per vehicle)
FAST_RX = mavfast.specs("SET_POSITION_TARGET_LOCAL_NED")
# encoded on the fast path: the lock-step sample of every tick
FAST_TX = {
    n: mavfast.spec(n) for n in ("LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED")
}


@dataclass
class ParseResult:
    """Messages accepted from one datagram plus what was dropped, by reason. ``raws`` holds,
    per message, its frame's bytes when it came off the fast path (None: ``get_msgbuf()``)."""

    messages: list
    dropped: Counter
    authenticated: int = 0  # messages whose signature verified (signing off: all accepted)
    raws: list | None = None


class Channel:
    """One MAVLink channel (encoder + parser) of system ``sysid`` component ``compid``."""

    def __init__(
        self,
        sysid: int,
        compid: int = 1,
        signing_key: bytes | None = None,
        allow_unsigned: tuple[str, ...] = (),
        link_id: int = 0,
    ) -> None:
        self.mav = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self.signing = signing_key is not None
        self.last_authenticated = 0  # of the latest parse(), see the module docstring
        self._allowed = {message_id(n) for n in allow_unsigned}
        self._link_id = link_id
        if signing_key is not None:
            self.configure_signing(signing_key)

    def configure_signing(self, key: bytes | None, timestamp: int | None = None) -> None:
        """Sign and verify with ``key`` from now on (None: signing off). SETUP_SIGNING and the
        configured keys both come here; ``timestamp`` (10 µs units) starts the outgoing count."""
        sig = self.mav.signing
        if key is None:
            self.signing = False
            sig.secret_key = None
            sig.sign_outgoing = False
            sig.allow_unsigned_callback = None
            return
        self.signing = True
        allowed = self._allowed
        sig.secret_key = key
        sig.sign_outgoing = True
        sig.link_id = self._link_id
        sig.timestamp = max(timestamp or 0, signing_timestamp_now())
        sig.allow_unsigned_callback = lambda _mav, msg_id: msg_id in allowed
        harden_signing(self.mav)

    def pack(self, msg) -> bytes:
        """Serialise one message (advances this channel's sequence number)."""
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256
        return buf

    def pack_fast(self, spec: mavfast.MessageSpec, values: tuple) -> bytes:
        """``pack`` of a message given as its field values (pymavlink's field order), on the
        fast path: the same bytes, signed when this channel signs."""
        mav = self.mav
        buf = mavfast.encode(
            spec, values, mav.seq, mav.srcSystem, mav.srcComponent,
            mav.signing if self.signing else None,
        )  # fmt: skip
        mav.seq = (mav.seq + 1) % 256
        return buf

    def parse(self, data: bytes, dropped: Counter | None = None) -> ParseResult:
        """Parse one datagram. Partial frames left at the end are dropped as truncated.

        Drop reasons are added to ``dropped`` (a fresh Counter if None)."""
        if dropped is None:
            dropped = Counter()
        mav = self.mav
        fast, off = mavfast.decode(data, FAST_RX, mav.check_signature if self.signing else None)
        if fast:
            raws = []
            start = 0
            for _ in fast:  # each frame's bytes, for the .tlog
                end = start + 12 + data[start + 1] + (13 if data[start + 2] & 1 else 0)
                raws.append(data[start:end])
                start = end
            if off == len(data):  # the common case: the datagram was one setpoint
                self.last_authenticated = len(fast)
                return ParseResult(fast, dropped, len(fast), raws)
            data = data[off:]
        out = []
        msgs = []
        try:
            m = mav.parse_char(data)
            while m is not None:
                msgs.append(m)
                if mav.buf_len() == 0:
                    break
                m = mav.parse_char(b"")
        except Exception:  # robust_parsing should prevent this; never let input crash us
            dropped["malformed"] += 1
        for m in msgs:
            t = m.get_type()
            if t == "BAD_DATA":
                reason = str(getattr(m, "reason", ""))
                if "signature" in reason.lower():
                    raw = m.get_msgbuf()
                    signed = len(raw) > 2 and raw[0] == 253 and raw[2] & M.MAVLINK_IFLAG_SIGNED
                    dropped["bad_signature" if signed else "unsigned"] += 1
                elif "CRC" in reason:
                    dropped["bad_crc"] += 1
                else:
                    dropped["malformed"] += 1
                continue
            if t == "UNKNOWN" or isinstance(m, M.MAVLink_unknown):
                dropped["unknown_id"] += 1
                continue
            if self.signing and not m.get_signed() and (m._header.incompat_flags & 1):
                # the allow-unsigned callback passed a frame whose signature is wrong
                dropped["bad_signature"] += 1
                continue
            out.append(m)
        authenticated = sum(1 for m in out if m.get_signed()) if self.signing else len(out)
        if mav.buf_len() > 0:
            dropped["truncated"] += 1
            mav.buf = bytearray()
            mav.buf_index = 0
            mav.expected_length = M.HEADER_LEN_V1 + 2
        if fast:  # fast-path frames first, then the rest, in the datagram's order
            self.last_authenticated = authenticated + len(fast)
            return ParseResult(
                fast + out, dropped, authenticated + len(fast), raws + [None] * len(out)
            )
        self.last_authenticated = authenticated
        return ParseResult(out, dropped, authenticated)


def finite_int(x: float) -> int | None:
    """int(x) for a finite float parameter, None for NaN / ±inf (which int() cannot take)."""
    return int(x) if math.isfinite(x) else None


def stamp_ms(tick: int, dt_s: float) -> int:
    """time_boot_ms of tick n: round(n · T · 1000) (Python's round, half to even)."""
    return round(tick * dt_s * 1000.0)


def stamp_us(tick: int, dt_s: float) -> int:
    """Simulated time of tick n in integer microseconds: round(n · T · 1e6)."""
    return round(tick * dt_s * 1_000_000.0)
