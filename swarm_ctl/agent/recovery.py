"""The last phase of a tick: the next sample, and what happens when it does not come.

A vehicle silent for ``swarm.sample_timeout_s`` (or rebooted: its clock restarted) is
recovered: the agent waits for its heartbeat, sets it up again and flies on in a new epoch
(what was learned kept, the observer afresh). With process-mates the recovery, and in real
time the wait for a sample later than ``Tuning.late_sample_s``, runs in a thread of its own
(``TickState.recovering`` until it is back), so that the mates fly on meanwhile.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import TYPE_CHECKING

from swarm_ctl.agent import lifecycle
from swarm_ctl.agent.base import AgentError, tick_of
from swarm_ctl.agent.state import TickState
from swarm_ctl.core import controller
from swarm_ctl.link.common import VehicleSample

if TYPE_CHECKING:
    from swarm_ctl.agent.agent import Agent


def advance(agent: Agent, ts: TickState, mates: bool = False) -> None:
    """Phase 6: the next tick's sample (after every agent of the process has sent its
    setpoint: in lock-step the SITL's clock waits for all of them); a silent or rebooted
    vehicle is recovered here. Sets ``ts.done`` if it cannot go on. ``mates``: other agents
    share this process's loop (see the module docstring)."""
    sw, link = agent.sc.swarm, agent.link
    s, n = ts.s, ts.n
    late_s = agent.tuning.late_sample_s
    resets = link.stats["time_reset"]
    # the SITL holds the clock at the common start until every vehicle has answered
    # it: on a busy machine the slowest agent's setup, not a silent vehicle
    wait_s = sw.setup_timeout_s if n == agent.start_tick else sw.sample_timeout_s
    # real time with mates: a late vehicle waits beside the loop, not in it
    aside = mates and agent.realtime and n != agent.start_tick and wait_s > late_s
    nxt = link.next_sample(s.time_boot_ms, late_s if aside else wait_s)
    if link.stats["time_reset"] != resets:  # the vehicle rebooted: its clock restarted
        nxt = None
    elif nxt is None and aside:
        agent.summary.late_samples += 1
        ts.detach()  # in the loop's thread: the batch is the loop's
        _aside(agent, ts, "late", lambda: _late_wait(agent, ts, s, wait_s - late_s))
        return
    if nxt is None:
        ts.detach()
        if not mates:
            _timed_out(agent, ts, s)
            return
        _aside(agent, ts, "recover", lambda: _timed_out(agent, ts, s))
        return
    agent.take_next(ts, nxt)


def _timed_out(agent: Agent, ts: TickState, last: VehicleSample) -> None:
    """No sample within ``swarm.sample_timeout_s`` after ``last`` (or the vehicle
    rebooted): counted, the vehicle recovered, the agent rejoined or done."""
    agent.summary.sample_timeouts += 1
    _rejoin(agent, ts, recover(agent, last))


def _aside(agent: Agent, ts: TickState, what: str, fn: Callable[[], None]) -> None:
    """``fn()`` in a thread of its own while the loop flies the mates (``ts.recovering``
    until it returns); an error is handed to the loop's thread (``ts.error``), which
    raises it."""
    ts.recovering = True

    def run() -> None:
        try:
            fn()
        except BaseException as exc:
            ts.error = exc
            ts.done = True
        finally:
            ts.recovering = False

    threading.Thread(target=run, name=f"agent{agent.id}-{what}", daemon=True).start()


def _late_wait(agent: Agent, ts: TickState, last: VehicleSample, wait_s: float) -> None:
    """Real time, with mates (``_aside``): the rest of the wait for a late vehicle's next
    sample. The sample in time: the agent flies on from it (the ticks between missed);
    none within ``swarm.sample_timeout_s`` in all, or a rebooted vehicle: ``recover``."""
    link = agent.link
    resets = link.stats["time_reset"]
    nxt = link.next_sample(last.time_boot_ms, wait_s)
    if nxt is None or link.stats["time_reset"] != resets:
        _timed_out(agent, ts, last)
    else:
        agent.take_next(ts, nxt)


def _rejoin(agent: Agent, ts: TickState, nxt: VehicleSample | None) -> None:
    """After ``recover``: fly on from its sample ``nxt`` in a new epoch (what was learned
    kept, the observer afresh), or end (``ts.done``) if it returned None."""
    if nxt is None:
        ts.done = True
        return
    agent.epoch += 1  # a new clock: no missed ticks to count
    ts.u_last, ts.u_nom_last = (0.0, 0.0), (0.0, 0.0)
    if ts.st is not None:  # keep what was learned; the observer starts afresh
        pose1 = agent.formation_pose((nxt.x_m, nxt.y_m, nxt.theta_rad))
        ts.st = controller.restart(ts.st, pose=pose1, keep_learner=True)
    ts.s = nxt


def recover(agent: Agent, last: VehicleSample) -> VehicleSample | None:
    """The vehicle went silent (autopilot reboot, SITL restart) after sample ``last``: wait
    for its heartbeat, set it up again, and return the first sample to fly on (None if
    stopped)."""
    sc, sw, link, log = agent.sc, agent.sc.swarm, agent.link, agent.log
    log.warning(
        f"agent {agent.id}: vehicle silent for {sw.sample_timeout_s} s or rebooted "
        f"after t = {last.time_boot_ms} ms; waiting for the vehicle to come back"
    )
    deadline = agent.clock() + sw.setup_timeout_s
    while not agent.stop.is_set():
        try:
            link.reconnect(timeout_s=max(0.1, min(5.0, deadline - agent.clock())))
            break
        except Exception as exc:
            if agent.clock() > deadline:
                raise AgentError(f"agent {agent.id}: vehicle lost: {exc}") from exc
    else:
        return None
    agent.summary.reconnects += 1
    link.request_streams(1.0 / sc.dt_s, targets=agent.reported)
    link.prepare(sc.altitude_of(agent.id), timeout_s=sw.setup_timeout_s)
    s = link.next_sample(None, sw.sample_timeout_s)
    if s is not None and tick_of(s.time_boot_ms, sc.dt_s) < agent.start_tick:
        # a restarted SITL runs its clock from 0 again, free (the launcher turns its start
        # barrier off): the agent joins at the first sample past the swarm's start
        s = lifecycle.wait_for_start(agent, exact=False)
    if s is None:
        return None
    link.begin_velocity_control()
    s = link.latest_sample() or s  # the clock may have run on during the hand-over
    log.info(f"agent {agent.id}: vehicle back at t = {s.time_boot_ms} ms; flying on")
    return s
