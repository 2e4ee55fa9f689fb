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

Where no vehicle is near enough to matter, the QP is not called (``_quiet``): with |q_i| the
speed of the agent's own point and |q̂_j| the other's (0 for one that runs the layer), the
pair's condition 2T d·q_i ≥ −γh/2 (or −γh + 2T d·q̂_j) holds whatever the directions when
2T |d| (|q_i| + |q̂_j|) ≤ γh/2 (γh), with a margin of 1e-6 for rounding. The unchanged command
is then the QP's own answer (q₀ feasible, cost 0), so the result is the same bits; with finite
actuator limits the QP is always called.
"""

from __future__ import annotations

import math
import time
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass, replace

import numpy as np

from swarm_ctl.agent.state import TickState
from swarm_ctl.config import Scenario
from swarm_ctl.core import controller, safety
from transports import Flags, StateMsg, Transport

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
        self.others = sorted(_constraining(sc, agent_id, self.model))  # ascending, as simulate
        alt = sc.altitudes()
        self.dz = np.array([[alt[agent_id] - alt[j] for j in self.others]])
        self.age_limit_ticks = max(1, round(sc.swarm.max_neighbour_age_s / sc.dt_s))
        self.quiet_ticks = round(self.params.horizon_s / sc.dt_s)
        p, dt = self.params, sc.dt_s
        self._radius = safety.point_radius(p, self.model)
        self._gamma = min(1.0, dt / p.horizon_s)
        self._dt = dt
        self._dz = self.dz[0].tolist()
        self.last_active_k = -(10**9)  # the last tick k the layer changed the command
        self.summary = SeparationSummary()

    def _usable(self, n: int) -> Iterator[tuple[int, int, StateMsg]]:
        """(index in ``others``, agent id, its latest state) of every other vehicle whose
        state is usable at SITL tick ``n`` (within the neighbour age limit either way)."""
        around = self.tr.surroundings()
        limit = self.age_limit_ticks
        for c, j in enumerate(self.others):
            r = around.get(j)
            if r is not None and not (n - r.msg.tick >= limit or r.msg.tick > n + limit):
                yield c, j, r.msg

    def _view(self, n: int) -> tuple[np.ndarray, ...]:
        """(1, K, ·) the others' poses, point velocity estimates q̂ (m/s, world), whether
        each runs the layer, whether it is usable this tick (SITL tick ``n``)."""
        k = len(self.others)
        pose, u = np.zeros((k, 3)), np.zeros((k, 2))
        coop, valid = np.ones(k, dtype=bool), np.zeros(k, dtype=bool)
        for c, j, m in self._usable(n):
            valid[c] = True
            pose[c] = (m.x_m, m.y_m, m.theta_rad)
            u[c] = (m.v_applied_m_s, m.w_applied_rad_s)
            coop[c] = j != 0 and not m.flags & _NO_CONTROL
        u = u.astype(np.float32).astype(np.float64)  # as the wire carries commands
        q = safety.point_velocity(pose, u, self.ell)
        return pose[None], q[None], coop[None], valid[None]

    def _quiet(self, ts: TickState, u: Sequence[float], d: Sequence[float]) -> bool:
        """Whether no other vehicle can constrain this tick's command u + d̂ (the module
        docstring: a sufficient test, in floats; False means "call the QP")."""
        ell = self.ell
        x, y, th = ts.pose
        lx, ly = x + ell * math.cos(th), y + ell * math.sin(th)
        if self.model == "unicycle":
            qi = math.hypot(u[0] + d[0], ell * (u[1] + d[1]))
        else:  # the lateral's expected velocity is 0 (core.safety)
            qi = abs(u[0] + d[0])
        r2_full, rng2 = self._radius**2, self.params.range_m**2
        for c, j, m in self._usable(ts.n):
            r2 = r2_full - self._dz[c] ** 2
            if r2 <= 0.0:
                continue
            ox = m.x_m + ell * math.cos(m.theta_rad) - lx
            oy = m.y_m + ell * math.sin(m.theta_rad) - ly
            dist2 = ox * ox + oy * oy
            if rng2 > 0.0 and dist2 >= rng2:
                continue
            h = dist2 - r2
            if h <= 0.0:
                return False
            share = 0.5
            qj = 0.0
            if j == 0 or m.flags & _NO_CONTROL:
                share = 1.0
                qj = math.hypot(m.v_applied_m_s, ell * m.w_applied_rad_s)
            if (
                2.0 * self._dt * math.sqrt(dist2) * (qi + qj) * (1.0 + 1e-6)
                >= share * self._gamma * h
            ):
                return False
        return True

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
        if math.isinf(params.u_max[0]) and math.isinf(params.u_max[1]):
            ua, dh = out.u_applied.tolist(), out.d_hat.tolist()
            if all(sep._quiet(ts, ua[r], dh[r]) for r, (sep, ts) in enumerate(pairs)):
                return Separation._unchanged(pairs, st, out, t0)
        views = [(*sep._view(ts.n), sep.dz) for sep, ts in pairs]
        # members see different numbers of others (their altitude bands): padded with
        # vehicles that are not there (valid False: empty rows of the QP, no bit changes)
        kmax = max(v[0].shape[1] for v in views)
        cat = [np.concatenate([_pad(v[i], kmax) for v in views]) for i in range(5)]
        others = (cat[0], cat[1], cat[2], cat[3], cat[4])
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

    @staticmethod
    def _unchanged(
        pairs: list[tuple[Separation, TickState]],
        st: controller.ControllerState,
        out: controller.Output,
        t0: float,
    ) -> tuple[controller.ControllerState, controller.Output]:
        """What ``safety.apply`` does where nothing changes: the learner still pauses within a
        horizon of the last intervention (``controller.forget_transition``)."""
        recent = [
            r for r, (sep, ts) in enumerate(pairs) if ts.k - sep.last_active_k <= sep.quiet_ticks
        ]
        if recent:
            st = controller.forget_transition(st, np.array(recent))
        share = (time.perf_counter() - t0) / len(pairs)
        for sep, ts in pairs:
            sep.summary.ticks += 1
            sep.summary.cost_s += share
            ts.safety_du, ts.safety_code = 0.0, 0
        return st, out

    def summary_dict(self) -> dict:
        """The counters for ``agent<I>.json``, with r."""
        return {"radius_m": self.params.min_separation_m, **asdict(self.summary)}


def _pad(a: np.ndarray, k: int) -> np.ndarray:
    """(1, K, ...) -> (1, k, ...) with zeros (False) after the K real entries."""
    if a.shape[1] == k:
        return a
    return np.concatenate([a, np.zeros((1, k - a.shape[1], *a.shape[2:]), a.dtype)], axis=1)


def _constraining(sc: Scenario, agent_id: int, model: str) -> set[int]:
    """The other vehicles that can ever constrain agent ``agent_id``: those whose altitude
    (the scenario's layers) is less than R away from its own (``core.safety``: a pair with
    Δz² ≥ R² never is). Leaving the others out changes no bit of the QP: they would enter it
    as empty rows after every real one."""
    alt = sc.altitudes()
    big_r = safety.point_radius(sc.safety, model)
    dz = [float(alt[agent_id] - a) for a in alt]
    return {j for j in range(sc.n + 1) if j != agent_id and big_r * big_r - dz[j] * dz[j] > 0.0}


def watch_set(sc: Scenario, agent_id: int) -> frozenset[int]:
    """The agents whose states agent ``agent_id`` needs beyond its in-neighbours': every
    other vehicle of the swarm that can constrain it (``_constraining``: within R in
    altitude) for a follower running the layer, none otherwise."""
    if not sc.safety.enabled or agent_id == 0:
        return frozenset()
    model = "holonomic" if sc.vehicle.frame == "multicopter" else "unicycle"
    nbrs = {j for j, _ in sc.graph.in_neighbours(agent_id)}
    return frozenset(_constraining(sc, agent_id, model) - nbrs)


__all__ = ["CHANGED", "INFEASIBLE", "Separation", "SeparationSummary", "watch_set"]
