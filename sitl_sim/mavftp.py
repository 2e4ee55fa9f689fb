"""A read-only MAVFTP server (https://mavlink.io/en/services/ftp.html) over a virtual file
system, and ArduPilot's ``@PARAM/param.pck`` parameter file.

``FtpServer.handle(payload) -> [payload, ...]`` answers one FILE_TRANSFER_PROTOCOL payload
(seq u16, session u8, opcode u8, size u8, req_opcode u8, burst_complete u8, padding u8,
offset u32, data[239]) with the reply payloads: ListDirectory, OpenFileRO, ReadFile,
BurstReadFile, TerminateSession and ResetSessions; writes are refused (FileProtected), other
opcodes are UnknownCommand, a short payload is dropped (None). The files are what ``files``
gives for a path at the moment it is opened or listed; directories are the paths' prefixes.

``param_pck`` packs parameters as ArduPilot's AP_Filesystem_Param does (libraries/
AP_Filesystem/README.md): a header (magic 0x671B, or 0x671C with defaults; the count in the
file; the total count), then per parameter one byte type (AP_Param: 1 INT8, 2 INT16, 3 INT32,
4 FLOAT) | flags << 4 (bit 0: a default follows), one byte common_len | (name_len - 1) << 4
(the name's bytes shared with the previous name are left out), the rest of the name, the
value and the optional default, little-endian. MAVProxy's ``param fetch`` and QGroundControl
read the parameters of ArduPilot 4.1+ this way; pymavlink's ``mavftp`` decodes it.
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Iterable

ACK, NAK = 128, 129
TERMINATE, RESET, LIST, OPEN_RO, READ, CREATE, WRITE, REMOVE = 1, 2, 3, 4, 5, 6, 7, 8
MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME, CRC32, BURST_READ = 9, 10, 11, 12, 13, 14, 15
ERR_FAIL, ERR_INVALID_SESSION, ERR_NO_SESSIONS, ERR_EOF = 1, 4, 5, 6
ERR_UNKNOWN_COMMAND, ERR_FILE_PROTECTED, ERR_FILE_NOT_FOUND = 7, 9, 10
_WRITES = {CREATE, WRITE, REMOVE, MKDIR, RMDIR, OPEN_WO, TRUNCATE, RENAME}
_HEADER = struct.Struct("<HBBBBBBI")  # seq, session, opcode, size, req_opcode, burst, pad, offset
DATA_MAX = 239  # bytes of data in one payload (251 - the 12-byte header)
MAX_SESSIONS = 4
BURST_MAX = 64  # payloads one BurstReadFile answers at most (the client asks again from there)

# MAV_PARAM_TYPE -> (AP_Param type, struct format)
_AP_TYPES = {2: (1, "b"), 4: (2, "h"), 6: (3, "i"), 9: (4, "f")}


def param_pck(
    params: Iterable[tuple[str, float, int, float | None]], total: int | None = None
) -> bytes:
    """(name, value, MAV_PARAM_TYPE, default or None) -> the packed file (see above)."""
    rows = list(params)
    with_defaults = any(d is not None for *_, d in rows)
    out = bytearray(struct.pack("<HHH", 0x671C if with_defaults else 0x671B, len(rows),
                                len(rows) if total is None else total))  # fmt: skip
    last = b""
    for name, value, mav_type, default in rows:
        ap_type, fmt = _AP_TYPES.get(mav_type, (4, "f"))
        raw = name.encode()
        common = 0
        while common < min(len(raw), len(last), 15) and raw[common] == last[common]:
            common += 1
        common = min(common, len(raw) - 1)  # at least one byte of the name is written
        has_default = default is not None
        out += bytes([ap_type | (int(has_default) << 4), common | ((len(raw) - common - 1) << 4)])
        out += raw[common:]
        out += struct.pack("<" + fmt, _cast(value, fmt))
        if default is not None:
            out += struct.pack("<" + fmt, _cast(default, fmt))
        last = raw
    return bytes(out)


def _cast(value: float, fmt: str) -> float | int:
    return float(value) if fmt == "f" else int(value)


class FtpServer:
    """One vehicle's MAVFTP sessions over ``files(path) -> bytes | None`` (None: no such
    file) and ``paths`` (every file's full path, for listings)."""

    def __init__(self, files: Callable[[str], bytes | None], paths: Callable[[], list[str]]):
        self._files, self._paths = files, paths
        self._sessions: dict[int, bytes] = {}

    def handle(self, payload: bytes) -> list[bytes] | None:
        """The reply payloads to one request payload; None if it is too short to answer."""
        if len(payload) < _HEADER.size:
            return None
        seq, session, op, size, _, _, _, offset = _HEADER.unpack_from(payload)
        data = payload[_HEADER.size : _HEADER.size + min(size, DATA_MAX)]
        path = data.split(b"\0", 1)[0].decode("utf-8", "replace")

        def reply(kind: int, body: bytes = b"", at: int = 0, burst: int = 0) -> bytes:
            return (
                _HEADER.pack((seq + 1) & 0xFFFF, session, kind, len(body), op, burst, 0, at) + body
            )

        def nak(err: int) -> list[bytes]:
            return [reply(NAK, bytes([err]))]

        if op == TERMINATE:
            self._sessions.pop(session, None)
            return [reply(ACK)]
        if op == RESET:
            self._sessions.clear()
            return [reply(ACK)]
        if op == LIST:
            entries = self._listing(path)
            if entries is None:
                return nak(ERR_FILE_NOT_FOUND)
            if offset >= len(entries):
                return nak(ERR_EOF)
            body = b""
            for e in entries[offset:]:
                if len(body) + len(e) > DATA_MAX:
                    break
                body += e
            return [reply(ACK, body, offset)]
        if op == OPEN_RO:
            content = self._files(_normal(path))
            if content is None:
                return nak(ERR_FILE_NOT_FOUND)
            if session not in self._sessions and len(self._sessions) >= MAX_SESSIONS:
                return nak(ERR_NO_SESSIONS)
            self._sessions[session] = content  # the client's session id, echoed (ArduPilot)
            return [reply(ACK, struct.pack("<I", len(content)))]
        if op in (READ, BURST_READ):
            content = self._sessions.get(session)
            if content is None:
                return nak(ERR_INVALID_SESSION)
            if offset >= len(content):
                return nak(ERR_EOF)
            n = max(1, min(size or DATA_MAX, DATA_MAX))
            if op == READ:
                return [reply(ACK, content[offset : offset + n], offset)]
            starts = list(range(offset, len(content), n))[:BURST_MAX]
            return [reply(ACK, content[a : a + n], a, burst=int(a == starts[-1])) for a in starts]
        if op in _WRITES:
            return nak(ERR_FILE_PROTECTED)
        return nak(ERR_UNKNOWN_COMMAND)

    def _listing(self, path: str) -> list[bytes] | None:
        """Directory ``path``'s entries ("D<name>\\0", "F<name>\\t<size>\\0"), None if no
        file lies below it."""
        base = _normal(path).split("?", 1)[0].strip("/")
        prefix = base + "/" if base else ""
        dirs: dict[str, None] = {}
        files: list[bytes] = []
        for full in self._paths():
            if not full.startswith(prefix):
                continue
            rest = full[len(prefix) :]
            if "/" in rest:
                dirs[rest.split("/", 1)[0]] = None
            else:
                size = len(self._files(full) or b"")
                files.append(f"F{rest}\t{size}\0".encode())
        if not dirs and not files:
            return None
        return [f"D{d}\0".encode() for d in dirs] + files


def _normal(path: str) -> str:
    """A request's path without its leading slash (``/@PARAM/x`` and ``@PARAM/x`` are one)."""
    return path.lstrip("/")
