"""Degraded wrapper: seeded loss, reordering (seen as stale drops downstream) and delay."""

from __future__ import annotations

import time

import pytest

from transports import MemoryBus, StateMsg, make_transport
from transports.degraded import DegradedTransport

pytestmark = pytest.mark.timeout(30)


def st(tick: int) -> StateMsg:
    return StateMsg(0, tick, tick * 0.005, 0.0, 0.0, 0.0)


def received_ticks(seed: int, n: int = 400, **params: float) -> tuple[list[int], DegradedTransport]:
    """Publish ticks 0..n-1 from agent 0 through the wrapper; the ticks agent 1 stored."""
    bus = MemoryBus()
    rx = make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0])
    tx = DegradedTransport(
        make_transport("memory", bus=bus, agent_id=0, in_neighbours=[]), seed=seed, **params
    )
    seen: list[int] = []
    for k in range(n):
        tx.publish(st(k))  # the memory bus delivers synchronously
        r = rx.latest().get(0)
        if r is not None and (not seen or r.msg.tick != seen[-1]):
            seen.append(r.msg.tick)
    stale = rx.stats.dropped.get("stale", 0)
    tx.close()
    rx.close()
    return [*seen, -stale], tx


def test_loss_is_seeded_and_about_right() -> None:
    a, tx = received_ticks(seed=7, loss_prob=0.3)
    b, _ = received_ticks(seed=7, loss_prob=0.3)
    c, _ = received_ticks(seed=8, loss_prob=0.3)
    assert a == b and a != c
    lost = tx.stats.dropped["injected_loss"]
    assert 80 <= lost <= 160  # 400 x 0.3 = 120, binomial sd ~9
    assert len(a) - 1 == 400 - lost


def test_reorder_shows_up_as_stale_drops() -> None:
    ticks, tx = received_ticks(seed=3, reorder_prob=0.2)
    held = tx.stats.dropped["injected_reorder"]
    stale = -ticks[-1]
    assert held > 20
    # every held message goes out right after a newer one (except a last one still held)
    assert stale in (held, held - 1)
    assert ticks[:-1] == sorted(ticks[:-1])  # the receiver never goes back in time


def test_delay_is_applied() -> None:
    bus = MemoryBus()
    with (
        make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0]) as rx,
        make_transport(
            "degraded",
            inner=make_transport("memory", bus=bus, agent_id=0, in_neighbours=[]),
            delay_s=0.05,
            jitter_s=0.01,
        ) as tx,
    ):
        t0 = time.monotonic()
        tx.publish(st(1))
        got = rx.wait_for_tick(1, timeout_s=5.0)
        assert got[0] == st(1)
        assert rx.latest()[0].rx_monotonic_s - t0 >= 0.05 - 1e-3


def test_close_discards_pending() -> None:
    bus = MemoryBus()
    rx = make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0])
    tx = DegradedTransport(
        make_transport("memory", bus=bus, agent_id=0, in_neighbours=[]), delay_s=30.0
    )
    tx.publish(st(1))
    t0 = time.monotonic()
    tx.close()
    tx.close()
    assert time.monotonic() - t0 < 5.0
    assert rx.latest() == {}
    rx.close()


@pytest.mark.parametrize(
    "bad", [{"loss_prob": 1.5}, {"reorder_prob": -0.1}, {"delay_s": -1.0}, {"jitter_s": 100.0}]
)
def test_bad_parameters(bad: dict) -> None:
    inner = make_transport("memory", bus=MemoryBus(), agent_id=0, in_neighbours=[])
    with pytest.raises(ValueError):
        DegradedTransport(inner, **bad)
    inner.close()
