"""An agent's life cycle around its loop: the set-up (neighbours alive, connect, streams,
take-off), the start barrier, the initial weights, velocity control, the log; after the loop
its figures, the hold and the landing; a stand-down if stopped before the start.

Functions of an ``Agent`` (its vehicle link, transport, records and summary); every vehicle of
a fleet sets up at once on the same cores, so the command re-sends scale with the fleet
(``setup_retries``) and each step's failure names the step.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, TypeVar

import numpy as np

from swarm_ctl.agent.base import AgentError, StoppedInSetup, setup_retries, tick_of
from swarm_ctl.agent.state import TickState
from swarm_ctl.config import initial_weights
from swarm_ctl.link.common import VehicleSample
from swarm_ctl.vehicle_link import LinkError

if TYPE_CHECKING:
    from swarm_ctl.agent.agent import Agent

_T = TypeVar("_T")


def setup_rate_hz(agent: Agent) -> float:
    """The telemetry rate during setup: about 20 Hz, on a grid that contains the start
    tick (a stream's samples fall on multiples of its interval, and the start tick's
    sample must come whatever the rate when the clock reaches it)."""
    dt = agent.sc.dt_s
    m_max = max(1, int(0.05 / dt))
    m = next(m for m in range(m_max, 0, -1) if agent.start_tick % m == 0)
    return 1.0 / (m * dt)


def _setup_step(agent: Agent, name: str, fn: Callable[[], _T], t0: float) -> _T:
    """Run one setup step; a failure names the agent, its vehicle and the step. A stop
    request is honoured between steps (the step under way finishes first)."""
    if agent.stop.is_set():
        raise StoppedInSetup(name)
    try:
        return fn()
    except (LinkError, AgentError) as exc:
        raise AgentError(
            f"agent {agent.id} (vehicle sysid {agent.id + 1}): setup step '{name}' failed "
            f"{agent.clock() - t0:.1f} s into the setup: {exc}"
        ) from exc


def setup(agent: Agent) -> None:
    """Wait for the neighbours, connect, stream at the control rate, hover at altitude."""
    sc, sw, link = agent.sc, agent.sc.swarm, agent.link
    t0 = agent.clock()
    link.retries = max(link.retries, setup_retries(sc.n + 1))
    ids = [j for j, _ in agent.nbrs]
    if ids:
        alive = agent.tr.wait_for_peers(ids, timeout_s=sw.setup_timeout_s)
        missing = sorted(set(ids) - alive)
        if missing:
            raise AgentError(
                f"agent {agent.id}: setup step 'wait for the neighbours': neighbours "
                f"{missing} never came alive within swarm.setup_timeout_s = "
                f"{sw.setup_timeout_s:g} s"
            )
    ready = agent.records.ready_path()
    if ready is not None:
        ready.touch()
    alt = sc.altitude_of(agent.id)  # its formation layer
    _setup_step(agent, "connect", lambda: link.connect(timeout_s=sw.setup_timeout_s), t0)
    # the climb is watched at a low rate: N vehicles streaming at the control rate while
    # the SITL runs the setup faster than real time would swamp the cores
    rate = setup_rate_hz(agent)
    _setup_step(agent, "request streams", lambda: link.request_streams(rate), t0)
    _setup_step(
        agent, f"take off to {alt:g} m", lambda: link.prepare(alt, timeout_s=sw.setup_timeout_s), t0
    )
    _setup_step(
        agent,
        "control-rate streams",
        lambda: link.request_streams(1.0 / sc.dt_s, aux=False, targets=agent.reported),
        t0,
    )
    agent.summary.setup_s = agent.clock() - t0


def wait_for_start(agent: Agent, *, exact: bool | None = None) -> VehicleSample | None:
    """The sample of the start tick (simulated time swarm.start_s); None if stopped.

    ``exact`` (default: in lock-step) requires the start tick itself, which the SITL's
    start barrier holds the clock at; without it (real time, or a restarted SITL, which
    runs free without a barrier) the first sample at or after the start is taken."""
    if exact is None:
        exact = not agent.realtime
    sw = agent.sc.swarm
    start_ms = round(sw.start_s * 1000.0)
    s = None
    deadline = agent.clock() + sw.setup_timeout_s
    while True:
        if agent.stop.is_set():
            return None
        s = agent.link.next_sample(None if s is None else s.time_boot_ms, 1.0)
        if s is not None and s.time_boot_ms >= start_ms:
            break
        if agent.clock() > deadline:
            raise AgentError(f"agent {agent.id}: no telemetry reached t = {start_ms} ms")
    if exact and s.time_boot_ms != start_ms:
        raise AgentError(
            f"agent {agent.id}: ready only at t = {s.time_boot_ms} ms, after the swarm's "
            f"start time swarm.start_s = {sw.start_s} s; raise swarm.start_s"
        )
    return s


def stand_down(agent: Agent) -> None:
    """Stopped before the swarm's start (Ctrl-C / SIGTERM during the setup or at the start
    barrier): leave the lock-step contract, so that the SITL's clock no longer waits for
    this vehicle at the barrier and its landing can be flown, then land if it is armed."""
    link = agent.link
    if link.autopilot is None:  # never connected: nothing to release
        return
    try:
        if not agent.realtime:
            link.set_param("SIM_LOCKSTEP", 0)  # its reply also refreshes the heartbeat
        if link.autopilot.armed:
            link.land()
            agent.log.info(f"agent {agent.id}: stopped during the setup: landing")
    except Exception as exc:  # the vehicle may be gone; nothing else to save here
        agent.log.warning(f"agent {agent.id}: stand-down failed: {exc}")


def prepare(agent: Agent) -> TickState | None:
    """Everything before the first tick: the setup, the start barrier, the initial
    weights, velocity control, the log; None if stopped before the start (stood down)."""
    sc, link, tr = agent.sc, agent.link, agent.tr
    try:
        setup(agent)
    except StoppedInSetup:
        stand_down(agent)
        return None
    # the receiver's clock for the transport's future-stamp guard: no neighbour state
    # stamped implausibly far ahead of the swarm's start (forged) is stored from now on
    tr.set_clock(agent.start_tick)
    s: VehicleSample | None
    if agent.rejoin:
        s = link.next_sample(None, sc.swarm.sample_timeout_s)
        if s is None:
            raise AgentError(f"agent {agent.id}: no telemetry after reconnecting")
        tr.set_clock(max(agent.start_tick, tick_of(s.time_boot_ms, sc.dt_s)))
        if tick_of(s.time_boot_ms, sc.dt_s) < agent.start_tick:
            s = wait_for_start(agent)
    else:
        s = wait_for_start(agent)
    if s is None:
        stand_down(agent)
        return None
    if agent.id > 0:  # the Riccati initialisation takes tens of ms: not inside the first tick
        pose0 = np.array([[s.x_m, s.y_m, s.theta_rad]])
        agent.w0 = initial_weights(sc, np.array([agent.id]), pose0[:, 2])
        restored = agent.records.restored_weights() if agent.rejoin else None
        agent.w_start = agent.w0 if restored is None else restored
        if restored is not None:
            agent.log.info(
                f"agent {agent.id}: restored weights from {agent.records.checkpoint_path()}"
            )
    link.begin_velocity_control()
    if agent.rejoin:  # the clock ran on while the vehicle was handed over: fly the newest
        s = link.latest_sample() or s
    agent.records.open_log(append=agent.rejoin)
    ts = TickState(s=s)
    agent.summary.start_tick = agent.start_tick
    # a restarted agent's neighbours see it alive from here on and wait for its states
    tr.announce()
    return ts


def close_loop(agent: Agent, ts: TickState, loop_s: float, cpu_s: float, wakeups: int) -> None:
    """After the last tick: the loop's figures, and the lock-step contract's last wait."""
    summary = agent.summary
    summary.loop_s = loop_s
    summary.loop_cpu_s = cpu_s
    summary.loop_wakeups = wakeups
    if not agent.stop.is_set():
        # the last command is integrated once the tick after it is stamped: only then may
        # the mode change (a hold arriving before the last tick is integrated would make
        # that tick a hover, depending on how fast the other agents answer)
        agent.link.next_sample(ts.s.time_boot_ms, agent.sc.swarm.sample_timeout_s)
    # a breach whose action changed no mode (report only) is recorded here
    agent.note_geofence(None, ts.k * agent.sc.dt_s)
    agent.records.summarize(summary)


def finish(agent: Agent) -> None:
    """After the loop: close the log, hold, land. The vehicle may be gone (the log is
    what matters now); a refused hold must not skip the landing (the link does not
    re-send to a vehicle silent for swarm.sample_timeout_s, so a dead one costs little)."""
    agent.records.close_log()
    for name, step in (("hold", agent.link.hold), ("land", agent.link.land)):
        try:
            step()
        except Exception as exc:
            agent.log.warning(f"agent {agent.id}: {name} failed: {exc}")
