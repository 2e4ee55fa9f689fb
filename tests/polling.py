"""Polling for a condition that has no event to wait on (a file, the process table, another
program's effect): the one helper every test folder uses (tests/ is on sys.path through
tests/conftest.py, as pytest puts the folder of every rootless conftest there)."""

from __future__ import annotations

import time
from collections.abc import Callable


def wait_until(cond: Callable[[], bool], timeout_s: float = 10.0, period_s: float = 0.01) -> bool:
    """Poll ``cond`` every ``period_s`` until it holds or ``timeout_s`` passes; returns its
    last value (never a bare sleep to synchronise)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(period_s)
    return cond()
