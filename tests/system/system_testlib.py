"""Helpers of the system tests (imported by name: a ``conftest`` import would depend on which
conftest pytest loaded last)."""

from __future__ import annotations

import contextlib
import os
import shutil
import subprocess
from collections.abc import Iterator
from pathlib import Path

from polling import wait_until

# a faster setup for tests: 2 m altitude, common start 5 s after the SITL's boot
FAST_SETUP = {"vehicle": {"altitude_m": 2.0}, "swarm": {"start_s": 5.0}}


def processes_with(marker: str, *, skip_launcher: bool = False) -> list[int]:
    """Pids of the processes whose command line contains ``marker`` (not this one; with
    ``skip_launcher`` not ``swarm-ctl launch`` either)."""
    pids = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if marker not in cmd or int(d.name) == os.getpid():
                continue
            if skip_launcher and " launch " in cmd:
                continue
            pids.append(int(d.name))
    return pids


def wait_for(cond, timeout_s: float) -> bool:
    """``polling.wait_until`` every 50 ms (files and the process table of other processes)."""
    return wait_until(cond, timeout_s, period_s=0.05)


def sh(*cmd: str, check: bool = True) -> subprocess.CompletedProcess:
    """Run a command (iproute2, tc), output captured."""
    return subprocess.run(cmd, capture_output=True, text=True, check=check, timeout=20)


def netns_available() -> str | None:
    """None if namespaces + veth work here, else the reason they do not."""
    if os.geteuid() != 0 or shutil.which("ip") is None:
        return "needs root and iproute2"
    r = sh("ip", "netns", "add", "swctl_probe", check=False)
    if r.returncode != 0:
        return f"ip netns add refused: {r.stderr.strip()}"
    sh("ip", "netns", "del", "swctl_probe", check=False)
    return None


@contextlib.contextmanager
def veth_namespaces(
    ns: tuple[str, str], devs: tuple[str, str], ips: tuple[str, str]
) -> Iterator[None]:
    """Two network namespaces joined by a veth pair (``devs``), ``ips`` on a /24; deleted
    afterwards (also a leftover of an earlier run first)."""
    for n in ns:
        sh("ip", "netns", "del", n, check=False)
        sh("ip", "netns", "add", n)
        sh("ip", "netns", "exec", n, "ip", "link", "set", "lo", "up")
    try:
        sh("ip", "link", "add", devs[0], "netns", ns[0], "type", "veth", "peer", "name", devs[1],
           "netns", ns[1])  # fmt: skip
        for n, dev, ip in zip(ns, devs, ips, strict=True):
            sh("ip", "netns", "exec", n, "ip", "addr", "add", f"{ip}/24", "dev", dev)
            sh("ip", "netns", "exec", n, "ip", "link", "set", dev, "up")
        yield
    finally:
        for n in ns:
            sh("ip", "netns", "del", n, check=False)


def ctrl_c_when(p: subprocess.Popen, cond, timeout_s: float, what: str) -> tuple[str, str]:
    """Wait for ``cond()``, then SIGINT ``p``'s process group (what a terminal's Ctrl-C sends)
    and return its (stdout, stderr); the group is killed if it outlives this."""
    import signal

    try:
        assert wait_for(cond, timeout_s), what
        os.killpg(p.pid, signal.SIGINT)
        return p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
