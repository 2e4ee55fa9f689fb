"""The thin UDP loop around SitlCore, and the public ``Sitl`` API.

Port scheme (PX4 multi-vehicle convention, every number configurable, see sitl_sim.config):

- API link of vehicle i (0-based; sysid i + 1, compid 1): the SITL binds
  ``host:(api_local_port_base + i)`` (default 127.0.0.1:14580 + i; 0 = OS-chosen) and sends
  to ``api_remote_host:(api_remote_port_base + i)`` (default 127.0.0.1:14540 + i; a vehicle's
  own ``api_remote_host`` / ``api_remote_port`` override the fleet's), so an agent
  connects with pymavlink ``udpin:127.0.0.1:14540+i``. Whoever sends to the vehicle's local
  port becomes its peer: replies and telemetry then go to that address (like PX4's and
  ArduPilot's UDP links).
- GCS link: one socket for all vehicles, bound to ``host:gcs_local_port`` (default 18570),
  sending to ``gcs_remote_host:gcs_remote_port`` (default 127.0.0.1:14550); incoming messages
  are routed by target_system (0 = every vehicle); the sender becomes the peer.

Use in-process::

    with Sitl(SitlConfig.fleet(2)) as sitl:   # binds and runs in a background thread
        print(sitl.endpoints())
    # or: sitl = Sitl(cfg); sitl.run()  (blocks; sitl.stop() from another thread/signal)
"""

from __future__ import annotations

import contextlib
import select
import selectors
import socket
import threading
import time
from collections.abc import Iterable
from typing import cast

from sitl_sim.clock import BARRIER_RESEND_S, TickClock
from sitl_sim.config import SitlConfig
from sitl_sim.core import SitlCore

__all__ = ["BARRIER_RESEND_S", "Sitl"]

_RCVBUF = 1 << 20


class Sitl:
    """N simulated autopilots on UDP. ``run()`` blocks until ``stop()`` or ``max_ticks``."""

    def __init__(self, config: SitlConfig) -> None:
        self.config = config
        self.core = SitlCore(config)
        self._stop = threading.Event()
        self._bound = threading.Event()
        self._thread: threading.Thread | None = None
        self.api_socks: list[socket.socket] = []
        self.api_peers: list[tuple[str, int]] = []
        self.gcs_sock: socket.socket | None = None
        self.gcs_peer: tuple[str, int] | None = None
        self.error: BaseException | None = None
        self._cpu_s = 0.0  # process CPU time spent while the loop ran (all threads)
        self._wall_s = 0.0
        self._loop_ticks = 0
        # the clock of the running (or last) loop: its lock-step turnaround figures
        self._clock: TickClock | None = None

    # ------------------------------------------------------------------ sockets
    def bind(self) -> None:
        """Create and bind every socket (idempotent)."""
        if self._bound.is_set():
            return
        cfg = self.config
        for i, v in enumerate(cfg.vehicles):
            if v.api_local_port is not None:
                local = v.api_local_port
            else:
                local = cfg.api_local_port_base + i if cfg.api_local_port_base else 0
            self.api_socks.append(_udp(cfg.host, local))
            self.api_peers.append(v.api_remote(i, cfg))
        if cfg.gcs_enabled:
            self.gcs_sock = _udp(cfg.host, cfg.gcs_local_port)
            self.gcs_peer = (cfg.gcs_remote_host, cfg.gcs_remote_port)
        self._bound.set()

    def api_address(self, index: int) -> tuple[str, int]:
        """The (host, port) vehicle ``index``'s API socket is bound to."""
        return self.api_socks[index].getsockname()[:2]

    def gcs_address(self) -> tuple[str, int] | None:
        return self.gcs_sock.getsockname()[:2] if self.gcs_sock is not None else None

    def endpoints(self) -> list[str]:
        """Human-readable endpoint lines (printed by the CLI on start)."""
        self.bind()
        cfg = self.config
        lines = [
            f"sitl-sim: {cfg.count} vehicle(s), clock {_clock_text(cfg)}, T = {cfg.dt_s} s"
            + (f", logs in {cfg.log_dir}" if cfg.log_dir else "")
            + (
                ", signing on"
                if cfg.signing_key or any(v.signing_key for v in cfg.vehicles)
                else ""
            )
        ]
        for i, v in enumerate(cfg.vehicles):
            h, p = self.api_address(i)
            rh, rp = self.api_peers[i]
            lines.append(
                f"  vehicle {i} sysid {i + 1} {v.personality}: api {h}:{p} -> {rh}:{rp}"
                f"  (agent: udpin:{rh}:{rp})"
            )
        if self.gcs_sock is not None:
            h, p = cast(tuple[str, int], self.gcs_address())  # None only without gcs_sock
            rh, rp = cast(tuple[str, int], self.gcs_peer)  # set with gcs_sock
            lines.append(f"  gcs (all vehicles): {h}:{p} -> {rh}:{rp}  (gcs: udpin:{rh}:{rp})")
        return lines

    # ------------------------------------------------------------------ lifecycle
    def start(self) -> Sitl:
        """Bind, then run in a daemon thread; returns once the sockets are bound."""
        self.bind()
        self._thread = threading.Thread(target=self._run_guarded, name="sitl", daemon=True)
        self._thread.start()
        return self

    def _run_guarded(self) -> None:
        try:
            self.run()
        except BaseException as exc:  # surfaced through .error for in-process users
            self.error = exc

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the loop to finish (safe from signal handlers and other threads)."""
        self._stop.set()
        if self._thread is not None and threading.current_thread() is not self._thread:
            self._thread.join(timeout)

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self) -> Sitl:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    def close(self) -> None:
        for s in self.api_socks:
            s.close()
        if self.gcs_sock is not None:
            self.gcs_sock.close()
        self.core.close()

    # ------------------------------------------------------------------ the loop
    def run(self) -> None:
        """Serve until stop() or max_ticks; always closes sockets and logs."""
        self.bind()
        cpu0, wall0, tick0 = time.process_time(), time.monotonic(), self.core.tick
        try:
            self._loop()
        finally:
            self._cpu_s += time.process_time() - cpu0
            self._wall_s += time.monotonic() - wall0
            self._loop_ticks += self.core.tick - tick0
            self.close()

    def stats(self) -> dict:
        """``SitlCore.stats()`` plus the loop's cost: ``loop`` = {"ticks", "wall_s", "cpu_s",
        "cpu_us_per_tick"} (process CPU time while it ran: what one tick costs the SITL) and,
        over the ticks the lock-step vehicles released, "released_ticks",
        "turnaround_us_mean" / "turnaround_us_max": wall time from the last setpoint's
        arrival to the next tick's telemetry sent (what every agent waits for; wall time, so it
        includes whatever else ran on the cores meanwhile)."""
        ticks, c = self._loop_ticks, self._clock
        turns = c.released_ticks if c is not None else 0
        out = self.core.stats()
        out["loop"] = {
            "ticks": ticks,
            "wall_s": round(self._wall_s, 3),
            "cpu_s": round(self._cpu_s, 3),
            "cpu_us_per_tick": round(self._cpu_s / ticks * 1e6, 1) if ticks else None,
            "released_ticks": turns,
            "turnaround_us_mean": round(c.turnaround_s / turns * 1e6, 1)
            if c is not None and turns
            else None,
            "turnaround_us_max": round(c.turnaround_max_s * 1e6, 1)
            if c is not None and turns
            else None,
        }
        return out

    def _send_telemetry(self) -> None:
        """The tick's telemetry: one datagram per link and destination (frames bundled)."""
        api, gcs = self.core.telemetry()
        socks, peers = self.api_socks, self.api_peers
        for i, frames in enumerate(api):
            if frames:
                _send_frames(socks[i], frames, peers[i])
        if gcs and self.gcs_sock is not None:
            _send_frames(self.gcs_sock, gcs, self.gcs_peer)

    def _drain(self, sock: socket.socket, index: int) -> None:
        """Every datagram queued on one socket (until EAGAIN); replies bundled per datagram."""
        core = self.core
        recvfrom = sock.recvfrom
        while True:
            try:
                data, addr = recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ICMP port unreachable reported on the socket
                core.counters["socket_errors"] += 1
                return
            # with signing on, only a datagram holding a correctly signed message may move
            # the peer (else any unsigned sender could divert the replies and telemetry)
            if index < 0:
                replies = core.handle_gcs(data)
                if core.gcs_channel.last_authenticated or not core.gcs_channel.signing:
                    self.gcs_peer = addr[:2]
            else:
                replies = core.handle(index, data, "api")
                ch = core.vehicles[index].channels["api"]
                if ch.last_authenticated or not ch.signing:
                    self.api_peers[index] = addr[:2]
            if replies:
                _send_frames(sock, replies, addr)

    def _loop(self) -> None:
        """The shared clock (sitl_sim.clock.TickClock) fed by the sockets."""
        core = self.core
        socks = list(enumerate(self.api_socks))
        if self.gcs_sock is not None:
            socks.append((-1, self.gcs_sock))
        poller = _Poller(socks)
        # released / paced / gated, updated per datagram instead of asked of every vehicle at
        # every wake-up (sitl_sim.core.GateTracker)
        gate = core.gate()
        poll = poller.poll
        drain = self._drain
        update, reset = gate.update, gate.reset

        def wait(timeout_s: float) -> bool:
            ready = poll(timeout_s)
            for sock, index in ready:
                drain(sock, index)
                if index < 0:
                    reset()  # the GCS link reaches every vehicle
                else:
                    update(index)
            return bool(ready)

        def resend(pairs: Iterable[tuple[int, list[bytes]]]) -> None:
            for i, frames in pairs:
                _send_frames(self.api_socks[i], frames, self.api_peers[i])

        self._clock = TickClock(
            core, gate, wait=wait, emit=self._send_telemetry, resend=resend,
            stopped=self._stop.is_set,
        )  # fmt: skip
        try:
            self._clock.run()
        finally:
            poller.close()


class _Poller:
    """Readable sockets of the loop, each with its vehicle index (-1: the GCS socket): epoll
    where the platform has it (one syscall and a dict lookup per wake-up; ``selectors``
    builds key objects on every call), else ``selectors``."""

    def __init__(self, socks: list[tuple[int, socket.socket]]) -> None:
        self._epoll = getattr(select, "epoll", None)
        if self._epoll is not None:
            self._ep = self._epoll()
            self._by_fd = {}
            for index, s in socks:
                self._ep.register(s.fileno(), select.EPOLLIN)
                self._by_fd[s.fileno()] = (s, index)
        else:  # pragma: no cover - non-Linux
            self._sel = selectors.DefaultSelector()
            for index, s in socks:
                self._sel.register(s, selectors.EVENT_READ, index)

    def poll(self, timeout_s: float) -> list[tuple[socket.socket, int]]:
        """(socket, index) of every readable socket, waiting up to ``timeout_s``."""
        if self._epoll is not None:
            by_fd = self._by_fd
            return [by_fd[fd] for fd, _ in self._ep.poll(timeout_s)]
        return [
            (cast(socket.socket, k.fileobj), k.data) for k, _ in self._sel.select(timeout_s)
        ]  # pragma: no cover

    def close(self) -> None:
        if self._epoll is not None:
            self._ep.close()
        else:  # pragma: no cover
            self._sel.close()


def _clock_text(cfg: SitlConfig) -> str:
    n_lock = sum(v.opted_into_lockstep(cfg.clock) for v in cfg.vehicles)
    text = f"free {cfg.speed_factor:g}x real time"
    if n_lock:
        text = f"lockstep ({n_lock} vehicle(s) opted in; else {text})"
    return text


def _udp(host: str, port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    with contextlib.suppress(OSError):
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RCVBUF)
    try:
        s.bind((host, port))
    except OSError as exc:  # name the port: "Address already in use" alone says too little
        s.close()
        raise OSError(exc.errno, exc.strerror, f"udp {host}:{port}") from None
    s.setblocking(False)
    return s


# a datagram carries several MAVLink frames (as ArduPilot's and PX4's UDP links send them), up
# to this many bytes: one sendto (and one wake-up of the receiver) per link per tick instead of
# one per message; it fits a 1500-byte Ethernet MTU, so a multi-host link is not fragmented
DATAGRAM_MAX = 1400


def _send_frames(sock: socket.socket, frames: list[bytes], addr) -> None:
    """Send ``frames`` (whole MAVLink frames, in order) in as few datagrams as fit."""
    if len(frames) == 1:
        data = frames[0]
    else:
        data = b"".join(frames)
        if len(data) > DATAGRAM_MAX:
            for d in _bundle(frames):
                _sendto(sock, d, addr)
            return
    _sendto(sock, data, addr)


def _bundle(frames: list[bytes], limit: int = DATAGRAM_MAX) -> list[bytes]:
    """Consecutive frames joined into datagrams of at most ``limit`` bytes (a longer frame
    goes alone); never splits a frame."""
    out: list[bytes] = []
    cur: list[bytes] = []
    size = 0
    for f in frames:
        if cur and size + len(f) > limit:
            out.append(b"".join(cur))
            cur, size = [], 0
        cur.append(f)
        size += len(f)
    if cur:
        out.append(b"".join(cur))
    return out


def _sendto(sock: socket.socket, data: bytes, addr) -> None:
    try:
        sock.sendto(data, addr)
    except OSError:  # a full buffer or an absent peer loses the datagram, as UDP does
        return
