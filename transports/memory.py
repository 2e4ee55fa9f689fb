"""In-memory transport: a ``MemoryBus`` shared by the transports of one process.

Used by tests and in-process runs. Messages go through the real codec (encode on publish,
decode on delivery), so the memory path carries exactly the bytes the Zenoh path does. An
attached, open transport counts as alive, as a liveliness token would.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable

from transports.base import (
    NeighbourStore,
    StoreTransport,
    TransportClosed,
    check_own,
)
from transports.codec import StateMsg, encode


class MemoryBus:
    """A thread-safe in-process broadcast bus keyed by publisher id."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._members: dict[int, MemoryTransport] = {}

    def _attach(self, t: MemoryTransport, announce: bool = True) -> None:
        with self._lock:
            if t.agent_id in self._members:
                raise ValueError(f"agent {t.agent_id} is already attached to this bus")
            self._members[t.agent_id] = t
            alive = [a for a, m in self._members.items() if m._announced and a != t.agent_id]
        # Liveliness: the newcomer learns who is there (history), the others learn of it.
        for a in alive:
            t._store.set_alive(a, True)
        if announce:
            self._announce(t)

    def _announce(self, t: MemoryTransport) -> None:
        with self._lock:
            if t._announced or self._members.get(t.agent_id) is not t:
                return
            t._announced = True
            members = [m for m in self._members.values() if m is not t]
        for m in members:
            m._store.set_alive(t.agent_id, True)

    def _detach(self, t: MemoryTransport) -> None:
        with self._lock:
            if self._members.get(t.agent_id) is not t:
                return
            del self._members[t.agent_id]
            members = list(self._members.values())
            was_alive = t._announced
        for m in members if was_alive else ():
            m._store.set_alive(t.agent_id, False)

    def send(self, key_id: int, payload: bytes) -> None:
        """Deliver ``payload`` published under agent ``key_id``'s key to every other member.

        Also the hook for tests that inject forged or malformed payloads.
        """
        with self._lock:
            members = [m for a, m in self._members.items() if a != key_id]
        for m in members:
            m._deliver(key_id, payload)


class MemoryTransport(StoreTransport):
    """``Transport`` over a ``MemoryBus``. Messages of agents neither in-neighbours nor
    ``watch``-ed (``Transport.watched``) are dropped and counted."""

    def __init__(
        self,
        bus: MemoryBus,
        agent_id: int,
        in_neighbours: Iterable[int],
        announce: bool = True,
        watch: Iterable[int] = (),
    ) -> None:
        self._bus = bus
        self._store = NeighbourStore(agent_id, in_neighbours, watch)
        self._closed = threading.Event()
        self._close_lock = threading.Lock()
        self._announced = False
        bus._attach(self, announce)

    def announce(self) -> None:
        """Declare this agent alive to the bus (see ``Transport.announce``)."""
        if not self._closed.is_set():
            self._bus._announce(self)

    def _deliver(self, key_id: int, payload: bytes) -> None:
        if self._closed.is_set():
            return
        self._store.offer_payload(key_id, payload)

    def publish(self, msg: StateMsg) -> None:
        """Encode ``msg`` and broadcast it on the bus."""
        if self._closed.is_set():
            raise TransportClosed(f"transport of agent {self.agent_id} is closed")
        check_own(self.agent_id, msg)
        payload = encode(msg)
        self._store.count_published(msg.tick)
        self._bus.send(self.agent_id, payload)

    def close(self) -> None:
        """Detach from the bus (neighbours see this agent die); idempotent."""
        with self._close_lock:
            if self._closed.is_set():
                return
            self._closed.set()
        self._bus._detach(self)
        self._store.wake()
