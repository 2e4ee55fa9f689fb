"""Neighbour state exchange between swarm agents (see docs/design.md §1, §2).

``make_transport(kind, **params)`` picks an implementation by name. Zenoh is imported only
when a Zenoh transport is made: the controller side never imports it.
"""

from __future__ import annotations

from typing import Any

from transports.base import Received, Transport, TransportClosed, TransportStats
from transports.codec import DecodeStats, DropReason, Flags, StateMsg, decode, encode
from transports.memory import MemoryBus, MemoryTransport

KINDS: tuple[str, ...] = ("memory", "zenoh", "degraded")

__all__ = [
    "KINDS",
    "DecodeStats",
    "DropReason",
    "Flags",
    "MemoryBus",
    "MemoryTransport",
    "Received",
    "StateMsg",
    "Transport",
    "TransportClosed",
    "TransportStats",
    "decode",
    "encode",
    "make_transport",
]


def make_transport(kind: str, **params: Any) -> Transport:
    """Make a transport by ``kind``.

    - ``"memory"``: ``bus: MemoryBus, agent_id, in_neighbours``.
    - ``"zenoh"``: ``swarm_id, agent_id, in_neighbours`` and one of ``config`` (a
      ``zenoh.Config``), ``config_file`` (JSON5 path; ``lease_ms`` optional) or
      ``base_port`` + ``agent_ids`` (local 127.0.0.1 peer mesh); optional ``subscription``;
      with ``base_port``, ``tls=TlsFiles(...)`` (``transports.zenoh_security``) makes the mesh
      mutual TLS with the swarm ACL (``acl=False`` to leave the ACL out).
    - ``"degraded"``: ``inner: Transport`` and ``loss_prob, delay_s, jitter_s, reorder_prob,
      seed``.

    ``announce=False`` (memory, zenoh) opens without declaring the agent alive until
    ``Transport.announce()`` (a restarted agent: see there). ``watch=`` (memory, zenoh): other
    agents whose states it receives too (``Transport.watched``; on Zenoh a wildcard
    subscription, ``elsewhere=`` the agents it then ignores: its process-mates).
    """
    if kind == "memory":
        return MemoryTransport(params.pop("bus"), **params)
    if kind == "zenoh":
        from transports import zenoh_transport as zt

        config = params.pop("config", None)
        config_file = params.pop("config_file", None)
        lease_ms = params.pop("lease_ms", zt.DEFAULT_LEASE_MS)
        base_port = params.pop("base_port", None)
        agent_ids = params.pop("agent_ids", None)
        tls = params.pop("tls", None)
        acl = params.pop("acl", True)
        if tls is not None and base_port is None:
            raise ValueError("zenoh transport: tls= goes with base_port (else put it in config)")
        given = [
            n
            for n, v in (("config", config), ("config_file", config_file), ("base_port", base_port))
            if v is not None
        ]
        if len(given) != 1:
            raise ValueError(
                f"zenoh transport needs exactly one of config, config_file, base_port; got {given}"
            )
        if config_file is not None:
            config = zt.load_config(config_file, lease_ms=lease_ms)
        elif base_port is not None:
            if agent_ids is None:
                raise ValueError("zenoh transport with base_port needs agent_ids")
            if tls is not None:
                from transports.zenoh_security import local_tls_config

                config = local_tls_config(
                    params["swarm_id"], params["agent_id"], base_port, agent_ids, tls,
                    acl=acl, lease_ms=lease_ms,
                )  # fmt: skip
            else:
                config = zt.local_peer_config(
                    params["swarm_id"], params["agent_id"], base_port, agent_ids, lease_ms=lease_ms
                )
        return zt.ZenohTransport(config=config, **params)
    if kind == "degraded":
        from transports.degraded import DegradedTransport

        return DegradedTransport(params.pop("inner"), **params)
    raise ValueError(f"unknown transport kind {kind!r}; allowed: {', '.join(KINDS)}")
