"""The separation safety layer in an agent process (docs/safety.md): the function the
reference simulation runs (``core.safety.apply``), on a follower's command after its
``controller.step``, with the states of every other vehicle of the swarm its transport
receives (``Transport.surroundings``: the in-neighbours' and the watched agents').

The other vehicles are taken in ascending id, as ``simulate`` takes them; a vehicle whose
newest state is older than ``swarm.max_neighbour_age_s`` (or stamped as far ahead), or never
heard from, does not constrain this tick (docs/safety.md: old or missing states are where the
guarantee stops). The leader, and a vehicle out of velocity control (``Flags.NO_CONTROL``), do
not run the layer: the follower takes the whole of such a pair's condition, with the other's
velocity estimated from its last pose and last applied command (rounded to float32, as the
wire carries commands). Poses are the paper's world frame (x east m, y north m, θ rad ccw).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from swarm_ctl.agent.state import TickState
from swarm_ctl.config import Scenario
from swarm_ctl.core import controller, safety
from transports import Flags, Transport

_NO_CONTROL = int(Flags.NO_CONTROL)
CHANGED, INFEASIBLE = 1, 2  # the log's ``safety`` column: bits of this tick's outcome


@dataclass
class SeparationSummary:
    """What the layer did in one agent's run (``agent<I>.json`` "safety"): ticks filtered,
    ticks it changed the command, ticks with no feasible command, Σ and max of ‖Δu‖ (the
    (v m/s, w rad/s) change's norm) and the wall time it cost (s, this agent's share of each
    call)."""

    ticks: int = 0
    active_ticks: int = 0
    infeasible_ticks: int = 0
    du_sum: float = 0.0
    du_max: float = 0.0
    cost_s: float = 0.0


class Separation:
    """One follower's layer: its view of the other vehicles, its last intervention and its
    counters. ``filter`` applies it to the rows of a step's output (one agent, or the
    followers of a process stepped as one batch)."""

    def __init__(self, sc: Scenario, agent_id: int, transport: Transport) -> None:
        self.params = sc.safety
        self.model = "holonomic" if sc.vehicle.frame == "multicopter" else "unicycle"
        self.ell = self.params.lookahead_m if self.model == "unicycle" else 0.0
        self.tr = transport
        self.others = [j for j in range(sc.n + 1) if j != agent_id]  # ascending, as simulate
        alt = sc.altitudes()
        self.dz = np.array([[alt[agent_id] - alt[j] for j in self.others]])
        self.age_limit_ticks = max(1, round(sc.swarm.max_neighbour_age_s / sc.dt_s))
        self.quiet_ticks = round(self.params.horizon_s / sc.dt_s)
        self.last_active_k = -(10**9)  # the last tick k the layer changed the command
        self.summary = SeparationSummary()

    def _view(self, n: int) -> tuple[np.ndarray, ...]:
        """(1, K, ·) the others' poses, point velocity estimates q̂ (m/s, world), whether
        each runs the layer, whether it is usable this tick (SITL tick ``n``)."""
        around = self.tr.surroundings()
        k = len(self.others)
        pose, u = np.zeros((k, 3)), np.zeros((k, 2))
        coop, valid = np.ones(k, dtype=bool), np.zeros(k, dtype=bool)
        limit = self.age_limit_ticks
        for c, j in enumerate(self.others):
            r = around.get(j)
            if r is None:
                continue
            m = r.msg
            if n - m.tick >= limit or m.tick > n + limit:
                continue
            valid[c] = True
            pose[c] = (m.x_m, m.y_m, m.theta_rad)
            u[c] = (m.v_applied_m_s, m.w_applied_rad_s)
            coop[c] = j != 0 and not m.flags & _NO_CONTROL
        u = u.astype(np.float32).astype(np.float64)  # as the wire carries commands
        q = safety.point_velocity(pose, u, self.ell)
        return pose[None], q[None], coop[None], valid[None]

    @staticmethod
    def filter(
        layers: Sequence[Separation],
        members: Sequence[TickState],
        st: controller.ControllerState,
        out: controller.Output,
        params: controller.ControllerParams,
    ) -> tuple[controller.ControllerState, controller.Output]:
        """``safety.apply`` on the rows of ``st``/``out`` (row r: ``layers[r]`` of
        ``members[r]``, this tick's poses and tick numbers in them); returns the state the
        observer and learner were told about and the output with the filtered command.
        Each member's log fields (``safety_du``, ``safety_code``) are set."""
        t0 = time.perf_counter()
        first = layers[0]
        pairs = list(zip(layers, members, strict=True))
        views = [sep._view(ts.n) for sep, ts in pairs]
        others = (
            np.concatenate([v[0] for v in views]),
            np.concatenate([v[1] for v in views]),
            np.concatenate([v[2] for v in views]),
            np.concatenate([v[3] for v in views]),
            np.concatenate([sep.dz for sep in layers]),
        )
        pose = np.array([ts.pose for ts in members])
        recent = np.array([ts.k - sep.last_active_k <= sep.quiet_ticks for sep, ts in pairs])
        st, u, res = safety.apply(st, out, pose, others, first.params, params, first.model, recent)
        out = replace(out, u_applied=u)
        if res.u_lat is not None:  # the multicopter's lateral command, filtered
            out = replace(out, u_lateral=res.u_lat)
        share = (time.perf_counter() - t0) / len(layers)
        for r, (sep, ts) in enumerate(pairs):
            s = sep.summary
            s.ticks += 1
            s.cost_s += share
            du = float(res.du[r])
            ts.safety_du = du
            ts.safety_code = 0
            if res.active[r]:
                sep.last_active_k = ts.k
                s.active_ticks += 1
                s.du_sum += du
                s.du_max = max(s.du_max, du)
                ts.safety_code |= CHANGED
            if res.infeasible[r]:
                s.infeasible_ticks += 1
                ts.safety_code |= INFEASIBLE
        return st, out

    def summary_dict(self) -> dict:
        """The counters for ``agent<I>.json``, with r."""
        return {"radius_m": self.params.min_separation_m, **asdict(self.summary)}


def watch_set(sc: Scenario, agent_id: int) -> frozenset[int]:
    """The agents whose states agent ``agent_id`` needs beyond its in-neighbours': every
    other vehicle of the swarm for a follower running the layer, none otherwise."""
    if not sc.safety.enabled or agent_id == 0:
        return frozenset()
    nbrs = {j for j, _ in sc.graph.in_neighbours(agent_id)}
    return frozenset(j for j in range(sc.n + 1) if j != agent_id and j not in nbrs)


__all__ = ["CHANGED", "INFEASIBLE", "Separation", "SeparationSummary", "watch_set"]
