"""Instances and the free-port check of a launched swarm.

``--instance N`` moves every port of the swarm by ``INSTANCE_STEP · N`` (as ArduPilot's
``sim_vehicle.py -I N`` moves its ports by 10 · N and PX4 its by the instance number; a swarm
needs a block per instance, hence 100), a swarm of 32 vehicles or more (the wide layout,
``swarm_common.portmap``) by 1000 · N. Before anything starts the launcher binds each port it
will need on 127.0.0.1 for a moment; a port already taken is a one-line error that names the
port, the process holding it when /proc says so, and the option to use instead.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import socket
import tempfile
from pathlib import Path

from swarm_common.portmap import INSTANCE_STEP, instance_step
from swarm_ctl.config import ConfigError, Scenario, SwarmConfig


def instance_offset(instance: int, vehicles: int = 1) -> int:
    """The port offset of instance ``instance`` (0 = the default ports) for a swarm of
    ``vehicles`` (the wide layout's instances are 1000 apart)."""
    if instance < 0:
        raise ConfigError(f"--instance = {instance}: must be >= 0")
    return instance_step(vehicles) * instance


def data_vehicles(data: dict) -> int:
    """Vehicles of a scenario document: its followers and the leader."""
    return len(data.get("followers", [])) + 1


def shifted(data: dict, offset: int) -> dict:
    """The scenario dict with every port of [swarm] moved by ``offset`` (parallel runs)."""
    if not offset:
        return data
    sw = dict(data.get("swarm", {}))
    defaults = SwarmConfig()
    for key in ("zenoh_base_port", "api_port_base", "sitl_port_base", "gcs_port"):
        sw[key] = int(sw.get(key, getattr(defaults, key))) + offset
    return {**data, "swarm": sw}


def needed_ports(sc: Scenario, share=None) -> list[tuple[str, str, int]]:
    """(what, protocol, port) of every local port a launch of ``sc`` binds on 127.0.0.1.

    Agent i listens on UDP api_port_base + i (MAVLink) and TCP zenoh_base_port + i (its Zenoh
    peer in the mesh; in a star the launched router listens on zenoh_base_port alone; nothing
    with a Zenoh config file or a router elsewhere); the SITL binds UDP sitl_port_base + i.
    The GCS port is where the SITL sends to (a GCS listens there), not one it binds.
    """
    sw, na = sc.swarm, sc.n + 1
    if share is not None:  # one host's share of a split swarm (swarm_ctl.hosts)
        out = [(f"agent {i} MAVLink", "udp", sw.api_port_base + i) for i in share.agents]
        if share.sitl:
            out += [(f"SITL vehicle {i}", "udp", sw.sitl_port_base + i) for i in range(na)]
        if share.router:
            out.append(("the Zenoh router", "tcp", sw.zenoh_base_port))
        return out
    out = [(f"agent {i} MAVLink", "udp", sw.api_port_base + i) for i in range(na)]
    out += [(f"SITL vehicle {i}", "udp", sw.sitl_port_base + i) for i in range(na)]
    if sw.zenoh_config or sw.zenoh_router:
        pass  # a Zenoh config file, or a router run elsewhere: nothing listened on here
    elif sw.zenoh_fabric == "router":
        out.append(("the Zenoh router", "tcp", sw.zenoh_base_port))
    else:
        out += [(f"agent {i} Zenoh", "tcp", sw.zenoh_base_port + i) for i in range(na)]
    return out


def _inode_of(proto: str, port: int) -> set[str]:
    """Socket inodes bound to ``port`` (IPv4 and IPv6), from /proc/net/<proto>[6]."""
    inodes: set[str] = set()
    for name in (proto, proto + "6"):
        with contextlib.suppress(OSError):
            for line in Path(f"/proc/net/{name}").read_text().splitlines()[1:]:
                f = line.split()
                if len(f) > 9 and int(f[1].rsplit(":", 1)[1], 16) == port:
                    inodes.add(f[9])
    return inodes


def holder(proto: str, port: int) -> str | None:
    """``pid N (command)`` of a process holding ``port``, if /proc tells (else None)."""
    inodes = _inode_of(proto, port)
    if not inodes:
        return None
    marks = {f"socket:[{i}]" for i in inodes}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            for fd in (d / "fd").iterdir():
                if os.readlink(fd) in marks:
                    cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode().strip()
                    return f"pid {d.name} ({cmd[:80]})"
        except OSError:
            continue
    return None


def port_free(proto: str, port: int, host: str = "127.0.0.1") -> bool:
    """True if ``port`` can be bound on ``host`` right now."""
    kind = socket.SOCK_DGRAM if proto == "udp" else socket.SOCK_STREAM
    with socket.socket(socket.AF_INET, kind) as s:
        if proto == "tcp":
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind((host, port))
        except OSError:
            return False
    return True


def address_here(host: str) -> bool:
    """True if ``host`` (IPv4) is an address of this machine (a socket can bind it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.bind((host, 0))
        except OSError:
            return False
    return True


def check_free(sc: Scenario, instance: int = 0, share=None) -> None:
    """Raise ConfigError for the first port of the launch that is taken (nothing started);
    a host's share is checked on its own address."""
    host = "127.0.0.1" if share is None else share.address
    if share is not None and not address_here(host):
        raise ConfigError(
            f"--host {share.name}: its address {host} (hosts.address) is not an address of "
            "this machine: run --host "
            f"{share.name} on the host that has it"
        )
    for what, proto, port in needed_ports(sc, share):
        if not port_free(proto, port, host):
            who = holder(proto, port)
            held = f" held by {who}" if who else " already in use"
            raise ConfigError(
                f"port {proto} {host}:{port} ({what}){held}: another swarm is running? "
                f"use --instance {instance + 1} (ports + {instance_step(sc.n + 1)}) or "
                "--port-offset"
            )


def lock_dir() -> Path:
    """Where the per-port lock files live: $XDG_RUNTIME_DIR/swarm-ctl or the temp dir's."""
    base = os.environ.get("XDG_RUNTIME_DIR") or tempfile.gettempdir()
    d = Path(base) / f"swarm-ctl-{os.getuid()}"
    d.mkdir(mode=0o700, exist_ok=True)
    return d


class PortLock:
    """An exclusive lock on every port of a launch, held for the launch's life.

    The free-port check alone has a race: two launches started together both find the ports
    free before either has started its children. Each port also has a lock file (flock,
    released by the kernel when the launcher dies); the second launch is refused at once."""

    def __init__(self, sc: Scenario, instance: int = 0, share=None) -> None:
        self.sc, self.instance, self.share = sc, instance, share
        self.fds: list[int] = []

    def acquire(self) -> PortLock:
        """Lock every port or raise ConfigError naming the first one taken (and by whom)."""
        d = lock_dir()
        for what, proto, port in needed_ports(self.sc, self.share):
            fd = os.open(d / f"{proto}-{port}.lock", os.O_RDWR | os.O_CREAT, 0o600)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                pid = os.read(fd, 32).decode(errors="replace").strip() or "?"
                os.close(fd)
                self.release()
                raise ConfigError(
                    f"port {proto} 127.0.0.1:{port} ({what}) is taken by another swarm-ctl "
                    f"launch (pid {pid}): use --instance {self.instance + 1} "
                    f"(ports + {instance_step(self.sc.n + 1)}) or --port-offset"
                ) from None
            os.ftruncate(fd, 0)
            os.write(fd, f"{os.getpid()}\n".encode())
            self.fds.append(fd)
        return self

    def release(self) -> None:
        """Unlock every port."""
        for fd in self.fds:
            with contextlib.suppress(OSError):
                os.close(fd)
        self.fds = []


__all__ = [
    "INSTANCE_STEP",
    "PortLock",
    "check_free",
    "data_vehicles",
    "holder",
    "instance_offset",
    "needed_ports",
]
