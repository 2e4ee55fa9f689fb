"""Memory transport specifics: the bus hook for forged and malformed payloads."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from transports import MemoryBus, StateMsg, encode, make_transport

pytestmark = pytest.mark.timeout(30)


def test_forged_and_malformed_are_counted() -> None:
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as t:
        good = StateMsg(0, 4, 0.02, 1.0, 2.0, 0.0)
        bus.send(0, encode(StateMsg(5, 4, 0.0, 0.0, 0.0, 0.0)))  # key 0, payload claims 5
        bus.send(3, encode(StateMsg(3, 4, 0.0, 0.0, 0.0, 0.0)))  # not an in-neighbour
        bus.send(3, encode(StateMsg(0, 4, 0.0, 0.0, 0.0, 0.0)))  # non-neighbour key claims 0
        bus.send(0, b"SWST")
        bus.send(0, encode(good))
        assert t.latest()[0].msg == good
        assert t.stats.dropped == {"id_mismatch": 2, "not_neighbour": 1, "bad_length": 1}
        assert t.stats.received == 1


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=120), st.integers(0, 5))
def test_fuzzed_payloads_never_raise(payload: bytes, key: int) -> None:
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0, 2]) as t:
        bus.send(key, payload)
        assert t.stats.received + t.stats.dropped_total() <= 1
        assert set(t.latest()) <= {0, 2}


def test_duplicate_agent_on_bus_refused() -> None:
    bus = MemoryBus()
    with (
        make_transport("memory", bus=bus, agent_id=1, in_neighbours=[]),
        pytest.raises(ValueError, match="already attached"),
    ):
        make_transport("memory", bus=bus, agent_id=1, in_neighbours=[])


def test_self_neighbour_refused() -> None:
    with pytest.raises(ValueError, match="itself"):
        make_transport("memory", bus=MemoryBus(), agent_id=1, in_neighbours=[1])


def test_bench_ping_pong_smoke() -> None:
    """The transport bench (bench/bench_transport.py, outside the installed packages) runs."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "bench" / "bench_transport.py"
    spec = importlib.util.spec_from_file_location("bench_transport", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    ping_pong = mod.ping_pong

    bus = MemoryBus()
    with (
        make_transport("memory", bus=bus, agent_id=0, in_neighbours=[1]) as a,
        make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as b,
    ):
        assert len(ping_pong(a, b, 20)) == 20


def test_restarted_neighbour_may_count_ticks_afresh() -> None:
    """After a neighbour's liveliness is lost its last state stays visible (with its age), and
    its next incarnation is not judged stale against the old tick."""
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as rx:
        with make_transport("memory", bus=bus, agent_id=0, in_neighbours=[]) as a:
            a.publish(StateMsg(0, 100, 0.5, 0.0, 0.0, 0.0))
            a.publish(StateMsg(0, 99, 0.5, 0.0, 0.0, 0.0))
        assert rx.stats.dropped == {"stale": 1}
        assert rx.alive() == set() and rx.latest()[0].msg.tick == 100
        with make_transport("memory", bus=bus, agent_id=0, in_neighbours=[]) as a:
            assert rx.wait_for_peers({0}, 1.0) == {0}
            a.publish(StateMsg(0, 0, 0.0, 1.0, 0.0, 0.0))
            a.publish(StateMsg(0, 1, 0.0, 1.0, 0.0, 0.0))
            assert rx.wait_for_tick(1, 1.0)[0].tick == 1
        assert rx.stats.dropped == {"stale": 1}
