"""Zenoh session configs of the agents: a local peer mesh (``local_peer_config``), a client
of a router (``client_config``), a JSON5 file (``load_config``), and what decides the fabric
in a config (``config_summary``).

Multicast scouting is off and endpoints are explicit; the link lease is 1000 ms so that a
hung process loses its liveliness token in about 1 s (a killed one in ms).
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Sequence
from pathlib import Path

import zenoh

from swarm_common.schema import check_endpoint
from transports.zenoh_keys import check_swarm_id

DEFAULT_LEASE_MS = 1000
OPEN_TIMEOUT_MS = 2000  # handshake bound on loopback; the default is 10 s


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
    _link_settings(conf, lease_ms)
    return conf


def _link_settings(conf: zenoh.Config, lease_ms: float) -> None:
    """What every agent session sets, peer or client: quick reconnects, the lease, and
    handshake timeouts (a hung peer whose kernel still accepts TCP must not stall for the
    10 s default: session.close() waits for pending handshakes)."""
    conf.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": 50, "period_max_ms": 1000, "period_increase_factor": 2}),
    )
    conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    conf.insert_json5("transport/unicast/open_timeout", str(OPEN_TIMEOUT_MS))
    conf.insert_json5("transport/unicast/accept_timeout", str(OPEN_TIMEOUT_MS))


def client_config(
    endpoints: Sequence[str],
    *,
    lease_ms: int = DEFAULT_LEASE_MS,
    connect_timeout_ms: int = 30_000,
) -> zenoh.Config:
    """Zenoh config of an agent that is a client of a router (the star fabric): one link, to
    the first of ``endpoints`` that answers; nothing listened on; multicast scouting off.

    ``open()`` keeps dialling (every 50 ms at first, then up to 1 s apart) for
    ``connect_timeout_ms`` and then fails (a router that never comes up is an error, not a
    hang); the lease and handshake bounds are those of ``local_peer_config``."""
    eps = [check_endpoint(e) for e in endpoints]
    if not eps:
        raise ValueError("client_config needs at least one router endpoint")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps("client"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    conf.insert_json5("scouting/delay", "0")
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("connect/endpoints", json.dumps(eps))
    conf.insert_json5("connect/timeout_ms", str(int(connect_timeout_ms)))
    conf.insert_json5("connect/exit_on_failure", "true")
    _link_settings(conf, lease_ms)
    return conf


def config_summary(conf: zenoh.Config) -> dict:
    """The parts of a Zenoh config that decide the fabric: ``mode`` and the listen / connect
    endpoints (read back from the config's JSON form)."""
    d = json.loads(str(conf))

    def eps(key: str) -> list[str]:
        v = (d.get(key) or {}).get("endpoints") or []
        if isinstance(v, dict):  # per-mode form {router: [...], peer: [...], client: [...]}
            v = v.get(d.get("mode") or "peer") or []
        return [str(e) for e in v]

    return {"mode": d.get("mode") or "peer", "listen": eps("listen"), "connect": eps("connect")}


def load_config(path: str | Path, *, lease_ms: int | None = DEFAULT_LEASE_MS) -> zenoh.Config:
    """Load a Zenoh JSON5 config file (router/client/peer, multi-host runs).

    ``lease_ms`` (default 1000) overrides ``transport/link/tx/lease`` so that a hung process
    is noticed in about a second; pass ``None`` to keep the file's value.
    """
    conf = zenoh.Config.from_file(str(path))
    if lease_ms is not None:
        conf.insert_json5("transport/link/tx/lease", str(int(lease_ms)))
    return conf
