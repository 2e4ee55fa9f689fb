"""The agent process: one vehicle, one controller, neighbour state over a Transport.

Per tick (docs/design.md §2): read own state from the vehicle → publish it → wait for the
in-neighbours' states of this tick (lock-step) or take the newest (real time) →
``controller.step`` with a batch of one → velocity + yaw-rate setpoint stamped for the tick.
The leader (agent 0) flies the scenario's leader command and publishes its state.

Neighbour data older than ``swarm.max_neighbour_age_s`` (simulated time, by tick stamps) is
treated as missing: its weight is 0 this tick, and the tick's log row counts it. With no
usable neighbour at all the agent holds (nominal command 0, wind still compensated) and says
so in its flags. Nothing here imports sitl_sim: the same code flies a real autopilot.
"""

from __future__ import annotations

import collections
import json
import math
import os
import resource
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm_ctl.config import Scenario, controller_params, initial_weights
from swarm_ctl.core import controller, step_one
from swarm_ctl.core.consensus import formation_frame
from swarm_ctl.logio import CsvLog
from swarm_ctl.vehicle_link import LinkError, VehicleLink
from transports import Flags, StateMsg, Transport

AGENT_LOG_COLUMNS = (
    "tick", "k", "t_s", "x", "y", "theta", "v", "w", "v_nom", "w_nom", "x_hat", "y_hat",
    "theta_hat", "d1_hat", "d2_hat", "e_x", "e_y", "e_theta", "J_hat", "wc_norm", "wa_norm",
    "n_missing", "max_nbr_age_s", "latency_s", "flags", "guard", "nbr_ages_s", "epoch",
)  # fmt: skip


# the row format of AGENT_LOG_COLUMNS (floats %r: round-trip exact)
AGENT_LOG_FMT = "%d,%d," + "%r," * 19 + "%d,%r,%r,%d,%d,%s,%d"


_NO_ESTIMATE = (math.nan,) * 11  # the leader's log row has no controller estimates
_NO_CONTROL = int(Flags.NO_CONTROL)
_HOLD = {flag: np.array([flag]) for flag in (False, True)}  # Inputs.hold, read-only
for _h in _HOLD.values():
    _h.flags.writeable = False


class AgentError(RuntimeError):
    """A failure the agent cannot fly through (no vehicle, not ready by the start time...)."""


class _StoppedInSetup(Exception):
    """Ctrl-C / SIGTERM arrived during the setup (between two of its steps)."""


@dataclass
class AgentSummary:
    """What one agent run did (written as JSON beside its log)."""

    agent_id: int
    steps: int = 0
    start_tick: int = -1
    missing_neighbour_ticks: int = 0
    hold_ticks: int = 0
    uncontrolled_ticks: int = 0  # ticks the vehicle was out of velocity control (its own mode)
    missed_ticks: int = 0
    sample_timeouts: int = 0
    # real time with process-mates: samples later than LATE_SAMPLE_S, waited for beside the loop
    late_samples: int = 0
    reconnects: int = 0
    latency_p50_s: float = math.nan
    latency_p99_s: float = math.nan
    age_p50_s: float = math.nan
    age_p99_s: float = math.nan
    # lock-step: wall time a tick waited for its in-neighbours' states of that tick (part of
    # the latency above: the transport's hand-off from the neighbours' publish to this loop)
    nbr_wait_p50_s: float = math.nan
    nbr_wait_p99_s: float = math.nan
    setup_s: float = math.nan
    loop_s: float = math.nan
    loop_cpu_s: float = math.nan
    # the process's CPU time (user + system, all threads) and voluntary context switches in
    # the loop, divided by the agents it flies (``agents_in_process``)
    loop_wakeups: int = -1
    agents_in_process: int = 1
    gaps_not_learned: int = 0  # steps followed by skipped samples: nothing learned across
    # swarm.observer_command "reported" (followers): the observer predicts with the command
    # the autopilot reports it flew. Samples whose flown command was not the one predicted
    # with (amended), samples skipped by a late agent and observed only, and samples that
    # came without a report (predicted with the command sent)
    observer_reported: bool = False
    flown_amended: int = 0
    skipped_observed: int = 0
    flown_unreported: int = 0


def setup_retries(vehicles: int) -> int:
    """Command re-sends during setup for a fleet of ``vehicles`` (leader included): 3, plus
    one per two vehicles beyond four. Measured: with 16 vehicles setting up at once on 2 cores
    an ack can take more than 4 attempts of 1 s."""
    return 3 + max(0, vehicles - 4) // 2


def tick_of(time_boot_ms: int, dt_s: float) -> int:
    """The SITL tick index of a stamp (time_boot_ms = round(n · T · 1000))."""
    return round(time_boot_ms / (1000.0 * dt_s))


VIEW_PERIOD_S = 0.1  # the view report's period (simulated time): 10 Hz
CHECKPOINT_TICKS = 200  # an agent saves its learned weights every this many ticks
# real time, agents sharing a process: how long the loop waits for one agent's next sample
# before it leaves that agent to wait in a thread of its own (its vehicle late or gone) and
# flies the others on. Longer than a busy machine's scheduling delays (a late agent leaves its
# process's batch for good), far shorter than swarm.sample_timeout_s, which the mates would
# otherwise wait through tick after tick
LATE_SAMPLE_S = 0.05


def view_report(tick: int, t_s: float, out, r: int, ages_txt: str, flags: int, summary) -> bytes:
    """The decimated report for monitors (``swarm/<id>/agent/<i>/view``, JSON): time, consensus
    error e (m, m, rad), INESO estimate d̂ (m/s, rad/s), weight norms, Ĵ (row ``r`` of the
    controller's output), every in-neighbour's data age (s, null if never heard), missed and
    holding ticks so far."""
    msg: dict = {"tick": tick, "t_s": t_s, "flags": int(flags), "missed": summary.missed_ticks,
                 "hold": summary.hold_ticks}  # fmt: skip
    if out is not None:
        msg.update(e=[float(v) for v in out.e[r]], d_hat=[float(v) for v in out.d_hat[r]],
                   wc_norm=float(out.wc_norm[r]), wa_norm=float(out.wa_norm[r]),
                   J_hat=float(out.j_hat[r]), guard=int(out.guard[r]))  # fmt: skip
    ages = {}
    for part in filter(None, ages_txt.split(";")):
        j, _, age = part.partition(":")
        ages[j] = None if age == "-" else float(age)
    msg["ages"] = ages
    return json.dumps(msg).encode()


class Agent:
    """One agent's control loop; ``run()`` blocks until the scenario's duration has flown."""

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
    ) -> None:
        if not 0 <= agent_id <= sc.n:
            raise AgentError(f"--id {agent_id}: must be 0 (leader) .. {sc.n}")
        self.sc = sc
        self.id = agent_id
        self.link = link
        self.tr = transport
        self.realtime = realtime
        self.stop = stop or threading.Event()
        self.log_dir = log_dir
        self.summary = AgentSummary(agent_id)
        self.params = controller_params(sc, wire_float32=True)  # MAVLink rounds commands
        self.nbrs = sc.graph.in_neighbours(agent_id) if agent_id > 0 else []
        self.age_limit_ticks = max(1, round(sc.swarm.max_neighbour_age_s / sc.dt_s))
        self.rejoin = rejoin
        self.start_tick = round(sc.swarm.start_s / sc.dt_s)  # the swarm's common k = 0
        self._seen_alive: set[int] = set()
        self._dead: frozenset[int] = frozenset()
        self._liveness_seen: int | None = None
        self.cut_off = False  # no path to the leader left
        self.delta = sc.formation.offset_array(sc.n)  # formation offsets δ (m), leader's 0
        self.epoch = 0  # vehicle lives seen (0; +1 after every reconnect to a restarted vehicle)
        self._lost_mode: str | None = None  # the vehicle's mode while out of velocity control
        # the view report goes out whether or not a viewer listens, and nothing reads it
        # back: a lock-step run is the same with and without a viewer attached
        self._view_put = transport.put_aux if transport.supports_aux else None
        # a remote publish the transport keeps off the tick (transports.local.SplitTransport)
        self._flush_state = transport.flush_deferred if transport.defers_publish else None
        self._view_every = max(1, round(VIEW_PERIOD_S / sc.dt_s))
        # per in-neighbour: id, weight a_ij, its formation offset δ_j (floats)
        self._nbr_table = [(j, a, tuple(float(d) for d in self.delta[j])) for j, a in self.nbrs]
        self._nbr_waits: list[float] = []  # lock-step: s waited for the neighbours, per tick
        self._nbr_follower = np.array([[j != 0 for j, _ in self.nbrs]], dtype=bool)
        self._nbr_follower.flags.writeable = False
        self._leader_u = tuple(float(u) for u in sc.leader_command)
        oc = sc.swarm.observer_command
        self.reported = agent_id > 0 and (oc == "reported" or (oc == "auto" and realtime))
        self.summary.observer_reported = self.reported
        self._steps = sc.steps

    def checkpoint_path(self) -> Path | None:
        """Where this agent keeps its latest learned weights (restored on --rejoin)."""
        return None if self.log_dir is None else self.log_dir / f"agent{self.id}.weights.npz"

    def _save_weights(self, st) -> None:
        path = self.checkpoint_path()
        if path is None or st is None:
            return
        tmp = path.with_suffix(".part.npz")
        np.savez(tmp, w_c=st.learner.w_c, w_a=st.learner.w_a, k=st.k)
        os.replace(tmp, path)  # a crash leaves the previous checkpoint or this one, whole

    def _restored_weights(self):
        path = self.checkpoint_path()
        if not self.rejoin or path is None or not path.exists():
            return None
        with np.load(path) as z:
            return z["w_c"], z["w_a"]

    def _update_liveness(self, k: int) -> None:
        """Track which agents of the swarm have gone (seen alive, then lost) and whether this
        agent still has a path to the leader through the live ones, from tick ``k`` on (said
        with the tick: a log read later cannot tell it otherwise). Cheap when nothing changed
        (the transport's ``liveness_version``, where it has one)."""
        version = self.tr.liveness_version
        if version == self._liveness_seen:
            return
        self._liveness_seen = version
        alive = self.tr.alive_agents()
        self._seen_alive |= alive
        dead = frozenset(self._seen_alive - alive - {self.id})
        if dead == self._dead:
            return
        self._dead = dead
        cut = self.id > 0 and self.id in self.sc.graph.unreachable(removed=dead)
        gone = sorted(dead)
        if cut and not self.cut_off:
            print(f"agent {self.id}: no path to the leader at k = {k} (gone: {gone}); holding",
                  flush=True)  # fmt: skip
        elif self.cut_off and not cut:
            print(f"agent {self.id}: path to the leader restored at k = {k} (gone: {gone})",
                  flush=True)  # fmt: skip
        elif gone:
            print(f"agent {self.id}: agents {gone} gone at k = {k}; a path to the leader remains",
                  flush=True)  # fmt: skip
        self.cut_off = cut

    # ------------------------------------------------------------------ setup
    def ready_path(self) -> Path | None:
        """The file this agent creates once its neighbours are alive and before it talks to
        its vehicle (the launcher starts the SITL when every agent has one: a fleet set up in
        parallel on few cores must not let the SITL's setup clock run ahead of slow agents)."""
        return None if self.log_dir is None else self.log_dir / f"agent{self.id}.ready"

    def setup_rate_hz(self) -> float:
        """The telemetry rate during setup: about 20 Hz, on a grid that contains the start
        tick (a stream's samples fall on multiples of its interval, and the start tick's
        sample must come whatever the rate when the clock reaches it)."""
        m_max = max(1, int(0.05 / self.sc.dt_s))
        m = next(m for m in range(m_max, 0, -1) if self.start_tick % m == 0)
        return 1.0 / (m * self.sc.dt_s)

    def _setup_step(self, name: str, fn, t0: float):
        """Run one setup step; a failure names the agent, its vehicle and the step. A stop
        request is honoured between steps (the step under way finishes first)."""
        if self.stop.is_set():
            raise _StoppedInSetup(name)
        try:
            return fn()
        except (LinkError, AgentError) as exc:
            raise AgentError(
                f"agent {self.id} (vehicle sysid {self.id + 1}): setup step '{name}' failed "
                f"{time.monotonic() - t0:.1f} s into the setup: {exc}"
            ) from exc

    def setup(self) -> None:
        """Wait for the neighbours, connect, stream at the control rate, hover at altitude.

        Every vehicle of the fleet sets up at once on the same cores, so the command retries
        scale with the fleet (``setup_retries``); each step's failure names the step."""
        sw = self.sc.swarm
        t0 = time.monotonic()
        self.link.retries = max(self.link.retries, setup_retries(self.sc.n + 1))
        ids = [j for j, _ in self.nbrs]
        if ids:
            alive = self.tr.wait_for_peers(ids, timeout_s=sw.setup_timeout_s)
            missing = sorted(set(ids) - alive)
            if missing:
                raise AgentError(
                    f"agent {self.id}: setup step 'wait for the neighbours': neighbours "
                    f"{missing} never came alive within swarm.setup_timeout_s = "
                    f"{sw.setup_timeout_s:g} s"
                )
        ready = self.ready_path()
        if ready is not None:
            ready.touch()
        alt = self.sc.altitude_of(self.id)  # its formation layer
        self._setup_step("connect", lambda: self.link.connect(timeout_s=sw.setup_timeout_s), t0)
        # the climb is watched at a low rate: N vehicles streaming at the control rate while
        # the SITL runs the setup faster than real time would swamp the cores
        self._setup_step(
            "request streams", lambda: self.link.request_streams(self.setup_rate_hz()), t0
        )
        self._setup_step(
            f"take off to {alt:g} m",
            lambda: self.link.prepare(alt, timeout_s=sw.setup_timeout_s),
            t0,
        )
        self._setup_step(
            "control-rate streams",
            lambda: self.link.request_streams(1.0 / self.sc.dt_s, aux=False, targets=self.reported),
            t0,
        )
        self.summary.setup_s = time.monotonic() - t0

    def wait_for_start(self, *, exact: bool | None = None):
        """The sample of the start tick (simulated time swarm.start_s).

        ``exact`` (default: in lock-step) requires the start tick itself, which the SITL's
        start barrier holds the clock at; without it (real time, or a restarted SITL, which
        runs free without a barrier) the first sample at or after the start is taken."""
        if exact is None:
            exact = not self.realtime
        start_ms = round(self.sc.swarm.start_s * 1000.0)
        s = None
        deadline = time.monotonic() + self.sc.swarm.setup_timeout_s
        while True:
            if self.stop.is_set():
                return None
            s = self.link.next_sample(None if s is None else s.time_boot_ms, 1.0)
            if s is not None and s.time_boot_ms >= start_ms:
                break
            if time.monotonic() > deadline:
                raise AgentError(f"agent {self.id}: no telemetry reached t = {start_ms} ms")
        if exact and s.time_boot_ms != start_ms:
            raise AgentError(
                f"agent {self.id}: ready only at t = {s.time_boot_ms} ms, after the swarm's "
                f"start time swarm.start_s = {self.sc.swarm.start_s} s; raise swarm.start_s"
            )
        return s

    def _stand_down(self) -> None:
        """Stopped before the swarm's start (Ctrl-C / SIGTERM during the setup or at the start
        barrier): leave the lock-step contract, so that the SITL's clock no longer waits for
        this vehicle at the barrier and its landing can be flown, then land if it is armed."""
        if self.link.autopilot is None:  # never connected: nothing to release
            return
        try:
            if not self.realtime:
                self.link.set_param("SIM_LOCKSTEP", 0)  # its reply also refreshes the heartbeat
            if self.link.autopilot.armed:
                self.link.land()
                print(f"agent {self.id}: stopped during the setup: landing", flush=True)
        except Exception as exc:  # the vehicle may be gone; nothing else to save here
            print(f"agent {self.id}: stand-down failed: {exc}", flush=True)

    # ------------------------------------------------------------------ loop
    def run(self) -> AgentSummary:
        """Set up, fly the scenario for its duration, hold, land (``fly`` with this agent
        alone).

        With ``rejoin`` (a restarted agent) the vehicle may already be in the air: the link
        resumes it, the agent restores its last weight checkpoint if there is one (else it
        re-learns from the initial weights), appends to its log, and joins at the current tick
        instead of the common start."""
        return fly([self])[0]

    def _prepare(self) -> _TickState | None:
        """Everything before the first tick: the setup, the start barrier, the initial
        weights, velocity control, the log; None if stopped before the start (stood down)."""
        try:
            self.setup()
        except _StoppedInSetup:
            self._stand_down()
            return None
        # the receiver's clock for the transport's future-stamp guard: no neighbour state
        # stamped implausibly far ahead of the swarm's start (forged) is stored from now on
        self.tr.set_clock(self.start_tick)
        if self.rejoin:
            s = self.link.next_sample(None, self.sc.swarm.sample_timeout_s)
            if s is None:
                raise AgentError(f"agent {self.id}: no telemetry after reconnecting")
            self.tr.set_clock(max(self.start_tick, tick_of(s.time_boot_ms, self.sc.dt_s)))
            if tick_of(s.time_boot_ms, self.sc.dt_s) < self.start_tick:
                s = self.wait_for_start()
        else:
            s = self.wait_for_start()
        if s is None:
            self._stand_down()
            return None
        if self.id > 0:  # the Riccati initialisation takes tens of ms: not inside the first tick
            pose0 = np.array([[s.x_m, s.y_m, s.theta_rad]])
            self._w0 = initial_weights(self.sc, np.array([self.id]), pose0[:, 2])
            restored = self._restored_weights()
            self._w_start = self._w0 if restored is None else restored
            if restored is not None:
                print(
                    f"agent {self.id}: restored weights from {self.checkpoint_path()}", flush=True
                )
        self.link.begin_velocity_control()
        if self.rejoin:  # the clock ran on while the vehicle was handed over: fly the newest
            s = self.link.latest_sample() or s
        log = None
        if self.log_dir is not None:
            log = CsvLog(self.log_dir / f"agent{self.id}.csv", AGENT_LOG_COLUMNS,
                         append=self.rejoin, fmt=AGENT_LOG_FMT)  # fmt: skip
        ts = _TickState(s=s, log=log, dx=float(self.delta[self.id][0]),
                        dy=float(self.delta[self.id][1]))  # fmt: skip
        self.summary.start_tick = self.start_tick
        # a restarted agent's neighbours see it alive from here on and wait for its states
        self.tr.announce()
        return ts

    def _finish(self, ts: _TickState) -> None:
        """After the loop: close the log, hold, land. The vehicle may be gone (the log is
        what matters now); a refused hold must not skip the landing (the link does not
        re-send to a vehicle silent for swarm.sample_timeout_s, so a dead one costs little)."""
        if ts.log is not None:
            ts.log.close()
        for name, step in (("hold", self.link.hold), ("land", self.link.land)):
            try:
                step()
            except Exception as exc:
                print(f"agent {self.id}: {name} failed: {exc}", flush=True)

    def _detach(self, ts: _TickState) -> None:
        """Take this agent's controller state out of its process's batch (it is about to be
        restarted, or it skips a step the others take); it is stepped alone from now on."""
        if ts.batch is not None:
            ts.st = ts.batch.remove(ts)

    def _state(self, ts: _TickState):
        """This agent's controller state as a batch of one (a view of its batch's row)."""
        return ts.st if ts.batch is None else ts.batch.row_state(ts)

    def _begin_tick(self, ts: _TickState) -> None:
        """Phase 1 of a tick: the sample's tick, the vehicle's mode, this agent's state
        published (before anyone of the process waits for a neighbour: lock-step)."""
        s = ts.s
        ts.n = n = tick_of(s.time_boot_ms, self.sc.dt_s)
        ts.k = k = n - self.start_tick  # k counts from the swarm's common start
        ts.pose = (s.x_m, s.y_m, s.theta_rad)
        ts.flags = Flags.LEADER if self.id == 0 else Flags.NONE
        lost = self.link.control_lost()
        if lost != self._lost_mode:
            self._detach(ts)
            ts.st = self._control_changed(lost, k * self.sc.dt_s, ts.st, ts.pose)
        ts.lost = lost
        if lost is not None:
            ts.flags |= Flags.NO_CONTROL  # said at once: its neighbours must not follow it
            self._detach(ts)  # no step this tick
        self.tr.publish(
            StateMsg(self.id, n, k * self.sc.dt_s, s.x_m, s.y_m, s.theta_rad,
                     ts.u_last[0], ts.u_last[1], ts.u_nom_last[0], ts.u_nom_last[1],
                     int(ts.flags))
        )  # fmt: skip

    def _gather(self, ts: _TickState) -> None:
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
        # the controller sees X − δ (consensus.formation_frame, in floats)
        pose_f = (s.x_m - ts.dx, s.y_m - ts.dy, s.theta_rad)
        nbr_pose, nbr_u, w, ts.n_missing, ts.max_age, ts.ages_txt = self._inputs(pose_f, ts.n)
        if ts.st is None and ts.batch is None:
            ts.st = controller.init_state(np.array([self.id]), np.array([pose_f]), *self._w0)
            if self._w_start is not self._w0:
                ts.st = controller.restart(ts.st, weights=self._w_start)
        self._update_liveness(ts.k)
        if self.cut_off:
            ts.n_missing = len(self.nbrs)  # chasing stale data is worse than holding
        # nobody to follow: the core holds (u_nom = 0, still rejecting the wind)
        ts.inp = (pose_f, nbr_pose, nbr_u, w, ts.n_missing == len(self.nbrs))

    def _step_inputs(self, ts: _TickState) -> controller.Inputs:
        """This tick's inputs as a batch of one (``_gather``'s floats as arrays)."""
        pose_f, nbr_pose, nbr_u, w, hold = ts.inp
        k = len(w)
        return controller.Inputs(
            pose=np.array([pose_f]),
            nbr_pose=np.array(nbr_pose, dtype=float).reshape(1, k, 3),
            nbr_u=np.array(nbr_u, dtype=float).reshape(1, k, 2),
            nbr_weight=np.array([w], dtype=float).reshape(1, k),
            nbr_follower=self._nbr_follower,
            hold=_HOLD[hold],
        )

    def _send(self, ts: _TickState) -> None:
        """Phase 4 (after the step): the setpoint sent, its latency taken."""
        out, r = ts.out, ts.row
        if out is not None:
            if out.held[r]:
                ts.flags |= Flags.HOLDING
                self.summary.hold_ticks += 1
            ts.u_nom, ts.u_app = out.u_nominal[r].tolist(), out.u_applied[r].tolist()
        self.link.send_velocity(ts.u_app[0], ts.u_app[1], ts.s.time_boot_ms)
        ts.latency = time.monotonic() - ts.s.received_s

    def _record(self, ts: _TickState) -> None:
        """Phase 5 (every setpoint of the process sent: in lock-step this runs while the SITL
        integrates the tick): the tick logged and counted; sets ``ts.done`` after the
        scenario's last tick."""
        if self._flush_state is not None:
            self._flush_state()
        sc, k, r, out = self.sc, ts.k, ts.row, ts.out
        u_app, latency = ts.u_app, ts.latency
        ts.lat.append(latency)
        ts.ages.append(ts.max_age)
        if ts.n_missing:
            self.summary.missing_neighbour_ticks += 1
        ts.u_last, ts.u_nom_last = u_app, ts.u_nom
        if self.reported:
            ts.sent.appendleft(tuple(u_app))
        if ts.log is not None:
            ts.log.row(self._row(ts.n, k, k * sc.dt_s, ts.pose, u_app, ts.u_nom, out, r,
                                 ts.n_missing, ts.max_age, latency, int(ts.flags), ts.ages_txt,
                                 (ts.dx, ts.dy), self.epoch))  # fmt: skip
        if self._view_put is not None and k % self._view_every == 0:
            self._view_put("view", view_report(ts.n, k * sc.dt_s, out, r, ts.ages_txt, ts.flags,
                                               self.summary))  # fmt: skip
        self.summary.steps += 1
        last = k >= self._steps - 1
        # every CHECKPOINT_TICKS, each agent at a tick of its own (agents of one process saving
        # at the same tick cost a real-time tick: 8 of them missed it every 1 s), and the last
        # (metrics.json reads it)
        if (ts.st is not None or ts.batch is not None) and (
            (k - self.id) % CHECKPOINT_TICKS == 0 or last
        ):
            self._save_weights(self._state(ts))
        if last:
            ts.done = True

    def _advance(self, ts: _TickState, mates: bool = False) -> None:
        """Phase 6: the next tick's sample (after every agent of the process has sent its
        setpoint: in lock-step the SITL's clock waits for all of them); a silent or rebooted
        vehicle is recovered here. Sets ``ts.done`` if it cannot go on.

        With ``mates`` (other agents share this process's loop) the recovery runs in a thread
        of its own (``ts.recovering`` until it is back), so that the mates fly on meanwhile
        instead of waiting through the reconnect and set-up; in real time so does the wait for
        a sample later than ``LATE_SAMPLE_S`` (``_late_wait``)."""
        sc = self.sc
        s, n = ts.s, ts.n
        resets = self.link.stats["time_reset"]
        # the SITL holds the clock at the common start until every vehicle has answered
        # it: on a busy machine the slowest agent's setup, not a silent vehicle
        wait_s = sc.swarm.setup_timeout_s if n == self.start_tick else sc.swarm.sample_timeout_s
        # real time with mates: a late vehicle waits beside the loop, not in it
        aside = mates and self.realtime and n != self.start_tick and wait_s > LATE_SAMPLE_S
        nxt = self.link.next_sample(s.time_boot_ms, LATE_SAMPLE_S if aside else wait_s)
        if self.link.stats["time_reset"] != resets:  # the vehicle rebooted: its clock restarted
            nxt = None
        elif nxt is None and aside:
            self.summary.late_samples += 1
            self._detach(ts)  # in the loop's thread: the batch is the loop's
            self._aside(ts, "late", lambda: self._late_wait(ts, s, wait_s - LATE_SAMPLE_S))
            return
        if nxt is None:
            self._detach(ts)
            if not mates:
                self._timed_out(ts, s)
                return
            self._aside(ts, "recover", lambda: self._timed_out(ts, s))
            return
        self._take_next(ts, nxt)

    def _timed_out(self, ts: _TickState, last) -> None:
        """No sample within ``swarm.sample_timeout_s`` after ``last`` (or the vehicle
        rebooted): counted, the vehicle recovered, the agent rejoined or done."""
        self.summary.sample_timeouts += 1
        self._rejoin(ts, self._recover(last))

    def _aside(self, ts: _TickState, what: str, fn) -> None:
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

        threading.Thread(target=run, name=f"agent{self.id}-{what}", daemon=True).start()

    def _take_next(self, ts: _TickState, nxt) -> None:
        """The next sample ``nxt`` taken: what the vehicle flew observed ("reported"), the
        ticks it skipped counted and not learned across."""
        if self.reported and ts.inp is not None and ts.lost is None:
            self._observe_flown(ts, nxt)
        gap = tick_of(nxt.time_boot_ms, self.sc.dt_s) - ts.n
        if gap > 1:
            self.summary.missed_ticks += gap - 1
            if ts.inp is not None and ts.lost is None:  # a follower that stepped this tick
                self._update_state(ts, controller.forget_transition)
                self.summary.gaps_not_learned += 1
        ts.s = nxt

    def _late_wait(self, ts: _TickState, last, wait_s: float) -> None:
        """Real time, with mates (``_aside``): the rest of the wait for a late vehicle's next
        sample. The sample in time: the agent flies on from it (the ticks between missed);
        none within ``swarm.sample_timeout_s`` in all, or a rebooted vehicle: ``_recover``."""
        resets = self.link.stats["time_reset"]
        nxt = self.link.next_sample(last.time_boot_ms, wait_s)
        if nxt is None or self.link.stats["time_reset"] != resets:
            self._timed_out(ts, last)
        else:
            self._take_next(ts, nxt)

    def _rejoin(self, ts: _TickState, nxt) -> None:
        """After ``_recover``: fly on from its sample ``nxt`` in a new epoch (what was learned
        kept, the observer afresh), or end (``ts.done``) if it returned None."""
        if nxt is None:
            ts.done = True
            return
        self.epoch += 1  # a new clock: no missed ticks to count
        ts.u_last, ts.u_nom_last = (0.0, 0.0), (0.0, 0.0)
        if ts.st is not None:  # keep what was learned; the observer starts afresh
            pose1 = np.array([[nxt.x_m, nxt.y_m, nxt.theta_rad]])
            pose1 = formation_frame(pose1, self.delta[self.id])
            ts.st = controller.restart(ts.st, pose=pose1, keep_learner=True)
        ts.s = nxt

    def _observe_flown(self, ts: _TickState, nxt) -> None:
        """swarm.observer_command "reported", after a step: the observer told what the
        vehicle flew up to sample ``nxt``. For every sample since this tick's (those a late
        agent skipped, then ``nxt``) the command the autopilot reports in force over the step
        ending there replaces the one the observer predicted with (``controller.amend_command``;
        a report that renders a command this agent sent, to float32, is taken as that
        command's exact value), and each skipped sample is observed (``controller.observe``)
        with the last command sent, so that no motion the observer did not predict is taken
        for wind. A sample without a report keeps the command sent."""
        sent = ts.sent
        u_last = tuple(ts.u_last)
        pairs = self.link.flown_commands(ts.s.time_boot_ms, nxt)
        last = len(pairs) - 1
        for i, (smp, reported) in enumerate(pairs):
            if reported is None:
                self.summary.flown_unreported += 1
            else:
                flown = _match_sent(reported, sent)
                if flown != u_last:
                    du = np.array([[flown[0] - u_last[0], flown[1] - u_last[1]]])
                    self._update_state(ts, lambda st, rows, du=du: controller.amend_command(
                        st, rows, du, self.params))  # fmt: skip
                    self.summary.flown_amended += 1
            if i < last:  # a sample the agent had no time to step
                pose = np.array([[smp.x_m - ts.dx, smp.y_m - ts.dy, smp.theta_rad]])
                u = np.array([u_last])
                self._update_state(ts, lambda st, rows, pose=pose, u=u: controller.observe(
                    st, rows, pose, u, self.params))  # fmt: skip
                self.summary.skipped_observed += 1

    def _update_state(self, ts: _TickState, fn) -> None:
        """This agent's controller state replaced by ``fn(state, rows)`` (its row of its
        batch, or row 0 of its own state)."""
        if ts.batch is not None:
            r = ts.row
            ts.batch.st = fn(ts.batch.st, _ROWS[r] if r < len(_ROWS) else np.array([r]))
        else:
            ts.st = fn(ts.st, _ROWS[0])

    def _close_loop(self, ts: _TickState, loop_s: float, cpu_s: float, wakeups: int) -> None:
        """After the last tick: the loop's figures, and the lock-step contract's last wait."""
        self.summary.loop_s = loop_s
        self.summary.loop_cpu_s = cpu_s
        self.summary.loop_wakeups = wakeups
        if not self.stop.is_set():
            # the last command is integrated once the tick after it is stamped: only then may
            # the mode change (a hold arriving before the last tick is integrated would make
            # that tick a hover, depending on how fast the other agents answer)
            self.link.next_sample(ts.s.time_boot_ms, self.sc.swarm.sample_timeout_s)
        if ts.lat:
            self.summary.latency_p50_s = float(np.percentile(ts.lat, 50))
            self.summary.latency_p99_s = float(np.percentile(ts.lat, 99))
            self.summary.age_p50_s = float(np.percentile(ts.ages, 50))
            self.summary.age_p99_s = float(np.percentile(ts.ages, 99))
        if self._nbr_waits:
            self.summary.nbr_wait_p50_s = float(np.percentile(self._nbr_waits, 50))
            self.summary.nbr_wait_p99_s = float(np.percentile(self._nbr_waits, 99))

    def _control_changed(self, lost: str | None, t_s: float, st, pose):
        """Report the vehicle leaving (``lost`` = its mode) or re-entering velocity control;
        on re-entry the observer starts afresh at the current pose (what it estimated before
        is stale) and the learned weights are kept. Returns the controller state."""
        want = self.link.velocity_mode()
        if lost is not None:
            print(f"agent {self.id}: vehicle sysid {self.id + 1} left {want} (now {lost}) at "
                  f"t = {t_s:.2f} s: not flying the consensus command; observer and learner "
                  f"frozen until it is back in {want}", flush=True)  # fmt: skip
        else:
            print(f"agent {self.id}: vehicle sysid {self.id + 1} back in {want} at "
                  f"t = {t_s:.2f} s: flying on (observer restarted, learned weights kept)",
                  flush=True)  # fmt: skip
            if st is not None:
                pose_f = formation_frame(np.array([pose]), self.delta[self.id])
                st = controller.restart(st, pose=pose_f, keep_learner=True)
        self._lost_mode = lost
        return st

    def _recover(self, last):
        """The vehicle went silent (autopilot reboot, SITL restart): wait for its heartbeat,
        set it up again, and return the first sample to fly on (None if stopped)."""
        sw = self.sc.swarm
        print(f"agent {self.id}: vehicle silent for {sw.sample_timeout_s} s or rebooted after "
              f"t = {last.time_boot_ms} ms; waiting for the vehicle to come back", flush=True)  # fmt: skip
        deadline = time.monotonic() + sw.setup_timeout_s
        while not self.stop.is_set():
            try:
                self.link.reconnect(timeout_s=max(0.1, min(5.0, deadline - time.monotonic())))
                break
            except Exception as exc:
                if time.monotonic() > deadline:
                    raise AgentError(f"agent {self.id}: vehicle lost: {exc}") from exc
        else:
            return None
        self.summary.reconnects += 1
        self.link.request_streams(1.0 / self.sc.dt_s, targets=self.reported)
        self.link.prepare(self.sc.altitude_of(self.id), timeout_s=sw.setup_timeout_s)
        s = self.link.next_sample(None, sw.sample_timeout_s)
        if s is not None and tick_of(s.time_boot_ms, self.sc.dt_s) < self.start_tick:
            # a restarted SITL runs its clock from 0 again, free (the launcher turns its start
            # barrier off): the agent joins at the first sample past the swarm's start
            s = self.wait_for_start(exact=False)
        if s is None:
            return None
        self.link.begin_velocity_control()
        s = self.link.latest_sample() or s  # the clock may have run on during the hand-over
        print(f"agent {self.id}: vehicle back at t = {s.time_boot_ms} ms; flying on", flush=True)
        return s

    def _inputs(self, pose: tuple, n: int) -> tuple[list, list, list, int, float, str]:
        """Controller inputs (floats) from the neighbours' newest states: each in-neighbour's
        formation-frame pose, last nominal command and weight; stale ones get weight 0 (at
        the agent's own formation-frame ``pose``, a harmless placeholder).

        Also returns the number missing, the largest age used and every in-neighbour's age
        ("j:age_s" joined by ";", age = own tick time − the neighbour's tick time, "j:-" if
        never heard from)."""
        sc, dt = self.sc, self.sc.dt_s
        if self.realtime:
            got = {j: r.msg for j, r in self.tr.latest().items()}
        else:
            t0 = time.monotonic()
            got = self.tr.wait_for_tick(n, sc.swarm.neighbour_wait_s)
            self._nbr_waits.append(time.monotonic() - t0)
        nbr_pose, nbr_u, w = [], [], []
        missing, max_age = 0, 0.0
        ages = []
        for j, a, (djx, djy) in self._nbr_table:
            m = got.get(j)
            ages.append(f"{j}:-" if m is None else f"{j}:{(n - m.tick) * dt:.3f}")
            if (
                m is None
                or n - m.tick >= self.age_limit_ticks
                or m.tick > n + self.age_limit_ticks
                or m.flags & _NO_CONTROL
            ):  # a vehicle in its autopilot's mode: not consensus
                missing += 1
                if m is not None:
                    max_age = max(max_age, (n - m.tick) * dt)
                nbr_pose.append(pose)  # harmless placeholder, weight 0
                nbr_u.append((0.0, 0.0))
                w.append(0.0)
                continue
            max_age = max(max_age, (n - m.tick) * dt)
            # X_j − δ_j (consensus.formation_frame, in floats)
            nbr_pose.append((m.x_m - djx, m.y_m - djy, m.theta_rad))
            nbr_u.append((m.v_nominal_m_s, m.w_nominal_rad_s))
            w.append(a)
        return nbr_pose, nbr_u, w, missing, max_age, ";".join(ages)

    @staticmethod
    def _row(n, k, t_s, pose, u_app, u_nom, out, r, n_missing, max_age, latency, flags, ages,
             delta, epoch) -> tuple:  # fmt: skip
        """One log row (AGENT_LOG_COLUMNS) from Python floats (%r of a numpy scalar differs);
        the estimates from row ``r`` of the controller's output."""
        if out is None:
            est = _NO_ESTIMATE
            guard = 0
        else:
            xh = out.x_hat[r].tolist()
            # back to the world frame: X̂ + (δx, δy, 0), as the array sum did
            est = (xh[0] + delta[0], xh[1] + delta[1], xh[2] + 0.0, *out.d_hat[r].tolist(),
                   *out.e[r].tolist(), float(out.j_hat[r]), float(out.wc_norm[r]),
                   float(out.wa_norm[r]))  # fmt: skip
            guard = int(out.guard[r])
        return (n, k, float(t_s), float(pose[0]), float(pose[1]), float(pose[2]),
                float(u_app[0]), float(u_app[1]), float(u_nom[0]), float(u_nom[1]), *est,
                n_missing, float(max_age), float(latency), flags, guard, ages, epoch)  # fmt: skip


@dataclass
class _TickState:
    """One agent's loop variables, carried between the phases of a tick."""

    s: object  # the vehicle sample of this tick (LinkSample)
    log: CsvLog | None
    dx: float = 0.0  # own formation offset δ (m)
    dy: float = 0.0
    n: int = 0  # SITL tick
    k: int = 0  # ticks since the common start
    pose: tuple = ()
    flags: int = 0
    lost: str | None = None
    u_last: tuple = (0.0, 0.0)  # last applied command (floats: the tick works in Python floats)
    u_nom_last: tuple = (0.0, 0.0)
    u_app: tuple = (0.0, 0.0)
    u_nom: tuple = (0.0, 0.0)
    st: controller.ControllerState | None = None  # stepped alone (None: in a batch, or unborn)
    batch: _Batch | None = None
    row: int = 0  # its row in ``batch`` and in ``out``
    # this tick's step, if it takes one: (own pose, in-neighbours' poses, their nominal
    # commands, weights (floats, formation frame), hold)
    inp: tuple | None = None
    out: controller.Output | None = None
    n_missing: int = 0
    max_age: float = 0.0
    ages_txt: str = ""
    latency: float = 0.0  # s from the sample's arrival to the setpoint's send
    done: bool = False
    recovering: bool = False  # its vehicle recovered or waited for in a thread of its own (_aside)
    error: BaseException | None = None  # what ended that thread, for the loop to raise
    lat: list = field(default_factory=list)
    ages: list = field(default_factory=list)
    # the last commands sent, newest first (swarm.observer_command "reported": _match_sent)
    sent: collections.deque = field(default_factory=lambda: collections.deque(maxlen=8))


class _Batch:
    """Followers of one process stepped with one ``controller.step`` call: their states are
    the rows of one batch, stacked once (not every tick). Rows never mix, so each agent gets
    the numbers it would get alone (tests/core/test_step_one.py)."""

    def row_state(self, ts: _TickState) -> controller.ControllerState:
        return controller.select(self.st, slice(ts.row, ts.row + 1))

    def remove(self, ts: _TickState) -> controller.ControllerState:
        """Take ``ts``'s row out (it goes on alone); returns its state."""
        alone = self.row_state(ts)
        self.members.pop(ts.row)
        keep = [m.row for m in self.members]
        self.st = controller.select(self.st, np.array(keep)) if keep else None
        for r, m in enumerate(self.members):
            m.row = r
        ts.batch, ts.row = None, 0
        self._follower.pop(id(ts), None)
        return alone

    def __init__(self, members: list[_TickState], nbr_follower: list[np.ndarray]) -> None:
        self.members = list(members)
        self.st = controller.stack([m.st for m in self.members])
        for r, m in enumerate(self.members):
            m.batch, m.row, m.st = self, r, None
        # each member's in-neighbours' follower flags, as the floats of its inputs
        self._follower = {id(m): f[0].tolist() for m, f in zip(members, nbr_follower, strict=True)}

    def inputs(self) -> controller.Inputs:
        """The members' inputs of this tick as one batch, built from their floats at once."""
        rows = []
        for m in self.members:
            pose_f, nbr_pose, nbr_u, w, hold = m.inp
            rows.append((pose_f, nbr_pose, nbr_u, w, self._follower[id(m)], hold))
        return controller.batch_inputs(rows)

    def step(self, params: controller.ControllerParams) -> None:
        self.st, out = controller.step(self.st, self.inputs(), params)
        for m in self.members:
            m.out = out


_ROWS = tuple(np.array([r]) for r in range(64))  # one row's index array, made once
for _r in _ROWS:
    _r.flags.writeable = False

# a reported setpoint renders a command we sent if every component agrees this closely: the
# float32 wire and a north/east rotation and back (≈ 1e-7 relative) stay far inside, two
# commands a real difference apart (a late tick's change) far outside
_MATCH_ABS, _MATCH_REL = 1e-5, 1e-5


def _match_sent(reported: tuple[float, float], sent) -> tuple[float, float]:
    """The command (v, w) the autopilot reports flown, as the exact value of the newest sent
    command it renders (``sent``: newest first), else as reported."""
    rv, rw = reported
    for c in sent:
        if abs(c[0] - rv) <= _MATCH_ABS + _MATCH_REL * abs(rv) and abs(
            c[1] - rw
        ) <= _MATCH_ABS + _MATCH_REL * abs(rw):
            return c
    return reported


def _in_threads(agents: list[Agent], fn, *, fail_all: bool) -> list:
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

    threads = [threading.Thread(target=run, args=(i,), name=f"agent{a.id}", daemon=True)
               for i, a in enumerate(agents)]  # fmt: skip
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    if errors and fail_all:
        for a, ts in zip(agents, results, strict=True):
            if ts is not None:
                a._finish(ts)
        raise errors[0]
    for exc in errors:
        print(f"agents: {exc}", flush=True)
    return results


def fly(agents: list[Agent]) -> list[AgentSummary]:
    """Set up and fly ``agents`` (one, or several sharing this process) until the scenario's
    duration has flown; hold and land; returns their summaries in order.

    Set-ups run in a thread per agent. The loop runs in this thread, every tick phase by
    phase over the agents: all publish their state, all gather their neighbours', each
    setpoint sent as soon as it is computed (the leader's and any without a step first, then
    the followers' batch, or each follower stepped alone), all log the tick, all take their
    next sample. In lock-step no agent waits for a neighbour before every agent of the process
    has published, nor for a sample before all have sent their setpoints. In real time each
    agent begins on its newest sample."""
    if len(agents) == 1:
        ticks = [agents[0]._prepare()]
    else:
        ticks = _in_threads(agents, Agent._prepare, fail_all=True)
    live = [(a, ts) for a, ts in zip(agents, ticks, strict=True) if ts is not None]
    try:
        _loop(live, len(agents))
    finally:
        if len(live) == 1:
            live[0][0]._finish(live[0][1])
        elif live:
            by_id = {a.id: ts for a, ts in live}
            _in_threads([a for a, _ in live], lambda a: a._finish(by_id[a.id]), fail_all=False)
    return [a.summary for a in agents]


# fewer followers than this in one process are stepped one by one: one ``step_one`` (Python
# floats) takes ~200 µs here, a numpy ``step_batch`` 600-750 µs whatever its size up to 16
# (``python bench/bench_core.py --batch``), so a batch pays from four followers on
BATCH_MIN_FOLLOWERS = 4


def _loop(live: list[tuple[Agent, _TickState]], in_process: int) -> None:
    if not live:
        return
    params = live[0][0].params
    followers = sum(a.id > 0 for a, _ in live)
    batchable = followers >= max(2, BATCH_MIN_FOLLOWERS) and step_one.supported(params)
    batch: _Batch | None = None
    t_loop = time.monotonic()
    ru0 = resource.getrusage(resource.RUSAGE_SELF)
    mates = len(live) > 1
    if live[0][0].realtime:
        # the clock ran on while the agents prepared (set-ups in threads, the first sample
        # waited for by each, the initial weights): each flies its newest sample, not a stale
        # one that would put its first ticks behind (measured: 16 agents of one process began
        # 7-22 ms late and missed ticks until they had caught up)
        for a, ts in live:
            newest = a.link.latest_sample()
            if newest is not None and newest.time_boot_ms > ts.s.time_boot_ms:
                ts.s = newest
    while True:
        for _, ts in live:
            if ts.error is not None:
                raise ts.error
        # an agent whose vehicle is being recovered (in a thread: _advance) rejoins when back
        active = [(a, ts) for a, ts in live
                  if not ts.done and not a.stop.is_set() and not ts.recovering]  # fmt: skip
        if not active:
            if any(ts.recovering and not ts.done for _, ts in live):
                time.sleep(0.01)  # every agent left is recovering: wait for one to be back
                continue
            break
        for a, ts in active:
            a._begin_tick(ts)
        for a, ts in active:
            a._gather(ts)
        if batch is not None:  # a member that takes no step this tick goes on alone
            stepping = {id(ts) for _, ts in active if ts.inp is not None}
            for a, ts in live:
                if ts.batch is batch and id(ts) not in stepping:
                    a._detach(ts)
        elif batchable:
            lone = [ts for _, ts in active if ts.inp is not None and ts.st is not None]
            if len(lone) > 1 and len({ts.st.k for ts in lone}) == 1:
                by_ts = {id(ts): a for a, ts in active}
                batch = _Batch(lone, [by_ts[id(ts)]._nbr_follower for ts in lone])
        # each setpoint goes out as soon as it exists (a command without a step first, then
        # the batch's, then each lone follower's after its step): in lock-step the SITL
        # parses and applies the first while the later ones are computed
        for a, ts in active:
            if ts.inp is None:
                a._send(ts)
        if batch is not None and batch.members:
            batch.step(params)
            for a, ts in active:
                if ts.batch is batch:
                    a._send(ts)
        for a, ts in active:
            if ts.inp is not None and ts.batch is None:
                ts.st, ts.out = controller.step(ts.st, a._step_inputs(ts), params)
                ts.row = 0
                a._send(ts)
        for a, ts in active:
            a._record(ts)
        for a, ts in active:
            if not ts.done:
                a._advance(ts, mates)
    loop_s = time.monotonic() - t_loop
    ru1 = resource.getrusage(resource.RUSAGE_SELF)
    # the process's CPU and wake-ups, shared evenly by the agents it flies
    cpu = ((ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)) / in_process
    wakeups = (ru1.ru_nvcsw - ru0.ru_nvcsw) // in_process
    for a, ts in live:
        a.summary.agents_in_process = in_process
        a._close_loop(ts, loop_s, cpu, wakeups)
