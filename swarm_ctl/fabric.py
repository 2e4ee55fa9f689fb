"""Which Zenoh fabric the agents of a launched swarm join, and each one's session config.

Two fabrics (``[swarm] zenoh_fabric``, docs/launch.md):

- ``"mesh"``: every agent is a peer listening on ``zenoh_base_port + i`` and linked to every
  other agent (N − 1 links each, each with its lease keep-alives: the swarm's idle background
  grows as N²).
- ``"router"``: a star. Every agent is a client with one link, to one Zenoh router: the one the
  launcher starts on ``zenoh_base_port`` (``transports.router``), or ``[swarm] zenoh_router``
  (a router run elsewhere, e.g. on another host). The router forwards each state to the
  agents that subscribed to it.

``[swarm] zenoh_tls`` applies to all three ways of connecting (the mesh, the star, and a user's
``zenoh_config`` file): mutual TLS with the swarm CA and the ACL that lets agent j publish only
its own keys, enforced by every peer in the mesh and by the router in a star. The certificates
are ``ca.crt``, ``agent<i>.crt/.key``, ``router.crt/.key`` and the live view's
``viewer.crt/.key`` in ``zenoh_tls_dir``
(``transports.zenoh_security.make_local_pki`` makes a throw-away set). What cannot work is a
``ConfigError`` naming the key, checked before anything starts (``check``).
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, cast

from swarm_ctl.config import ConfigError, Scenario

if TYPE_CHECKING:
    import zenoh

LOCAL_HOST = "127.0.0.1"


def is_star(sc: Scenario) -> bool:
    """True if the agents are clients of a router (``zenoh_fabric = "router"``)."""
    return sc.swarm.zenoh_fabric == "router" and not sc.swarm.zenoh_config


def launches_router(sc: Scenario, share=None) -> bool:
    """True if this launch of ``sc`` starts the router: a one-host star without
    ``zenoh_router``, or a host share (``swarm_ctl.hosts.HostShare``) that says router."""
    if share is not None:
        return share.router
    return is_star(sc) and not sc.swarm.zenoh_router


def router_endpoint(sc: Scenario, host: str = LOCAL_HOST) -> str | None:
    """The endpoint the agents of a star connect to: ``zenoh_router``, else the launched
    router's ``tcp/`` (``tls/`` with zenoh_tls) ``host:zenoh_base_port``; None if no star."""
    from swarm_ctl.hosts import hosts_of
    from swarm_ctl.hosts import router_endpoint as hosts_router

    sw = sc.swarm
    if not is_star(sc):
        return None
    if hosts_of(sc):  # a split swarm: the router host's address (or swarm.zenoh_router)
        return hosts_router(sc)
    if sw.zenoh_router:
        return sw.zenoh_router
    return f"{'tls' if sw.zenoh_tls else 'tcp'}/{host}:{sw.zenoh_base_port}"


def _tls_dir(sc: Scenario) -> Path:
    if not sc.swarm.zenoh_tls_dir:
        raise ConfigError(
            f"{sc.source}: swarm.zenoh_tls = true needs swarm.zenoh_tls_dir (the launcher "
            "fills it with a throw-away CA when it is empty)"
        )
    return Path(sc.swarm.zenoh_tls_dir)


def _files(sc: Scenario, stem: str):
    from transports.zenoh_security import TlsFiles

    d = _tls_dir(sc)
    tls = TlsFiles(str(d / "ca.crt"), str(d / f"{stem}.crt"), str(d / f"{stem}.key"))
    missing = [p for p in (tls.root_ca, tls.cert, tls.key) if not Path(p).is_file()]
    if missing:
        raise ConfigError(
            f"{sc.source}: swarm.zenoh_tls_dir = {str(d)!r}: {', '.join(missing)} not found "
            f"(needs ca.crt and {stem}.crt / {stem}.key)"
        )
    return tls


def viewer_tls(sc: Scenario):
    """The live view's certificate files (``viewer.crt`` / ``viewer.key`` in zenoh_tls_dir)."""
    return _files(sc, "viewer")


def agent_config(sc: Scenario, agent_id: int) -> zenoh.Config:
    """Agent ``agent_id``'s Zenoh session config for the scenario's fabric (ConfigError for a
    combination that cannot work)."""
    from transports import zenoh_security as zs
    from transports import zenoh_transport as zt

    sw = sc.swarm
    ids = list(range(sc.n + 1))
    tls = _files(sc, f"agent{agent_id}") if sw.zenoh_tls else None
    # a client keeps dialling the router through the set-up (another host's router may come
    # up later), then gives up with an error
    timeout_ms = int(sw.setup_timeout_s * 1000)
    try:
        if sw.zenoh_config:
            try:
                conf = zt.load_config(sw.zenoh_config)
            except Exception as exc:  # zenoh.ZError: a file Zenoh cannot read or refuses
                why = str(exc).split(" at /")[0]  # without the Rust source location
                raise ConfigError(
                    f"{sc.source}: swarm.zenoh_config = {sw.zenoh_config!r}: {why}"
                ) from None
            if tls is not None:
                conf = zs.apply_tls(conf, sw.swarm_id, ids, tls,
                                    f"swarm.zenoh_config = {sw.zenoh_config!r}")  # fmt: skip
            return conf
        if is_star(sc):
            ep = [cast(str, router_endpoint(sc))]  # a star: never None
            if tls is not None:
                return zs.client_tls_config(ep, tls, connect_timeout_ms=timeout_ms)
            return zt.client_config(ep, connect_timeout_ms=timeout_ms)
        if tls is not None:
            return zs.local_tls_config(sw.swarm_id, agent_id, sw.zenoh_base_port, ids, tls)
        return zt.local_peer_config(sw.swarm_id, agent_id, sw.zenoh_base_port, ids)
    except ConfigError:
        raise
    except (ValueError, OSError) as exc:
        raise ConfigError(f"{sc.source}: {exc}") from None


def router_config(sc: Scenario, listen: str) -> dict:
    """The config (a JSON-able dict) of the swarm's router listening on ``listen``: with
    zenoh_tls, mutual TLS with ``router.crt`` and the swarm ACL."""
    from transports.router import router_dict

    tls = _files(sc, "router") if sc.swarm.zenoh_tls else None
    try:
        return router_dict([listen], swarm_id=sc.swarm.swarm_id, agent_ids=range(sc.n + 1),
                           tls=tls)  # fmt: skip
    except ConfigError:
        raise
    except (ValueError, OSError) as exc:
        raise ConfigError(f"{sc.source}: {exc}") from None


def check(sc: Scenario, share=None) -> None:
    """Build every session config a launch of ``sc`` needs (the agents of ``share``, default
    all; the router if launched), so that a bad file or endpoint fails before anything
    starts."""
    for i in range(sc.n + 1) if share is None else share.agents:
        agent_config(sc, i)
    if launches_router(sc, share):
        router_config(sc, cast(str, router_endpoint(sc)))  # a router: a star
