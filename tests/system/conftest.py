"""Shared settings of the system tests: real processes (SITL + agents) on 127.0.0.1."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from ports_testlib import SYSTEM_GRID, grid_offsets

# every launch in this session gets its own block of ports on the 198-port grid, every port
# below the kernel's ephemeral range (ports_testlib.SYSTEM_GRID). Under xdist the workers of
# one session take turns (worker w of n: blocks w, w + n, ...), so two of them never pick the
# same block at once; another session (its own controller's pid) starts elsewhere, and
# _block_free skips any block in use.
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:])
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_SESSION = os.getppid() if "PYTEST_XDIST_WORKER" in os.environ else os.getpid()
_offsets = grid_offsets(SYSTEM_GRID, _WORKER, _WORKERS, _SESSION)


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
