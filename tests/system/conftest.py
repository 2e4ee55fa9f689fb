"""Shared settings of the system tests: real processes (SITL + agents) on 127.0.0.1."""

from __future__ import annotations

import itertools
import os
import time
from pathlib import Path

import pytest

# every launch in this session gets its own block of ports (10 per agent range is plenty)
_offsets = itertools.count(start=1000 + (os.getpid() % 50) * 400, step=200)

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
    """Poll ``cond()`` until true or ``timeout_s`` passed (for files and the process table,
    which have no event to wait on); returns its last value."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.05)
    return cond()


def _block_free(offset: int) -> bool:
    """Every port of a paper launch at ``offset`` and ``offset + 100`` (tests that launch
    twice use both) is free now: another test session on the machine may be using it."""
    from swarm_ctl import config, ports
    from swarm_ctl.launch import scenario_data

    for off in (offset, offset + 100):
        sc = config.parse(scenario_data("paper", port_offset=off)[1])
        if not all(ports.port_free(proto, p) for _, proto, p in ports.needed_ports(sc)):
            return False
    return True


@pytest.fixture
def port_offset() -> int:
    """A port offset no other launch of this test session uses (and free right now)."""
    for _ in range(20):
        off = next(_offsets)
        if _block_free(off):
            return off
    return next(_offsets)
