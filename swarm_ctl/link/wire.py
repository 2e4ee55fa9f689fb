"""The wire: the connection, sending under a lock, and the one receive path."""

from __future__ import annotations

import contextlib
import os
import select
import threading
import time
from typing import TYPE_CHECKING, Any

from swarm_common import mavfast
from swarm_ctl.link.common import (
    _MAX_READS_PER_DRAIN,
    LinkError,
)
from swarm_ctl.link.telemetry import DISPATCHED
from swarm_ctl.mavlink_util import (
    M,
)

if TYPE_CHECKING:
    from swarm_ctl.link.parts import LinkParts as _Link
else:
    _Link = object

# the messages of the control loop and the setup, decoded without pymavlink's parser, and
# every type the link does not read, checked and skipped unread
_SKIPPED = mavfast.SKIPPED
_FAST_NAMES = ("LOCAL_POSITION_NED", "ATTITUDE", "POSITION_TARGET_LOCAL_NED", "HEARTBEAT",
               "COMMAND_ACK", "EXTENDED_SYS_STATE")  # fmt: skip
_FAST_RX: dict[int, mavfast.MessageSpec | mavfast.SkipSpec] = {
    **mavfast.skip_all_but(DISPATCHED),
    **mavfast.specs(*_FAST_NAMES),
}
_SETPOINT = mavfast.spec("SET_POSITION_TARGET_LOCAL_NED")


class WireMixin(_Link):
    """Connection, send lock and receive path of ``MavlinkVehicleLink``."""

    @property
    def local_address(self) -> tuple[str, int] | None:
        """The (host, port) our UDP/TCP socket is bound to, if it is a socket."""
        port: Any = getattr(self._conn, "port", None)  # a socket, a serial port, or None
        try:
            return port.getsockname()[:2]
        except (AttributeError, OSError):
            return None

    def close(self) -> None:
        """Stop the sender thread and close the connection (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake.set()
        if self._sender is not None and self._sender is not threading.current_thread():
            self._sender.join(2.0)
        with contextlib.suppress(OSError):
            self._conn.close()
        with self._waker_lock:  # no stop_waiting() write to a descriptor number reused later
            for fd in (self._waker_r, self._waker_w):
                with contextlib.suppress(OSError):
                    os.close(fd)
            self._waker_r = self._waker_w = -1

    def silent_for_s(self) -> float:
        """Seconds since the vehicle was last heard (any valid message from its sysid and
        component; since the link opened if it never was)."""
        return time.monotonic() - self._heard_s

    def vehicle_gone(self) -> bool:
        """True if the vehicle has been silent for ``silence_timeout_s`` (never without one)."""
        t = self.silence_timeout_s
        return t is not None and self.silent_for_s() >= t

    def stop_waiting(self) -> None:
        """The owner is stopping (Ctrl-C, SIGTERM): from now on no wait of this link outlasts
        ``silence_timeout_s`` of silence from the vehicle, the wait under way included. A
        live vehicle talks all the time, so its waits end as before; a vehicle that is gone
        (its SITL killed with the launcher) no longer holds the owner in a long wait (the
        first tick's, the takeoff's). Thread-safe; call it from a thread, not from a signal
        handler (``swarm_common.stopping.StopOnSignal`` does)."""
        self._stop_waits = True
        with self._waker_lock:
            if self._waker_w >= 0:
                with contextlib.suppress(OSError):  # full: a wake-up is pending anyway
                    os.write(self._waker_w, b"\0")

    def _fileno(self) -> int | None:
        fd = getattr(self._conn, "fd", None)
        if fd is None:
            try:
                fd = self._conn.port.fileno()
            except (AttributeError, OSError):
                fd = None
        return fd

    def _send(self, msg) -> None:
        with self._tx_lock:
            if self._closed:
                return
            self._tx.send(msg)

    def _send_fast(self, sp: mavfast.MessageSpec, values: tuple) -> None:
        """``_send`` of message ``sp`` with ``values`` (pymavlink's field order) encoded by
        ``mavfast``: the same bytes, sequence numbers and signing timestamps as
        ``self._tx.send`` (the sender thread's frames share them, under the lock)."""
        tx = self._tx
        with self._tx_lock:
            if self._closed:
                return
            sig = tx.signing if tx.signing.sign_outgoing else None
            buf = mavfast.encode(sp, values, tx.seq, tx.srcSystem, tx.srcComponent, sig)
            tx.file.write(buf)
            tx.seq = (tx.seq + 1) % 256
            tx.total_packets_sent += 1
            tx.total_bytes_sent += len(buf)

    def _pump(self, timeout_s: float, until) -> bool:
        """Read and dispatch everything that arrives until ``until()`` holds (True) or
        ``timeout_s`` passes (False). Blocks in select(), never sleeps or spins. After
        ``stop_waiting()`` it also returns False once the vehicle has been silent for
        ``silence_timeout_s``."""
        if self._closed:
            raise LinkError("the vehicle link is closed")
        deadline = time.monotonic() + max(timeout_s, 0.0)
        while True:
            self._drain()
            if until():
                return True
            end = deadline
            if self._stop_waits and self.silence_timeout_s is not None:
                end = min(end, self._heard_s + self.silence_timeout_s)
            remaining = end - time.monotonic()
            if remaining <= 0:
                return False
            self._wait_readable(remaining)

    def _wait_readable(self, timeout_s: float) -> None:
        if self._fd is None:  # no selectable descriptor (e.g. some serial drivers)
            self._conn.select(min(timeout_s, 0.01))
            return
        try:
            ready, _, _ = select.select([self._fd, self._waker_r], [], [], timeout_s)
        except (OSError, ValueError) as exc:
            raise LinkError(f"connection {self.url!r} failed: {exc}") from exc
        if self._waker_r in ready:  # stop_waiting(): the caller re-computes its deadline
            with contextlib.suppress(OSError):
                os.read(self._waker_r, 64)

    def _drain(self) -> None:
        conn = self._conn
        # datagrams: the telemetry, heartbeats and acks by the fast decoder (a frame never spans
        # datagrams); whatever it does not take (other types, anything malformed, a signature
        # that does not verify) goes to pymavlink's parser, which drops and counts it
        fast = _FAST_RX if self._datagrams else None
        check = self._rx.check_signature if self._signing else None
        for _ in range(_MAX_READS_PER_DRAIN):
            try:
                data = self._recv_udpin() if self._udpin else conn.recv(4096)
            except OSError as exc:
                raise LinkError(f"connection {self.url!r} failed: {exc}") from exc
            if not data:
                return
            if fast is not None:
                msgs, used = mavfast.decode(data, fast, check)
                if msgs:
                    now = time.monotonic()
                    for m in msgs:
                        if m is _SKIPPED:  # a valid frame of a type the link does not read
                            self.stats["skipped"] += 1
                        else:
                            self.stats["fast_decoded"] += 1
                            self._dispatch(m, now)
                if used == len(data):
                    continue
                data = data[used:]
            msgs = self._rx.parse_buffer(data)
            if self._datagrams and self._rx.buf_len() > 0:
                self.stats["truncated"] += 1
                self._rx.buf = bytearray()
                self._rx.buf_index = 0
                self._rx.expected_length = M.HEADER_LEN_V1 + 2
            if msgs:
                now = time.monotonic()
                for m in msgs:
                    self._dispatch(m, now)

    def _recv_udpin(self) -> bytes:
        """One datagram of a udpin connection (b"" if none), noting its sender. Before the
        autopilot is known every sender is a destination, as in pymavlink; afterwards
        datagrams from other addresses are still parsed (the sysid and signing checks
        apply) but counted as ``foreign_datagrams`` and never become destinations."""
        conn = self._conn
        try:
            data, addr = conn.port.recvfrom(65535)
        except (BlockingIOError, InterruptedError, ConnectionRefusedError):
            return b""
        self._rx_addr = addr
        if self.peer_address is None:
            if addr not in conn.clients:
                with self._tx_lock:  # the sender thread iterates conn.clients
                    conn.clients = {*conn.clients, addr}
                    conn.clients_last_alive[addr] = time.time()
        elif addr != self.peer_address:
            self.stats["foreign_datagrams"] += 1
        return data

    def _rx_hint(self) -> str:
        bad = self.stats["bad_signature"]
        if bad:
            return f" ({bad} frames failed the signature check: wrong signing key?)"
        if self._signing:
            return " (signing is on: does the vehicle use the same key?)"
        return ""
