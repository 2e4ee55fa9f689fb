"""Flying the agents of one process: their set-ups in threads, then one loop in this thread
that runs every tick phase by phase over the agents (``fly``).

All publish their state, all gather their neighbours', each setpoint goes out as soon as it
is computed (the leader's and any without a step first, then the followers' batch, or each
follower stepped alone), all log the tick, all take their next sample. In lock-step no agent
waits for a neighbour before every agent of the process has published, nor for a sample
before all have sent their setpoints. In real time each agent begins on its newest sample.
"""

from __future__ import annotations

import resource
import threading
import time
from collections.abc import Callable
from typing import TypeVar

import numpy as np

from swarm_ctl.agent import lifecycle, recovery
from swarm_ctl.agent.agent import Agent
from swarm_ctl.agent.records import AgentSummary
from swarm_ctl.agent.separation import Separation
from swarm_ctl.agent.state import TickState
from swarm_ctl.core import controller, step_one

_R = TypeVar("_R")


class Batch:
    """Followers of one process stepped with one controller call: their states are the rows
    of one batch, stacked once (not every tick). Rows never mix, so each agent gets the
    numbers it would get alone (tests/core/test_step_one.py)."""

    def __init__(self, members: list[TickState], nbr_follower: list[np.ndarray]) -> None:
        self.members = list(members)
        self.st: controller.ControllerState | None = controller.stack(
            [m.st for m in self.members if m.st is not None]
        )
        for r, m in enumerate(self.members):
            m.batch, m.row, m.st = self, r, None
        # each member's in-neighbours' follower flags, as the floats of its inputs
        self._follower = {id(m): f[0].tolist() for m, f in zip(members, nbr_follower, strict=True)}

    def row_state(self, ts: TickState) -> controller.ControllerState:
        assert self.st is not None
        return controller.select(self.st, slice(ts.row, ts.row + 1))

    def remove(self, ts: TickState) -> controller.ControllerState:
        """Take ``ts``'s row out (it goes on alone); returns its state."""
        alone = self.row_state(ts)
        self.members.pop(ts.row)
        keep = [m.row for m in self.members]
        assert self.st is not None
        self.st = controller.select(self.st, np.array(keep)) if keep else None
        for r, m in enumerate(self.members):
            m.row = r
        ts.batch, ts.row = None, 0
        self._follower.pop(id(ts), None)
        return alone

    def inputs(self) -> controller.Inputs:
        """The members' inputs of this tick as one batch, built from their floats at once."""
        rows = []
        for m in self.members:
            assert m.inp is not None
            pose_f, nbr_pose, nbr_u, w, hold = m.inp
            rows.append((pose_f, nbr_pose, nbr_u, w, self._follower[id(m)], hold))
        return controller.batch_inputs(rows)

    def step(self, params: controller.ControllerParams, step, layers: list | None) -> None:
        """One ``step(state, inputs, params)`` for every member, then the separation
        ``layers`` (one per member, or None: off) on its command; each gets the output."""
        self.st, out = step(self.st, self.inputs(), params)
        if layers is not None:
            assert self.st is not None
            self.st, out = Separation.filter(layers, self.members, self.st, out, params)
        for m in self.members:
            m.out = out


def _in_threads(agents: list[Agent], fn: Callable[[Agent], _R], *, fail_all: bool) -> list:
    """``fn(agent)`` for every agent in a thread of its own (set-ups and landings wait on
    their own vehicle and neighbours); returns the results in order. With ``fail_all`` the
    first error stops every agent (they stand down and land) and is raised once all ended."""
    results: list = [None] * len(agents)
    errors: list[BaseException] = []

    def run(i: int) -> None:
        try:
            results[i] = fn(agents[i])
        except BaseException as exc:
            errors.append(exc)
            if fail_all:
                for a in agents:
                    a.stop.set()

    threads = [
        threading.Thread(target=run, args=(i,), name=f"agent{a.id}", daemon=True)
        for i, a in enumerate(agents)
    ]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors and fail_all:
        for a, ts in zip(agents, results, strict=True):
            if ts is not None:
                lifecycle.finish(a)
        raise errors[0]
    for exc in errors:
        agents[0].log.warning(f"agents: {exc}")
    return results


def fly(agents: list[Agent]) -> list[AgentSummary]:
    """Set up and fly ``agents`` (one, or several sharing this process) until the scenario's
    duration has flown; hold and land; returns their summaries in order (module docstring)."""
    if len(agents) == 1:
        ticks = [lifecycle.prepare(agents[0])]
    else:
        ticks = _in_threads(agents, lifecycle.prepare, fail_all=True)
    live = [(a, ts) for a, ts in zip(agents, ticks, strict=True) if ts is not None]
    try:
        _loop(live, len(agents))
    finally:
        if len(live) == 1:
            lifecycle.finish(live[0][0])
        elif live:
            _in_threads([a for a, _ in live], lifecycle.finish, fail_all=False)
    return [a.summary for a in agents]


def _loop(live: list[tuple[Agent, TickState]], in_process: int) -> None:
    """The ticks of ``live`` until every one is done (or stopped); ``in_process``: the
    agents of this process, which share its CPU figures."""
    if not live:
        return
    first = live[0][0]
    params, step, clock = first.params, first.tuning.step, first.clock
    advance = recovery.advance
    followers = sum(a.id > 0 for a, _ in live)
    min_batch = first.tuning.batch_min_followers
    batchable = followers >= max(2, min_batch) and step_one.supported(params)
    batch: Batch | None = None
    # the separation layer of each follower (all or none: [safety] is the scenario's)
    guarded = any(a.separation is not None for a, _ in live)
    layer_of = {id(ts): a.separation for a, ts in live}
    t_loop = clock()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    mates = len(live) > 1
    if first.realtime:
        # the clock ran on while the agents prepared (set-ups in threads, the first sample
        # waited for by each, the initial weights): each flies its newest sample, not a stale
        # one that would put its first ticks behind (docs/scale.md)
        for a, ts in live:
            newest = a.link.latest_sample()
            if newest is not None and newest.time_boot_ms > ts.s.time_boot_ms:
                ts.s = newest
    while True:
        for _, ts in live:
            if ts.error is not None:
                raise ts.error
        # an agent whose vehicle is being recovered (in a thread: recovery) rejoins when back
        active = [
            (a, ts) for a, ts in live if not ts.done and not a.stop.is_set() and not ts.recovering
        ]
        if not active:
            if any(ts.recovering and not ts.done for _, ts in live):
                time.sleep(0.01)  # every agent left is recovering: wait for one to be back
                continue
            break
        for a, ts in active:
            a.begin_tick(ts)
        for a, ts in active:
            a.gather(ts)
        if batch is not None:  # a member that takes no step this tick goes on alone
            stepping = {id(ts) for _, ts in active if ts.inp is not None}
            for _, ts in live:
                if ts.batch is batch and id(ts) not in stepping:
                    ts.detach()
        elif batchable:
            lone = [ts for _, ts in active if ts.inp is not None and ts.st is not None]
            if len(lone) > 1 and len({ts.st.k for ts in lone if ts.st is not None}) == 1:
                by_ts = {id(ts): a for a, ts in active}
                batch = Batch(lone, [by_ts[id(ts)].nbr_follower for ts in lone])
        # each setpoint goes out as soon as it exists (a command without a step first, then
        # the batch's, then each lone follower's after its step): in lock-step the SITL
        # parses and applies the first while the later ones are computed
        for a, ts in active:
            if ts.inp is None:
                a.send(ts)
        if batch is not None and batch.members:
            layers = [layer_of[id(m)] for m in batch.members] if guarded else None
            batch.step(params, step, layers)
            for a, ts in active:
                if ts.batch is batch:
                    a.send(ts)
        for a, ts in active:
            if ts.inp is not None and ts.batch is None:
                assert ts.st is not None  # gather made it
                ts.st, ts.out = step(ts.st, a.step_inputs(ts.inp), params)
                if a.separation is not None:
                    ts.st, ts.out = Separation.filter([a.separation], [ts], ts.st, ts.out, params)
                ts.row = 0
                a.send(ts)
        for a, ts in active:
            a.record(ts)
        for a, ts in active:
            if not ts.done:
                advance(a, ts, mates)
    loop_s = clock() - t_loop
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    # the process's CPU and wake-ups, shared evenly by the agents it flies
    cpu = ((ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)) / in_process
    wakeups = (ru1.ru_nvcsw - ru0.ru_nvcsw) // in_process
    for a, ts in live:
        a.summary.agents_in_process = in_process
        lifecycle.close_loop(a, ts, loop_s, cpu, wakeups)
