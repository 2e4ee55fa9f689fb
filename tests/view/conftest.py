"""Shared helpers of the view tests: a headless Chromium (skips with the reason if absent)."""

from __future__ import annotations

import os
import shutil

import pytest
from ports_testlib import VIEW_GRID, grid_offsets

CHROMIUM = os.environ.get("SWARM_CTL_CHROMIUM", "/usr/bin/chromium")
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]

# a block of ports of its own, below the kernel's ephemeral range (32768..) for every port;
# the xdist workers of one session take turns on the 198-port grid (ports_testlib.VIEW_GRID)
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0")[2:])
_WORKERS = int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_SESSION = os.getppid() if "PYTEST_XDIST_WORKER" in os.environ else os.getpid()
_offsets = grid_offsets(VIEW_GRID, _WORKER, _WORKERS, _SESSION)


def _block_free(offset: int) -> bool:
    """Every port a paper launch at ``offset`` binds is free now (other test sessions share
    the machine)."""
    from swarm_ctl import config, ports
    from swarm_ctl.launch import scenario_data

    sc = config.parse(scenario_data("paper", port_offset=offset)[1])
    return all(ports.port_free(proto, p) for _, proto, p in ports.needed_ports(sc))


@pytest.fixture
def port_offset() -> int:
    """A port offset no other launch of this test session uses, and free right now."""
    for _ in range(30):
        off = next(_offsets)
        if _block_free(off):
            return off
    return next(_offsets)


@pytest.fixture(scope="module")
def browser():
    """A real headless Chromium driven by playwright (never downloaded: the system's)."""
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        pytest.skip("playwright not installed (pip install playwright)")
    if not (os.path.exists(CHROMIUM) or shutil.which(CHROMIUM)):
        pytest.skip(f"no Chromium at {CHROMIUM} (Debian: apt-get install -y chromium)")
    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()
