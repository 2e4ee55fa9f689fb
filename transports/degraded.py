"""A ``Transport`` wrapper that loses, delays and reorders published messages, seeded.

For experiments on the effect of a bad network on consensus. The degradation is applied on the
publish side (what this agent sends), so every receiver sees the same loss pattern, and a
message reordered behind a newer one is then dropped as stale by the receivers' guard, exactly
as a late packet on a real network would be. Receiving is delegated unchanged to the inner
transport. With ``loss_prob = reorder_prob = 0`` and no delay it is a pass-through (it is run
through the contract tests that way).
"""

from __future__ import annotations

import heapq
import itertools
import random
import threading
import time
from collections.abc import Iterable
from dataclasses import replace

from transports.base import (
    Received,
    Transport,
    TransportBase,
    TransportClosed,
    TransportStats,
    check_own,
)
from transports.codec import StateMsg


class DegradedTransport(TransportBase):
    """Wraps ``inner``: each published message is lost with probability ``loss_prob``, held
    back behind the next one with probability ``reorder_prob``, and sent after ``delay_s`` plus
    a uniform ``[0, jitter_s]`` (seconds, wall clock). ``seed`` makes the pattern repeatable."""

    def __init__(
        self,
        inner: Transport,
        *,
        loss_prob: float = 0.0,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        reorder_prob: float = 0.0,
        seed: int = 0,
    ) -> None:
        for name, p in (("loss_prob", loss_prob), ("reorder_prob", reorder_prob)):
            if not 0.0 <= p <= 1.0:
                raise ValueError(f"{name} = {p} not in [0, 1]")
        for name, d in (("delay_s", delay_s), ("jitter_s", jitter_s)):
            if not 0.0 <= d < 60.0:
                raise ValueError(f"{name} = {d} not in [0, 60) s")
        self._inner = inner
        self._loss = loss_prob
        self._reorder = reorder_prob
        self._delay = delay_s
        self._jitter = jitter_s
        self._rng = random.Random(seed)
        self._lock = threading.Condition(threading.Lock())
        self._held: StateMsg | None = None
        self._heap: list[tuple[float, int, StateMsg]] = []
        self._seq = itertools.count()
        self._closed = False
        self._lost = 0
        self._reordered = 0
        self._worker: threading.Thread | None = None
        if delay_s > 0 or jitter_s > 0:
            self._worker = threading.Thread(
                target=self._run, name=f"degraded-{inner.agent_id}", daemon=True
            )
            self._worker.start()

    @property
    def agent_id(self) -> int:
        return self._inner.agent_id

    @property
    def in_neighbours(self) -> frozenset[int]:
        return self._inner.in_neighbours

    def publish(self, msg: StateMsg) -> None:
        """Publish ``msg`` through the degradation (decisions drawn from the seeded RNG)."""
        check_own(self.agent_id, msg)
        out: list[StateMsg] = []
        with self._lock:
            if self._closed:
                raise TransportClosed(f"transport of agent {self.agent_id} is closed")
            if self._rng.random() < self._loss:
                self._lost += 1
                return
            if self._held is None and self._rng.random() < self._reorder:
                self._held = msg
                self._reordered += 1
                return
            out.append(msg)
            if self._held is not None:
                out.append(self._held)  # the held one goes out after the newer one
                self._held = None
            if self._worker is not None:
                now = time.monotonic()
                for m in out:
                    due = now + self._delay + self._rng.uniform(0.0, self._jitter)
                    heapq.heappush(self._heap, (due, next(self._seq), m))
                self._lock.notify_all()
                return
        for m in out:
            self._inner.publish(m)

    def _run(self) -> None:
        while True:
            with self._lock:
                while not self._closed and (not self._heap or self._heap[0][0] > time.monotonic()):
                    timeout = self._heap[0][0] - time.monotonic() if self._heap else None
                    self._lock.wait(timeout)
                if self._closed:
                    return
                _, _, m = heapq.heappop(self._heap)
            try:
                self._inner.publish(m)
            except TransportClosed:
                return

    def latest(self) -> dict[int, Received]:
        return self._inner.latest()

    @property
    def watched(self) -> frozenset[int]:
        return self._inner.watched

    def surroundings(self) -> dict[int, Received]:
        return self._inner.surroundings()

    def wait_for_tick(self, tick: int, timeout_s: float) -> dict[int, StateMsg]:
        return self._inner.wait_for_tick(tick, timeout_s)

    def set_clock(self, tick: int) -> None:
        """The receiver's own tick (the inner transport's future-stamp guard)."""
        self._inner.set_clock(tick)

    def alive(self) -> set[int]:
        return self._inner.alive()

    def announce(self) -> None:
        self._inner.announce()

    def alive_agents(self) -> set[int]:
        return self._inner.alive_agents()

    @property
    def liveness_version(self) -> int:
        return self._inner.liveness_version

    @property
    def supports_aux(self) -> bool:
        return self._inner.supports_aux

    def put_aux(self, suffix: str, payload: bytes) -> None:
        """The side channel is not degraded: straight to the inner transport."""
        self._inner.put_aux(suffix, payload)

    @property
    def defers_publish(self) -> bool:
        return self._inner.defers_publish

    def flush_deferred(self) -> None:
        self._inner.flush_deferred()

    @property
    def local_neighbours(self) -> frozenset[int]:
        return self._inner.local_neighbours

    def wait_for_peers(self, ids: Iterable[int], timeout_s: float, alive: bool = True) -> set[int]:
        return self._inner.wait_for_peers(ids, timeout_s, alive)

    @property
    def stats(self) -> TransportStats:
        """The inner stats, with the injected losses under ``dropped["injected_loss"]`` and
        the held-back messages under ``dropped["injected_reorder"]`` (those are still sent)."""
        s = self._inner.stats
        with self._lock:
            extra = {"injected_loss": self._lost, "injected_reorder": self._reordered}
        return replace(s, dropped={**s.dropped, **{k: v for k, v in extra.items() if v}})

    def close(self) -> None:
        """Stop the delay worker (pending messages are discarded) and close the inner one."""
        with self._lock:
            self._closed = True
            self._heap.clear()
            self._held = None
            self._lock.notify_all()
        if self._worker is not None and self._worker is not threading.current_thread():
            self._worker.join(timeout=2.0)
        self._inner.close()
