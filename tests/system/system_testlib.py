"""Helpers of the system tests (imported by name: a ``conftest`` import would depend on which
conftest pytest loaded last)."""

from __future__ import annotations

import os
import time
from pathlib import Path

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
