"""Helpers for the transport tests (a unique module name: not ``conftest``, which others have)."""

from __future__ import annotations

import itertools
import os
import random
import socket

# split: Zenoh between processes, agents 2m and 2m + 1 in one process (transports.local)
KIND_PARAMS = ["memory", "zenoh", "degraded", "split"]
_swarm_counter = itertools.count()


def ports_free(base: int, n: int) -> bool:
    """True if tcp/127.0.0.1 ports base..base+n-1 can all be bound right now."""
    socks = []
    try:
        for p in range(base, base + n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            socks.append(s)
            s.bind(("127.0.0.1", p))
        return True
    except OSError:
        return False
    finally:
        for s in socks:
            s.close()


def free_base_port(n: int) -> int:
    """A base port with n consecutive free ports on 127.0.0.1 (random in 20000..59000)."""
    rng = random.Random(os.getpid() ^ next(_swarm_counter) ^ int.from_bytes(os.urandom(4)))
    for _ in range(200):
        base = rng.randrange(20000, 59000)
        if ports_free(base, n):
            return base
    raise RuntimeError("no free port range found")


def unique_swarm_id() -> str:
    return f"t{os.getpid()}x{next(_swarm_counter)}"
