"""The lock-step gate: which vehicles the clock waits for, and whether they have answered.

``LockstepGate`` is a mixin of ``SitlCore`` (sitl_sim.core, whose docstring states the
lock-step protocol): the questions the clock asks of the fleet before it advances a tick
(``released()``, ``paced()``, ``gated()`` / ``waiting()``, the start barrier).
``GateTracker`` keeps the same answers up to date per vehicle for the UDP loop.
"""

from __future__ import annotations

from collections import Counter
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from sitl_sim.autopilot import SimVehicle


class LockstepGate:
    """The lock-step gate's rules over ``SitlCore``'s vehicles (state set by ``SitlCore``)."""

    vehicles: list[SimVehicle]
    tick: int
    barrier_tick: int | None  # the start barrier's tick (None: no barrier)
    counters: Counter[str]

    @property
    def lockstep(self) -> bool:
        """True when any vehicle's client opted into lock-step (they may change at run time)."""
        return any(v.lockstep for v in self.vehicles)

    def paced(self) -> bool:
        """True when an armed vehicle has a plain (not lock-step) client: the ticks then keep
        at most the wall-clock pace, whoever else holds the clock."""
        return any(v.armed and not v.lockstep for v in self.vehicles)

    def at_barrier(self) -> bool:
        """True while the clock stands at the start barrier's tick (lock-step vehicles only)."""
        return self.tick == self.barrier_tick and self.lockstep

    def gated(self) -> list[int]:
        """Indices of the vehicles the lock-step clock waits for."""
        if self.at_barrier():
            return [v.index for v in self.vehicles if v.lockstep]
        return [v.index for v in self.vehicles if v.gated]

    def waiting(self) -> list[int]:
        """Gated vehicles that have not yet answered the current tick."""
        n = self.tick
        if self.at_barrier():
            return [v.index for v in self.vehicles if v.lockstep and v.answered_tick != n]
        return [v.index for v in self.vehicles if v.gated and v.answered_tick != n]

    def gate(self) -> GateTracker:
        """An incremental view of ``released()`` / ``paced()`` / ``waiting()`` for a loop
        that learns which vehicle a datagram touched (see ``GateTracker``)."""
        return GateTracker(self)

    def resend_to_waiting(self) -> list[tuple[int, list[bytes]]]:
        """(vehicle index, frames): the current tick's sample again for every lock-step vehicle
        still owing its answer at the start barrier. A datagram lost there (a client's
        receive buffer overflowing while the clock ran ahead during set-up) would otherwise
        stall the swarm until the barrier times out."""
        if not self.at_barrier():
            return []
        out = [(i, self.vehicles[i].resend_sample("api")) for i in self.waiting()]
        self.counters["barrier_resends"] += len(out)
        return out

    def released(self) -> bool:
        """True when at least one vehicle is gated and every gated vehicle has answered."""
        n = self.tick
        if self.at_barrier():
            return all(v.answered_tick == n for v in self.vehicles if v.lockstep)
        any_gated = False
        for v in self.vehicles:
            if v.gated:
                any_gated = True
                if v.answered_tick != n:
                    return False
        return any_gated


class GateTracker:
    """``released()``, ``paced()`` and ``gated()`` / ``waiting()`` kept up to date per vehicle.

    The clock wakes once per arriving setpoint; asking the core's O(N) questions at every
    wake-up costs O(N²) per tick (≈ 10 µs per wake-up at 16 vehicles). The loop instead calls
    ``reset()`` when the tick changes or a datagram may have touched any vehicle (the shared
    GCS link), and ``update(i)`` after a datagram on vehicle ``i``'s own link, which can change
    only that vehicle's state. Same rules as the core's methods (a test pins the parity)."""

    def __init__(self, core: LockstepGate) -> None:
        self.core = core
        n = len(core.vehicles)
        self._lock = [False] * n  # opted into lock-step
        self._gated = [False] * n  # the clock waits for it (the barrier's rule at the barrier)
        self._answered = [False] * n  # answered the current tick
        self._plain = [False] * n  # armed with a plain client: the ticks keep the wall pace
        self.n_gated = self.n_waiting = self.n_plain = 0
        self.reset()

    def reset(self) -> None:
        """Recompute everything from the core (tick changed, or any vehicle may have)."""
        core = self.core
        self.at_barrier = core.at_barrier()
        for i in range(len(core.vehicles)):
            self._set(i)
        self.n_gated = sum(self._gated)
        self.n_waiting = sum(g and not a for g, a in zip(self._gated, self._answered, strict=True))
        self.n_plain = sum(self._plain)

    def _set(self, i: int) -> None:
        v = self.core.vehicles[i]
        self._lock[i] = lock = v.lockstep
        self._gated[i] = lock if self.at_barrier else v.gated
        self._answered[i] = v.answered_tick == self.core.tick
        self._plain[i] = v.armed and not lock

    def update(self, i: int) -> None:
        """Vehicle ``i``'s state may have changed (a datagram on its own link)."""
        if self.core.vehicles[i].lockstep != self._lock[i]:
            self.reset()  # may start or end the barrier for everyone
            return
        g, a, p = self._gated[i], self._answered[i], self._plain[i]
        self._set(i)
        g2, a2, p2 = self._gated[i], self._answered[i], self._plain[i]
        self.n_gated += g2 - g
        self.n_waiting += (g2 and not a2) - (g and not a)
        self.n_plain += p2 - p

    @property
    def released(self) -> bool:
        """= ``SitlCore.released()``: some vehicle is gated and every gated one answered."""
        return self.n_gated > 0 and self.n_waiting == 0

    @property
    def paced(self) -> bool:
        """= ``SitlCore.paced()``."""
        return self.n_plain > 0
