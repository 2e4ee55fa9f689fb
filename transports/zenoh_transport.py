"""Zenoh transport: neighbour state over Zenoh pub/sub, process liveliness over tokens.

Key expressions (``<swarm_id>`` is one chunk: no ``/``, ``*``, ``$``, ``?``, ``#``)::

    swarm/<swarm_id>/agent/<id>/state   one 88-byte ``codec`` message per publish
    swarm/<swarm_id>/agent/<id>/alive   liveliness token, held while the session is open

Subscriptions (``subscription=``):

- ``"per_neighbour"`` (default): one subscriber per in-neighbour key. Zenoh routes only the
  keys an agent asked for, so non-neighbour traffic never reaches it (N agents x d neighbours
  of traffic instead of N x N). The callback still checks the sample's concrete key against the
  subscribed one, because a ``put`` on a wildcard key (``.../agent/*/state``) matches every
  subscription.
- ``"wildcard"``: one subscriber on ``swarm/<swarm_id>/agent/*/state``; the id is parsed from the
  key and non-neighbours are dropped and counted. Costs N x N traffic; useful for monitors and
  to count stray publishers.

Either way a payload whose ``agent_id`` differs from the id in its key is dropped and counted
(impersonation guard), as is a tick older than the stored one. Callbacks only decode, store
under a lock and notify: a slow callback would stall the session's receive thread.

Pitfalls handled (DESIGN.md §7): sessions are opened inside the process that uses them (use
the ``spawn`` start method); every open transport is closed by ``close()``, the context manager,
or at interpreter exit before non-daemon threads are joined (a session with callback
subscribers left open hangs the exit, see ``_install_exit_hook``);
multicast scouting is off and endpoints are explicit 127.0.0.1 in ``local_peer_config``; the
link lease is 1000 ms so a hung process loses its token in about 1 s (a killed one in ms).
"""

from __future__ import annotations

import atexit
import contextlib
import json
import re
import threading
import weakref
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any, Literal

import zenoh

from transports.base import (
    NeighbourStore,
    StoreTransport,
    TransportClosed,
    check_own,
)
from transports.codec import DropReason, StateMsg, encode

DEFAULT_LEASE_MS = 1000
OPEN_TIMEOUT_MS = 2000  # handshake bound on loopback; the default is 10 s
Subscription = Literal["per_neighbour", "wildcard"]

_SWARM_ID_RE = re.compile(r"^[A-Za-z0-9_.\-]+$")


def check_swarm_id(swarm_id: str) -> str:
    """Return ``swarm_id`` if it is a single safe key-expression chunk, else raise ValueError."""
    if not _SWARM_ID_RE.fullmatch(swarm_id):
        raise ValueError(
            f"swarm_id {swarm_id!r} must be one key-expression chunk of letters, digits, '_.-'"
        )
    return swarm_id


def state_key(swarm_id: str, agent_id: int) -> str:
    """Key expression of agent ``agent_id``'s state."""
    return f"swarm/{check_swarm_id(swarm_id)}/agent/{int(agent_id)}/state"


def alive_key(swarm_id: str, agent_id: int) -> str:
    """Key expression of agent ``agent_id``'s liveliness token."""
    return f"swarm/{check_swarm_id(swarm_id)}/agent/{int(agent_id)}/alive"


def parse_agent_key(key: str, swarm_id: str, suffix: str) -> int | None:
    """The agent id in ``swarm/<swarm_id>/agent/<id>/<suffix>``, or ``None`` if ``key`` is not
    exactly of that form with a canonical decimal id (so ``01``, ``*`` or ``+1`` are refused)."""
    parts = key.split("/")
    if len(parts) != 5 or parts[0] != "swarm" or parts[1] != swarm_id or parts[2] != "agent":
        return None
    if parts[4] != suffix:
        return None
    text = parts[3]
    if not text.isascii() or not text.isdigit() or (len(text) > 1 and text[0] == "0"):
        return None
    return int(text)


def local_peer_config(
    swarm_id: str,
    agent_id: int,
    base_port: int,
    agent_ids: Iterable[int],
    *,
    host: str = "127.0.0.1",
    lease_ms: int = DEFAULT_LEASE_MS,
) -> zenoh.Config:
    """Zenoh config for agent ``agent_id`` of a swarm whose agents all run on ``host``.

    Peer mode, multicast scouting and gossip off (the topology is explicit), agent ``i``
    listens on ``tcp/<host>:<base_port + i>`` and connects to the endpoint of every agent with
    a lower id: a full mesh (peers do not forward for each other, and ``wait_for_peers`` of
    all agents needs a link to each) with exactly one link per pair, opened by the higher id.
    Both sides dialling each other races two handshakes for one pair, and a state published
    into the losing link is lost (seen as a missing tick-0 state under load). The higher id
    re-dials a restarted lower one (measured: within ms). Connect retries start at 50 ms so
    that start-up order does not matter, and the scouting delay is 0
    (``open()`` returns at once; then ``wait_for_peers``). ``swarm_id`` is checked here so that
    a bad id fails before a session is opened.
    """
    check_swarm_id(swarm_id)
    ids = sorted({int(i) for i in agent_ids} | {int(agent_id)})
    if not 0 < base_port + max(ids) < 65536 or base_port <= 0:
        raise ValueError(f"base_port {base_port} + agent ids {ids} leave the port range")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("peer"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/gossip/enabled", "false")
    # No scouting to wait for: without this, open() idles ~0.5 s per session.
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/{host}:{base_port + agent_id}"]))
    conf.insert_json5(
        "connect/endpoints",
        json.dumps([f"tcp/{host}:{base_port + j}" for j in ids if j < agent_id]),
    )
    conf.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}),
    )
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    # A handshake with a hung peer (its kernel still accepts TCP) must not stall for the 10 s
    # default: session.close() waits for pending handshakes.
    conf.insert_json5("transport/unicast/open_timeout", str(OPEN_TIMEOUT_MS))
    conf.insert_json5("transport/unicast/accept_timeout", str(OPEN_TIMEOUT_MS))
    return conf


def load_config(path: str | Path, *, lease_ms: int | None = DEFAULT_LEASE_MS) -> zenoh.Config:
    """Load a Zenoh JSON5 config file (router/client/peer, multi-host runs).

    ``lease_ms`` (default 1000) overrides ``transport/link/tx/lease`` so that a hung process
    is noticed in about a second; pass ``None`` to keep the file's value.
    """
    conf = zenoh.Config.from_file(str(path))
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    return conf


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
    """``Transport`` over a Zenoh session opened by (and owned by) this object."""

    def __init__(
        self,
        swarm_id: str,
        agent_id: int,
        in_neighbours: Iterable[int],
        config: zenoh.Config,
        *,
        subscription: Subscription = "per_neighbour",
    ) -> None:
        if subscription not in ("per_neighbour", "wildcard"):
            raise ValueError(
                f"subscription {subscription!r} not allowed; use 'per_neighbour' or 'wildcard'"
            )
        self._swarm_id = check_swarm_id(swarm_id)
        self._store = NeighbourStore(agent_id, in_neighbours)
        self._closed = threading.Event()
        self._close_lock = threading.Lock()
        self._entities: list[Any] = []  # undeclared in reverse order on close
        self.close_error: Exception | None = None  # what session.close() raised, if anything
        _install_exit_hook()
        self._session = zenoh.open(config)
        try:
            # Order matters: state subscribers before the token, so that a peer that has seen
            # our token has also seen our subscriptions (declarations travel in order), and its
            # first publish after wait_for_peers reaches us.
            if subscription == "per_neighbour":
                for j in sorted(self._store.in_neighbours):
                    key = state_key(swarm_id, j)
                    self._entities.append(
                        self._session.declare_subscriber(key, self._make_state_cb(j, key))
                    )
            else:
                self._entities.append(
                    self._session.declare_subscriber(
                        f"swarm/{swarm_id}/agent/*/state", self._on_state_wildcard
                    )
                )
            self._entities.append(
                self._session.liveliness().declare_subscriber(
                    f"swarm/{swarm_id}/agent/*/alive", self._on_alive, history=True
                )
            )
            self._publisher = self._session.declare_publisher(
                state_key(swarm_id, agent_id),
                congestion_control=zenoh.CongestionControl.DROP,
                express=True,
            )
            self._entities.append(self._publisher)
            self._entities.append(
                self._session.liveliness().declare_token(alive_key(swarm_id, agent_id))
            )
        except BaseException:
            self._session.close()
            raise
        _OPEN.add(self)

    # -- callbacks: decode, store under a lock, notify; never block, never raise -----------
    def _make_state_cb(self, j: int, key: str) -> Any:
        def on_state(sample: zenoh.Sample) -> None:
            try:
                if sample.kind != zenoh.SampleKind.PUT or str(sample.key_expr) != key:
                    self._store.count_drop(DropReason.BAD_KEY)
                    return
                self._store.offer_payload(j, sample.payload.to_bytes())
            except Exception:  # a Zenoh receive thread must never see an exception
                self._store.count_drop(DropReason.BAD_TYPE)

        return on_state

    def _on_state_wildcard(self, sample: zenoh.Sample) -> None:
        try:
            key_id = parse_agent_key(str(sample.key_expr), self._swarm_id, "state")
            if sample.kind != zenoh.SampleKind.PUT or key_id is None:
                self._store.count_drop(DropReason.BAD_KEY)
                return
            if key_id == self._store.agent_id:
                return  # our own publication, if the session delivers it locally
            self._store.offer_payload(key_id, sample.payload.to_bytes())
        except Exception:
            self._store.count_drop(DropReason.BAD_TYPE)

    def _on_alive(self, sample: zenoh.Sample) -> None:
        try:
            a = parse_agent_key(str(sample.key_expr), self._swarm_id, "alive")
            if a is None or a == self._store.agent_id:
                return
            self._store.set_alive(a, sample.kind == zenoh.SampleKind.PUT)
        except Exception:
            return

    # -- Transport -------------------------------------------------------------------------
    @property
    def session(self) -> zenoh.Session:
        """The underlying session (tests and tools; the controller never touches it)."""
        return self._session

    def publish(self, msg: StateMsg) -> None:
        """Encode ``msg`` and put it on this agent's state key (non-blocking, DROP on
        congestion: a newer state supersedes a lost one)."""
        if self._closed.is_set():
            raise TransportClosed(f"transport of agent {self.agent_id} is closed")
        check_own(self.agent_id, msg)
        self._publisher.put(encode(msg))
        self._store.count_published()

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """Put ``payload`` on ``swarm/<swarm_id>/agent/<own id>/<suffix>`` (auxiliary topics
        for monitors such as the viewer; best effort, DROP on congestion, never raises)."""
        if self._closed.is_set() or not suffix.isidentifier():
            return
        with contextlib.suppress(Exception):  # an ACL may deny it; the swarm must not care
            self._session.put(
                f"swarm/{self._swarm_id}/agent/{self.agent_id}/{suffix}",
                payload,
                congestion_control=zenoh.CongestionControl.DROP,
            )

    def close(self) -> None:
        """Undeclare everything and close the session; idempotent, safe from any thread."""
        with self._close_lock:
            if self._closed.is_set():
                return
            self._closed.set()
        _OPEN.discard(self)
        try:
            for e in reversed(self._entities):
                with contextlib.suppress(Exception):
                    e.undeclare()
            self._entities.clear()
        finally:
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
