"""The SITL's one clock (sitl_sim.clock.TickClock) on a simulated wall clock: which tick ends
when (released at once, paced to its slot, timed out, free on the grid), how the grid moves
after a late tick, and what is counted. Time is an input, so these are exact and load-proof;
the real loops (UDP and in-process) run the same code (test_sitl_clock_loops.py)."""

from __future__ import annotations

import pytest
from sitl_testlib import Client, ardupilot_airborne, lockstep_config, run_until

from sitl_sim.clock import BARRIER_RESEND_S, MAX_WAIT_S, TickClock
from sitl_sim.config import SitlConfig, VehicleConfig
from sitl_sim.core import SitlCore

T = 0.005


class Harness:
    """A TickClock over a real SitlCore whose wall clock is ``self.t`` (s). ``at(tick, s, fn)``
    schedules ``fn()`` (input to the core, e.g. a client's setpoint) ``s`` seconds after tick
    ``tick`` began; ``stall(tick, s)`` makes the first wait of that tick return ``s`` late
    (the process was off the CPU)."""

    def __init__(self, core: SitlCore, n_ticks: int, vehicle_of: dict | None = None) -> None:
        self.core, self.t = core, 0.0
        self.gate = core.gate()
        self.stop_tick = core.tick + n_ticks
        self.events: list[tuple[int, float, int, object]] = []  # (tick, after_s, vehicle, fn)
        self.stalls: dict[int, float] = {}
        self.emits: list[tuple[int, float]] = []  # (tick, wall time its telemetry left)
        self.resends: list[tuple[int, float, list[int]]] = []
        self.waits: list[float] = []
        self.tick_began = self.t
        self.clock = TickClock(
            core, self.gate, wait=self.wait, emit=self.emit, resend=self.resend,
            stopped=lambda: core.tick >= self.stop_tick, now=lambda: self.t,
        )  # fmt: skip

    def at(self, tick: int, after_s: float, vehicle: int, fn) -> None:
        self.events.append((tick, after_s, vehicle, fn))

    def stall(self, tick: int, late_s: float) -> None:
        self.stalls[tick] = late_s

    def emit(self) -> None:
        self.core.telemetry()
        self.emits.append((self.core.tick, self.t))
        self.tick_began = self.t

    def resend(self, pairs) -> None:
        idx = [i for i, _ in pairs]
        if idx:
            self.resends.append((self.core.tick, self.t - self.tick_began, idx))

    def wait(self, timeout_s: float) -> bool:
        assert 0 <= timeout_s <= MAX_WAIT_S + 1e-12  # 0: a tick behind its slot polls
        self.waits.append(timeout_s)
        tick = self.core.tick
        if tick in self.stalls:
            self.t += timeout_s + self.stalls.pop(tick)
            return False
        due = [
            e for e in self.events if e[0] == tick and self.tick_began + e[1] <= self.t + timeout_s
        ]
        if not due:
            self.t += timeout_s
            return False
        first = min(due, key=lambda e: e[1])
        self.events.remove(first)
        self.t = max(self.t, self.tick_began + first[1])
        first[3]()
        self.gate.update(first[2])
        return True

    def run(self) -> Harness:
        self.clock.run()
        return self

    def gaps(self) -> list[float]:
        """Wall time between consecutive ticks' telemetry (s)."""
        return [b[1] - a[1] for a, b in zip(self.emits, self.emits[1:], strict=False)]


def _airborne_lockstep(n: int, **kw):
    core = SitlCore(lockstep_config(n, dt_s=T, **kw))
    clients = [ardupilot_airborne(core, i) for i in range(n)]
    for c in clients:
        c.setpoint(0.5)  # velocity control: now gated, and tick n0 answered
    assert core.gated() == list(range(n)) and core.released()
    return core, clients


def test_released_ticks_go_at_once_and_a_silent_vehicle_times_out_then_is_dropped():
    core, (c0, c1) = _airborne_lockstep(2, lockstep_timeout_s=0.2, lockstep_drop_after=2)
    n0 = core.tick
    h = Harness(core, 8)
    for k in range(n0 + 1, n0 + 9):
        h.at(k, 0.001, 0, lambda: c0.setpoint(0.5))
        if k < n0 + 3:  # vehicle 1 answers ticks n0+1, n0+2, then falls silent
            h.at(k, 0.002, 1, lambda: c1.setpoint(0.5))
    h.run()
    assert [k for k, _ in h.emits] == list(range(n0, n0 + 9))
    gaps = h.gaps()
    # n0 (answered in set-up) goes at once; n0+1, n0+2 at the last answer (2 ms, not T = 5 ms)
    assert gaps[:3] == pytest.approx([0.0, 0.002, 0.002])
    # n0+3, n0+4: held for vehicle 1 up to lockstep_timeout_s, then advanced as timed out
    assert gaps[3:5] == pytest.approx([0.2, 0.2])
    # dropped after 2 misses: vehicle 0 alone releases the rest at once
    assert gaps[5:] == pytest.approx([0.001] * 3)
    assert core.counters["lockstep_timeouts"] == 2
    v0, v1 = core.vehicles
    assert v1.counters["lockstep_missed"] == 2 and v1.counters["lockstep_dropped"] == 1
    assert v0.counters["lockstep_missed"] == 0 and not v1.gated
    # a held tick is never "late"; but 0.2 s is 40 periods behind the wall-clock grid, so each
    # timed-out tick also resyncs it (the next free tick then keeps its pace, no burst)
    assert core.counters["late_ticks"] == 0 and core.counters["clock_resyncs"] == 2
    assert h.clock.released_ticks == 6  # n0, n0+1, n0+2 and the three after the drop
    assert h.resends == []  # resends are the start barrier's only


def test_a_plain_client_keeps_released_ticks_on_the_wall_clock_pace():
    cfg = SitlConfig(
        vehicles=(VehicleConfig(lockstep=True), VehicleConfig(pose=(5.0, 0.0, 0.0))),
        dt_s=T, start_unix_s=1.7e9,
    )  # fmt: skip
    core = SitlCore(cfg)
    agent, _plain = ardupilot_airborne(core, 0), ardupilot_airborne(core, 1)
    agent.setpoint(0.5)
    n0 = core.tick
    h = Harness(core, 6)
    for k in range(n0 + 1, n0 + 7):
        h.at(k, 0.001, 0, lambda: agent.setpoint(0.5))
    h.run()
    assert core.gated() == [0] and core.paced()  # premise: held by vehicle 0, yet paced
    # every tick waits for its slot: exactly T apart (speed_factor 1), never 1 ms
    assert h.gaps() == pytest.approx([T] * 6)
    assert h.clock.released_ticks == 0  # a paced tick is no lock-step turnaround
    assert core.counters["lockstep_timeouts"] == 0


def test_free_ticks_keep_the_grid_count_late_ticks_and_resync_far_behind():
    core = SitlCore(SitlConfig.fleet(1, dt_s=T, speed_factor=2.0, start_unix_s=1.7e9))
    period = T / 2.0
    h = Harness(core, 40)
    h.stall(3, 2.5 * period)  # tick 3's slot missed by 2.5 periods: late, then caught up
    h.stall(20, 25 * period)  # more than 10 periods behind: counted and resynced
    h.run()
    t = [e[1] - h.emits[0][1] for e in h.emits]  # tick k's telemetry, s after tick 0's
    assert t[1:4] == pytest.approx([period, 2 * period, 3 * period])
    # tick 3 ended 2.5 periods after its slot (4 periods) ...
    assert t[4] == pytest.approx(6.5 * period)
    # ... and the grid stayed: the slots of ticks 4 and 5 (5, 6 periods) have passed, so those
    # go at once (not late: within a period of their slots), then the grid again from tick 6
    assert t[5:7] == pytest.approx([6.5 * period] * 2)
    assert t[7:12] == pytest.approx([k * period for k in range(7, 12)])
    # tick 20: 25 periods late -> resynced to now: the next tick one period after it ended
    assert t[22] - t[21] == pytest.approx(period)
    assert t[21] == pytest.approx(46 * period)
    assert core.counters["late_ticks"] == 2 and core.counters["clock_resyncs"] == 1
    assert h.clock.released_ticks == 0 and core.counters["lockstep_timeouts"] == 0


def test_ticks_that_cost_more_than_their_period_still_read_the_links():
    """Every tick costs two periods of wall time (an expensive plant: the rotorpy frame on a
    busy host), so every tick begins behind its slot: the links are still read once per tick
    (without waiting), so a client's command is answered instead of starving for good."""
    core = SitlCore(SitlConfig.fleet(1, dt_s=T, start_unix_s=1.7e9))
    h = Harness(core, 30)
    period = T
    advance = core.advance

    def slow_advance(*a, **kw):
        advance(*a, **kw)
        h.t += 2 * period

    core.advance = slow_advance  # type: ignore[method-assign]
    c = Client(core)
    got = []
    h.at(10, 0.0, 0, lambda: got.append(c.command(176, 1, 4)[0]))  # DO_SET_MODE GUIDED
    h.run()
    assert got == [0] and core.vehicles[0].mode == "GUIDED"
    assert h.waits.count(0.0) >= 25  # behind from the first ticks on: polls, no waits
    assert core.counters["clock_resyncs"] >= 1  # premise: the ticks were late


def test_start_barrier_resends_to_the_waiting_vehicle_then_times_out():
    core = SitlCore(lockstep_config(2, dt_s=T, start_barrier_s=2.0, start_barrier_timeout_s=1.2))
    c0, _c1 = ardupilot_airborne(core, 0), ardupilot_airborne(core, 1)
    run_until(core, core.at_barrier)
    nb = core.tick
    h = Harness(core, 1)
    h.at(nb, 0.01, 0, lambda: c0.setpoint(0.5))
    h.run()
    assert h.gaps() == pytest.approx([1.2])  # start_barrier_timeout_s, not lockstep_timeout_s
    # vehicle 1 got the barrier sample again every BARRIER_RESEND_S while it was waited for
    assert [(k, idx) for k, _, idx in h.resends] == [(nb, [1]), (nb, [1])]
    assert [s for _, s, _ in h.resends] == pytest.approx(
        [BARRIER_RESEND_S, 2 * BARRIER_RESEND_S], abs=MAX_WAIT_S
    )
    assert core.counters["barrier_resends"] == 2 and core.counters["barrier_timeouts"] == 1
    assert core.counters["lockstep_timeouts"] == 0


def test_idle_waits_flush_the_logs_and_waits_are_capped(tmp_path, monkeypatch):
    cfg = SitlConfig.fleet(
        1, dt_s=T, speed_factor=0.025, log_dir=str(tmp_path), start_unix_s=1.7e9
    )  # a 0.2 s wall-clock slot per tick
    core = SitlCore(cfg)
    flushes = []
    monkeypatch.setattr(core, "flush_logs", lambda: flushes.append(core.tick))
    h = Harness(core, 2)
    h.run()
    # a 0.2 s slot is waited for in MAX_WAIT_S slices, each idle one a chance to flush (the
    # core's advance also flushes when its own timer says so: hence >=)
    assert max(h.waits) == pytest.approx(MAX_WAIT_S)
    assert len(flushes) >= len(h.waits) >= 8
