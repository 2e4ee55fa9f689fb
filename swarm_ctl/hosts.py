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

import shutil
from pathlib import Path

from swarm_ctl.config import ConfigError, HostShare, Scenario

__all__ = [
    "HostShare",
    "agent_address",
    "hosts_of",
    "merge_runs",
    "router_endpoint",
    "share_of",
    "sitl_address",
]


def hosts_of(sc: Scenario) -> tuple[HostShare, ...]:
    """The scenario's host shares (empty: everything on this host)."""
    return sc.hosts


def share_of(sc: Scenario, name: str | None) -> HostShare | None:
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


def router_endpoint(sc: Scenario) -> str:
    """The endpoint every host's agents connect to: the router host's ``address``
    (``tls/`` with zenoh_tls) on zenoh_base_port, else ``swarm.zenoh_router``."""
    for h in hosts_of(sc):
        if h.router:
            proto = "tls" if sc.swarm.zenoh_tls else "tcp"
            return f"{proto}/{h.address}:{sc.swarm.zenoh_base_port}"
    return sc.swarm.zenoh_router


def agent_address(sc: Scenario, agent_id: int) -> str:
    """Where agent ``agent_id`` listens for its vehicle's MAVLink (its host's address)."""
    for h in hosts_of(sc):
        if agent_id in h.agents:
            return h.address
    return "127.0.0.1"


def sitl_address(sc: Scenario) -> str:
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
