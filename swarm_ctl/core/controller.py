"""One control step for a batch of followers: consensus error → observer → learning → command.

The same function serves the in-process reference simulation (all followers in one batch)
and an agent process (a batch of one). Everything an agent knows at tick k arrives in
``Inputs``; everything it remembers is in ``ControllerState``; nothing else is read.

Command (34): u(k) = u_nom(k) − d̂(k), with u_nom = u_ff + u_learned + probe, where
- u_learned is the actor output û = W_aᵀ z(k) (``applied = "actor"``), or the critic-derived
  u* of (33) evaluated at e(k) as the stand-in for the unknown e(k+1) (``applied = "critic"``),
  or, as a classical baseline, a Kanayama-type tracking law (``applied = "kanayama"``) on the
  neighbour-mean pose error (x_e, y_e, θ_e) = −z/(d_i + a_i0) in the body frame with the
  feed-forward (v_r, w_r) = u_ff: δu = (v_r (cos θ_e − 1) + k_x x_e, v_r (k_y y_e + k_θ sin θ_e));
- u_ff is, by ``feedforward``: "neighbours", the weighted mean of the in-neighbours' (and the
  leader's) last nominal commands (docs/paper.md §4.2); "leader", the leader's command u0 (known to
  every follower from the scenario); "off", 0;
- probe is a decaying sum of sines (docs/paper.md §4.3), a deterministic function of the agent id.
Numerical guard (``guard``): a weight whose norm exceeds ``guard_weight_max``, a learned command
above ``guard_command_max`` or anything non-finite resets that agent's learner to its initial
weights at the step it appears (a non-finite observer state re-initialises the observer); the
event is flagged in the output and counted in the state. The applied command is saturated to
``u_max`` (the vehicle's limits). The stage cost C_i (30) used for learning charges the inputs
relative to u_ff (with feed-forward off this is exactly (30)); the metrics report (30) as printed
and this one, with the same function (``consensus.stage_cost``).
Holding: an agent with no usable neighbour (every weight 0) or told to hold (``Inputs.hold``)
flies u_nom = 0, u = −d̂ (still rejecting the disturbance), saturated and rounded like any
command; the observer is told exactly that command, and the learner does not learn from a
transition that involves a held tick, nor from one across which the in-neighbour weights in use
changed (d_i + a_i0 at k−1 ≠ at k: a neighbour missing at one of the two ticks; the consensus
error then jumps with no motion, docs/observer-command.md §4).
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from swarm_ctl.core import learning, observer
from swarm_ctl.core import step_one as _step_one_module
from swarm_ctl.core.batch import batch_inputs, select, stack, take_rows, unstack, unstack_output
from swarm_ctl.core.consensus import consensus_error, stage_cost
from swarm_ctl.core.learning import LearnerState
from swarm_ctl.core.observer import ObserverState
from swarm_ctl.core.probe import probe_phases, probe_signal
from swarm_ctl.core.step_one import step_one
from swarm_ctl.core.step_one_floats import make as _make
from swarm_ctl.core.types import (
    APPLIED,
    FEEDFORWARDS,
    ControllerParams,
    ControllerState,
    Inputs,
    Output,
)

_add = np.add.reduce  # what ndarray.sum calls: the same sums, without its Python layer


def init_state(
    agent_id: np.ndarray,
    pose0: np.ndarray,
    w_c0: np.ndarray,
    w_a0: np.ndarray,
) -> ControllerState:
    """Controller state at tick 0 from the measured initial poses (N, 3) and initial weights
    (N, 6) / (N, 3, 2). d_i + a_i0 is taken from the inputs' weights at every tick."""
    n = pose0.shape[0]
    return ControllerState(
        k=0,
        agent_id=np.asarray(agent_id),
        gain_prev=np.zeros(n),
        obs=observer.init_observer(pose0),
        learner=learning.init_learner(w_c0, w_a0),
        w_c0=np.array(w_c0, dtype=float),
        w_a0=np.array(w_a0, dtype=float),
        probe_cs=(np.cos(ph := probe_phases(np.asarray(agent_id))), np.sin(ph)),
        z_prev=np.zeros((n, 3)),
        f_prev=np.zeros((n, 6)),
        theta_prev=np.array(pose0[:, 2], dtype=float),
        e_prev=np.zeros((n, 3)),
        du_prev=np.zeros((n, 2)),
        uff_prev=np.zeros((n, 2)),
        has_prev=False,
        guard_count=np.zeros(n, dtype=np.int64),
        held_prev=np.zeros(n, dtype=bool),
        used_prev=np.zeros(n, dtype=np.int64),
    )


def used_mask(nbr_weight: np.ndarray) -> np.ndarray:
    """(N,) int: the in-neighbours in use, bit j set where column j of ``nbr_weight`` (N, K)
    is > 0. Two ticks with the same weights' sum can use different neighbours (one missing at
    k−1, another at k): the mask tells them apart."""
    k = nbr_weight.shape[1]
    bits = _BITS.get(k)
    if bits is None:
        bits = _BITS[k] = np.int64(1) << np.arange(k, dtype=np.int64)
    return ((nbr_weight > 0.0) * bits).sum(axis=1)


_BITS: dict[int, np.ndarray] = {}  # used_mask's bit of each column, per column count
_LIMITS: dict[tuple[float, float], tuple[np.ndarray, np.ndarray]] = {}  # (−u_max, u_max)


def _limits(u_max: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """The command's bounds (−u_max, u_max) as arrays, made once per u_max."""
    lim = _LIMITS.get(u_max)
    if lim is None:
        hi = np.asarray(u_max, dtype=float)
        lim = _LIMITS[u_max] = (-hi, hi)
    return lim


def restart(
    st: ControllerState,
    mask: np.ndarray | None = None,
    *,
    weights: tuple[np.ndarray, np.ndarray] | None = None,
    pose: np.ndarray | None = None,
    keep_learner: bool = False,
) -> ControllerState:
    """Reset or restore agents ``mask`` (N,) bool (default all): the one helper shared by the
    numerical guard (learner and observer resets) and the agent runtime (checkpoint restore,
    autopilot reboot).

    The learner is set to ``weights`` (w_c (N, 6), w_a (N, 3, 2), e.g. a checkpoint) or to
    the initial weights if None, with its optimiser memory emptied, unless ``keep_learner``.
    pose (N, 3): also restart the observer there (X̂ = X, d̂ = 0) and forget the last
    transition (a new clock: nothing to learn across it).
    """
    n = st.agent_id.shape[0]
    mask = np.ones(n, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    new = st
    if not keep_learner:
        w_c, w_a = (st.w_c0, st.w_a0) if weights is None else weights
        new = replace(new, learner=learning.restore(st.learner, mask, w_c, w_a))
    if pose is not None:
        hp = np.broadcast_to(np.asarray(new.has_prev, dtype=bool), (n,))
        new = replace(new, obs=_restore_observer(new.obs, mask, pose), has_prev=hp & ~mask)
    return new


def _restore_observer(
    obs: observer.ObserverState, mask: np.ndarray, pose: np.ndarray
) -> observer.ObserverState:
    """The observer of agents ``mask`` restarted at ``pose`` (X̂ = X, d̂ = 0, ξ = 0)."""
    fresh = observer.init_observer(pose)
    return observer.ObserverState(
        x_hat=np.where(mask[:, None], fresh.x_hat, obs.x_hat),
        d_hat=np.where(mask[:, None], 0.0, obs.d_hat),
        theta_prev=np.where(mask, fresh.theta_prev, obs.theta_prev),
        xi_prev=np.where(mask[:, None], 0.0, obs.xi_prev),
        u_bar=None if obs.u_bar is None else np.where(mask[:, None], 0.0, obs.u_bar),
        d_world=None if obs.d_world is None else np.where(mask[:, None], 0.0, obs.d_world),
        d_lat=None if obs.d_lat is None else np.where(mask, 0.0, obs.d_lat),
        a_bar=None if obs.a_bar is None else np.where(mask[:, None], 0.0, obs.a_bar),
    )


def _learned_command(
    learner: LearnerState,
    z: np.ndarray,
    theta: np.ndarray,
    gain: np.ndarray,
    p: ControllerParams,
    e: np.ndarray,
    uff: np.ndarray,
) -> np.ndarray:
    """û = W_aᵀ z ("actor"), u* of (33) with the critic's gradient at e(k) ("critic"), or the
    Kanayama-type baseline ("kanayama", module docstring)."""
    if p.applied == "actor":
        return learning.actor(learner.w_a, z)
    if p.applied == "critic":
        return learning.optimal_command(learner.w_c, z, theta, theta, gain, p.learner, p.dt_s)
    zb = z if p.learner.features == "body" else learning.features(e, theta, "body")
    err = -zb / np.where(gain > 0, gain, 1.0)[:, None]
    kx, ky, kt = p.kanayama_gains
    vr = uff[:, 0]
    du = np.empty_like(uff)
    du[:, 0] = vr * (np.cos(err[:, 2]) - 1.0) + kx * err[:, 0]
    du[:, 1] = vr * (ky * err[:, 1] + kt * np.sin(err[:, 2]))
    return du


def step(st: ControllerState, inp: Inputs, p: ControllerParams) -> tuple[ControllerState, Output]:
    """Tick k for all N followers of the batch (see the module docstring for the law).

    A batch of one (an agent process) is computed by ``step_one`` with Python floats, to the
    bit the same numbers as ``step_batch`` (which it falls back to on any unusual tick)."""
    if st.agent_id.shape[0] == 1:
        fast = step_one(st, inp, p)
        if fast is not None:
            return fast
    return step_batch(st, inp, p)


def step_batch(
    st: ControllerState, inp: Inputs, p: ControllerParams
) -> tuple[ControllerState, Output]:
    """``step`` with numpy for any batch size: the reference that ``step_one`` reproduces."""
    dt = p.dt_s
    lp = p.learner
    pose = inp.pose
    theta = pose[:, 2]
    n = pose.shape[0]

    e = consensus_error(pose, inp.nbr_pose, inp.nbr_weight)
    z = learning.features(e, theta, lp.features)
    f = learning.phi_c(z)

    # d_i + a_i0 from the weights in use: a neighbour treated as missing does not count
    gain = _add(inp.nbr_weight, axis=1)
    held = gain <= 0.0
    if inp.hold is not None:
        held = held | inp.hold
    any_held = bool(held.any())
    if p.feedforward == "neighbours":
        uff = np.einsum("nk,nkj->nj", inp.nbr_weight, inp.nbr_u)
        uff /= np.where(gain > 0, gain, 1.0)[:, None]
    elif p.feedforward == "leader":
        uff = np.broadcast_to(np.asarray(p.leader_command, dtype=float), (n, 2)).copy()
    else:
        uff = np.zeros((n, 2))

    learner = st.learner
    held_prev = st.held_prev if st.held_prev is not None else np.zeros(n, dtype=bool)
    # nothing learned across a change of the in-neighbours in use (a neighbour missing at k−1
    # or at k, also where another one's return keeps the weights' sum): the consensus error
    # then jumps without any motion, and the temporal difference of (31) would read that jump
    # as the cost of the transition
    used = used_mask(inp.nbr_weight)
    can_learn = np.asarray(st.has_prev, dtype=bool) & ~held_prev & ~held & (gain == st.gain_prev)
    if st.used_prev is not None:
        can_learn &= used == st.used_prev
    if p.learn and can_learn.any():
        # C_i(k−1) of (30), inputs relative to i's feed-forward u_ff(k−1)
        cost_prev = stage_cost(
            st.e_prev,
            st.du_prev,
            inp.nbr_u - st.uff_prev[:, None, :],
            inp.nbr_follower,
            lp.s_ii,
            lp.r_ii,
            lp.r_ij if lp.neighbour_cost else 0.0 * lp.r_ij,
        )
        new_learner, _ = learning.update(
            learner,
            st.z_prev,
            z,
            st.theta_prev,
            theta,
            cost_prev,
            st.gain_prev,
            lp,
            dt,
            st.f_prev,
            f,
            st.du_prev,
        )
        learner = new_learner if can_learn.all() else _select(can_learn, new_learner, learner)

    u_learned = _learned_command(learner, z, theta, gain, p, e, uff)
    wc_norm = np.sqrt(_add(learner.w_c * learner.w_c, axis=1))
    wa_norm = np.sqrt(_add(learner.w_a * learner.w_a, axis=(1, 2)))
    guard = np.zeros(n, dtype=bool)
    guard_count = st.guard_count
    if p.guard:
        # a non-finite or exploding weight or command: reset that agent's learner to its
        # initial weights (and its observer if its estimate is non-finite), count it
        ok = (wc_norm <= p.guard_weight_max) & (wa_norm <= p.guard_weight_max)
        ok &= (np.abs(u_learned) <= p.guard_command_max).all(axis=1)  # False for NaN too
        if not ok.all():
            guard = ~ok
            learner = learning.restore(learner, guard, st.w_c0, st.w_a0)
            u_learned = _learned_command(learner, z, theta, gain, p, e, uff)
            wc_norm = np.sqrt(_add(learner.w_c * learner.w_c, axis=1))
            wa_norm = np.sqrt(_add(learner.w_a * learner.w_a, axis=(1, 2)))
    if p.probe_amplitude[0] != 0.0 or p.probe_amplitude[1] != 0.0:
        du = u_learned + probe_signal(st.k * dt, st.probe_cs, p.probe_amplitude, p.probe_decay_s)
    else:
        du = u_learned
    if any_held:
        du = np.where(held[:, None], 0.0, du)
        uff = np.where(held[:, None], 0.0, uff)
    u_nom = uff + du

    obs, xi = observer.correct(st.obs, pose, p.observer, dt)
    bad = None
    if p.guard and not (np.isfinite(obs.d_hat).all() and np.isfinite(obs.x_hat).all()):
        bad = ~np.isfinite(obs.d_hat).all(axis=1) | ~np.isfinite(obs.x_hat).all(axis=1)
        obs = _restore_observer(obs, bad, pose)
        xi = np.where(bad[:, None], 0.0, xi)
        guard = guard | bad
        u_nom = np.where(np.isfinite(u_nom), u_nom, 0.0)
    if p.guard:
        guard_count = guard_count + guard
    x_hat = obs.x_hat
    comp, comp_lat = observer.compensation(st.obs, obs, pose, p.observer, dt, bad)
    u_app = u_nom - comp if p.compensate else u_nom.copy()
    if p.u_max[0] != math.inf or p.u_max[1] != math.inf:
        lo, hi = _limits(p.u_max)  # np.clip's result, without its dispatch
        u_app = np.minimum(np.maximum(u_app, lo), hi)
    if p.command_float32:
        u_app = u_app.astype(np.float32).astype(np.float64)
    u_lat = lateral_command(comp_lat, p)
    obs = observer.predict(obs, pose, u_app, xi, p.observer, dt, u_lat)

    new = _make(
        ControllerState,
        k=st.k + 1,
        agent_id=st.agent_id,
        gain_prev=gain,
        obs=obs,
        learner=learner,
        w_c0=st.w_c0,
        w_a0=st.w_a0,
        probe_cs=st.probe_cs,
        z_prev=z,
        f_prev=f,
        theta_prev=theta.copy(),
        e_prev=e,
        du_prev=du,
        uff_prev=uff,
        # a transition the autopilot's limits shaped is not the policy's: not learned from
        # (docs/multicopter.md §4)
        has_prev=True if obs.shaped is None or not obs.shaped.any() else ~obs.shaped,
        guard_count=guard_count,
        held_prev=held,
        used_prev=used,
    )
    out = _make(
        Output,
        u_applied=u_app,
        u_nominal=u_nom,
        e=e,
        d_hat=obs.d_hat,
        x_hat=x_hat,
        j_hat=_add(learner.w_c * f, axis=1),
        wc_norm=wc_norm,
        wa_norm=wa_norm,
        guard=guard,
        u_ff=uff,
        held=held,
        u_lateral=u_lat,
    )
    return new, out


def lateral_command(comp_lat: np.ndarray | None, p: ControllerParams) -> np.ndarray | None:
    """The multicopter model's lateral command v_r = −c_lat (N,), m/s body left: the
    compensation of the disturbance across the heading, which (v, w) cannot reject
    (observer.compensation); clipped to the speed limit and rounded as the wire rounds; None
    without that model, 0 with ``compensate`` off."""
    if comp_lat is None:
        return None
    u_lat = -comp_lat if p.compensate else np.zeros_like(comp_lat)
    if p.u_max[0] != math.inf:
        u_lat = np.clip(u_lat, -p.u_max[0], p.u_max[0])
    if p.command_float32:
        u_lat = u_lat.astype(np.float32).astype(np.float64)
    return u_lat


def _select(mask: np.ndarray, a: LearnerState, b: LearnerState) -> LearnerState:
    """Per agent: a where mask, else b."""

    def pick(x: np.ndarray, y: np.ndarray) -> np.ndarray:
        return np.where(mask.reshape(-1, *([1] * (x.ndim - 1))), x, y)

    return LearnerState(
        w_c=pick(a.w_c, b.w_c),
        w_a=pick(a.w_a, b.w_a),
        m_c=pick(a.m_c, b.m_c),
        m_a=pick(a.m_a, b.m_a),
        lm=pick(a.lm, b.lm),
        lb=pick(a.lb, b.lb),
        ln=pick(a.ln, b.ln),
        lg=pick(a.lg, b.lg),
    )


def amend_command(
    st: ControllerState,
    rows: np.ndarray,
    du: np.ndarray,
    p: ControllerParams,
    du_lat: np.ndarray | None = None,
) -> ControllerState:
    """Agents ``rows`` flew u_flown instead of the command their last step predicted with
    (reported by the autopilot: a setpoint that arrived late, a tick skipped; or changed by
    the separation layer): du = u_flown − u (len(rows), 2, v m/s and w rad/s), du_lat the
    lateral command's change (len(rows),, m/s body left; the multicopter model), and the
    observer's X̂(k+1) becomes the prediction with u_flown (``observer.amend``), so the motion
    of that command is not taken for wind at the next correction. Nothing else changes."""
    if len(rows) == 1 and p.observer.model_lag_s == 0.0:
        return _step_one_module.amend_row(st, int(rows[0]), du, p)
    return replace(st, obs=observer.amend(st.obs, rows, du, p.dt_s, p.observer, du_lat))


def forget_transition(st: ControllerState, rows: np.ndarray) -> ControllerState:
    """Agents ``rows`` learn nothing from their next step: the samples of their last step and
    of the next are more than one tick apart (a late real-time agent skipped some), and the
    temporal-difference update of (31)–(32) is written for one period T between them."""
    n = st.agent_id.shape[0]
    hp = np.array(np.broadcast_to(np.asarray(st.has_prev, dtype=bool), (n,)))
    hp[rows] = False
    return replace(st, has_prev=hp)


def observe(
    st: ControllerState, rows: np.ndarray, pose: np.ndarray, u: np.ndarray, p: ControllerParams
) -> ControllerState:
    """An observer-only tick for agents ``rows``: a sample X(m) (len(rows), 3, the paper
    frame) that the agent had no time to step (real time, late), corrected (d̂(m)) and
    predicted on to X̂(m+1) with u (len(rows), 2: the command in force as far as the agent
    knows, amended by ``amend_command`` once the autopilot reports what it flew). Nothing is
    learned or commanded, k is unchanged; a non-finite estimate restarts the observer at X(m)
    with the guard (counted), as in a step. One row is computed in floats
    (``step_one.observe_row``, the same bits)."""
    if len(rows) == 1:
        fast = _step_one_module.observe_row(st, int(rows[0]), pose, u, p)
        if fast is not None:
            return fast
    return observe_batch(st, rows, pose, u, p)


def observe_batch(
    st: ControllerState, rows: np.ndarray, pose: np.ndarray, u: np.ndarray, p: ControllerParams
) -> ControllerState:
    """``observe`` with numpy for any batch: the reference ``observe_one`` reproduces."""
    dt = p.dt_s
    o = st.obs
    sub = take_rows(o, rows)
    sub, xi = observer.correct(sub, pose, p.observer, dt)
    guard_count = st.guard_count
    if p.guard and not (np.isfinite(sub.d_hat).all() and np.isfinite(sub.x_hat).all()):
        bad = ~np.isfinite(sub.d_hat).all(axis=1) | ~np.isfinite(sub.x_hat).all(axis=1)
        sub = _restore_observer(sub, bad, pose)
        xi = np.where(bad[:, None], 0.0, xi)
        guard_count = guard_count.copy()
        guard_count[rows] += bad
    # the lateral command in force, as far as an observer-only tick knows: the compensation
    # of the estimate without its lead (real time, a late agent; docs/multicopter.md)
    lat = None if sub.d_lat is None else lateral_command(sub.d_lat, p)
    sub = observer.predict(sub, pose, u, xi, p.observer, dt, lat)
    new = ObserverState(o.x_hat.copy(), o.d_hat.copy(), o.theta_prev.copy(), o.xi_prev.copy())
    new.x_hat[rows], new.d_hat[rows] = sub.x_hat, sub.d_hat
    new.theta_prev[rows], new.xi_prev[rows] = sub.theta_prev, sub.xi_prev
    n = o.x_hat.shape[0]
    for name, shape in (("u_bar", (n, 2)), ("d_world", (n, 3)), ("d_lat", (n,)), ("a_bar", (n, 2))):
        part = getattr(sub, name)
        if part is not None:
            full = getattr(o, name)
            full = np.zeros(shape) if full is None else full.copy()
            full[rows] = part
            new = replace(new, **{name: full})
    return replace(st, obs=new, guard_count=guard_count)


__all__ = [
    "APPLIED",
    "FEEDFORWARDS",
    "ControllerParams",
    "ControllerState",
    "Inputs",
    "Output",
    "amend_command",
    "batch_inputs",
    "forget_transition",
    "init_state",
    "observe",
    "observe_batch",
    "probe_phases",
    "probe_signal",
    "restart",
    "select",
    "stack",
    "stage_cost",
    "step",
    "step_batch",
    "unstack",
    "unstack_output",
]
