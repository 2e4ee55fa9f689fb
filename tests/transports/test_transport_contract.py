"""One contract suite, run over every Transport implementation (memory, zenoh, degraded)."""

from __future__ import annotations

import threading
import time

import pytest
from polling import wait_until

from transports import StateMsg, Transport, TransportClosed, make_transport

pytestmark = pytest.mark.timeout(30)

# 0 -> 1, 2 -> 1, 0 -> 2, 1 -> 3 ; agent 3 is not an in-neighbour of 1.
TOPOLOGY = {0: set(), 1: {0, 2}, 2: {0}, 3: {1}}
MARGIN_S = 2.0  # generous: bounded waits are checked for an upper bound only


def st(agent: int, tick: int, x: float = 0.0) -> StateMsg:
    return StateMsg(agent, tick, tick * 0.005, x, -x, 0.1 * agent, 1.0, 0.2, 0.9, 0.1)


def test_is_a_transport(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    assert all(isinstance(t, Transport) for t in sw.values())
    assert sw[1].agent_id == 1 and sw[1].in_neighbours == frozenset({0, 2})


def test_publish_receive_newest(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    t_before = time.monotonic()
    for k in range(3):
        sw[0].publish(st(0, k, x=float(k)))
    sw[2].publish(st(2, 2))
    got = sw[1].wait_for_tick(2, timeout_s=5.0)
    assert got == {0: st(0, 2, x=2.0), 2: st(2, 2)}
    rec = sw[1].latest()[0]
    assert rec.msg == st(0, 2, x=2.0)
    assert t_before <= rec.rx_monotonic_s <= time.monotonic()
    assert sw[1].stats.received >= 2
    assert sw[0].stats.published == 3
    # agent 2 hears 0 as well; agent 3 does not
    assert sw[2].wait_for_tick(2, timeout_s=5.0)[0].tick == 2
    assert 0 not in sw[3].latest()


def test_only_in_neighbours_delivered(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    sw[3].publish(st(3, 7))
    sw[0].publish(st(0, 7))
    sw[2].publish(st(2, 7))
    got = sw[1].wait_for_tick(7, timeout_s=5.0)
    assert set(got) == {0, 2}
    assert set(sw[1].latest()) == {0, 2}
    assert sw[0].latest() == {}


def test_wait_for_tick_returns_early_when_all_arrived(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    result: dict = {}

    def waiter() -> None:
        t0 = time.monotonic()
        result["got"] = sw[1].wait_for_tick(5, timeout_s=20.0)
        result["elapsed"] = time.monotonic() - t0

    th = threading.Thread(target=waiter)
    th.start()
    sw[0].publish(st(0, 5))
    sw[2].publish(st(2, 6))  # newer than asked also counts
    th.join(timeout=25.0)
    assert not th.is_alive()
    assert {j: m.tick for j, m in result["got"].items()} == {0: 5, 2: 6}
    assert result["elapsed"] < 20.0 - MARGIN_S  # woken by the arrival, not by the timeout


def test_wait_for_tick_partial_at_timeout(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    sw[0].publish(st(0, 5))
    sw[2].publish(st(2, 5))
    assert set(sw[1].wait_for_tick(5, timeout_s=5.0)) == {0, 2}
    sw[0].publish(st(0, 6))
    sw[1].wait_for_tick(6, timeout_s=0.0)  # no wait: just a snapshot
    timeout = 0.3
    t0 = time.monotonic()
    got = sw[1].wait_for_tick(6, timeout_s=timeout)
    elapsed = time.monotonic() - t0
    assert elapsed < timeout + MARGIN_S
    assert got[0].tick == 6  # arrived
    assert got[2].tick == 5  # what it has: older than asked; the caller decides
    # nobody heard from at all: empty, still bounded
    t0 = time.monotonic()
    assert sw[2].wait_for_tick(99, timeout_s=0.2).keys() <= {0}
    assert time.monotonic() - t0 < 0.2 + MARGIN_S


def test_out_of_order_dropped(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    sw[0].publish(st(0, 5))
    assert sw[2].wait_for_tick(5, timeout_s=5.0)[0].tick == 5
    sw[0].publish(st(0, 3))  # older: dropped and counted
    sw[0].publish(st(0, 6))  # same link, FIFO: when 6 is in, 3 was seen
    assert sw[2].wait_for_tick(6, timeout_s=5.0)[0].tick == 6
    sw[0].publish(st(0, 4))
    sw[0].publish(st(0, 7, x=1.5))
    assert sw[2].wait_for_tick(7, timeout_s=5.0)[0] == st(0, 7, x=1.5)
    assert sw[2].stats.dropped.get("stale") == 2
    assert sw[2].latest()[0].msg.tick == 7


def test_publish_checks_own_id(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    with pytest.raises(ValueError, match="publish agent 2"):
        sw[0].publish(st(2, 0))


def test_alive_and_close_seen_by_neighbours(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    assert sw[1].alive() == {0, 2}
    assert sw[3].alive() == {1}
    sw[0].publish(st(0, 3))
    sw[2].publish(st(2, 3))
    assert set(sw[1].wait_for_tick(3, timeout_s=5.0)) == {0, 2}
    sw[2].close()
    assert sw[1].wait_for_peers({2}, timeout_s=5.0, alive=False) == set()
    assert sw[1].alive() == {0}
    # A dead neighbour's last state stays visible (with its age), and the dead neighbour is not
    # waited for: a lock-step swarm must not stall a whole timeout per tick on a dead process.
    t0 = time.monotonic()
    got = sw[1].wait_for_tick(4, timeout_s=0.5)  # neighbour 0 alive but silent: waits for it
    assert time.monotonic() - t0 >= 0.5 - 0.05
    assert got[2] == st(2, 3) and sw[1].latest()[2].msg == st(2, 3)
    sw[0].publish(st(0, 4))
    t0 = time.monotonic()
    got = sw[1].wait_for_tick(4, timeout_s=5.0)  # only the live neighbour is waited for
    assert time.monotonic() - t0 < MARGIN_S
    assert got[0] == st(0, 4) and got[2] == st(2, 3)


def test_a_restarted_neighbour_is_waited_for_once_it_announces(make_swarm) -> None:
    """A restarted agent opens its transport without announcing itself (it connects and
    resumes its vehicle first, seconds): meanwhile it stays gone for its neighbours, who fly on
    without waiting for it. Once it announces it is alive and waited for again, and its new
    incarnation's first state counts whatever its tick (a restarted process counts afresh)."""
    sw = make_swarm(TOPOLOGY)
    sw[0].publish(st(0, 100))
    sw[2].publish(st(2, 100))
    assert set(sw[1].wait_for_tick(100, timeout_s=5.0)) == {0, 2}
    sw[2].close()
    assert sw[1].wait_for_peers({2}, timeout_s=5.0, alive=False) == set()
    again = make_swarm.reopen(2, announce=False)
    assert again.wait_for_peers({0}, timeout_s=10.0) == {0}  # it sees its own neighbour
    sw[0].publish(st(0, 101))
    t0 = time.monotonic()
    got = sw[1].wait_for_tick(101, timeout_s=20.0)
    assert time.monotonic() - t0 < MARGIN_S  # not a 20 s wait for the unannounced one
    assert got[0].tick == 101 and got[2] == st(2, 100)  # its old state: the caller sees the age
    assert sw[1].alive() == {0}
    again.announce()
    again.announce()  # idempotent
    assert sw[1].wait_for_peers({2}, timeout_s=10.0) == {2}
    sw[0].publish(st(0, 102))
    t0 = time.monotonic()
    sw[1].wait_for_tick(102, timeout_s=0.5)  # alive again: waited for (old tick no floor)
    assert time.monotonic() - t0 >= 0.5 - 0.05
    again.publish(st(2, 40))
    assert wait_until(lambda: sw[1].latest()[2].msg.tick == 40)
    again.publish(st(2, 102))
    assert sw[1].wait_for_tick(102, timeout_s=20.0)[2].tick == 102


def test_close_idempotent(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    t = sw[0]
    t.close()
    t.close()
    with pytest.raises(TransportClosed):
        t.publish(st(0, 1))
    t0 = time.monotonic()
    t.wait_for_tick(1, timeout_s=10.0)  # a closed transport does not make anyone wait
    t.wait_for_peers({1}, timeout_s=10.0)
    assert time.monotonic() - t0 < MARGIN_S


def test_close_wakes_a_waiter(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    done = threading.Event()

    def waiter() -> None:
        sw[1].wait_for_tick(1, timeout_s=20.0)
        done.set()

    th = threading.Thread(target=waiter)
    th.start()
    sw[1].close()
    assert done.wait(timeout=5.0)
    th.join(timeout=5.0)


def test_context_manager(make_swarm) -> None:
    sw = make_swarm(TOPOLOGY)
    with sw[3] as t:
        assert t is sw[3]
        t.publish(st(3, 0))
    with pytest.raises(TransportClosed):
        sw[3].publish(st(3, 1))


def test_liveness_version_and_alive_agents_follow_every_agent(make_swarm) -> None:
    """Every agent of the swarm, not only in-neighbours, is in ``alive_agents``; the version
    stays put while nothing changes and moves when any agent goes (the agent's per-tick
    "anything new?" check)."""
    sw = make_swarm(TOPOLOGY)
    assert wait_until(lambda: sw[1].alive_agents() >= {0, 2, 3}, 10.0)
    v0 = sw[1].liveness_version
    assert isinstance(v0, int) and sw[1].liveness_version == v0
    sw[3].close()  # not an in-neighbour of 1: still seen going
    assert wait_until(lambda: 3 not in sw[1].alive_agents(), 10.0)
    assert sw[1].liveness_version != v0
    assert sw[1].alive() == {0, 2}


def test_set_clock_keeps_states_stamped_far_ahead_out(make_swarm) -> None:
    """The receiver's clock for the future-stamp guard, through every wrapper: a state
    stamped more than MAX_LEAD_TICKS ahead is dropped as ``future``, one within is kept
    (agent 1 hears 0 from its process-mate in "split" and 2 over Zenoh)."""
    from transports.base import NeighbourStore

    sw = make_swarm(TOPOLOGY)
    sw[1].set_clock(100)
    far = 101 + NeighbourStore.MAX_LEAD_TICKS
    for j in (0, 2):
        sw[j].publish(st(j, far))
        sw[j].publish(st(j, 100))
    got = sw[1].wait_for_tick(100, timeout_s=5.0)
    assert {j: m.tick for j, m in got.items()} == {0: 100, 2: 100}
    assert sw[1].stats.dropped.get("future") == 2


def test_optional_abilities_are_declared(make_swarm) -> None:
    """The side channel (Zenoh's ``put_aux``), a deferred publish and in-process neighbours
    are said by every kind, the wrappers saying their inner transport's; the calls are safe
    where the ability is absent."""
    sw = make_swarm(TOPOLOGY)
    kind = make_swarm.kind
    assert sw[1].supports_aux is (kind in ("zenoh", "split"))
    sw[1].put_aux("view", b"{}")  # never raises, listened to or not
    assert sw[1].defers_publish is False  # the suite's split publishes remotely at once
    sw[0].publish(st(0, 3))
    sw[0].flush_deferred()  # nothing deferred: nothing sent twice
    sw[2].publish(st(2, 3))
    assert set(sw[1].wait_for_tick(3, timeout_s=5.0)) == {0, 2}
    assert sw[1].local_neighbours == (frozenset({0}) if kind == "split" else frozenset())
    assert sw[3].local_neighbours == frozenset()  # its in-neighbour 1 flies elsewhere
    # nothing watched unless asked for: the surroundings are the in-neighbours
    assert sw[1].watched == frozenset()
    assert set(sw[1].surroundings()) == set(sw[1].latest()) == {0, 2}


def test_watched_agents_are_kept_beside_the_neighbours_and_returned_by_surroundings(
    make_swarm,
) -> None:
    """Agent 1 watches 3 (not an in-neighbour; in "split" 3 flies in another process, 0 in
    1's): 3's states are stored with the same guards (stale dropped and counted), returned by
    ``surroundings`` and never by ``latest`` or ``wait_for_tick``; not counted as drops. Agent
    3 watches 2 (its process-mate in "split": handed over in memory)."""
    sw = make_swarm(TOPOLOGY, watch={1: {3}, 3: {2}})
    assert sw[1].watched == frozenset({3}) and sw[2].watched == frozenset()
    assert sw[3].watched == frozenset({2})
    for j in (0, 2, 3):
        sw[j].publish(st(j, 5, x=float(j)))
    got = sw[1].wait_for_tick(5, timeout_s=5.0)
    assert set(got) == {0, 2} and set(sw[1].latest()) == {0, 2}
    around = sw[1].surroundings()
    assert {j: r.msg for j, r in around.items()} == {j: st(j, 5, x=float(j)) for j in (0, 2, 3)}
    sw[3].publish(st(3, 4))  # older: dropped and counted, as a neighbour's would be
    sw[3].publish(st(3, 6, x=7.0))
    assert wait_until(lambda: sw[1].surroundings()[3].msg.tick == 6, 5.0)
    assert sw[1].stats.dropped.get("stale") == 1
    assert "not_neighbour" not in sw[1].stats.dropped
    assert set(sw[2].surroundings()) <= {0}  # 2 watches nobody: only its neighbour
    sw[1].publish(st(1, 5))
    assert set(sw[3].wait_for_tick(5, timeout_s=5.0)) == {1}
    assert {j: r.msg.tick for j, r in sw[3].surroundings().items()} == {1: 5, 2: 5}


def test_wait_for_tick_waits_for_a_watched_agent_until_it_is_gone(make_swarm) -> None:
    """A watched agent is waited for as an in-neighbour is (lock-step: the separation layer
    needs every vehicle's state of the tick), and not once its liveliness is lost."""
    sw = make_swarm(TOPOLOGY, watch={1: {3}})
    sw[0].publish(st(0, 6))
    sw[2].publish(st(2, 6))
    t0 = time.monotonic()
    sw[1].wait_for_tick(6, timeout_s=0.5)  # 3 is silent: waited for to the timeout
    assert time.monotonic() - t0 >= 0.5 - 0.05
    result: dict = {}

    def waiter() -> None:
        t1 = time.monotonic()
        sw[1].wait_for_tick(7, timeout_s=20.0)
        result["elapsed"] = time.monotonic() - t1

    for j in (0, 2):
        sw[j].publish(st(j, 7))
    th = threading.Thread(target=waiter)
    th.start()
    sw[3].publish(st(3, 7))
    th.join(timeout=25.0)
    assert result["elapsed"] < 20.0 - MARGIN_S  # woken by the watched agent's state
    sw[3].close()
    assert sw[1].wait_for_peers({3}, timeout_s=5.0, alive=False) == set()
    for j in (0, 2):
        sw[j].publish(st(j, 8))
    t0 = time.monotonic()
    sw[1].wait_for_tick(8, timeout_s=20.0)  # gone: not waited for
    assert time.monotonic() - t0 < MARGIN_S
    assert sw[1].surroundings()[3].msg == st(3, 7)  # its last state stays, with its age


def test_factory_unknown_kind() -> None:
    with pytest.raises(ValueError, match="allowed: memory, zenoh, degraded"):
        make_transport("carrier-pigeon")
