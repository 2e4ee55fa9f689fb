"""Neighbour states between agents that share a process, handed over in memory.

A process flying several agents (``swarm-ctl agent --id 1-4``) keeps one transport per agent
(its own Zenoh session: identity, keys, ACL, liveliness token). What ``SplitTransport`` changes
is the path of a state from one of those agents to another: it is offered straight to the
receiver's store (``LocalExchange``), instead of going out through Zenoh and the router and
back. States from agents of other processes arrive over the agent's own transport as before,
which then subscribes to those in-neighbours only; the agent's own state is published on both,
so other processes and monitors hear every agent (for an agent no other process steps on, the
remote publish follows its setpoint: ``remote_readers``). Liveliness (who is alive, who is
gone, a path to the leader) stays the remote transport's, the same for local and remote agents.

The local path keeps the receiver's guards (a state older than the newest held is stale, one
stamped implausibly far ahead of the receiver's clock is dropped and counted) and its counters;
it skips the codec, since the state never leaves the process as bytes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterable

from transports.base import NeighbourStore, Received, Transport, TransportBase, TransportStats
from transports.codec import StateMsg


class LocalExchange:
    """The agents of one process: who of them receives whose states."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._subscribers: dict[int, list[NeighbourStore]] = {}

    def subscribe(
        self, agent_id: int, publishers: Iterable[int], watched: Iterable[int] = ()
    ) -> NeighbourStore:
        """A store for ``agent_id`` that receives the states ``publishers`` (its in-neighbours)
        and ``watched`` (others: ``Transport.watched``) publish here."""
        store = NeighbourStore(agent_id, publishers, watched)
        with self._lock:
            for j in store.in_neighbours | store.watched:
                self._subscribers.setdefault(j, []).append(store)
        return store

    def unsubscribe(self, store: NeighbourStore) -> None:
        with self._lock:
            for stores in self._subscribers.values():
                if store in stores:
                    stores.remove(store)

    def offer(self, msg: StateMsg) -> None:
        """Offer ``msg`` (published by ``msg.agent_id``) to every local subscriber of it."""
        with self._lock:
            stores = list(self._subscribers.get(msg.agent_id, ()))
        now = time.monotonic()
        for store in stores:
            store.offer(msg.agent_id, msg, now)


def _merge_stats(a: TransportStats, b: TransportStats) -> TransportStats:
    dropped = dict(a.dropped)
    for reason, n in b.dropped.items():
        dropped[reason] = dropped.get(reason, 0) + n
    return TransportStats(received=a.received + b.received, published=a.published, dropped=dropped)


class SplitTransport(TransportBase):
    """``Transport`` of an agent some of whose in-neighbours (``local``) fly in its process:
    their states through ``exchange``, every other in-neighbour's through ``remote``, which
    must be subscribed to those only (see the module docstring).

    ``remote_readers`` False says that no agent of another process needs this agent's states
    to step (every out-neighbour flies here): the remote publish, for monitors only, then
    waits for ``flush_deferred`` (the agent calls it once its setpoint is sent), off the
    tick's critical path (a Zenoh put is ~15 µs of the publishing thread).

    ``watch_local``: process-mates, not in-neighbours, whose states this agent watches
    (``Transport.watched``; the remote transport watches the agents of other processes and
    must ignore these: ``ZenohTransport(elsewhere=...)``)."""

    def __init__(
        self,
        remote: Transport,
        exchange: LocalExchange,
        local: Iterable[int],
        remote_readers: bool = True,
        watch_local: Iterable[int] = (),
    ) -> None:
        self._remote = remote
        self._remote_readers = remote_readers
        self._deferred: StateMsg | None = None
        self._exchange = exchange
        self._local = exchange.subscribe(remote.agent_id, local, watch_local)
        overlap = self._local.in_neighbours & remote.in_neighbours
        if overlap:
            raise ValueError(f"in-neighbours {sorted(overlap)} are both local and remote")
        if self._local.watched & remote.watched:
            raise ValueError(
                f"watched agents {sorted(self._local.watched & remote.watched)} are both local "
                "and remote"
            )
        self._in = remote.in_neighbours | self._local.in_neighbours
        self._watched = (remote.watched | self._local.watched) - self._in
        self._closed = threading.Event()
        self._seen_version: int | None = None  # the remote's liveness version last mirrored
        self._local_alive: set[int] = set()

    @property
    def agent_id(self) -> int:
        return self._remote.agent_id

    @property
    def in_neighbours(self) -> frozenset[int]:
        return self._in

    @property
    def local_neighbours(self) -> frozenset[int]:
        """The in-neighbours whose states are handed over in memory."""
        return self._local.in_neighbours

    def publish(self, msg: StateMsg) -> None:
        """Publish on the remote transport (other processes, monitors; with
        ``remote_readers`` False at ``flush_deferred``), then hand the state to this
        process's subscribers."""
        if self._remote_readers:
            self._remote.publish(msg)
        else:
            self.flush_deferred()  # an unflushed state is published before its successor
            self._deferred = msg
        self._local.count_published(msg.tick)  # the receiver's clock (future-stamp guard)
        self._exchange.offer(msg)

    @property
    def defers_publish(self) -> bool:
        return not self._remote_readers

    def flush_deferred(self) -> None:
        """The remote publish ``publish`` deferred (``remote_readers`` False), if any."""
        msg, self._deferred = self._deferred, None
        if msg is not None:
            self._remote.publish(msg)

    def latest(self) -> dict[int, Received]:
        return {**self._remote.latest(), **self._local.latest()}

    @property
    def watched(self) -> frozenset[int]:
        return self._watched

    def surroundings(self) -> dict[int, Received]:
        return {**self._remote.surroundings(), **self._local.surroundings()}

    def wait_for_tick(self, tick: int, timeout_s: float) -> dict[int, StateMsg]:
        """The local in-neighbours' states of ``tick`` (in lock-step already here: every agent
        of the process publishes before any waits), then the remote ones', within
        ``timeout_s`` together."""
        deadline = time.monotonic() + max(0.0, timeout_s)
        self._mirror_liveness()
        got = self._local.wait_for_tick(tick, timeout_s, self._closed)
        if self._remote.in_neighbours or self._remote.watched:  # else nothing to wait for
            got.update(self._remote.wait_for_tick(tick, max(0.0, deadline - time.monotonic())))
        return got

    def _mirror_liveness(self) -> None:
        """The remote's liveliness of the local in-neighbours into the local store, so that
        a local agent known gone is not waited for (as the remote store does for its own)."""
        version = self.liveness_version
        if version == self._seen_version:
            return
        self._seen_version = version
        mates = self._local.in_neighbours | self._local.watched
        alive = self.alive_agents() & mates
        for j in mates:
            if (j in alive) != (j in self._local_alive):
                self._local.set_alive(j, j in alive)
        self._local_alive = alive

    def alive(self) -> set[int]:
        return self.alive_agents() & self._in

    def alive_agents(self) -> set[int]:
        return self._remote.alive_agents()

    @property
    def liveness_version(self) -> int:
        return self._remote.liveness_version

    @property
    def supports_aux(self) -> bool:
        return self._remote.supports_aux

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """The side channel is the remote transport's (monitors are in other processes)."""
        self._remote.put_aux(suffix, payload)

    def announce(self) -> None:
        self._remote.announce()

    def wait_for_peers(self, ids: Iterable[int], timeout_s: float, alive: bool = True) -> set[int]:
        return self._remote.wait_for_peers(ids, timeout_s, alive)

    def set_clock(self, tick: int) -> None:
        self._local.set_clock(tick)
        self._remote.set_clock(tick)

    @property
    def stats(self) -> TransportStats:
        return _merge_stats(self._remote.stats, self._local.stats())

    def close(self) -> None:
        """Close the remote transport and leave the exchange; idempotent."""
        if self._closed.is_set():
            return
        self._closed.set()
        self._exchange.unsubscribe(self._local)
        self._local.wake()
        self._remote.close()
