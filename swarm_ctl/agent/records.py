"""What an agent leaves behind: its summary, its per-tick log rows, the decimated view report
for monitors and its weight checkpoints.

Log rows are Python floats formatted ``%r`` (round-trip exact; a numpy scalar's ``%r``
differs), in the paper's world frame (x east m, y north m, θ rad ccw from east).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from swarm_ctl.agent.state import TickState
from swarm_ctl.core import controller
from swarm_ctl.logio import CsvLog

AGENT_LOG_COLUMNS = (
    "tick", "k", "t_s", "x", "y", "theta", "v", "w", "v_nom", "w_nom", "x_hat", "y_hat",
    "theta_hat", "d1_hat", "d2_hat", "e_x", "e_y", "e_theta", "J_hat", "wc_norm", "wa_norm",
    "n_missing", "max_nbr_age_s", "latency_s", "flags", "guard", "nbr_ages_s", "epoch",
    "safety", "safety_du",
)  # fmt: skip

# the row format of AGENT_LOG_COLUMNS (floats %r: round-trip exact); ``safety``: the
# separation layer's outcome bits (1 changed the command, 2 infeasible), ``safety_du`` ‖Δu‖
AGENT_LOG_FMT = "%d,%d," + "%r," * 19 + "%d,%r,%r,%d,%d,%s,%d,%d,%r"

_NO_ESTIMATE = (math.nan,) * 11  # the leader's log row has no controller estimates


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
    # real time with process-mates: samples later than Tuning.late_sample_s, waited for
    # beside the loop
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
    # the autopilot's geofence breaches: {"t_s" (from the start), "x_m", "y_m" (paper frame),
    # "text" (its STATUSTEXT), "mode" (the mode its action switched to, None: none seen)}
    geofence_breaches: list[dict] = field(default_factory=list)


def log_row(
    n, k, t_s, pose, u_app, u_nom, out, r, n_missing, max_age, latency, flags, ages, delta, epoch,
    safety_code=0, safety_du=0.0,
) -> tuple:  # fmt: skip
    """One log row (AGENT_LOG_COLUMNS) from Python floats; the estimates from row ``r`` of
    the controller's output (None: the leader, or no step this tick), X̂ back in the world
    frame by the agent's formation offset ``delta`` (m)."""
    est: tuple[float, ...]
    if out is None:
        est = _NO_ESTIMATE
        guard = 0
    else:
        xh = out.x_hat[r].tolist()
        # back to the world frame: X̂ + (δx, δy, 0), as the array sum did
        est = (
            xh[0] + delta[0],
            xh[1] + delta[1],
            xh[2] + 0.0,
            *out.d_hat[r].tolist(),
            *out.e[r].tolist(),
            float(out.j_hat[r]),
            float(out.wc_norm[r]),
            float(out.wa_norm[r]),
        )
        guard = int(out.guard[r])
    return (
        n,
        k,
        float(t_s),
        float(pose[0]),
        float(pose[1]),
        float(pose[2]),
        float(u_app[0]),
        float(u_app[1]),
        float(u_nom[0]),
        float(u_nom[1]),
        *est,
        n_missing,
        float(max_age),
        float(latency),
        flags,
        guard,
        ages,
        epoch,
        safety_code,
        float(safety_du),
    )


def view_report(tick: int, t_s: float, out, r: int, ages_txt: str, flags: int, summary) -> bytes:
    """The decimated report for monitors (``swarm/<id>/agent/<i>/view``, JSON): time, consensus
    error e (m, m, rad), INESO estimate d̂ (m/s, rad/s), weight norms, Ĵ (row ``r`` of the
    controller's output), every in-neighbour's data age (s, null if never heard), missed and
    holding ticks so far."""
    msg: dict = {
        "tick": tick,
        "t_s": t_s,
        "flags": int(flags),
        "missed": summary.missed_ticks,
        "hold": summary.hold_ticks,
    }
    if out is not None:
        msg.update(
            e=[float(v) for v in out.e[r]],
            d_hat=[float(v) for v in out.d_hat[r]],
            wc_norm=float(out.wc_norm[r]),
            wa_norm=float(out.wa_norm[r]),
            J_hat=float(out.j_hat[r]),
            guard=int(out.guard[r]),
        )
    ages: dict[str, float | None] = {}
    for part in filter(None, ages_txt.split(";")):
        j, _, age = part.partition(":")
        ages[j] = None if age == "-" else float(age)
    msg["ages"] = ages
    return json.dumps(msg).encode()


class Records:
    """One agent's files in its run folder (none without one) and the per-tick samples its
    summary's percentiles come from."""

    def __init__(self, agent_id: int, log_dir: Path | None) -> None:
        self.agent_id = agent_id
        self.log_dir = log_dir
        self.log: CsvLog | None = None
        self.lat: list[float] = []  # s from each sample's arrival to its setpoint's send
        self.ages: list[float] = []  # the largest in-neighbour age used, per tick (s)
        self.nbr_waits: list[float] = []  # lock-step: s waited for the neighbours, per tick

    def checkpoint_path(self) -> Path | None:
        """Where this agent keeps its latest learned weights (restored on --rejoin)."""
        return None if self.log_dir is None else self.log_dir / f"agent{self.agent_id}.weights.npz"

    def ready_path(self) -> Path | None:
        """The file the agent creates once its neighbours are alive and before it talks to its
        vehicle (the launcher starts the SITL when every agent has one: a fleet set up in
        parallel on few cores must not let the SITL's setup clock run ahead of slow agents)."""
        return None if self.log_dir is None else self.log_dir / f"agent{self.agent_id}.ready"

    def save_weights(self, st: controller.ControllerState | None) -> None:
        path = self.checkpoint_path()
        if path is None or st is None:
            return
        tmp = path.with_suffix(".part.npz")
        np.savez(tmp, w_c=st.learner.w_c, w_a=st.learner.w_a, k=st.k)
        os.replace(tmp, path)  # a crash leaves the previous checkpoint or this one, whole

    def restored_weights(self) -> tuple[np.ndarray, np.ndarray] | None:
        """The last checkpoint's (w_c, w_a), or None if there is none."""
        path = self.checkpoint_path()
        if path is None or not path.exists():
            return None
        with np.load(path) as z:
            return z["w_c"], z["w_a"]

    def open_log(self, append: bool) -> None:
        if self.log_dir is not None:
            self.log = CsvLog(
                self.log_dir / f"agent{self.agent_id}.csv",
                AGENT_LOG_COLUMNS,
                append=append,
                fmt=AGENT_LOG_FMT,
            )

    def log_tick(self, ts: TickState, t_s: float, delta: tuple[float, float], epoch: int) -> None:
        """Tick ``ts``'s row (at ``t_s`` s since the common start) in the log, if there is one."""
        if self.log is not None:
            self.log.row(
                log_row(
                    ts.n,
                    ts.k,
                    t_s,
                    ts.pose,
                    ts.u_app,
                    ts.u_nom,
                    ts.out,
                    ts.row,
                    ts.n_missing,
                    ts.max_age,
                    ts.latency,
                    int(ts.flags),
                    ts.ages_txt,
                    delta,
                    epoch,
                    ts.safety_code,
                    ts.safety_du,
                )
            )

    def close_log(self) -> None:
        if self.log is not None:
            self.log.close()

    def summarize(self, summary: AgentSummary) -> None:
        """The latency, age and neighbour-wait percentiles into ``summary``."""
        if self.lat:
            summary.latency_p50_s = float(np.percentile(self.lat, 50))
            summary.latency_p99_s = float(np.percentile(self.lat, 99))
            summary.age_p50_s = float(np.percentile(self.ages, 50))
            summary.age_p99_s = float(np.percentile(self.ages, 99))
        if self.nbr_waits:
            summary.nbr_wait_p50_s = float(np.percentile(self.nbr_waits, 50))
            summary.nbr_wait_p99_s = float(np.percentile(self.nbr_waits, 99))
