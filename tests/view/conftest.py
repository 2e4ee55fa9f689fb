"""Shared helpers of the view tests: a headless Chromium (skips with the reason if absent)."""

from __future__ import annotations

import itertools
import os
import shutil

import pytest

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

# a block of ports of its own, below the kernel's ephemeral range (32768..) for every port
_offsets = itertools.count(start=16000 + (os.getpid() % 10) * 150, step=30)


@pytest.fixture
def port_offset() -> int:
    """A port offset no other launch of this test session uses."""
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
