"""In-process vehicles: the SITL's socket-free core behind a MAVLink link, no sockets at all.

``SimWorld`` owns a ``sitl_sim.SitlCore`` (the very autopilots and plant the UDP SITL serves)
and drives it in a thread with the UDP server's very clock (``sitl_sim.clock.TickClock``): a
tick held by lock-step vehicles advances when every one has answered it (or after
``lockstep_timeout_s`` of wall time), ticks nobody holds (setup, hover) at ``speed_factor`` ×
real time. ``SimWorld.link(i)`` is a
``MavlinkVehicleLink`` whose wire is a ``SimWire``: frames the link writes go straight into
``SitlCore.handle`` and the replies and telemetry come back as datagrams. The link's recipes,
acks, retries and sample pairing are therefore the same code as over UDP, and the link contract
tests run over both (``tests/link``). Agents run in threads of one process with the in-memory
transport (``tests/link/test_agent_inproc.py``).

Test support (not installed): it imports ``sitl_sim``, which the agent path never does (the
agent flies any ``VehicleLink``; ``swarm_ctl.vehicle_link`` never imports the SITL).
"""

from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable, Iterable

from sitl_sim import SitlConfig, SitlCore
from sitl_sim.clock import TickClock
from swarm_ctl.vehicle_link import MavlinkVehicleLink

__all__ = ["SimWire", "SimWorld"]


class SimWire:
    """One vehicle's API link as a pymavlink-style connection without a descriptor:
    ``write(frame)``, ``recv()`` (one datagram or b""), ``select(timeout)``, ``close()``."""

    fd = None  # no descriptor: the link waits through select()

    def __init__(self, world: SimWorld, index: int) -> None:
        self._world = world
        self.index = index
        self.inbox: collections.deque[bytes] = collections.deque()
        self.closed = False
        self.muted = False  # a silent vehicle (tests of the agent's recovery)

    def write(self, buf: bytes) -> None:
        """A frame from the link to vehicle ``index`` (its replies are queued at once)."""
        w = self._world
        with w.cond:
            if self.closed:
                return
            replies = w.core.handle(self.index, bytes(buf), "api")
            w.gate.update(self.index)  # only this vehicle's state can have changed
            if not self.muted:
                self.inbox.extend(replies)
            w.cond.notify_all()

    def recv(self, n: int = 65535) -> bytes:
        """One datagram, or b"" if none is queued."""
        with self._world.cond:
            return self.inbox.popleft() if self.inbox else b""

    def select(self, timeout: float) -> bool:
        """Wait up to ``timeout`` seconds for a datagram; True if one is queued."""
        w = self._world
        deadline = time.monotonic() + max(0.0, timeout)
        with w.cond:
            while not self.inbox and not self.closed and not w.stopped:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                w.cond.wait(remaining)
            return bool(self.inbox)

    def close(self) -> None:
        with self._world.cond:
            self.closed = True
            self._world.cond.notify_all()


class SimWorld:
    """A ``SitlCore`` and its clock in a daemon thread; ``link(i)`` flies vehicle ``i``.

    Use as a context manager (``start`` / ``stop``). ``error`` holds what the clock thread
    raised, if anything. ``on_tick`` (optional) is called under the world's lock after every
    advance with the core (tests use it to mute a vehicle at a given tick)."""

    def __init__(self, config: SitlConfig, *, on_tick: Callable[[SitlCore], None] | None = None):
        self.config = config
        self.core = SitlCore(config)
        self.cond = threading.Condition(threading.Lock())
        # released / paced / gated for the clock, kept current by the wires (under cond)
        self.gate = self.core.gate()
        self.wires = [SimWire(self, i) for i in range(len(config.vehicles))]
        self.stopped = False
        self.error: BaseException | None = None
        self.on_tick = on_tick
        self._thread: threading.Thread | None = None

    def link(
        self, index: int, cls: type[MavlinkVehicleLink] = MavlinkVehicleLink, **kw
    ) -> MavlinkVehicleLink:
        """A MAVLink link to vehicle ``index`` (keyword arguments as ``MavlinkVehicleLink``;
        ``cls``: a subclass of it, e.g. a test's link that is late to send)."""
        return cls(f"sim:{index}", wire=self.wires[index], **kw)

    def start(self) -> SimWorld:
        self._thread = threading.Thread(target=self._run, name="sim-world", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        with self.cond:
            self.stopped = True
            self.cond.notify_all()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)
        self.core.close()

    def __enter__(self) -> SimWorld:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _deliver(self) -> None:
        api, _gcs = self.core.telemetry()
        for wire, frames in zip(self.wires, api, strict=True):
            if not wire.closed and not wire.muted:
                wire.inbox.extend(frames)

    def _run(self) -> None:
        try:
            self._loop()
        except BaseException as exc:  # surfaced through .error
            self.error = exc
            with self.cond:
                self.stopped = True
                self.cond.notify_all()

    def _loop(self) -> None:
        """The SITL's one clock (``sitl_sim.clock.TickClock``, as the UDP server runs it), fed
        by the wires instead of sockets: it runs under the world's lock, which ``wait``
        releases while it waits; ``SimWire.write`` hands each frame to the core and
        updates the gate under that lock, and wakes the clock."""
        cond, wires = self.cond, self.wires

        def emit() -> None:  # the first call is the start tick's telemetry, not an advance
            if self.on_tick is not None and self.core.tick > tick0:
                self.on_tick(self.core)
            self._deliver()
            cond.notify_all()

        def resend(pairs: Iterable[tuple[int, list[bytes]]]) -> None:
            for i, frames in pairs:
                wire = wires[i]
                if not wire.closed and not wire.muted:
                    wire.inbox.extend(frames)
            cond.notify_all()

        with cond:
            tick0 = self.core.tick
            clock = TickClock(
                self.core,
                self.gate,
                wait=cond.wait,
                emit=emit,
                resend=resend,
                stopped=lambda: self.stopped,
            )
            clock.run()
            self.stopped = True  # max_ticks reached (or stopped): wake whoever waits
            cond.notify_all()
