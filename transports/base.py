"""The ``Transport`` protocol and the neighbour store every implementation shares.

A transport carries ``StateMsg`` values between swarm agents over a directed graph: an agent
publishes its own state and receives only its in-neighbours' states, and, where it asks for
them at open (``watch=``: the separation layer's other vehicles), the states of other agents
too. The guards (impersonation, non-neighbour, stale tick) and the bounded waits live once, in
``NeighbourStore``; the implementations only move bytes and liveliness events into it.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from types import TracebackType
from typing import Protocol, Self, runtime_checkable

from transports.codec import DecodeStats, DropReason, StateMsg, decode


class TransportClosed(RuntimeError):
    """Raised by ``publish`` on a closed transport."""


@dataclass(frozen=True, slots=True)
class Received:
    """A neighbour's newest state and when it arrived (``time.monotonic()`` seconds, local)."""

    msg: StateMsg
    rx_monotonic_s: float


@dataclass(frozen=True, slots=True)
class TransportStats:
    """A snapshot of a transport's counters.

    ``received``: messages accepted into the store; ``published``: own messages sent;
    ``dropped``: drops by ``DropReason`` value (codec and transport reasons together).
    """

    received: int = 0
    published: int = 0
    dropped: dict[str, int] = field(default_factory=dict)

    def dropped_total(self) -> int:
        """All drops over all reasons."""
        return sum(self.dropped.values())


@runtime_checkable
class Transport(Protocol):
    """Neighbour state exchange for one agent. Implementations: memory, zenoh, degraded,
    local (``SplitTransport``). Every member is on every implementation (the optional
    abilities with the defaults of ``TransportBase``); wrappers forward each one explicitly.
    ``tests/transports/test_transport_contract.py`` checks them all on every kind."""

    @property
    def agent_id(self) -> int:
        """This agent's id."""
        ...

    @property
    def in_neighbours(self) -> frozenset[int]:
        """The agents whose state this agent receives."""
        ...

    def publish(self, msg: StateMsg) -> None:
        """Send own state (``msg.agent_id`` must be ``agent_id``) to the out-neighbours."""
        ...

    def latest(self) -> dict[int, Received]:
        """Newest state per in-neighbour heard from so far, with its local receive time."""
        ...

    def wait_for_tick(self, tick: int, timeout_s: float) -> dict[int, StateMsg]:
        """Wait until every in-neighbour (and every ``watched`` agent: their states are in
        ``surroundings``, not here) has a state with ``msg.tick >= tick``, at most
        ``timeout_s`` seconds; return the newest state of each neighbour heard from (possibly
        partial, possibly older than ``tick``; the caller decides what missing means). The
        last state of a neighbour whose liveliness was lost stays in the result but does not
        count as arrived until its next incarnation publishes, and such a neighbour is not
        waited for."""
        ...

    def alive(self) -> set[int]:
        """In-neighbours whose process is known alive (liveliness)."""
        ...

    def announce(self) -> None:
        """Declare this agent alive (its liveliness token), if it was opened with
        ``announce=False``; idempotent. A restarted agent opens its transport early (to see
        its neighbours) but announces itself only when it is about to publish its first
        state: its neighbours wait for every live neighbour's state of each tick, and must not
        wait, tick after tick, for one still resuming its vehicle."""
        ...

    def wait_for_peers(self, ids: Iterable[int], timeout_s: float, alive: bool = True) -> set[int]:
        """Wait until all ``ids`` (any agents of the swarm) are alive (``alive=False``: all
        gone), at most ``timeout_s`` seconds; return those of ``ids`` that are alive."""
        ...

    def alive_agents(self) -> set[int]:
        """Every agent of the swarm (not only in-neighbours) known alive (liveliness)."""
        ...

    @property
    def liveness_version(self) -> int:
        """Changes whenever any agent's liveliness does (a per-tick "anything new?" without
        a copy of the alive set)."""
        ...

    def set_clock(self, tick: int) -> None:
        """The receiver's own tick for the future-stamp guard (``NeighbourStore.set_clock``)."""
        ...

    @property
    def supports_aux(self) -> bool:
        """Whether ``put_aux`` reaches anyone (monitors on Zenoh); if False it does nothing."""
        ...

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """Publish ``payload`` on this agent's side channel ``suffix`` (e.g. the view report);
        nothing reads it back into the swarm."""
        ...

    @property
    def defers_publish(self) -> bool:
        """Whether ``publish`` may leave a remote send for ``flush_deferred``."""
        ...

    def flush_deferred(self) -> None:
        """Send what ``publish`` deferred, if anything."""
        ...

    @property
    def local_neighbours(self) -> frozenset[int]:
        """The in-neighbours whose states are handed over in memory by this process."""
        ...

    @property
    def watched(self) -> frozenset[int]:
        """Other agents whose states this transport receives too (``watch=`` at open): kept
        with the same guards, waited for as neighbours, returned by ``surroundings`` only."""
        ...

    def surroundings(self) -> dict[int, Received]:
        """Newest state of every in-neighbour and watched agent heard from (``latest`` and
        the watched agents'), with its local receive time."""
        ...

    @property
    def stats(self) -> TransportStats:
        """A snapshot of the counters."""
        ...

    def close(self) -> None:
        """Release everything; idempotent."""
        ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...


class NeighbourStore:
    """Thread-safe newest-state-per-neighbour store with the guards and the bounded waits.

    ``offer_payload`` is what a transport callback calls: decode (outside the lock), check, store
    under the lock, notify. It never blocks beyond the short critical section and never raises.
    """

    # a genuine neighbour runs on the same clock, at most a few ticks ahead; a state stamped
    # further ahead of the receiver's own last published tick is forged or from another run,
    # and stored it would make every genuine state "stale" (locking the neighbour out)
    MAX_LEAD_TICKS = 1000

    def __init__(
        self, agent_id: int, in_neighbours: Iterable[int], watched: Iterable[int] = ()
    ) -> None:
        self.agent_id = int(agent_id)
        self._own_tick: int | None = None  # the receiver's clock: its last published tick
        self.in_neighbours = frozenset(int(j) for j in in_neighbours)
        if self.agent_id in self.in_neighbours:
            raise ValueError(f"agent {self.agent_id} lists itself as an in-neighbour")
        # other agents whose states are kept too (in ``_others``) and waited for (Transport.watched)
        self.watched = frozenset(int(j) for j in watched) - self.in_neighbours - {self.agent_id}
        self._awaitable = sorted(self.in_neighbours | self.watched)
        self._cond = threading.Condition(threading.Lock())
        self._latest: dict[int, Received] = {}
        self._others: dict[int, Received] = {}  # the watched agents' newest states
        self._alive: set[int] = set()
        self._new_incarnation: set[int] = set()
        self._gone: set[int] = set()  # agents whose liveliness was seen and then lost
        self._received = 0
        self._published = 0
        self.drops = DecodeStats()
        self.liveness_version = 0  # +1 on every liveliness change (cheap "anything new?")

    # -- producer side (transport callbacks) ----------------------------------------------
    def offer_payload(self, key_id: int | None, payload: object) -> StateMsg | None:
        """Decode ``payload`` received under the key of agent ``key_id`` (``None``: the key did
        not name a valid agent) and store it if it passes the guards. Returns the stored msg."""
        rx = time.monotonic()
        msg = decode(payload, self.drops)
        if msg is None:
            return None
        return self.offer(key_id, msg, rx)

    def offer(self, key_id: int | None, msg: StateMsg, rx_monotonic_s: float) -> StateMsg | None:
        """Store an already decoded ``msg`` if it passes the guards; count it otherwise."""
        if key_id is None:
            self.drops.count(DropReason.BAD_KEY)
            return None
        if msg.agent_id != key_id:
            self.drops.count(DropReason.ID_MISMATCH)
            return None
        if key_id in self.in_neighbours:
            held = self._latest
        elif key_id in self.watched:
            held = self._others
        else:
            self.drops.count(DropReason.NOT_NEIGHBOUR)
            return None
        drop: DropReason | None = None
        with self._cond:
            own = self._own_tick
            old = held.get(key_id)
            if key_id in self._new_incarnation:
                # First message after the neighbour's liveliness was lost: a restarted process
                # may count ticks afresh, so the previous incarnation's tick is no floor.
                old = None
            if own is not None and msg.tick > own + self.MAX_LEAD_TICKS:
                drop = DropReason.FUTURE
            elif old is not None and msg.tick < old.msg.tick:
                drop = DropReason.STALE
            else:
                self._new_incarnation.discard(key_id)
                held[key_id] = Received(msg, rx_monotonic_s)
                self._received += 1
                self._cond.notify_all()
        if drop is not None:
            self.drops.count(drop)
            return None
        return msg

    def count_drop(self, reason: DropReason) -> None:
        """Count a drop decided by the transport itself (e.g. a malformed key)."""
        self.drops.count(reason)

    def set_alive(self, agent: int, alive: bool) -> None:
        """Record a liveliness change of any agent of the swarm."""
        with self._cond:
            self.liveness_version += 1
            if alive:
                self._alive.add(agent)
                self._gone.discard(agent)
            else:
                self._alive.discard(agent)
                self._gone.add(agent)
                if agent in self._latest or agent in self._others:
                    # Keep its last state (the caller sees its age) but not as a tick floor.
                    self._new_incarnation.add(agent)
            self._cond.notify_all()

    def count_published(self, tick: int | None = None) -> None:
        """Count one own message sent; its stamp ``tick`` is the receiver's clock (set_clock)."""
        with self._cond:
            self._published += 1
        if tick is not None:
            self.set_clock(tick)

    def set_clock(self, tick: int) -> None:
        """The receiver's own tick, for the future-stamp guard: a state stamped more than
        MAX_LEAD_TICKS ahead of it is dropped (and one already stored is removed), counted as
        ``future``. An agent sets it to the swarm's start tick before its first tick, so that
        no state forged during the setup is stored; every publish then moves it on."""
        purged = 0
        with self._cond:
            self._own_tick = int(tick)
            limit = self._own_tick + self.MAX_LEAD_TICKS
            for held in (self._latest, self._others):
                for j in [j for j, r in held.items() if r.msg.tick > limit]:
                    del held[j]
                    purged += 1
        for _ in range(purged):
            self.drops.count(DropReason.FUTURE)

    def wake(self) -> None:
        """Wake every waiter (used on close so that no one waits on a dead transport)."""
        with self._cond:
            self._cond.notify_all()

    # -- consumer side (the agent's control loop) ------------------------------------------
    def latest(self) -> dict[int, Received]:
        with self._cond:
            return dict(self._latest)

    def surroundings(self) -> dict[int, Received]:
        """The newest state of every in-neighbour and watched agent heard from."""
        with self._cond:
            return {**self._others, **self._latest}

    def _awaited(self, tick: int) -> list[int]:
        # A state from a neighbour's previous incarnation (liveliness lost since) does not
        # count as arrived: its tick says nothing about the new process. A neighbour known to
        # be gone (its liveliness token lost) is not waited for at all: there is nobody to wait
        # for, and a lock-step swarm must not stall on a dead process. (A restarted agent
        # declares its token only when it is about to fly: ``announce``.) Call under the lock.
        # The watched agents are waited for alike (Transport.watched).
        return [
            j
            for j in self._awaitable
            if (j in self._alive or j not in self._gone)
            and (
                (r := self._latest.get(j, self._others.get(j))) is None
                or r.msg.tick < tick
                or j in self._new_incarnation
            )
        ]

    def awaited(self, tick: int) -> list[int]:
        """The in-neighbours and watched agents ``wait_for_tick(tick)`` still waits for
        (ascending ids)."""
        with self._cond:
            return self._awaited(tick)

    def snapshot(self) -> dict[int, StateMsg]:
        """The newest state of every neighbour heard from."""
        with self._cond:
            return {j: r.msg for j, r in self._latest.items()}

    def wait_for_tick(
        self, tick: int, timeout_s: float, closed: threading.Event | None = None
    ) -> dict[int, StateMsg]:
        """Block on the store's condition (for transports whose producers call ``offer``)."""
        deadline = time.monotonic() + max(0.0, timeout_s)

        def done() -> bool:
            return (closed is not None and closed.is_set()) or not self._awaited(tick)

        with self._cond:
            while not done():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            return {j: r.msg for j, r in self._latest.items()}

    def alive_neighbours(self) -> set[int]:
        with self._cond:
            return self._alive & self.in_neighbours

    def alive_all(self) -> set[int]:
        with self._cond:
            return set(self._alive)

    def wait_for_peers(
        self,
        ids: Iterable[int],
        timeout_s: float,
        alive: bool = True,
        closed: threading.Event | None = None,
    ) -> set[int]:
        wanted = {int(i) for i in ids}
        deadline = time.monotonic() + max(0.0, timeout_s)

        def done() -> bool:
            if closed is not None and closed.is_set():
                return True
            return wanted <= self._alive if alive else not (wanted & self._alive)

        with self._cond:
            while not done():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                self._cond.wait(remaining)
            return wanted & self._alive

    def stats(self) -> TransportStats:
        with self._cond:
            received, published = self._received, self._published
        return TransportStats(received=received, published=published, dropped=self.drops.snapshot())


def check_own(agent_id: int, msg: StateMsg) -> None:
    """Refuse to publish another agent's state (a wiring bug at the sender)."""
    if msg.agent_id != agent_id:
        raise ValueError(f"transport of agent {agent_id} asked to publish agent {msg.agent_id}")


class ClosingContext:
    """``with t:`` closes ``t`` on exit (every Transport implementation is a context manager)."""

    def close(self) -> None:  # pragma: no cover - overridden
        raise NotImplementedError

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


class TransportBase(ClosingContext):
    """The defaults of a transport's optional abilities: no side channel, nothing deferred,
    no in-process neighbours. An implementation that has one overrides it."""

    @property
    def supports_aux(self) -> bool:
        return False

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """Nobody listens: nothing to do."""

    @property
    def defers_publish(self) -> bool:
        return False

    def flush_deferred(self) -> None:
        """Nothing is deferred: nothing to do."""

    @property
    def local_neighbours(self) -> frozenset[int]:
        return frozenset()

    @property
    def watched(self) -> frozenset[int]:
        return frozenset()

    def surroundings(self) -> dict[int, Received]:
        """Nothing is watched: the in-neighbours' states."""
        return self.latest()  # type: ignore[attr-defined]  # every transport has latest()


class StoreTransport(TransportBase):
    """The receive side every transport shares: a ``NeighbourStore`` (``self._store``) and a
    closed flag (``self._closed``, a ``threading.Event``). Subclasses move the bytes:
    ``publish`` and ``close``."""

    _store: NeighbourStore
    _closed: threading.Event

    @property
    def agent_id(self) -> int:
        return self._store.agent_id

    @property
    def in_neighbours(self) -> frozenset[int]:
        return self._store.in_neighbours

    def latest(self) -> dict[int, Received]:
        return self._store.latest()

    @property
    def watched(self) -> frozenset[int]:
        return self._store.watched

    def surroundings(self) -> dict[int, Received]:
        return self._store.surroundings()

    def wait_for_tick(self, tick: int, timeout_s: float) -> dict[int, StateMsg]:
        return self._store.wait_for_tick(tick, timeout_s, self._closed)

    def alive(self) -> set[int]:
        return self._store.alive_neighbours()

    def alive_agents(self) -> set[int]:
        """Every agent of the swarm (not only in-neighbours) known alive."""
        return self._store.alive_all()

    @property
    def liveness_version(self) -> int:
        """Changes whenever any agent's liveliness does (a per-tick check without a copy)."""
        return self._store.liveness_version

    def wait_for_peers(self, ids: Iterable[int], timeout_s: float, alive: bool = True) -> set[int]:
        """Wait for the liveliness of ``ids`` (a peer's ``open()`` may return before anyone is
        connected): wait for in- and out-neighbours before the first tick."""
        return self._store.wait_for_peers(ids, timeout_s, alive, self._closed)

    def set_clock(self, tick: int) -> None:
        """The receiver's own tick for the future-stamp guard (NeighbourStore.set_clock)."""
        self._store.set_clock(tick)

    @property
    def stats(self) -> TransportStats:
        return self._store.stats()
