"""Zenoh transport: neighbour state over Zenoh pub/sub, process liveliness over tokens.

Key expressions (``<swarm_id>`` is one chunk: no ``/``, ``*``, ``$``, ``?``, ``#``)::

    swarm/<swarm_id>/agent/<id>/state   one 88-byte ``codec`` message per publish
    swarm/<swarm_id>/agent/<id>/alive   liveliness token, held while the session is open

Subscriptions (``subscription=``):

- ``"per_neighbour"`` (default): one subscriber per in-neighbour key. Zenoh routes only the
  keys an agent asked for, so non-neighbour traffic never reaches it (N agents x d neighbours
  of traffic instead of N x N). The receiver still checks the sample's concrete key against the
  subscribed one, because a ``put`` on a wildcard key (``.../agent/*/state``) matches every
  subscription.
- ``"wildcard"``: one subscriber on ``swarm/<swarm_id>/agent/*/state``; the id is parsed from the
  key and non-neighbours are dropped and counted. Costs N x N traffic; useful for monitors and
  to count stray publishers. A transport opened with ``watch=`` (``Transport.watched``: the
  states of other agents too, for the separation layer) subscribes so, and keeps the watched
  agents' states beside the neighbours' instead of dropping them.

Either way a payload whose ``agent_id`` differs from the id in its key is dropped and counted
(impersonation guard), as is a tick older than the stored one. States are read from Zenoh ring
channels by the consumer's own thread (no Python callback on the hot path, see
``ZenohTransport``); only liveliness uses a callback, which stores and returns at once.

Pitfalls handled (docs/design.md §7): sessions are opened inside the process that uses them (use
the ``spawn`` start method); every open transport is closed by ``close()``, the context manager,
or at interpreter exit before non-daemon threads are joined (a session with callback
subscribers left open hangs the exit, see ``_install_exit_hook``);
multicast scouting is off and endpoints are explicit 127.0.0.1 in ``local_peer_config``; the
link lease is 1000 ms so a hung process loses its token in about 1 s (a killed one in ms).

The key expressions are built in ``zenoh_keys``, the session configs in ``zenoh_config``;
their names are importable from here too.
"""

from __future__ import annotations

import atexit
import contextlib
import math
import os
import threading
import time
import weakref
from collections.abc import Iterable, Sequence
from typing import Any, Literal

import zenoh

from swarm_common.schema import check_endpoint
from transports.base import (
    NeighbourStore,
    Received,
    StoreTransport,
    TransportClosed,
    TransportStats,
    check_own,
)
from transports.codec import DropReason, StateMsg, encode
from transports.zenoh_config import (
    DEFAULT_LEASE_MS,
    OPEN_TIMEOUT_MS,
    client_config,
    config_summary,
    load_config,
    local_peer_config,
)
from transports.zenoh_keys import alive_key, aux_key, check_swarm_id, parse_agent_key, state_key

RING_CAPACITY = 4096  # newest samples kept per state subscription until the consumer reads
WATCHDOG_PERIOD_S = 0.05  # how late past its deadline a blocked wait_for_tick may return (the
# watchdog wakes 20 times a second whether or not anyone waits: ~1-4 ms of CPU per second)
Subscription = Literal["per_neighbour", "wildcard"]


# Every open transport of this process, closed at interpreter exit (see module docstring).
_OPEN: weakref.WeakSet[ZenohTransport] = weakref.WeakSet()
_exit_hook_lock = threading.Lock()
_exit_hook_installed = False


def close_all() -> None:
    """Close every Zenoh transport still open in this process."""
    for t in list(_OPEN):
        t.close()


def _install_exit_hook() -> None:
    """Close leftover sessions at exit, *before* the interpreter joins non-daemon threads.

    zenoh-python runs callback subscribers on non-daemon Python threads, and Python joins those
    before it runs ``atexit`` handlers: an open session therefore hangs the exit forever
    (reproduced). ``threading._register_atexit`` (what ``concurrent.futures`` uses) runs before
    that join. Installed on the first open, not at import (no import-time side effects).
    """
    global _exit_hook_installed
    with _exit_hook_lock:
        if _exit_hook_installed:
            return
        register = getattr(threading, "_register_atexit", None)
        try:
            if register is None:
                raise RuntimeError("no threading._register_atexit")
            register(close_all)
        except RuntimeError:  # interpreter already shutting down, or another Python
            atexit.register(close_all)
        _exit_hook_installed = True


class ZenohTransport(StoreTransport):
    """``Transport`` over a Zenoh session opened by (and owned by) this object.

    State samples are received without a Python callback: each state subscriber has a Zenoh
    ring channel (``RING_CAPACITY`` newest samples) that the consumer's own thread reads.
    ``wait_for_tick`` takes what is queued and then blocks in the channel's ``recv()`` of a
    neighbour it still waits for (the GIL is released there), so a sample reaches the control
    loop with one hand-off (Zenoh's receive thread -> the waiting thread) instead of three
    (Zenoh's thread -> a Python callback thread -> a condition variable -> the waiter).
    ``recv()`` has no timeout: a daemon watchdog (``WATCHDOG_PERIOD_S``) and the liveliness
    callback end a wait that is due (deadline, a neighbour gone, ``close``) by putting a
    session-local wake-up sample (empty, with this object's random attachment token) on the
    key being waited on; it never leaves the session and is not counted as a drop.
    Receive times (``Received.rx_monotonic_s``) are when the consumer took the sample.
    Liveliness stays a callback subscriber (rare events).
    """

    def __init__(
        self,
        swarm_id: str,
        agent_id: int,
        in_neighbours: Iterable[int],
        config: zenoh.Config,
        *,
        subscription: Subscription = "per_neighbour",
        announce: bool = True,
        watch: Iterable[int] = (),
        elsewhere: Iterable[int] = (),
    ) -> None:
        if subscription not in ("per_neighbour", "wildcard"):
            raise ValueError(
                f"subscription {subscription!r} not allowed; use 'per_neighbour' or 'wildcard'"
            )
        self._swarm_id = check_swarm_id(swarm_id)
        self._store = NeighbourStore(agent_id, in_neighbours, watch)
        if self._store.watched:  # every agent's key: one wildcard subscription
            subscription = "wildcard"
        # agents whose states reach this agent by another path (its process-mates':
        # transports.local), ignored uncounted when the wildcard brings them too
        self._elsewhere = frozenset(int(j) for j in elsewhere)
        self._closed = threading.Event()
        self._close_lock = threading.Lock()
        self._pull_lock = threading.Lock()  # one taker at a time: per-key FIFO order kept
        self._recv_lock = threading.Lock()  # held while a consumer is blocked in recv()
        self._wake_token = os.urandom(16)
        self._blocked_key: str | None = None  # the key a consumer is blocked on, if any
        self._blocked_deadline = math.inf
        self._wildcard = subscription == "wildcard"
        # (subscriber, neighbour id (None: wildcard), its key); neighbour id -> subscriber
        self._subs: list[tuple[Any, int | None, str]] = []
        self._sub_of: dict[int | None, tuple[Any, int | None, str]] = {}
        self._entities: list[Any] = []  # undeclared in reverse order on close
        self.close_error: Exception | None = None  # what session.close() raised, if anything
        _install_exit_hook()
        self._session = zenoh.open(config)
        try:
            # Order matters: state subscribers before the token, so that a peer that has seen
            # our token has also seen our subscriptions (declarations travel in order), and its
            # first publish after wait_for_peers reaches us.
            keys: list[tuple[int | None, str]]
            if subscription == "per_neighbour":
                keys = [(j, state_key(swarm_id, j)) for j in sorted(self._store.in_neighbours)]
            else:
                keys = [(None, f"swarm/{swarm_id}/agent/*/state")]
            for j, key in keys:
                sub = self._session.declare_subscriber(
                    key, zenoh.handlers.RingChannel(RING_CAPACITY)
                )
                entry = (sub, j, key if j is not None else state_key(swarm_id, agent_id))
                self._subs.append(entry)
                self._sub_of[j] = entry
                self._entities.append(sub)
            self._entities.append(
                self._session.liveliness().declare_subscriber(
                    f"swarm/{swarm_id}/agent/*/alive", self._on_alive, history=True
                )
            )
            # BLOCK, not DROP: a lock-step neighbour waits for exactly this tick's state, so a
            # state dropped because Zenoh's tx queue was full for a moment (its thread starved
            # of CPU: seen with two CPU hogs) costs the receiver its whole neighbour wait and
            # makes the tick non-deterministic; BLOCK waits only while that queue is full
            self._publisher = self._session.declare_publisher(
                state_key(swarm_id, agent_id),
                congestion_control=zenoh.CongestionControl.BLOCK,
                express=True,
            )
            self._entities.append(self._publisher)
            self._token: zenoh.LivelinessToken | None = None
            if announce:
                self.announce()
        except BaseException:
            self._session.close()
            raise
        if self._subs:
            threading.Thread(
                target=self._watchdog, name=f"zenoh-wake-{agent_id}", daemon=True
            ).start()
        _OPEN.add(self)

    # -- receiving: the consumer's thread takes samples from the channels ------------------
    def _take(self, sample: zenoh.Sample, j: int | None, key: str) -> None:
        """Judge one sample of the subscription of neighbour ``j`` (None: wildcard)."""
        try:
            payload = sample.payload.to_bytes()
            if not payload:
                att = sample.attachment
                if att is not None and att.to_bytes() == self._wake_token:
                    return  # our own wake-up
            if sample.kind != zenoh.SampleKind.PUT:
                self._store.count_drop(DropReason.BAD_KEY)
                return
            if j is not None:
                if str(sample.key_expr) != key:  # a put on a wildcard key matches us too
                    self._store.count_drop(DropReason.BAD_KEY)
                    return
                self._store.offer_payload(j, payload)
                return
            key_id = parse_agent_key(str(sample.key_expr), self._swarm_id, "state")
            if key_id is None:
                self._store.count_drop(DropReason.BAD_KEY)
                return
            if key_id == self._store.agent_id or key_id in self._elsewhere:
                return  # our own publication (if delivered locally), or a process-mate's
            self._store.offer_payload(key_id, payload)
        except Exception:  # a hostile sample must never break the consumer
            self._store.count_drop(DropReason.BAD_TYPE)

    def _pull(self) -> None:
        """Take every queued sample into the store (never blocks)."""
        if self._closed.is_set():
            return
        with self._pull_lock:
            for sub, j, key in self._subs:
                while (sample := sub.try_recv()) is not None:
                    self._take(sample, j, key)

    def _wake(self) -> None:
        key = self._blocked_key
        if key is None:
            return
        with contextlib.suppress(Exception):  # the session may be closing
            self._session.put(
                key,
                b"",
                attachment=self._wake_token,
                allowed_destination=zenoh.Locality.SESSION_LOCAL,
            )

    def _watchdog(self) -> None:
        """End a blocked wait once its deadline has passed (see the class docstring)."""
        while not self._closed.wait(WATCHDOG_PERIOD_S):
            if self._blocked_key is not None and time.monotonic() >= self._blocked_deadline:
                self._wake()

    def _block_once(self, tick: int, deadline: float) -> bool:
        """Block in the channel of the first neighbour still awaited; False if none is."""
        with self._recv_lock:
            awaited = self._store.awaited(tick)
            if not awaited or self._closed.is_set() or time.monotonic() >= deadline:
                return False
            sub, j, key = self._sub_of[None if self._wildcard else awaited[0]]
            self._blocked_deadline = deadline
            self._blocked_key = key
            try:
                # re-checked after publishing the blocked key: a liveliness change or close
                # that came before it is seen here, one after it wakes the recv()
                if self._closed.is_set() or not self._store.awaited(tick):
                    return False
                sample = sub.recv()
            finally:
                self._blocked_key = None
                self._blocked_deadline = math.inf
        with self._pull_lock:
            self._take(sample, j, key)
        return True

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            a = parse_agent_key(str(sample.key_expr), self._swarm_id, "alive")
            if a is None or a == self._store.agent_id:
                return
            self._store.set_alive(a, sample.kind == zenoh.SampleKind.PUT)
            self._wake()  # a waiter may no longer have to wait for ``a``
        except Exception:
            return

    def announce(self) -> None:
        """Declare this agent's liveliness token (see ``Transport.announce``); declared after
        the subscriptions, so a peer that sees it also sees them. Idempotent."""
        with self._close_lock:
            if self._token is not None or self._closed.is_set():
                return
            self._token = self._session.liveliness().declare_token(
                alive_key(self._swarm_id, self._store.agent_id)
            )
            self._entities.append(self._token)

    # -- Transport -------------------------------------------------------------------------
    @property
    def session(self) -> zenoh.Session:
        """The underlying session (tests and tools; the controller never touches it)."""
        return self._session

    def latest(self) -> dict[int, Received]:
        self._pull()
        return self._store.latest()

    def surroundings(self) -> dict[int, Received]:
        self._pull()
        return self._store.surroundings()

    def wait_for_tick(self, tick: int, timeout_s: float) -> dict[int, StateMsg]:
        deadline = time.monotonic() + max(0.0, timeout_s)
        self._pull()
        while self._block_once(tick, deadline):
            self._pull()
        return self._store.snapshot()

    @property
    def stats(self) -> TransportStats:
        self._pull()
        return self._store.stats()

    def publish(self, msg: StateMsg) -> None:
        """Encode ``msg`` and put it on this agent's state key (waits only while Zenoh's tx
        queue is full, never drops: see the publisher's declaration)."""
        if self._closed.is_set():
            raise TransportClosed(f"transport of agent {self.agent_id} is closed")
        check_own(self.agent_id, msg)
        self._publisher.put(encode(msg))
        self._store.count_published(msg.tick)

    @property
    def supports_aux(self) -> bool:
        return True

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """Put ``payload`` on ``swarm/<swarm_id>/agent/<own id>/<suffix>`` (auxiliary topics
        for monitors such as the viewer; best effort, DROP on congestion, never raises)."""
        if self._closed.is_set() or not suffix.isidentifier():
            return
        with contextlib.suppress(Exception):  # an ACL may deny it; the swarm must not care
            self._session.put(
                aux_key(self._swarm_id, self.agent_id, suffix),
                payload,
                congestion_control=zenoh.CongestionControl.DROP,
            )

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, safe from any thread (a
        consumer blocked in ``wait_for_tick`` is woken first)."""
        with self._close_lock:
            if self._closed.is_set():
                return
            self._closed.set()
        _OPEN.discard(self)
        self._wake()
        got = self._recv_lock.acquire(timeout=5.0)  # the woken consumer leaves recv()
        try:
            for e in reversed(self._entities):
                with contextlib.suppress(Exception):
                    e.undeclare()
            self._entities.clear()
        finally:
            if got:
                self._recv_lock.release()
            try:
                self._session.close()
            except Exception as e:  # e.g. "close operation timed out" with a hung peer
                self.close_error = e
            self._store.wake()


def open_local(
    swarm_id: str,
    agent_id: int,
    in_neighbours: Iterable[int],
    base_port: int,
    agent_ids: Sequence[int],
    **kwargs: Any,
) -> ZenohTransport:
    """A ``ZenohTransport`` for agent ``agent_id`` of a local (127.0.0.1) peer swarm."""
    conf = local_peer_config(swarm_id, agent_id, base_port, agent_ids)
    return ZenohTransport(swarm_id, agent_id, in_neighbours, conf, **kwargs)


__all__ = [
    "DEFAULT_LEASE_MS",
    "OPEN_TIMEOUT_MS",
    "RING_CAPACITY",
    "WATCHDOG_PERIOD_S",
    "Subscription",
    "ZenohTransport",
    "alive_key",
    "aux_key",
    "check_endpoint",
    "check_swarm_id",
    "client_config",
    "close_all",
    "config_summary",
    "load_config",
    "local_peer_config",
    "open_local",
    "parse_agent_key",
    "state_key",
]
