"""``Agent``: one vehicle, one controller, neighbour state over a Transport, and the phases
of its tick (docs/design.md §2).

Per tick: read own state from the vehicle → publish it → wait for the in-neighbours' states
of this tick (lock-step) or take the newest (real time) → ``controller.step`` (alone, or as a
row of its process's batch: ``scheduler``) → velocity + yaw-rate setpoint stamped for the
tick → log. The leader (agent 0) flies the scenario's leader command and publishes its state.

Neighbour data older than ``swarm.max_neighbour_age_s`` (simulated time, by tick stamps) is
treated as missing: its weight is 0 this tick, and the tick's log row counts it. With no
usable neighbour at all the agent holds (nominal command 0, wind still compensated) and says
so in its flags. Nothing here imports sitl_sim: the same code flies a real autopilot.
"""

from __future__ import annotations

import collections
import threading
from pathlib import Path

import numpy as np

from swarm_ctl.agent import lifecycle
from swarm_ctl.agent.base import AgentError, Tuning, agent_logger, tick_of
from swarm_ctl.agent.events import control_changed
from swarm_ctl.agent.flown import observe_flown
from swarm_ctl.agent.liveness import Liveness
from swarm_ctl.agent.neighbours import NeighbourInputs
from swarm_ctl.agent.records import AgentSummary, Records, view_report
from swarm_ctl.agent.separation import Separation
from swarm_ctl.agent.state import Command, TickInput, TickState
from swarm_ctl.config import Scenario, controller_params
from swarm_ctl.core import controller
from swarm_ctl.core.consensus import formation_frame
from swarm_ctl.link.common import VehicleSample
from swarm_ctl.vehicle_link import VehicleLink
from transports import Flags, StateMsg, Transport

_HOLD = {flag: np.array([flag]) for flag in (False, True)}  # Inputs.hold, read-only
for _h in _HOLD.values():
    _h.flags.writeable = False
_ROWS = tuple(np.array([r]) for r in range(64))  # one row's index array, made once
for _r in _ROWS:
    _r.flags.writeable = False


class Agent:
    """One agent: what it knows of its vehicle, neighbours and controller, and the phases of
    its tick.

    Flown by ``scheduler.fly([agent, ...])`` (``fly([agent])`` alone). ``tuning`` holds the timing constants, the clock
    and the controller step (tests inject theirs); the set-up and teardown are
    ``lifecycle``'s, the recovery of a silent vehicle ``recovery``'s, the reports of a vehicle
    leaving velocity control or breaching its geofence ``events``'. With ``rejoin`` (a
    restarted agent) the vehicle may already be in the air: the link resumes it, the agent
    restores its last weight checkpoint if there is one (else it re-learns from the initial
    weights), appends to its log, and joins at the current tick instead of the common
    start."""

    def __init__(
        self,
        sc: Scenario,
        agent_id: int,
        link: VehicleLink,
        transport: Transport,
        *,
        realtime: bool = False,
        log_dir: Path | None = None,
        stop: threading.Event | None = None,
        rejoin: bool = False,
        tuning: Tuning | None = None,
    ) -> None:
        if not 0 <= agent_id <= sc.n:
            raise AgentError(f"--id {agent_id}: must be 0 (leader) .. {sc.n}")
        self.sc = sc
        self.id = agent_id
        self.link = link
        self.tr = transport
        self.realtime = realtime
        self.stop = stop or threading.Event()
        self.rejoin = rejoin
        self.tuning = tuning = tuning or Tuning()
        self.clock = tuning.clock
        self.log = agent_logger(agent_id)
        self.summary = AgentSummary(agent_id)
        self.records = Records(agent_id, log_dir)
        self.liveness = Liveness(agent_id, sc.graph, transport, self.log)
        self.params = controller_params(sc, wire_float32=True)  # MAVLink rounds commands
        self.nbrs = sc.graph.in_neighbours(agent_id) if agent_id > 0 else []
        self.age_limit_ticks = max(1, round(sc.swarm.max_neighbour_age_s / sc.dt_s))
        self.start_tick = round(sc.swarm.start_s / sc.dt_s)  # the swarm's common k = 0
        self.delta = sc.formation.offset_array(sc.n)  # formation offsets δ (m), leader's 0
        self.dx, self.dy = (float(d) for d in self.delta[agent_id][:2])  # its own δ
        # [formation] frame = "leader": δ is turned every tick (gather), θ less its slot
        # heading φ; self.dx, self.dy then hold this tick's turned δ (world frame)
        self.turn = sc.formation.frame == "leader"
        self.offset = (self.dx, self.dy)  # δ as configured (leader frame when turning)
        self.phis = [float(p) for p in sc.formation.heading_array(sc.n, sc.leader_command)]
        self.phi = self.phis[agent_id]
        self.epoch = 0  # vehicle lives seen (0; +1 after every reconnect to a restarted vehicle)
        self.lost_mode: str | None = None  # the vehicle's mode while out of velocity control
        # the initial weights (w_c, w_a) and those the run starts from (a checkpoint on
        # --rejoin), set before the first tick (lifecycle.prepare)
        self.w0: tuple[np.ndarray, np.ndarray] | None = None
        self.w_start: tuple[np.ndarray, np.ndarray] | None = None
        # the view report goes out whether or not a viewer listens, and nothing reads it
        # back: a lock-step run is the same with and without a viewer attached
        self._view_put = transport.put_aux if transport.supports_aux else None
        # a remote publish the transport keeps off the tick (transports.local.SplitTransport)
        self._flush_state = transport.flush_deferred if transport.defers_publish else None
        self._view_every = max(1, round(tuning.view_period_s / sc.dt_s))
        self._checkpoint_ticks = tuning.checkpoint_ticks
        self._update_liveness = self.liveness.update
        # per in-neighbour: id, weight a_ij, its formation offset δ_j (floats)
        table = [(j, a, tuple(float(d) for d in self.delta[j])) for j, a in self.nbrs]
        self._neighbours = NeighbourInputs(
            table,
            transport,
            dt_s=sc.dt_s,
            age_limit_ticks=self.age_limit_ticks,
            wait_s=sc.swarm.neighbour_wait_s,
            realtime=realtime,
            clock=self.clock,
            waits=self.records.nbr_waits,
        )
        if self.turn and agent_id > 0:
            idx, _, _ = sc.graph.neighbour_table()
            row = sc.graph.reference_table()[agent_id - 1]
            self._neighbours.turn = (int(idx[agent_id - 1][row == 1.0][0]), self.phis)
        self._inputs = self._neighbours.inputs
        self.nbr_follower = np.array([[j != 0 for j, _ in self.nbrs]], dtype=bool)
        self.nbr_follower.flags.writeable = False
        u0, w0 = sc.leader_command
        self._leader_u: Command = (float(u0), float(w0))
        oc = sc.swarm.observer_command
        self.reported = agent_id > 0 and (oc == "reported" or (oc == "auto" and realtime))
        self.summary.observer_reported = self.reported
        # the last commands sent, newest first (observer_command "reported": match_sent)
        self.sent: collections.deque[tuple[float, ...]] = collections.deque(maxlen=8)
        self._steps = sc.steps
        # the separation layer (followers, [safety] on): on the command after each step
        self.separation: Separation | None = None
        if sc.safety.enabled and agent_id > 0:
            self.separation = Separation(sc, agent_id, transport)

    # ------------------------------------------------------------------ life cycle
    def wait_for_start(self, *, exact: bool | None = None) -> VehicleSample | None:
        """The sample of the start tick (``lifecycle.wait_for_start``)."""
        return lifecycle.wait_for_start(self, exact=exact)

    # ------------------------------------------------------------------ tick phases
    def begin_tick(self, ts: TickState) -> None:
        """Phase 1 of a tick: the sample's tick, the vehicle's mode, this agent's state
        published (before anyone of the process waits for a neighbour: lock-step)."""
        s = ts.s
        ts.n = n = tick_of(s.time_boot_ms, self.sc.dt_s)
        ts.k = k = n - self.start_tick  # k counts from the swarm's common start
        ts.pose = (s.x_m, s.y_m, s.theta_rad)
        ts.flags = Flags.LEADER if self.id == 0 else Flags.NONE
        lost = self.link.control_lost()
        if lost != self.lost_mode:
            ts.detach()
            ts.st = control_changed(self, lost, k * self.sc.dt_s, ts.st, ts.pose)
        ts.lost = lost
        if lost is not None:
            ts.flags |= Flags.NO_CONTROL  # said at once: its neighbours must not follow it
            ts.detach()  # no step this tick
        self.tr.publish(
            StateMsg(
                self.id,
                n,
                k * self.sc.dt_s,
                s.x_m,
                s.y_m,
                s.theta_rad,
                ts.u_last[0],
                ts.u_last[1],
                ts.u_nom_last[0],
                ts.u_nom_last[1],
                int(ts.flags),
            )
        )

    def gather(self, ts: TickState) -> None:
        """Phase 2: the in-neighbours' states of this tick → this tick's controller inputs
        (``ts.inp``), or the command itself where no step is taken (leader, no control)."""
        ts.n_missing, ts.max_age, ts.ages_txt, ts.inp, ts.out = 0, 0.0, "", None, None
        if ts.lost is not None:
            # the autopilot flies its own mode (a hover, a landing): our command is not flown,
            # so nothing is observed or learned; zero setpoints keep PX4's OFFBOARD stream
            # alive for an operator who switches back
            ts.flags |= Flags.HOLDING
            self.summary.uncontrolled_ticks += 1
            ts.u_app = ts.u_nom = (0.0, 0.0)
            return
        if self.id == 0:
            ts.u_app = ts.u_nom = self._leader_u
            return
        s = ts.s
        if self.turn:  # X − R(ψ) δ, θ − φ (consensus.leader_frame_poses, in floats)
            world = (s.x_m, s.y_m, s.theta_rad)
            (
                pose_f,
                (self.dx, self.dy),
                nbr_pose,
                nbr_u,
                w,
                ts.n_missing,
                ts.max_age,
                ts.ages_txt,
            ) = self._neighbours.inputs_turned(world, self.offset, self.phi, ts.n)
        else:  # the controller sees X − δ (consensus.formation_frame, in floats)
            pose_f = (s.x_m - self.dx, s.y_m - self.dy, s.theta_rad)
            nbr_pose, nbr_u, w, ts.n_missing, ts.max_age, ts.ages_txt = self._inputs(pose_f, ts.n)
        if ts.st is None and ts.batch is None:
            assert self.w0 is not None, "lifecycle.prepare sets the initial weights"
            ts.st = controller.init_state(np.array([self.id]), np.array([pose_f]), *self.w0)
            if self.w_start is not self.w0:
                ts.st = controller.restart(ts.st, weights=self.w_start)
        if self._update_liveness(ts.k):
            ts.n_missing = len(self.nbrs)  # cut off: chasing stale data is worse than holding
        # nobody to follow: the core holds (u_nom = 0, still rejecting the wind)
        ts.inp = TickInput(pose_f, nbr_pose, nbr_u, w, ts.n_missing == len(self.nbrs))

    def step_inputs(self, inp: TickInput) -> controller.Inputs:
        """This tick's inputs ``inp`` (``gather``'s floats) as a batch of one."""
        pose_f, nbr_pose, nbr_u, w, hold = inp
        k = len(w)
        return controller.Inputs(
            pose=np.array([pose_f]),
            nbr_pose=np.array(nbr_pose, dtype=float).reshape(1, k, 3),
            nbr_u=np.array(nbr_u, dtype=float).reshape(1, k, 2),
            nbr_weight=np.array([w], dtype=float).reshape(1, k),
            nbr_follower=self.nbr_follower,
            hold=_HOLD[hold],
        )

    def send(self, ts: TickState) -> None:
        """Phase 4 (after the step): the setpoint sent, its latency taken."""
        out, r = ts.out, ts.row
        if out is not None:
            held = out.held
            if held is not None and held[r]:
                ts.flags |= Flags.HOLDING
                self.summary.hold_ticks += 1
            ts.u_nom, ts.u_app = out.u_nominal[r].tolist(), out.u_applied[r].tolist()
            if out.u_lateral is not None:  # a multicopter's lateral compensation
                self.link.send_velocity(
                    ts.u_app[0], ts.u_app[1], ts.s.time_boot_ms, out.u_lateral[r].item()
                )
                ts.latency = self.clock() - ts.s.received_s
                return
        self.link.send_velocity(ts.u_app[0], ts.u_app[1], ts.s.time_boot_ms)
        ts.latency = self.clock() - ts.s.received_s

    def record(self, ts: TickState) -> None:
        """Phase 5 (every setpoint of the process sent: in lock-step this runs while the SITL
        integrates the tick): the tick logged and counted; sets ``ts.done`` after the
        scenario's last tick."""
        if self._flush_state is not None:
            self._flush_state()
        sc, k, r, out, rec = self.sc, ts.k, ts.row, ts.out, self.records
        u_app, latency = ts.u_app, ts.latency
        rec.lat.append(latency)
        rec.ages.append(ts.max_age)
        if ts.n_missing:
            self.summary.missing_neighbour_ticks += 1
        ts.u_last, ts.u_nom_last = u_app, ts.u_nom
        if self.reported:
            self.sent.appendleft(tuple(u_app))
        if rec.log is not None:
            rec.log_tick(ts, k * sc.dt_s, (self.dx, self.dy), self.epoch)
        if self._view_put is not None and k % self._view_every == 0:
            self._view_put(
                "view", view_report(ts.n, k * sc.dt_s, out, r, ts.ages_txt, ts.flags, self.summary)
            )
        self.summary.steps += 1
        last = k >= self._steps - 1
        # every checkpoint_ticks, each agent at a tick of its own (agents of one process
        # saving at the same tick cost a real-time tick: docs/scale.md), and the last
        # (metrics.json reads it)
        if (ts.st is not None or ts.batch is not None) and (
            (k - self.id) % self._checkpoint_ticks == 0 or last
        ):
            rec.save_weights(ts.state())
        if last:
            ts.done = True

    def take_next(self, ts: TickState, nxt: VehicleSample) -> None:
        """Phase 6's end: the next sample ``nxt`` taken: what the vehicle flew observed
        ("reported"), the ticks it skipped counted and not learned across."""
        if self.reported and ts.inp is not None and ts.lost is None:
            observe_flown(self, ts, nxt)
        gap = tick_of(nxt.time_boot_ms, self.sc.dt_s) - ts.n
        if gap > 1:
            self.summary.missed_ticks += gap - 1
            if ts.inp is not None and ts.lost is None:  # a follower that stepped this tick
                self.update_state(ts, controller.forget_transition)
                self.summary.gaps_not_learned += 1
        ts.s = nxt

    def update_state(self, ts: TickState, fn) -> None:
        """This agent's controller state replaced by ``fn(state, rows)`` (its row of its
        batch, or row 0 of its own state)."""
        if ts.batch is not None:
            r = ts.row
            ts.batch.st = fn(ts.batch.st, _ROWS[r] if r < len(_ROWS) else np.array([r]))
        else:
            ts.st = fn(ts.st, _ROWS[0])

    # ------------------------------------------------------------------ helpers
    def formation_pose(self, pose) -> np.ndarray:
        """(1, 3) the formation-frame pose of a world ``pose`` (x, y m, θ rad) with this
        agent's offset: δ as configured, or (frame = "leader") as turned at the last tick
        with θ less the slot heading φ."""
        if not self.turn:
            return formation_frame(np.array([pose]), self.delta[self.id])
        return np.array([[pose[0] - self.dx, pose[1] - self.dy, pose[2] - self.phi]])
