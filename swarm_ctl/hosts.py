"""A swarm split over several hosts: the scenario's ``[[hosts]]`` tables and each host's share.

Every host runs ``swarm-ctl launch SCENARIO --host NAME`` with the same scenario file; the
``[[hosts]]`` tables say what runs where (docs/launch.md, "Multi-host runs")::

    [swarm]
    zenoh_fabric = "router"     # required: the hosts meet at one Zenoh router

    [[hosts]]
    name = "a"                  # letters, digits, _ or -
    address = "10.0.0.1"        # this host's address: its parts bind here, the others reach it here
    agents = [0, 1]             # the agents (0 = the leader) that run here
    sitl = true                 # the SITL (every vehicle) runs here; exactly one host
    router = true               # the Zenoh router runs here, on address:zenoh_base_port

    [[hosts]]
    name = "b"
    address = "10.0.0.2"
    agents = [2, 3]

Each agent runs on exactly one host. Without a ``router = true`` host, ``[swarm] zenoh_router``
names a router run elsewhere. The SITL's vehicle i sends its MAVLink to the address of the host
that runs agent i (a per-vehicle remote address); agent i listens there on api_port_base + i.
With ``zenoh_tls`` every host needs the same ``zenoh_tls_dir`` (one CA; the router's
certificate must name the router host's address): ``python -m transports.zenoh_security``.

Each host's launch writes a run folder of its own; ``swarm-ctl merge-hosts OUT DIR...`` puts
them together (``merge_runs``) into one run folder with the same trajectory.csv and metrics as
a one-host launch.
"""

from __future__ import annotations

import ipaddress
import re
import shutil
from dataclasses import dataclass
from pathlib import Path

from swarm_ctl.config import ConfigError

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")
KEYS = ("name", "address", "agents", "sitl", "router")


@dataclass(frozen=True)
class HostShare:
    """What one host runs: its agents, and whether the SITL and/or the router run there."""

    name: str
    address: str
    agents: tuple[int, ...]
    sitl: bool = False
    router: bool = False


def parse_hosts(tables: object, n_agents: int, swarm, src: str) -> tuple[HostShare, ...]:
    """Validate the ``[[hosts]]`` tables of a scenario with ``n_agents`` agents (0..n) and its
    [swarm] settings ``swarm``; one-line ConfigError naming the field otherwise."""
    if not isinstance(tables, list) or not tables or not all(isinstance(t, dict) for t in tables):
        raise ConfigError(f"{src}: hosts: must be one or more [[hosts]] tables")
    shares = []
    for i, t in enumerate(tables):
        where = f"{src}: hosts[{i}]"
        for k in t:
            if k not in KEYS:
                raise ConfigError(f"{where}.{k}: unknown key (allowed: {', '.join(KEYS)})")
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


def hosts_of(sc) -> tuple[HostShare, ...]:
    """The scenario's host shares (empty: everything on this host)."""
    if "hosts" not in sc.extra:
        return ()
    return parse_hosts(sc.extra["hosts"], sc.n + 1, sc.swarm, sc.source)


def share_of(sc, name: str | None) -> HostShare | None:
    """The share of host ``name`` (``--host``); None for a one-host launch. ConfigError for a
    name the scenario does not list, or a split scenario launched without ``--host``."""
    hosts = hosts_of(sc)
    if name is None:
        if hosts:
            raise ConfigError(
                f"{sc.source}: the scenario splits the swarm over hosts "
                f"{', '.join(h.name for h in hosts)}: give --host NAME"
            )
        return None
    for h in hosts:
        if h.name == name:
            return h
    listed = ", ".join(h.name for h in hosts) or "none ([[hosts]] missing)"
    raise ConfigError(f"--host = {name!r}: not a host of {sc.source} (hosts: {listed})")


def router_endpoint(sc) -> str:
    """The endpoint every host's agents connect to: the router host's ``address``
    (``tls/`` with zenoh_tls) on zenoh_base_port, else ``swarm.zenoh_router``."""
    for h in hosts_of(sc):
        if h.router:
            proto = "tls" if sc.swarm.zenoh_tls else "tcp"
            return f"{proto}/{h.address}:{sc.swarm.zenoh_base_port}"
    return sc.swarm.zenoh_router


def agent_address(sc, agent_id: int) -> str:
    """Where agent ``agent_id`` listens for its vehicle's MAVLink (its host's address)."""
    for h in hosts_of(sc):
        if agent_id in h.agents:
            return h.address
    return "127.0.0.1"


def sitl_address(sc) -> str:
    """The address of the host that runs the SITL."""
    for h in hosts_of(sc):
        if h.sitl:
            return h.address
    return "127.0.0.1"


def merge_runs(out: Path, dirs: list[Path]) -> Path:
    """Put the run folders of a split launch together in ``out``: the SITL host's
    scenario.toml, sitl.toml and sitl/ logs, every host's agent logs and summaries; returns
    ``out``. ConfigError if a folder is not a host share's run folder or an agent's log is
    missing."""
    out = Path(out)
    sitl_dirs = [d for d in dirs if (Path(d) / "sitl" / "plant.csv").exists()]
    if len(sitl_dirs) != 1:
        raise ConfigError(
            f"merge-hosts: exactly one of {[str(d) for d in dirs]} must hold the SITL's "
            f"sitl/plant.csv (found {len(sitl_dirs)})"
        )
    for d in map(Path, dirs):
        if not (d / "scenario.toml").exists():
            raise ConfigError(f"merge-hosts: {d}: no scenario.toml (not a run folder)")
    out.mkdir(parents=True, exist_ok=True)
    (out / "logs").mkdir(exist_ok=True)
    for d in map(Path, dirs):
        for pattern in ("agent*.csv", "agent*.json", "logs/*.log"):
            for f in d.glob(pattern):
                rel = f.relative_to(d)
                if rel.parts[0] == "logs":
                    rel = Path("logs") / f"{d.name}.{f.name}"
                shutil.copy2(f, out / rel)
    src = Path(sitl_dirs[0])
    for name in ("scenario.toml", "sitl.toml"):
        shutil.copy2(src / name, out / name)
    shutil.copytree(src / "sitl", out / "sitl", dirs_exist_ok=True)
    return out
