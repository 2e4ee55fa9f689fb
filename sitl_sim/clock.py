"""The SITL's clock, once: when a tick ends, how the wall-clock pace moves, what is counted.

Both drivers of a ``SitlCore`` run this loop: the UDP server (``sitl_sim.server.Sitl``) and the
in-process, socket-free world of the agent tests (``tests/sim_world.py``: ``SimWorld``). They differ
only in how input arrives, so that is what they pass in (``wait``), with how a tick's telemetry
and the barrier's resent samples leave (``emit``, ``resend``) and how a stop is asked
(``stopped``). The rules (docs/sitl.md, "Clock"):

- a tick no lock-step vehicle holds ends at its wall-clock slot: ticks go at
  ``speed_factor`` x real time (``period = dt_s / speed_factor`` of wall time each);
- a tick held by lock-step vehicles ends as soon as every one has answered it (*released*),
  unless an armed vehicle has a plain client (*paced*): then it still waits for its slot;
- a held tick that is not released ends after ``lockstep_timeout_s`` of wall time since it began
  (``start_barrier_timeout_s`` at the start barrier) and is advanced as timed out
  (``lockstep_timeouts`` / ``barrier_timeouts``, counted by ``SitlCore.advance``);
- while a tick is held, the vehicles still owing their answer at the start barrier get the
  tick's sample again every ``BARRIER_RESEND_S`` (``SitlCore.resend_to_waiting``);
- the slot of the next tick: a released, unpaced tick restarts the pace from now; otherwise the
  slots stay on their grid (``next_wall += period``). A free tick that ends more than one period
  after its slot is counted in ``late_ticks``; more than ten periods behind, the grid is
  resynced to now (``clock_resyncs``) rather than running ticks back to back to catch up;
- every tick reads the links at least once: a tick that begins behind its slot (a tick that
  costs more than its period) still polls them without waiting before it ends.

Why one loop parameterised by its input rather than a class of decisions both loops call: the
order of the steps (reset the gate after the tick's telemetry, resend only while held, check
the stop after every wait) is part of the policy, and a second copy of that order is what had
drifted. Time is an input too (``now``), so tests drive the loop on a simulated clock.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable

from sitl_sim.core import GateTracker, SitlCore

# while the clock stands at the start barrier, the waiting vehicles get their sample again
# this often (wall time, s): see SitlCore.resend_to_waiting
BARRIER_RESEND_S = 0.5
# the longest single wait (wall s): how soon a stop asked from another thread is noticed
MAX_WAIT_S = 0.05


class TickClock:
    """Drives ``core`` tick by tick until ``stopped()`` or ``cfg.max_ticks``.

    ``wait(timeout_s) -> bool`` blocks up to ``timeout_s`` (wall s) for input, hands whatever
    arrived to the core and keeps ``gate`` current (``gate.update(i)`` after input on vehicle
    ``i``'s own link, ``gate.reset()`` after input that may touch any vehicle), and returns
    True if anything arrived (idle waits flush the logs). ``emit()`` sends the current tick's
    telemetry (``core.telemetry()``); ``resend(pairs)`` sends the barrier's (vehicle index,
    frames) again. ``now`` is the wall clock (s, monotonic).

    After ``run()``: ``released_ticks``, ``turnaround_s`` (sum) and ``turnaround_max_s``: over
    the ticks the lock-step vehicles released, the wall time from the release to the next
    tick's telemetry sent (the SITL's own share of a lock-step tick)."""

    def __init__(
        self,
        core: SitlCore,
        gate: GateTracker,
        *,
        wait: Callable[[float], bool],
        emit: Callable[[], None],
        resend: Callable[[Iterable[tuple[int, list[bytes]]]], None],
        stopped: Callable[[], bool],
        now: Callable[[], float] = time.monotonic,
    ) -> None:
        self.core = core
        self.gate = gate
        self._wait = wait
        self._emit = emit
        self._resend = resend
        self._stopped = stopped
        self._now = now
        self.released_ticks = 0
        self.turnaround_s = 0.0
        self.turnaround_max_s = 0.0

    def run(self) -> None:
        """Emit the current tick's telemetry, then advance tick after tick (see the module)."""
        core, gate = self.core, self.gate
        cfg = core.cfg
        period = cfg.dt_s / cfg.speed_factor
        timeout_s = cfg.lockstep_timeout_s
        barrier_timeout_s = cfg.start_barrier_timeout_s
        max_ticks = cfg.max_ticks
        counters = core.counters
        mono, wait, stopped, emit = self._now, self._wait, self._stopped, self._emit
        gate.reset()
        next_wall = mono() + period
        tick_start = mono()
        next_resend = BARRIER_RESEND_S
        emit()
        while not stopped():
            wait_s = barrier_timeout_s if gate.at_barrier else timeout_s
            gated = released = paced = False
            polled = False  # the links read at least once this tick
            while True:
                released = gate.released
                paced = gate.paced
                if released and not paced:
                    break  # the last gated vehicle answered: advance now
                # gating may start or end during the tick (a mode change, SIM_LOCKSTEP)
                gated = gate.n_gated > 0
                deadline = next_wall if released or not gated else tick_start + wait_s
                now = mono()
                if now >= deadline:
                    if polled:
                        break
                    # behind the grid (a tick that costs more than its period: an expensive
                    # plant, a busy host): still read what arrived, once, without waiting,
                    # or the links starve while the ticks chase the wall clock
                    polled = True
                    wait(0.0)
                    continue
                polled = True
                if not wait(min(deadline - now, MAX_WAIT_S)):
                    core.flush_logs()  # the clock waits: the logs catch up meanwhile
                if stopped():
                    return
                if gated and not released and mono() - tick_start >= next_resend:
                    next_resend += BARRIER_RESEND_S
                    self._resend(core.resend_to_waiting())
            now = mono()
            if released:
                core.advance()
            else:
                core.advance(timed_out=gated and gate.n_waiting > 0)
            if released and not paced:
                next_wall = now + period
            else:
                next_wall += period
                if now - next_wall > period:
                    if not gated:
                        counters["late_ticks"] += 1
                    if now - next_wall > 10 * period:
                        counters["clock_resyncs"] += 1
                        next_wall = now + period
            tick_start = mono()
            next_resend = BARRIER_RESEND_S
            emit()
            if released and not paced:  # the SITL's own share of a lock-step tick
                turn = mono() - now
                self.released_ticks += 1
                self.turnaround_s += turn
                if turn > self.turnaround_max_s:
                    self.turnaround_max_s = turn
            core.after_emit()
            gate.reset()
            if max_ticks and core.tick >= max_ticks:
                return
