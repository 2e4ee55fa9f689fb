"""Free TCP ports on 127.0.0.1 for tests that bind listeners of their own (Zenoh peers and
routers), every test folder's one helper (tests/ is on sys.path through tests/conftest.py).

The ports are drawn below the kernel's ephemeral range (``ip_local_port_range``, 32768.. by
default): a port in that range can be taken between the check and the bind by any outgoing
connection on the machine (another xdist worker's Zenoh client dialling, for one), which is
how full run 162 lost a test to "Address already in use"."""

from __future__ import annotations

import itertools
import os
import random
import socket

_counter = itertools.count()


def ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (32768 if it cannot be read)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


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
    """A base port with n consecutive free ports on 127.0.0.1, drawn at random from 20000 up to
    the ephemeral range (10000 up, if that range starts lower)."""
    lo, hi = 20000, ephemeral_low() - n
    if hi <= lo:
        lo = 10000
    rng = random.Random(os.getpid() ^ next(_counter) ^ int.from_bytes(os.urandom(4)))
    for _ in range(200):
        base = rng.randrange(lo, hi)
        if ports_free(base, n):
            return base
    raise RuntimeError("no free port range found")
