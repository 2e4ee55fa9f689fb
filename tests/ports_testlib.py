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
from collections.abc import Iterator

_counter = itertools.count()


def ephemeral_low() -> int:
    """The first port of the kernel's ephemeral range (32768 if it cannot be read)."""
    try:
        with open("/proc/sys/net/ipv4/ip_local_port_range") as fh:
            return int(fh.read().split()[0])
    except (OSError, ValueError, IndexError):
        return 32768


# Port offsets of the launching tests (``--port-offset``; a launch binds 7450 + offset up to
# 14711 + offset: a paper launch and one at offset + 100, or a --count swarm of up to 30
# followers). Every port of every offset a grid can hand out lies below ephemeral_low(), and
# no two blocks share a port, across the grids of the system launches, the live-view launches
# and the wide (41-vehicle) launch (tests/app/test_port_grids.py checks both over all
# sessions and worker counts).
# The step, 198, keeps every block's ports apart from every other's: with 200, a block's
# Zenoh ports (7450 + offset) met the GCS port of the twin of the block 7200 below.
SYSTEM_GRID = (1000, 1000 + 68 * 198, 198)  # first offset, end (exclusive), step
VIEW_GRID = (1000 + 68 * 198, 1000 + 74 * 198, 198)  # the same lattice, 6 blocks on
WIDE_OFFSETS = range(15712, 17000, 581)  # chosen between the grid blocks' ports (the test)


def grid_offsets(
    grid: tuple[int, int, int], worker: int, workers: int, session: int
) -> Iterator[int]:
    """The offsets of ``grid`` = (first, end, step) that xdist worker ``worker`` of
    ``workers`` takes in turn, for ever: worker w of n takes blocks s + w, s + w + n, ... modulo
    the grid's size (a multiple of n), so two workers of one session never share a block (unless
    the grid has fewer blocks than there are workers); the start s comes from the session (its
    controller's pid), so another session on the machine most likely starts elsewhere (a block
    in use is skipped by the callers' free check)."""
    first, end, step = grid
    blocks = (end - first) // step // workers * workers or (end - first) // step
    start = session % blocks // workers * workers
    for k in itertools.count():
        yield first + (start + worker + k * workers) % blocks * step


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
