"""A neighbour state stamped implausibly far ahead of the receiver's clock is dropped and
counted: stored, it would make every genuine state look stale and lock the neighbour out."""

from __future__ import annotations

import pytest

from transports import MemoryBus, StateMsg, encode, make_transport
from transports.base import NeighbourStore

pytestmark = pytest.mark.timeout(30)

FORGED_TICK = 10**9


def test_forged_future_states_are_dropped_and_genuine_ones_still_arrive() -> None:
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as t:
        # forged before the receiver's first tick: stored for now (no clock yet) ...
        bus.send(0, encode(StateMsg(0, FORGED_TICK, 0.0, 9.0, 9.0, 0.0)))
        t.publish(StateMsg(1, 2400, 0.0, 0.0, 0.0, 0.0))  # ... purged on the first own tick
        assert 0 not in t.latest()
        for k in range(5000):  # a flood of forged states
            bus.send(0, encode(StateMsg(0, FORGED_TICK + k, 0.0, 9.0, 9.0, 0.0)))
        good = StateMsg(0, 2400, 0.0, 1.0, 2.0, 0.0)
        bus.send(0, encode(good))
        assert t.latest()[0].msg == good  # not locked out as "stale"
        assert t.stats.dropped == {"future": 5001}
        assert t.stats.received == 2  # the early forged one (then purged) and the good one


def test_a_clock_set_before_the_first_tick_keeps_forged_states_out_from_the_start() -> None:
    """The agent sets the swarm's start tick as its clock after its setup: a state forged
    before the genuine ones arrive is never stored, so it cannot make them "stale"."""
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as t:
        t.set_clock(2400)
        bus.send(0, encode(StateMsg(0, FORGED_TICK, 0.0, 9.0, 9.0, 0.0)))
        good = StateMsg(0, 2400, 0.0, 1.0, 2.0, 0.0)
        bus.send(0, encode(good))
        assert t.latest()[0].msg == good
        assert t.stats.dropped == {"future": 1}
        t.publish(StateMsg(1, 2400, 0.0, 0.0, 0.0, 0.0))
        assert t.wait_for_tick(2400, 1.0)[0] == good
    bus = MemoryBus()
    degraded = make_transport("degraded", inner=make_transport("memory", bus=bus,
                              agent_id=1, in_neighbours=[0]))  # fmt: skip
    with degraded:
        degraded.set_clock(10)  # passed through to the inner transport's guard
        bus.send(0, encode(StateMsg(0, 11 + NeighbourStore.MAX_LEAD_TICKS, 0.0, 9.0, 9.0, 0.0)))
        assert degraded.stats.dropped == {"future": 1}


def test_a_neighbour_a_few_ticks_ahead_is_not_future() -> None:
    bus = MemoryBus()
    with make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as t:
        t.publish(StateMsg(1, 100, 0.0, 0.0, 0.0, 0.0))
        lead = NeighbourStore.MAX_LEAD_TICKS
        bus.send(0, encode(StateMsg(0, 100 + lead, 0.0, 1.0, 2.0, 0.0)))
        assert t.latest()[0].msg.tick == 100 + lead
        bus.send(0, encode(StateMsg(0, 101 + lead + lead, 0.0, 1.0, 2.0, 0.0)))
        assert t.stats.dropped == {"future": 1}
