"""Fixtures shared by the transport tests: free local ports and a swarm factory per kind."""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping

import pytest
from transport_testutil import KIND_PARAMS, free_base_port, unique_swarm_id

from transports import MemoryBus, Transport, make_transport
from transports.local import LocalExchange, SplitTransport

SwarmFactory = Callable[..., dict[int, Transport]]


@pytest.fixture(params=KIND_PARAMS)
def make_swarm(request: pytest.FixtureRequest) -> Iterator[SwarmFactory]:
    """Factory: topology {agent: in-neighbours} -> {agent: open Transport}, all peers alive.

    Every transport is closed at teardown."""
    kind = request.param
    opened: list[Transport] = []

    made: dict = {}

    def open_one(i: int, announce: bool = True) -> Transport:
        topology = made["topology"]
        watch = set(made["watch"].get(i, ()))
        if kind in ("memory", "degraded"):
            t = make_transport("memory", bus=made["bus"], agent_id=i, in_neighbours=topology[i],
                               announce=announce, watch=watch)  # fmt: skip
            if kind == "degraded":
                t = make_transport("degraded", inner=t, loss_prob=0.0, seed=1)
        else:
            mate = (lambda j: j // 2 == i // 2) if kind == "split" else (lambda j: False)
            local = {j for j in topology[i] if mate(j)}
            local_watch = {j for j in watch if mate(j)}
            t = make_transport(
                "zenoh",
                swarm_id=made["swarm_id"],
                agent_id=i,
                in_neighbours=set(topology[i]) - local,
                base_port=made["base"],
                agent_ids=sorted(topology),
                announce=announce,
                watch=watch - local_watch,
                elsewhere=local | local_watch,
            )
            if kind == "split":  # its process-mate's states in memory, the rest over Zenoh
                exchange = made["exchanges"].setdefault(i // 2, LocalExchange())
                t = SplitTransport(t, exchange, local, watch_local=local_watch)
        opened.append(t)
        return t

    def factory(
        topology: Mapping[int, set[int]], watch: Mapping[int, set[int]] | None = None
    ) -> dict[int, Transport]:
        """``watch``: per agent, the others it watches besides its in-neighbours."""
        ids = sorted(topology)
        made["topology"] = topology
        made["watch"] = dict(watch or {})
        if kind in ("memory", "degraded"):
            made["bus"] = MemoryBus()
        else:
            made["swarm_id"], made["base"] = unique_swarm_id(), free_base_port(max(ids) + 1)
            made["exchanges"] = {}
        out = {i: open_one(i) for i in ids}
        for i, t in out.items():
            others = set(ids) - {i}
            assert t.wait_for_peers(others, timeout_s=10.0) == others, f"agent {i} peers"
        return out

    factory.reopen = open_one  # type: ignore[attr-defined]  # a restarted agent: same id, anew
    factory.kind = kind  # type: ignore[attr-defined]
    yield factory
    for t in opened:
        t.close()
