"""The in-process reference simulation: leader and followers stepped in one process.

All followers of all trials form one batch for ``swarm_ctl.core.controller.step``; the plant
is ``swarm_common.vehicle.step`` (the SITL's own model) with the scenario's wind. Agent 0 is the
leader. With ``wire_float32`` the measurements and the vehicle commands are rounded as MAVLink
rounds them (``swarm_common.frames.wire_pose`` / ``wire_command``), which is what the launched
swarm sees; the neighbour transport carries float64.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from swarm_common import multicopter, vehicle
from swarm_common.autopilot_limits import resolve_limits
from swarm_common.frames import wire_command, wire_pose
from swarm_common.wind import Wind
from swarm_ctl.config import Scenario, controller_params, initial_weights
from swarm_ctl.core import controller, learning, safety
from swarm_ctl.core.consensus import formation_frame, leader_frame_poses, rotate_offsets
from swarm_ctl.core.step_one_floats import make

_add = np.add.reduce  # what ndarray.sum calls: the same sums, without its Python layer

REFERENCE_FRAMES = ("unicycle", "multicopter")  # the vehicle frames ``simulate`` models

__all__ = [
    "REFERENCE_FRAMES",
    "Progress",
    "SimResult",
    "controller_params",
    "initial_weights",
    "simulate",
]


@dataclass
class SimResult:
    """Recorded run. Shapes: S steps, M trials, n followers; agent axis n+1 has the leader at 0.

    t_s (S,); pose (S, M, n+1, 3) true X(k); u (S, M, n+1, 2) command applied to the vehicle
    (before the disturbance); d (S, M, n+1, 2) disturbance (0 for the leader); x_hat, d_hat,
    e (S, M, n, ·); u_nom (S, M, n, 2); j_hat, wc_norm, wa_norm (S, M, n);
    diverged_step (M,): first step with a non-finite value, −1 if none; loop_s: wall time of the
    stepping loop alone (loop_cpu_s: its CPU time, what a loaded machine does not inflate). u_ff (S, M, n, 2): the feed-forward part of u_nom; wc_dist, wa_dist
    (S, M, n): relative distance ‖W − W*‖/‖W*‖ of the critic and actor weights to the discounted
    Riccati weights of the linearised model (learning.initial_policy("riccati", …)).
    """

    scenario: Scenario
    t_s: np.ndarray
    pose: np.ndarray
    u: np.ndarray
    d: np.ndarray
    x_hat: np.ndarray
    d_hat: np.ndarray
    e: np.ndarray
    u_nom: np.ndarray
    j_hat: np.ndarray
    wc_norm: np.ndarray
    wa_norm: np.ndarray
    diverged_step: np.ndarray
    loop_s: float
    final_w_c: np.ndarray
    final_w_a: np.ndarray
    guard_count: np.ndarray | None = None  # (M, n) numerical-guard resets per follower
    first_guard_step: np.ndarray | None = None  # (M, n) first step the guard fired, −1 never
    u_ff: np.ndarray | None = None
    wc_dist: np.ndarray | None = None
    wa_dist: np.ndarray | None = None
    alt_m: np.ndarray | None = None  # (S, M, n+1) altitude (m); None: the scenario's layers
    # the separation layer ([safety], docs/safety.md), None when off: (S, M, n) per tick and
    # follower, whether it changed the command, ‖Δu‖ (v m/s, w rad/s), no command met every
    # condition; safety_s: wall time spent in it (s)
    safety_active: np.ndarray | None = None
    safety_du: np.ndarray | None = None
    safety_infeasible: np.ndarray | None = None
    safety_s: float = 0.0
    loop_cpu_s: float = float("nan")  # CPU time of this thread in the stepping loop (s)


class Progress:
    """A stderr progress bar (tqdm) that appears only once a run has taken more than a second.

    ``label`` names what runs (each of reproduce's configurations has its own)."""

    def __init__(self, total: int, label: str, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.total, self.done = total, 0
        self.bar = tqdm(total=total, desc=label, disable=not enabled, delay=1.0, unit="step",
                        file=sys.stderr, mininterval=0.2, dynamic_ncols=True, leave=True)  # fmt: skip

    def update(self, done: int) -> None:
        """Move the bar to ``done`` steps."""
        self.bar.update(done - self.done)
        self.done = done

    def close(self) -> None:
        """Complete and close the bar."""
        self.update(self.total)
        self.bar.close()


def initial_poses(sc: Scenario, trials: int = 1, randomise: bool = False) -> np.ndarray:
    """(M, n+1, 3) initial poses, leader first; trials after the first are perturbed uniformly
    by ± position_spread_m and ± heading_spread_rad (seeded; the leader is not perturbed)."""
    base = np.array([sc.leader_initial, *sc.follower_initial], dtype=float)
    out = np.repeat(base[None], trials, axis=0)
    if randomise and trials > 1:
        rng = np.random.default_rng(sc.trials.seed)
        tc = sc.trials
        spread = np.array([tc.position_spread_m, tc.position_spread_m, tc.heading_spread_rad])
        out[1:, 1:, :] += rng.uniform(-1.0, 1.0, size=(trials - 1, sc.n, 3)) * spread
    return out


def simulate(
    sc: Scenario,
    poses0: np.ndarray | None = None,
    *,
    steps: int | None = None,
    wire_float32: bool | None = None,
    record: bool = True,
    progress: bool | str = False,
) -> SimResult:
    """Run the scenario for ``steps`` (default duration/T) from poses0 (M, n+1, 3).

    Every trial is an independent copy of the swarm; all their followers are one batch. The
    plant is the SITL's for the scenario's ``vehicle.frame``: the paper's unicycle
    (``swarm_common.vehicle``, wind d in the input channels) or the multicopter
    (``swarm_common.multicopter``: the command (v, w) flown as a body-forward velocity and yaw
    rate setpoint, wind as air velocity; d records that air velocity, east and north m/s).
    ``progress``: show a bar (True: labelled with the scenario's name; a string: that label).
    """
    if poses0 is None:
        poses0 = initial_poses(sc)
    poses0 = np.asarray(poses0, dtype=float)
    m, na = poses0.shape[0], sc.n + 1
    n = sc.n
    steps = sc.steps if steps is None else steps
    wire = sc.wire_float32 if wire_float32 is None else wire_float32
    params = controller_params(sc, wire)
    dt = sc.dt_s

    # flat agent index: trial * (n+1) + id
    base = np.arange(m)[:, None] * na
    fol = (base + np.arange(1, na)[None, :]).ravel()  # (M n,)
    lead = base[:, 0]  # (M,)
    idx, w, isf = sc.graph.neighbour_table()
    nbr = (base[:, :, None] + idx[None, :, :]).reshape(m * n, -1)
    nbr_w = np.tile(w, (m, 1))
    nbr_f = np.tile(isf, (m, 1))
    ids = np.tile(np.arange(1, na), m)

    limits = sc.vehicle.limits
    if sc.vehicle.frame == "multicopter":  # what the SITL's multicopter flies: its autopilot's
        limits = resolve_limits(sc.vehicle.personality, limits)  # parameters, scenario's over
    mc_params = multicopter.MulticopterParams.from_limits(limits)
    plant: vehicle.VehicleState | multicopter.MulticopterState
    if sc.vehicle.frame == "multicopter":
        plant = multicopter.initial_state(poses0.reshape(m * na, 3))
    else:
        plant = vehicle.initial_state(poses0.reshape(m * na, 3))
    # vehicle index = agent id (the SITL's vehicle i is agent i; 0 is the windless leader)
    wind = Wind.build(sc.wind, m * n, dt, ids=tuple(int(i) for i in ids))
    meas0 = wire_pose(plant.pose) if wire else plant.pose
    # formation offsets δ of every flat agent (0 for the leaders): the controller sees X − δ
    delta = np.tile(sc.formation.offset_array(n), (m, 1))
    # [formation] frame = "leader": every follower turns δ by its neighbours' mean heading
    turn = sc.formation.frame == "leader"
    phi = np.tile(sc.formation.heading_array(n, sc.leader_command), m)
    ref_w = np.tile(sc.graph.reference_table(), (m, 1)) if turn else nbr_w
    w_c0, w_a0 = initial_weights(sc, ids, meas0[fol, 2])
    if turn:
        own0 = leader_frame_poses(meas0[fol], delta[fol], phi[fol], meas0[nbr], delta[nbr],
                                  phi[nbr], ref_w)[0]  # fmt: skip
    else:
        own0 = formation_frame(meas0, delta)[fol]
    st = controller.init_state(ids, own0, w_c0, w_a0)
    v0, w0 = sc.leader_command
    w_cs, w_as = learning.initial_policy(
        "riccati", sc.graph.gain[ids - 1], v0, w0, meas0[fol, 2], params.learner, dt
    )
    w_cs_n = np.linalg.norm(w_cs, axis=1)
    w_as_n = np.linalg.norm(w_as.reshape(m * n, 6), axis=1)

    u0 = np.array(sc.leader_command, dtype=float)
    u0_app = wire_command(u0[None])[0] if wire else u0
    u_nom_all = np.zeros((m * na, 2))  # last nominal command of every agent (k−1)
    u_all = np.zeros((m * na, 2))
    lat_all = np.zeros(m * na)  # the multicopter's lateral command (m/s, body left)
    d_all = np.zeros((m * na, 2))

    # the separation layer: every follower knows every other vehicle of its trial (the leader
    # does not run the layer: the followers take all of each leader pair's condition)
    sp = sc.safety
    if sp.enabled:
        oth = (base[:, None, :] + np.arange(na)[None, None, :]).repeat(n, 0).reshape(m * n, na)
        oth = oth[oth != fol[:, None]].reshape(m * n, n)  # (M n, n) the others of each follower
        oth_coop = (oth % na) != 0
        alt = np.tile(sc.altitudes(), m)
        oth_dz = alt[fol][:, None] - alt[oth]
        oth_valid = np.ones(oth.shape, dtype=bool)
        model = "holonomic" if sc.vehicle.frame == "multicopter" else "unicycle"
        ell = sp.lookahead_m if model == "unicycle" else 0.0
        # the leader's last applied command, as its state message carries it (0 before its
        # first tick): the followers estimate its velocity from it (agent/separation.py)
        u_lead = np.zeros((m * na, 2))
        last_act = np.full(m * n, -(10**9))  # the last step the layer changed each command
        quiet_ticks = round(sp.horizon_s / dt)
    safety_s = 0.0
    s_rec = steps if record else 1
    rec = {
        "pose": np.empty((s_rec, m * na, 3)),
        "u": np.empty((s_rec, m * na, 2)),
        "d": np.empty((s_rec, m * na, 2)),
        "x_hat": np.empty((s_rec, m * n, 3)),
        "d_hat": np.empty((s_rec, m * n, 2)),
        "e": np.empty((s_rec, m * n, 3)),
        "u_nom": np.empty((s_rec, m * n, 2)),
        "j_hat": np.empty((s_rec, m * n)),
        "wc_norm": np.empty((s_rec, m * n)),
        "wa_norm": np.empty((s_rec, m * n)),
        "u_ff": np.empty((s_rec, m * n, 2)),
        "wc_dist": np.empty((s_rec, m * n)),
        "wa_dist": np.empty((s_rec, m * n)),
    }
    if sp.enabled:
        rec["safety_active"] = np.zeros((s_rec, m * n), dtype=bool)
        rec["safety_du"] = np.zeros((s_rec, m * n))
        rec["safety_infeasible"] = np.zeros((s_rec, m * n), dtype=bool)
    first_guard = np.full(m * n, -1)
    label = progress if isinstance(progress, str) else sc.name
    bar = Progress(steps, label, enabled=bool(progress))
    t0, c0 = time.perf_counter(), time.thread_time()
    with np.errstate(all="ignore"):
        for k in range(steps):
            pose = plant.pose
            seen = wire_pose(pose) if wire else pose
            if turn:
                own_f, nbr_f_pose, psi = leader_frame_poses(
                    seen[fol], delta[fol], phi[fol], seen[nbr], delta[nbr], phi[nbr], ref_w
                )
            else:
                meas = formation_frame(seen, delta)
                own_f, nbr_f_pose = meas[fol], meas[nbr]
            inp = make(  # controller.Inputs without the frozen dataclass's per-field cost
                controller.Inputs,
                pose=own_f,
                nbr_pose=nbr_f_pose,
                nbr_u=u_nom_all[nbr],
                nbr_weight=nbr_w,
                nbr_follower=nbr_f,
                hold=None,
            )
            st, out = controller.step(st, inp, params)
            if out.guard.any():
                first_guard[(first_guard < 0) & out.guard] = k
            u_all[fol] = out.u_applied
            u_all[lead] = u0_app
            if sp.enabled:
                ts = time.perf_counter()
                q_lead = safety.point_velocity(seen, u_lead, ell)  # 0 but for the leaders
                others = (seen[oth], q_lead[oth], oth_coop, oth_valid, oth_dz)
                recent = k - last_act <= quiet_ticks
                st, u_all[fol], sres = safety.apply(
                    st, out, seen[fol], others, sp, params, model, recent
                )
                last_act[sres.active] = k
                u_lead[lead] = u0_app
                if sres.u_lat is not None:  # the multicopter's lateral command, filtered
                    out = replace(out, u_lateral=sres.u_lat)
                safety_s += time.perf_counter() - ts
                r = k if record else 0
                rec["safety_active"][r] = sres.active
                rec["safety_du"][r] = sres.du
                rec["safety_infeasible"][r] = sres.infeasible
            d_all[fol] = wind.at(k)
            r = k if record else 0
            rp = rec["pose"]
            rp[r] = pose
            rec["u"][r] = u_all
            rec["d"][r] = d_all
            rec["x_hat"][r] = out.x_hat
            if turn:
                rec["x_hat"][r, :, :2] += rotate_offsets(delta[fol], psi)
            else:
                rec["x_hat"][r, :, :2] += delta[fol]
            rec["d_hat"][r] = out.d_hat
            rec["e"][r] = out.e
            rec["u_nom"][r] = out.u_nominal
            rec["j_hat"][r] = out.j_hat
            rec["wc_norm"][r] = out.wc_norm
            rec["wa_norm"][r] = out.wa_norm
            rec["u_ff"][r] = out.u_ff
            if record:
                dc = st.learner.w_c - w_cs
                rec["wc_dist"][r] = np.sqrt(_add(dc * dc, axis=1)) / w_cs_n
                da = st.learner.w_a - w_as
                rec["wa_dist"][r] = np.sqrt(_add(da * da, axis=(1, 2))) / w_as_n
            if isinstance(plant, multicopter.MulticopterState):
                right = None
                if out.u_lateral is not None:
                    lat_all[fol] = out.u_lateral
                    right = -lat_all  # body left -> the setpoint's vy (right)
                v_des = multicopter.body_to_world(u_all[:, 0], pose[:, 2], right)
                plant = multicopter.step(plant, v_des, u_all[:, 1], d_all, dt, mc_params)
            else:
                plant = vehicle.step(plant, u_all, d_all, dt, limits)
            u_nom_all[fol] = out.u_nominal
            u_nom_all[lead] = u0
            if k % 256 == 0:
                bar.update(k)
    loop_s = time.perf_counter() - t0
    loop_cpu_s = time.thread_time() - c0
    bar.close()

    def shape(a: np.ndarray, agents: int) -> np.ndarray:
        return a.reshape(a.shape[0], m, agents, *a.shape[2:])

    pose_r = shape(rec["pose"], na)
    finite = np.isfinite(pose_r).all(axis=(2, 3))  # (S, M)
    bad = ~finite
    diverged = np.where(bad.any(axis=0), bad.argmax(axis=0), -1)
    return SimResult(
        scenario=sc,
        t_s=np.arange(s_rec) * dt,
        pose=pose_r,
        u=shape(rec["u"], na),
        d=shape(rec["d"], na),
        x_hat=shape(rec["x_hat"], n),
        d_hat=shape(rec["d_hat"], n),
        e=shape(rec["e"], n),
        u_nom=shape(rec["u_nom"], n),
        j_hat=shape(rec["j_hat"], n),
        wc_norm=shape(rec["wc_norm"], n),
        wa_norm=shape(rec["wa_norm"], n),
        diverged_step=diverged,
        loop_s=loop_s,
        final_w_c=st.learner.w_c.reshape(m, n, 6),
        final_w_a=st.learner.w_a.reshape(m, n, 3, 2),
        guard_count=st.guard_count.reshape(m, n),
        first_guard_step=first_guard.reshape(m, n),
        u_ff=shape(rec["u_ff"], n),
        wc_dist=shape(rec["wc_dist"], n),
        wa_dist=shape(rec["wa_dist"], n),
        safety_active=shape(rec["safety_active"], n) if sp.enabled else None,
        safety_du=shape(rec["safety_du"], n) if sp.enabled else None,
        safety_infeasible=shape(rec["safety_infeasible"], n) if sp.enabled else None,
        safety_s=safety_s,
        loop_cpu_s=loop_cpu_s,
    )
