"""What the vehicle does on its own, as the agent reports it: leaving and re-entering velocity
control (the autopilot's own mode: a failsafe, an operator, a geofence action), and the
geofence breaches its autopilot announces. Nothing here runs per tick: ``Agent.begin_tick``
calls ``control_changed`` when the vehicle's mode changes, and ``note_geofence`` runs then and
after the last tick (``lifecycle``)."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from swarm_ctl.agent.base import tick_of
from swarm_ctl.agent.state import Pose
from swarm_ctl.core import controller

if TYPE_CHECKING:
    from swarm_ctl.agent.agent import Agent


def note_geofence(agent: Agent, mode: str | None, t_s: float) -> None:
    """Record the geofence breaches the autopilot announced (its STATUSTEXT, at the pose
    and time of the newest sample when it came: paper frame, m; s from the start) in the
    summary, with ``mode``, the mode the vehicle left velocity control for (None: none
    seen). Called when the vehicle leaves velocity control and after the last tick (a
    breach whose action changes no mode, report only); nothing is read per tick. A breach
    whose text is lost shows only as the mode change (``uncontrolled_ticks``)."""
    dt = agent.sc.dt_s
    for text, smp in agent.link.geofence_breaches():
        if smp is None:  # announced before the first sample: nowhere to say
            _add_breach(agent, t_s, math.nan, math.nan, text, mode)
            continue
        at_s = (tick_of(smp.time_boot_ms, dt) - agent.start_tick) * dt
        _add_breach(agent, at_s, smp.x_m, smp.y_m, text, mode)


def _add_breach(agent: Agent, t_s: float, x: float, y: float, text: str, mode: str | None) -> None:
    agent.summary.geofence_breaches.append(
        {"t_s": round(t_s, 3), "x_m": round(x, 3), "y_m": round(y, 3), "text": text,
         "mode": mode}
    )  # fmt: skip
    agent.log.warning(f"agent {agent.id}: geofence breached at ({x:.2f}, {y:.2f}) m, "
                      f"t = {t_s:.2f} s: {text}"
                      f"{f' (now {mode})' if mode else ''}")  # fmt: skip


def control_changed(
    agent: Agent,
    lost: str | None,
    t_s: float,
    st: controller.ControllerState | None,
    pose: Pose,
) -> controller.ControllerState | None:
    """Report the vehicle leaving (``lost`` = its mode) or re-entering velocity control;
    on re-entry the observer starts afresh at the current pose (what it estimated before
    is stale) and the learned weights are kept. Sets ``agent.lost_mode``; returns the
    controller state."""
    want = agent.link.velocity_mode()
    sysid = agent.id + 1
    if lost is not None:
        note_geofence(agent, lost, t_s)
        agent.log.warning(
            f"agent {agent.id}: vehicle sysid {sysid} left {want} (now {lost}) "
            f"at t = {t_s:.2f} s: not flying the consensus command; observer "
            f"and learner frozen until it is back in {want}"
        )
    else:
        agent.log.info(
            f"agent {agent.id}: vehicle sysid {sysid} back in {want} at "
            f"t = {t_s:.2f} s: flying on (observer restarted, learned weights "
            f"kept)"
        )
        if st is not None:
            pose_f = agent.formation_pose(pose)
            st = controller.restart(st, pose=pose_f, keep_learner=True)
    agent.lost_mode = lost
    return st
