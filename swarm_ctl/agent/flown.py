"""swarm.observer_command "reported": the observer told what the vehicle flew (the command
the autopilot reports in force, POSITION_TARGET_LOCAL_NED), not what the agent sent
(docs/observer-command.md)."""

from __future__ import annotations

from collections.abc import Iterable
from typing import TYPE_CHECKING

import numpy as np

from swarm_ctl.agent.state import Command, TickState
from swarm_ctl.core import controller
from swarm_ctl.link.common import VehicleSample

if TYPE_CHECKING:
    from swarm_ctl.agent.agent import Agent

# a reported setpoint renders a command we sent if every component agrees this closely: the
# float32 wire and a north/east rotation and back (≈ 1e-7 relative) stay far inside, two
# commands a real difference apart (a late tick's change) far outside
_MATCH_ABS, _MATCH_REL = 1e-5, 1e-5


def match_sent(reported: Command, sent: Iterable[tuple[float, ...]]) -> tuple[float, ...]:
    """The command (v, w) the autopilot reports flown, as the exact value of the newest sent
    command it renders (``sent``: newest first), else as reported."""
    rv, rw = reported
    for c in sent:
        if abs(c[0] - rv) <= _MATCH_ABS + _MATCH_REL * abs(rv) and abs(
            c[1] - rw
        ) <= _MATCH_ABS + _MATCH_REL * abs(rw):
            return c
    return reported


def observe_flown(agent: Agent, ts: TickState, nxt: VehicleSample) -> None:
    """swarm.observer_command "reported", after a step: the observer told what the
    vehicle flew up to sample ``nxt``. For every sample since this tick's (those a late
    agent skipped, then ``nxt``) the command the autopilot reports in force over the step
    ending there replaces the one the observer predicted with (``controller.amend_command``;
    a report that renders a command this agent sent, to float32, is taken as that
    command's exact value), and each skipped sample is observed (``controller.observe``)
    with the last command sent, so that no motion the observer did not predict is taken
    for wind. A sample without a report keeps the command sent."""
    sent = agent.sent
    u_last = tuple(ts.u_last)
    pairs = agent.link.flown_commands(ts.s.time_boot_ms, nxt)
    last = len(pairs) - 1
    for i, (smp, reported) in enumerate(pairs):
        if reported is None:
            agent.summary.flown_unreported += 1
        else:
            flown = match_sent(reported, sent)
            if flown != u_last:
                du = np.array([[flown[0] - u_last[0], flown[1] - u_last[1]]])
                agent.update_state(
                    ts,
                    lambda st, rows, du=du: controller.amend_command(st, rows, du, agent.params),
                )
                agent.summary.flown_amended += 1
        if i < last:  # a sample the agent had no time to step
            pose = agent.formation_pose((smp.x_m, smp.y_m, smp.theta_rad))
            u = np.array([u_last])
            agent.update_state(
                ts,
                lambda st, rows, pose=pose, u=u: controller.observe(
                    st, rows, pose, u, agent.params
                ),
            )
            agent.summary.skipped_observed += 1
