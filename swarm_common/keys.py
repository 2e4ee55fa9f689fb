"""MAVLink 2 signing keys for a swarm: derived from one swarm secret, or loaded from a file.

Standard library only, so that the SITL, the launcher and the agent may all import it (the
agent never imports ``sitl_sim``).

Derivation (one 32-byte key per vehicle, so that a key stolen from one vehicle does not
command another)::

    vehicle_key(secret, sysid) = HMAC-SHA256(secret, b"vehicle-<sysid>")   # sysid 1..255
    gcs_key(secret)            = HMAC-SHA256(secret, b"gcs")               # the shared GCS link

Files:

- a *secret file* holds the swarm secret as hex text (>= 32 bytes = 64 hex digits; spaces,
  newlines and ``#`` comment lines are ignored). ``load_secret`` refuses a file that group or
  others may read (like ssh) unless ``require_private=False``.
- a *key file* lists explicit keys, one ``<sysid> <64 hex>`` per line (``#`` comments);
  ``gcs <64 hex>`` gives the GCS key.

Keys are never logged: errors name the file and the line, never the value; log
``fingerprint(key)`` (8 hex digits of SHA-256) to tell keys apart.

pymavlink pitfall (2.4.x, reproduced in tests/security): ``MAVLink.check_signature`` stores a
frame's timestamp as the stream's "latest" *before* it compares the signature, so one wrongly
signed frame with a far-future timestamp (and the spoofed link id / sysid / compid) makes every
later genuine frame of that stream "old" -- a denial of service by anyone who can send one
datagram. ``harden_signing(mav)`` restores the stream's timestamp when the check fails; apply it
to every signing codec that parses input (the SITL's channels do).
"""

from __future__ import annotations

import hashlib
import hmac
import os
import stat
import types
from pathlib import Path
from typing import Any

KEY_LEN = 32
MIN_SECRET_LEN = 32


class SigningKeyError(ValueError):
    """A key or secret is malformed, or its file is unsafe (the message never holds a key)."""


def vehicle_key(secret: bytes, sysid: int) -> bytes:
    """The 32-byte signing key of vehicle ``sysid`` (1..255): HMAC-SHA256(secret, "vehicle-N")."""
    _check_secret(secret)
    if isinstance(sysid, bool) or not isinstance(sysid, int) or not 1 <= sysid <= 255:
        raise SigningKeyError(f"sysid = {sysid!r}: expected an integer 1..255")
    return hmac.new(secret, f"vehicle-{sysid}".encode(), hashlib.sha256).digest()


def gcs_key(secret: bytes) -> bytes:
    """The 32-byte signing key of the shared GCS link: HMAC-SHA256(secret, "gcs")."""
    _check_secret(secret)
    return hmac.new(secret, b"gcs", hashlib.sha256).digest()


def fleet_keys(secret: bytes, count: int, first_sysid: int = 1) -> list[bytes]:
    """Keys of vehicles ``first_sysid .. first_sysid + count - 1`` (vehicle i = sysid i + 1)."""
    return [vehicle_key(secret, first_sysid + i) for i in range(count)]


def parse_key(text: str, what: str = "key") -> bytes:
    """64 hex digits -> 32 bytes; raises ``SigningKeyError`` naming ``what`` (never the value)."""
    try:
        key = bytes.fromhex(text.strip())
    except (TypeError, ValueError, AttributeError):
        raise SigningKeyError(f"{what}: not hex digits (value not shown)") from None
    if len(key) != KEY_LEN:
        raise SigningKeyError(f"{what}: {len(key)} bytes, expected {KEY_LEN} (64 hex digits)")
    return key


def fingerprint(key: bytes) -> str:
    """8 hex digits of SHA-256(key): safe to log, tells keys apart."""
    return hashlib.sha256(key).hexdigest()[:8]


def load_secret(path: str | Path, *, require_private: bool = True) -> bytes:
    """Read a swarm secret (hex text, >= 32 bytes) from ``path``."""
    text = _read_private(Path(path), require_private)
    lines = [ln.split("#", 1)[0] for ln in text.splitlines()]
    hex_text = "".join("".join(lines).split())
    try:
        secret = bytes.fromhex(hex_text)
    except ValueError:
        raise SigningKeyError(
            f"secret file {str(path)!r}: not hex digits (value not shown)"
        ) from None
    _check_secret(secret, f"secret file {str(path)!r}")
    return secret


def load_key_file(path: str | Path, *, require_private: bool = True) -> dict[int | str, bytes]:
    """Read ``<sysid> <64 hex>`` lines (and optionally ``gcs <64 hex>``) -> {sysid|"gcs": key}."""
    text = _read_private(Path(path), require_private)
    out: dict[int | str, bytes] = {}
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        where = f"key file {str(path)!r} line {n}"
        parts = line.split()
        if len(parts) != 2:
            raise SigningKeyError(f"{where}: expected '<sysid> <64 hex>' or 'gcs <64 hex>'")
        name, value = parts
        if name == "gcs":
            ident: int | str = "gcs"
        elif name.isdigit() and 1 <= int(name) <= 255:
            ident = int(name)
        else:
            raise SigningKeyError(f"{where}: {name!r} is not a sysid 1..255 or 'gcs'")
        if ident in out:
            raise SigningKeyError(f"{where}: duplicate entry for {name}")
        out[ident] = parse_key(value, where)
    return out


def _check_secret(secret: bytes, what: str = "swarm secret") -> None:
    if not isinstance(secret, bytes | bytearray) or len(secret) < MIN_SECRET_LEN:
        n = len(secret) if isinstance(secret, bytes | bytearray) else type(secret).__name__
        raise SigningKeyError(f"{what}: {n} bytes, expected at least {MIN_SECRET_LEN}")


def _read_private(path: Path, require_private: bool) -> str:
    try:
        st = path.stat()
        if require_private and os.name == "posix" and st.st_mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise SigningKeyError(
                f"{str(path)!r} is readable by group/others (mode {stat.S_IMODE(st.st_mode):o}); "
                "chmod 600 it"
            )
        return path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise SigningKeyError(f"key file {str(path)!r}: not found") from None
    except UnicodeDecodeError:
        raise SigningKeyError(f"key file {str(path)!r}: not ASCII text") from None


def harden_signing(mav: Any) -> Any:
    """Make ``mav.check_signature`` (a pymavlink ``MAVLink``) leave the stream timestamps alone
    when a frame fails the check (see the module docstring); returns ``mav``. Idempotent."""
    if getattr(mav, "_swarm_ctl_hardened", False):
        return mav
    original = type(mav).check_signature

    def check_signature(self: Any, msgbuf: Any, src_system: int, src_component: int) -> bool:
        stream = (msgbuf[-13], src_system, src_component)
        stamps = self.signing.stream_timestamps
        had, old = stream in stamps, stamps.get(stream)
        if original(self, msgbuf, src_system, src_component):
            return True
        if had:
            stamps[stream] = old
        else:
            stamps.pop(stream, None)
        return False

    mav.check_signature = types.MethodType(check_signature, mav)
    mav._swarm_ctl_hardened = True
    return mav
