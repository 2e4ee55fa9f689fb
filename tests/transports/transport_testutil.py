"""Helpers for the transport tests (a unique module name: not ``conftest``, which others have)."""

from __future__ import annotations

import itertools
import os

from ports_testlib import free_base_port, ports_free  # noqa: F401 - the folder's helpers

# split: Zenoh between processes, agents 2m and 2m + 1 in one process (transports.local)
KIND_PARAMS = ["memory", "zenoh", "degraded", "split"]
_swarm_counter = itertools.count()


def unique_swarm_id() -> str:
    return f"t{os.getpid()}x{next(_swarm_counter)}"
