"""The ``[[hosts]]`` tables of a swarm split over several hosts (docs/launch.md,
"Multi-host runs"): which agents, the SITL and the Zenoh router run where; checked into the
scenario's ``hosts`` (``swarm_ctl.hosts`` uses them at launch)."""

from __future__ import annotations

import ipaddress
import re

from swarm_common.schema import ConfigError, reject_unknown
from swarm_ctl.config.model import HostShare, SwarmConfig

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
KEYS = ("name", "address", "agents", "sitl", "router")


def parse_hosts(
    tables: object, n_agents: int, swarm: SwarmConfig, src: str
) -> tuple[HostShare, ...]:
    """Validate the ``[[hosts]]`` tables of a scenario with ``n_agents`` agents (0..n) and its
    [swarm] settings ``swarm``; one-line ConfigError naming the field otherwise."""
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{src}: hosts: must be one or more [[hosts]] tables")
    shares = []
    for i, t in enumerate(tables):
        where = f"{src}: hosts[{i}]"
        reject_unknown(t, KEYS, where)
        name = t.get("name")
        if not isinstance(name, str) or not _NAME.fullmatch(name):
            raise ConfigError(f"{where}.name = {name!r}: must be letters, digits, _ or -")
        addr = t.get("address")
        if not isinstance(addr, str) or not _valid_address(addr):
            raise ConfigError(f"{where}.address = {addr!r}: must be an IPv4 address")
        agents = t.get("agents", [])
        if not isinstance(agents, list) or not all(
            isinstance(a, int) and not isinstance(a, bool) and 0 <= a < n_agents for a in agents
        ):
            raise ConfigError(
                f"{where}.agents = {agents!r}: must be a list of agent ids 0..{n_agents - 1}"
            )
        flags = {}
        for k in ("sitl", "router"):
            v = t.get(k, False)
            if not isinstance(v, bool):
                raise ConfigError(f"{where}.{k} = {v!r}: must be true or false")
            flags[k] = v
        shares.append(HostShare(name, addr, tuple(agents), **flags))
    names = [s.name for s in shares]
    if len(set(names)) != len(names):
        raise ConfigError(f"{src}: hosts: names {names} must be unique")
    seen = [a for s in shares for a in s.agents]
    dup = sorted({a for a in seen if seen.count(a) > 1})
    missing = sorted(set(range(n_agents)) - set(seen))
    if dup or missing:
        raise ConfigError(
            f"{src}: hosts.agents: every agent 0..{n_agents - 1} must run on exactly one host "
            f"(on two: {dup}; on none: {missing})"
        )
    sitl = [s.name for s in shares if s.sitl]
    if len(sitl) != 1:
        raise ConfigError(f"{src}: hosts.sitl: exactly one host must say sitl = true (got {sitl})")
    routers = [s.name for s in shares if s.router]
    if len(routers) > 1:
        raise ConfigError(f"{src}: hosts.router: at most one host runs the router (got {routers})")
    if swarm.zenoh_fabric != "router":
        raise ConfigError(
            f"{src}: hosts with swarm.zenoh_fabric = {swarm.zenoh_fabric!r}: the hosts meet at "
            "a Zenoh router; set swarm.zenoh_fabric = 'router'"
        )
    if routers and swarm.zenoh_router:
        raise ConfigError(
            f"{src}: hosts.router = true on {routers[0]!r} and swarm.zenoh_router = "
            f"{swarm.zenoh_router!r}: give one"
        )
    if not routers and not swarm.zenoh_router:
        raise ConfigError(
            f"{src}: hosts: no host says router = true and swarm.zenoh_router is empty: "
            "where is the Zenoh router?"
        )
    return tuple(shares)


def _valid_address(addr: str) -> bool:
    """An IPv4 literal (the SITL's per-vehicle remote address and the router certificate's
    IP SAN take literals; a name would need DNS on every host)."""
    try:
        return ipaddress.ip_address(addr).version == 4
    except ValueError:
        return False
