"""Fixtures shared by the transport tests: free local ports and a swarm factory per kind."""

from __future__ import annotations

import itertools
import os
import random
import socket
from collections.abc import Callable, Iterator, Mapping

import pytest

from transports import MemoryBus, Transport, make_transport

KIND_PARAMS = ["memory", "zenoh", "degraded"]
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


SwarmFactory = Callable[[Mapping[int, set[int]]], dict[int, Transport]]


@pytest.fixture(params=KIND_PARAMS)
def make_swarm(request: pytest.FixtureRequest) -> Iterator[SwarmFactory]:
    """Factory: topology {agent: in-neighbours} -> {agent: open Transport}, all peers alive.

    Every transport is closed at teardown."""
    kind = request.param
    opened: list[Transport] = []

    def factory(topology: Mapping[int, set[int]]) -> dict[int, Transport]:
        ids = sorted(topology)
        out: dict[int, Transport] = {}
        if kind in ("memory", "degraded"):
            bus = MemoryBus()
            for i in ids:
                t = make_transport("memory", bus=bus, agent_id=i, in_neighbours=topology[i])
                if kind == "degraded":
                    t = make_transport("degraded", inner=t, loss_prob=0.0, seed=1)
                out[i] = t
                opened.append(t)
        else:
            swarm_id, base = unique_swarm_id(), free_base_port(max(ids) + 1)
            for i in ids:
                t = make_transport(
                    "zenoh",
                    swarm_id=swarm_id,
                    agent_id=i,
                    in_neighbours=topology[i],
                    base_port=base,
                    agent_ids=ids,
                )
                out[i] = t
                opened.append(t)
        for i, t in out.items():
            others = set(ids) - {i}
            assert t.wait_for_peers(others, timeout_s=10.0) == others, f"agent {i} peers"
        return out

    factory.kind = kind  # type: ignore[attr-defined]
    yield factory
    for t in opened:
        t.close()
