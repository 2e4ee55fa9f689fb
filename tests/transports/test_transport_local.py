"""Agents of one process (transports.local): a process-mate's states handed over in memory,
the others' over Zenoh; the receiver's guards, counters and liveliness kept."""

from __future__ import annotations

import time

import pytest
from polling import wait_until
from transport_testutil import free_base_port, unique_swarm_id

from transports import DropReason, StateMsg, make_transport
from transports.local import LocalExchange, SplitTransport

pytestmark = pytest.mark.timeout(30)


def st(agent: int, tick: int, x: float = 0.0) -> StateMsg:
    return StateMsg(agent, tick, tick * 0.005, x, -x, 0.1 * agent, 1.0, 0.2, 0.9, 0.1)


@pytest.fixture
def swarm():
    """Agents 0 and 1 in one process (1 hears 0 and 2), agent 2 in another (hears 0)."""
    sid, base = unique_swarm_id(), free_base_port(3)
    kw = {"swarm_id": sid, "base_port": base, "agent_ids": [0, 1, 2]}
    x = LocalExchange()
    z0 = make_transport("zenoh", agent_id=0, in_neighbours=set(), **kw)
    z1 = make_transport("zenoh", agent_id=1, in_neighbours={2}, **kw)
    z2 = make_transport("zenoh", agent_id=2, in_neighbours={0}, **kw)
    t0, t1 = SplitTransport(z0, x, set()), SplitTransport(z1, x, {0})
    out = {0: t0, 1: t1, 2: z2, "z1": z1}
    for t in (t0, t1, z2):
        assert t.wait_for_peers({0, 1, 2} - {t.agent_id}, timeout_s=10.0) == {0, 1, 2} - {
            t.agent_id
        }
    yield out
    for t in (t0, t1, z2):
        t.close()


def test_a_process_mates_state_arrives_in_memory_the_others_over_zenoh(swarm):
    t1, z1 = swarm[1], swarm["z1"]
    assert t1.in_neighbours == frozenset({0, 2}) and t1.local_neighbours == frozenset({0})
    swarm[0].publish(st(0, 5, x=1.5))
    swarm[2].publish(st(2, 5))
    got = t1.wait_for_tick(5, timeout_s=5.0)
    assert got == {0: st(0, 5, x=1.5), 2: st(2, 5)}
    # agent 1's Zenoh transport never saw agent 0's state: it is not subscribed to it
    assert set(z1.latest()) == {2} and z1.stats.received == 1
    assert t1.stats.received == 2
    # agent 0's state still went out over Zenoh: agent 2 (another process) hears it
    assert swarm[2].wait_for_tick(5, timeout_s=5.0)[0] == st(0, 5, x=1.5)


def test_the_receivers_guards_hold_on_the_local_path(swarm):
    t0, t1 = swarm[0], swarm[1]
    t1.set_clock(100)
    t0.publish(st(0, 100))
    t0.publish(st(0, 99))  # older than the newest held: stale
    t0.publish(st(0, 100 + 5000))  # implausibly far ahead of the receiver's clock
    assert t1.latest()[0].msg.tick == 100
    dropped = t1.stats.dropped
    assert dropped.get(DropReason.STALE.value) == 1 and dropped.get(DropReason.FUTURE.value) == 1


def test_a_process_mate_gone_is_not_waited_for(swarm):
    """Agent 0's liveliness is lost (its session closed): agent 1 stops waiting for it at
    once; negative control: while it lives, a missing state is waited for until the timeout."""
    t1 = swarm[1]
    swarm[2].publish(st(2, 7))
    t = time.monotonic()
    got = t1.wait_for_tick(7, timeout_s=0.5)
    assert 0 not in got and time.monotonic() - t >= 0.45  # waited for agent 0
    swarm[0].close()
    assert wait_until(lambda: 0 not in t1.alive_agents(), 10.0)
    t = time.monotonic()
    got = t1.wait_for_tick(7, timeout_s=5.0)
    assert time.monotonic() - t < 2.0 and got[2].tick == 7


def test_a_state_only_process_mates_step_on_goes_out_over_zenoh_once_flushed():
    """remote_readers=False (every out-neighbour in the process): the mate has the state at
    once, another process (a monitor) only after flush_deferred, or when the next is
    published; negative control: remote_readers=True publishes at once."""
    sid, base = unique_swarm_id(), free_base_port(4)
    kw = {"swarm_id": sid, "base_port": base, "agent_ids": [0, 1, 2, 3]}
    x = LocalExchange()
    z0 = make_transport("zenoh", agent_id=0, in_neighbours=set(), **kw)
    z1 = make_transport("zenoh", agent_id=1, in_neighbours=set(), **kw)
    z3 = make_transport("zenoh", agent_id=3, in_neighbours=set(), **kw)
    t0 = SplitTransport(z0, x, set(), remote_readers=False)
    t1 = SplitTransport(z1, x, {0})
    t3 = SplitTransport(z3, x, set())  # the control: published at once
    monitor = make_transport("zenoh", agent_id=2, in_neighbours={0, 3}, **kw)
    try:
        for t in (t0, t1, t3, monitor):
            others = {0, 1, 2, 3} - {t.agent_id}
            assert t.wait_for_peers(others, timeout_s=10.0) == others
        t0.publish(st(0, 5, x=2.0))
        t3.publish(st(3, 5))
        assert t1.wait_for_tick(5, timeout_s=2.0) == {0: st(0, 5, x=2.0)}
        got = monitor.wait_for_tick(5, timeout_s=1.0)
        assert 3 in got and 0 not in got, f"the monitor got {sorted(got)} before the flush"
        t0.flush_deferred()
        assert monitor.wait_for_tick(5, timeout_s=5.0)[0] == st(0, 5, x=2.0)
        t0.flush_deferred()  # nothing left: nothing sent twice
        t0.publish(st(0, 6))
        t0.publish(st(0, 7))  # 6 goes out before 7 is kept back
        assert wait_until(lambda: monitor.latest()[0].msg.tick == 6, 5.0)
        t0.flush_deferred()
        assert wait_until(lambda: monitor.latest()[0].msg.tick == 7, 5.0)
        assert monitor.stats.dropped.get(DropReason.STALE.value, 0) == 0
    finally:
        for t in (t0, t1, t3, monitor):
            t.close()
