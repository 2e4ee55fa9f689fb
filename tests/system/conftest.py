"""Shared settings of the system tests: real processes (SITL + agents) on 127.0.0.1."""

from __future__ import annotations

import itertools
import os
from pathlib import Path

import pytest

# every launch in this session gets its own block of ports (10 per agent range is plenty)
_offsets = itertools.count(start=1000 + (os.getpid() % 50) * 400, step=200)


def _block_free(offset: int) -> bool:
    """Every port of a paper launch at ``offset`` and ``offset + 100`` (tests that launch
    twice use both) is free now: another test session on the machine may be using it."""
    from swarm_ctl import config, ports
    from swarm_ctl.launch import scenario_data

    for off in (offset, offset + 100):
        sc = config.parse(scenario_data("paper", port_offset=off)[1])
        for _, proto, p in ports.needed_ports(sc):
            if not ports.port_free(proto, p) or _locked(ports.lock_dir() / f"{proto}-{p}.lock"):
                return False
    return True


def _locked(path: Path) -> bool:
    """True if a live process (another launch, or another test session's in-process launch)
    wrote this port's lock file; it may not have bound the port yet. Read, never locked here:
    a probe holding the lock would refuse a launch starting at that moment."""
    try:
        pid = int(path.read_text().strip() or 0)
    except (OSError, ValueError):
        return False
    return pid > 0 and pid != os.getpid() and Path(f"/proc/{pid}").exists()


@pytest.fixture
def port_offset() -> int:
    """A port offset no other launch of this test session uses (and free right now)."""
    for _ in range(20):
        off = next(_offsets)
        if _block_free(off):
            return off
    return next(_offsets)
