"""Separation safety layer: a discrete-time control barrier function (CBF) filter on the command.

Each agent i changes its command u_i (N, 2) = (v m/s, w rad/s, paper frame) as little as
needed so that every other vehicle j it knows of stays at least r away. The method
(docs/safety.md has the argument and its limits):

Point. The paper's unicycle has one translational input (v along the heading), so the centre
p_i alone is not fully actuated. The layer works on the look-ahead point
L_i = p_i + ℓ e(θ_i), e(θ) = (cos θ, sin θ), e⊥ = (−sin θ, cos θ), whose velocity is
q_i = M(θ_i) (v_i, w_i), M = [e, ℓ e⊥]: invertible for ℓ > 0, with orthogonal columns, so
‖q − q₀‖² = (v − v₀)² + ℓ² (w − w₀)² (the cost charges the yaw rate by the lever ℓ). Points that
stay R = r + 2ℓ + margin apart keep the centres r apart (‖p_i − p_j‖ ≥ ‖L_i − L_j‖ − 2ℓ).
The multicopter model (``holonomic``) flies a world velocity directly: L = p, q = the world
velocity = (v + d_v) e + (v_r + d_r) e⊥ with v_r the lateral command (m/s, body left; the
controller's lateral compensation, whose disturbance d_r it cancels: its expected lateral
velocity is 0), R = r + margin; the QP moves v and v_r (cost Δv² + Δv_r²), w is left alone.
Without a lateral command (the model without the lateral channel) only v moves.

Barrier. h_ij = ‖L_i − L_j‖² − R_ij² with, for vehicles at different heights Δz (altitude
layers), R_ij² = max(R² − Δz², 0) (3-D distance; a pair with |Δz| ≥ R is never constrained).
Over one period T with the command held, Δ = T (q_i − q_j) and

    h(k+1) = h(k) + 2 d·Δ + ‖Δ‖²  ≥  h(k) + 2 d·Δ,        d = L_i − L_j,

so the linear condition 2 d·Δ ≥ −γ h(k) is *sufficient* for the discrete CBF condition
h(k+1) ≥ (1 − γ) h(k), hence h(k) ≥ (1 − γ)^k h(0) ≥ 0 for ever; γ = min(1, T / horizon_s)
(the barrier may be approached with time constant horizon_s). The pair's condition is shared
as in reciprocal collision avoidance: a vehicle that runs the layer (``coop``) takes half,

    2T d·q_i ≥ −γ h / 2,                                 (j takes the other half)

and against one that does not (the leader: it flies its own command), i takes it all with j's
velocity estimated from its last state and command, q̂_j:

    2T d·q_i ≥ −γ h + 2T d·q̂_j.

Input. The vehicle flies u + d (d the disturbance in the input channels), so the layer
constrains the velocity it expects to fly, q = M (u + d̂), and maps back u = M⁻¹ q − d̂; the
actuator limits |u| ≤ u_max are half-planes in q too. Each agent solves the 2-D QP
min ‖q − q₀‖² over the half-planes exactly (the optimum is q₀, a projection on one line, or a
vertex of two: every candidate is tried, the feasible one of least cost kept), batched over
agents. Only the ``MAX_CONSTRAINTS`` nearest vehicles enter. If no candidate is feasible (more
constraints than the two inputs can meet, a non-cooperating vehicle too fast to evade, a pair
already closer than R), the candidate within the limits that violates the pairwise conditions
least (in metres per second along each normal) is flown and the agent is flagged infeasible.

Where the guarantee stops: the model (the velocity lag of a real vehicle, d − d̂, the heading's
turn within a tick: O(ℓ (Tw)²)) is covered only by the margin; states that are old (packet
loss, real-time jitter) or missing vehicles are not; the half share needs every cooperating
vehicle to run the same layer with the same r.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from swarm_ctl.core.controller import amend_command, forget_transition
from swarm_ctl.core.types import ControllerParams, ControllerState, Output

MODELS = ("unicycle", "holonomic")
MAX_CONSTRAINTS = 8  # the nearest vehicles that constrain an agent (bounded cost per tick)
_EPS = 1e-12


@dataclass(frozen=True)
class SafetyParams:
    """The ``[safety]`` table: r = ``min_separation_m`` (0: the layer is off), the horizon
    (s) that sets γ = T / horizon_s, the margin (m) added to r, the look-ahead ℓ (m, unicycle
    only), the range (m) beyond which another vehicle is ignored (0: no limit) and the yaw
    weight λ (m): the cost is Δv² + λ² Δw² (1 rad/s of yaw rate costs as λ m/s of speed)."""

    min_separation_m: float = 0.0
    horizon_s: float = 0.5
    margin_m: float = 0.1
    lookahead_m: float = 0.2
    range_m: float = 0.0
    yaw_weight_m: float = 1.0

    @property
    def enabled(self) -> bool:
        """Whether the layer changes anything (r > 0)."""
        return self.min_separation_m > 0.0


@dataclass(frozen=True)
class SafetyOutput:
    """The filtered command u (N, 2) (v m/s, w rad/s), and per agent (N,): ``active`` (the
    command changed), ``infeasible`` (no command met every condition: the least-violating one
    is flown), ``du`` = ‖u − u_in‖ (the (v, w, v_r) change's Euclidean norm); ``u_lat`` (N,)
    the filtered lateral command (m/s, body left; None without one)."""

    u: np.ndarray
    active: np.ndarray
    infeasible: np.ndarray
    du: np.ndarray
    u_lat: np.ndarray | None = None


def point_radius(p: SafetyParams, model: str = "unicycle") -> float:
    """R (m): how far apart the constrained points are kept, r + 2ℓ + margin (unicycle) or
    r + margin (holonomic); a pair at heights Δz with Δz² ≥ R² is never constrained."""
    ell = p.lookahead_m if model == "unicycle" else 0.0
    return p.min_separation_m + 2.0 * ell + p.margin_m


def lookahead_points(pose: np.ndarray, ell: float) -> np.ndarray:
    """(..., 2) L = p + ℓ e(θ) of poses (..., 3) (x m, y m, θ rad)."""
    return pose[..., :2] + ell * np.stack([np.cos(pose[..., 2]), np.sin(pose[..., 2])], -1)


def point_velocity(pose: np.ndarray, u: np.ndarray, ell: float) -> np.ndarray:
    """(..., 2) q = v e(θ) + ℓ w e⊥(θ): the look-ahead point's velocity (m/s, world) for the
    unicycle commands u (..., 2) at poses (..., 3)."""
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    v, w = u[..., 0], ell * u[..., 1]
    return np.stack([v * c - w * s, v * s + w * c], -1)


def _solve_qp(q0: np.ndarray, a: np.ndarray, b: np.ndarray, pair: np.ndarray) -> tuple:
    """Exact min ‖q − q0‖² s.t. a_k·q ≥ b_k for q0 (N, 2), a (N, K, 2), b (N, K); ``pair``
    (K,) marks the pairwise rows (the rest are limits, never traded off). Returns (q (N, 2),
    feasible (N,))."""
    n, k = b.shape
    aa = (a * a).sum(-1)  # (N, K)
    ok_row = aa > _EPS
    safe_aa = np.where(ok_row, aa, 1.0)
    # projections of q0 on each line a·q = b
    slack0 = b - (a * q0[:, None, :]).sum(-1)
    proj = q0[:, None, :] + (slack0 / safe_aa)[..., None] * a
    proj = np.where(ok_row[..., None], proj, np.nan)
    # vertices: every pair of lines
    i, j = np.triu_indices(k, 1)
    ai, aj = a[:, i], a[:, j]
    det = ai[..., 0] * aj[..., 1] - ai[..., 1] * aj[..., 0]
    good = np.abs(det) > 1e-9 * np.sqrt(aa[:, i] * aa[:, j]) + _EPS
    sd = np.where(good, det, 1.0)
    bi, bj = b[:, i], b[:, j]
    vx = (bi * aj[..., 1] - bj * ai[..., 1]) / sd
    vy = (ai[..., 0] * bj - aj[..., 0] * bi) / sd
    vert = np.where(good[..., None], np.stack([vx, vy], -1), np.nan)
    cand = np.concatenate([q0[:, None, :], proj, vert], axis=1)  # (N, C, 2)
    g = np.einsum("nkd,ncd->nck", a, cand) - b[:, None, :]  # (N, C, K): ≥ 0 is satisfied
    norm = np.sqrt(safe_aa)[:, None, :]
    tol = 1e-9 * (1.0 + np.abs(b))[:, None, :]
    finite = np.isfinite(cand).all(-1)
    within = finite & (g[..., ~pair] >= -tol[..., ~pair]).all(-1)
    viol = np.where(pair, np.maximum(-g / norm, 0.0), 0.0).max(-1)  # (N, C) m/s
    cost = ((cand - q0[:, None, :]) ** 2).sum(-1)
    feas = within & (viol <= 1e-9)
    best = np.where(feas, cost, np.inf).argmin(1)
    feasible = feas.any(1)
    # fallback: within the limits, least violation, then least cost
    fb_key = np.where(within, viol + 1e-12 * cost, np.inf)
    fb_key = np.where(np.isfinite(fb_key), fb_key, np.where(finite, cost + 1e30, np.inf))
    fallback = fb_key.argmin(1)
    pick = np.where(feasible, best, fallback)
    q = cand[np.arange(n), pick]
    return np.where(np.isfinite(q), q, q0), feasible


def filter_commands(
    pose: np.ndarray,
    u: np.ndarray,
    d_hat: np.ndarray,
    other_pose: np.ndarray,
    other_q: np.ndarray,
    other_coop: np.ndarray,
    other_valid: np.ndarray,
    dz: np.ndarray,
    p: SafetyParams,
    dt_s: float,
    u_max: tuple[float, float] = (math.inf, math.inf),
    model: str = "unicycle",
    u_lat: np.ndarray | None = None,
) -> SafetyOutput:
    """Filter the commands of N agents against K other vehicles each (see the module docstring).

    pose (N, 3) own (x m, y m, θ rad); u (N, 2) the controller's command (v m/s, w rad/s);
    d_hat (N, 2) the disturbance the vehicle will fly with it (input channels, 0 if unknown);
    other_pose (N, K, 3) the others' poses; other_q (N, K, 2) their point velocity estimates
    q̂_j (m/s world, ``point_velocity``; used only where not ``other_coop``); other_coop,
    other_valid (N, K) bool; dz (N, K) height differences (m); u_max the limits of |v|, |w|
    (|v| bounds the lateral command too); u_lat (N,) the lateral command (``holonomic`` only:
    moved by the layer; None: not used, only v moves).
    """
    if model not in MODELS:
        raise ValueError(f"safety model = {model!r}: must be one of {', '.join(MODELS)}")
    n = pose.shape[0]
    ell = p.lookahead_m if model == "unicycle" else 0.0
    gamma = min(1.0, dt_s / p.horizon_s)
    radius = point_radius(p, model)
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    e = np.stack([c, s], -1)
    ep = np.stack([-s, c], -1)
    own = pose[:, :2] + ell * e
    oth = other_pose[..., :2] + ell * np.stack(
        [np.cos(other_pose[..., 2]), np.sin(other_pose[..., 2])], -1
    )
    dvec = own[:, None, :] - oth  # (N, K, 2)
    dist2 = (dvec * dvec).sum(-1)
    r2 = np.maximum(radius * radius - dz * dz, 0.0)
    valid = other_valid & (r2 > 0.0)
    if p.range_m > 0.0:
        valid &= dist2 < p.range_m**2
    kk = min(MAX_CONSTRAINTS, other_pose.shape[1])
    order = np.argsort(np.where(valid, dist2 - r2, np.inf), axis=1)[:, :kk]
    take = np.take_along_axis
    dvec = take(dvec, order[..., None], 1)
    h = take(dist2 - r2, order, 1)
    valid = take(valid, order, 1)
    coop = take(other_coop, order, 1)
    qj = take(other_q, order[..., None], 1)
    a = 2.0 * dt_s * dvec
    b = np.where(coop, -0.5 * gamma * h, -gamma * h + (a * qj).sum(-1))
    a = np.where(valid[..., None], a, 0.0)
    b = np.where(valid, b, -1.0)
    # in the body frame y = (e·q, e⊥·q λ/ℓ) = (v, λ w) + (d_v, λ d_w) (unicycle; the cost
    # ‖y − y0‖² = Δv² + λ² Δw²): a·q = a_e y_1 + (ℓ/λ) a_⊥ y_2
    lam = p.yaw_weight_m
    ae, ap = (a * e[:, None, :]).sum(-1), (a * ep[:, None, :]).sum(-1)
    if model == "unicycle":
        y0 = np.stack([u[:, 0] + d_hat[:, 0], lam * (u[:, 1] + d_hat[:, 1])], -1)
        ay = np.stack([ae, (ell / lam) * ap], -1)
    else:  # holonomic: y = (v + d_v, Δv_r) (world velocity y_1 e + y_2 e⊥; without a
        # lateral command y_2 is held at 0 below)
        lateral = u_lat is not None
        y0 = np.stack([u[:, 0] + d_hat[:, 0], np.zeros(n)], -1)
        ay = np.stack([ae, ap if lateral else np.zeros_like(ap)], -1)
    # the limits |u| ≤ u_max as half-planes in y
    rows_a, rows_b = [], []
    vmax, wmax = u_max
    one, zero = np.ones(n), np.zeros(n)
    if math.isfinite(vmax):
        rows_a += [np.stack([-one, zero], -1), np.stack([one, zero], -1)]
        rows_b += [-(vmax + d_hat[:, 0]), -vmax + d_hat[:, 0]]
    if model == "unicycle" and math.isfinite(wmax):
        rows_a += [np.stack([zero, -one], -1), np.stack([zero, one], -1)]
        rows_b += [-lam * (wmax + d_hat[:, 1]), lam * (-wmax + d_hat[:, 1])]
    if model == "holonomic" and u_lat is None:
        rows_a += [np.stack([zero, one], -1), np.stack([zero, -one], -1)]
        rows_b += [zero, zero]
    elif model == "holonomic" and math.isfinite(vmax):  # |v_r + Δv_r| ≤ v_max
        assert u_lat is not None
        rows_a += [np.stack([zero, one], -1), np.stack([zero, -one], -1)]
        rows_b += [-(vmax + u_lat), u_lat - vmax]
    if rows_a:
        ay = np.concatenate([ay, np.stack(rows_a, 1)], 1)
        b = np.concatenate([b, np.stack(rows_b, 1)], 1)
    pair = np.arange(ay.shape[1]) < kk
    y, feasible = _solve_qp(y0, ay, b, pair)
    u_new = np.stack([y[:, 0] - d_hat[:, 0], y[:, 1] / lam - d_hat[:, 1]], -1)
    lat_out = None
    if model == "holonomic":
        u_new[:, 1] = u[:, 1]
    q, q0 = y, y0
    changed = np.abs(q - q0).max(-1) > 1e-12
    u_out = np.where(changed[:, None], u_new, u)
    du2 = ((u_out - u) ** 2).sum(-1)
    if model == "holonomic" and u_lat is not None:
        lat_out = np.where(changed, u_lat + y[:, 1], u_lat)
        du2 = du2 + (lat_out - u_lat) ** 2
    return SafetyOutput(
        u=u_out, active=changed, infeasible=~feasible, du=np.sqrt(du2), u_lat=lat_out
    )


def apply(
    st: ControllerState,
    out: Output,
    pose: np.ndarray,
    others: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    p: SafetyParams,
    cp: ControllerParams,
    model: str = "unicycle",
    recent: np.ndarray | None = None,
) -> tuple[ControllerState, np.ndarray, SafetyOutput]:
    """Filter a controller step's applied command and tell the observer.

    st, out: ``controller.step``'s result for N agents at poses (N, 3) (the measured poses,
    paper frame, not the formation frame); others = (other_pose, other_q, other_coop,
    other_valid, dz) as in ``filter_commands``. The filtered command is clipped to the limits
    and rounded as the controller rounds (``command_float32``); the agents whose command changed
    get ``controller.amend_command`` with u_safe − u, so that their observer predicts with what
    they fly and does not read the layer's change as wind, and ``controller.forget_transition``:
    the learner does not learn from a transition its policy did not choose (the temporal
    difference of (31) would charge the layer's change to the actor, whose weights then grow
    without bound). ``recent`` (N,) bool: agents the layer changed within the last horizon,
    which do not learn either (their consensus error is held by the barrier, not by their
    policy). The multicopter's lateral command (``out.u_lateral``) is filtered too: the output's
    ``u_lat``, clipped and rounded alike, told to the observer with the rest.
    Returns (state, u (N, 2), output).
    """
    lat_in = out.u_lateral if model == "holonomic" else None
    res = filter_commands(
        pose, out.u_applied, out.d_hat, *others, p, cp.dt_s, cp.u_max, model, lat_in
    )
    u = res.u
    if cp.u_max[0] != math.inf or cp.u_max[1] != math.inf:
        u = np.clip(u, -np.asarray(cp.u_max), np.asarray(cp.u_max))
    if cp.command_float32:
        u = u.astype(np.float32).astype(np.float64)
    du_lat = None
    rows = np.flatnonzero(res.active)
    if lat_in is not None and res.u_lat is not None:
        lat = res.u_lat
        if cp.u_max[0] != math.inf:
            lat = np.clip(lat, -cp.u_max[0], cp.u_max[0])
        if cp.command_float32:
            lat = lat.astype(np.float32).astype(np.float64)
        lat = np.where(res.active, lat, lat_in)
        res = replace(res, u_lat=lat)
        du_lat = lat[rows] - lat_in[rows]
    if rows.size:
        st = amend_command(st, rows, u[rows] - out.u_applied[rows], cp, du_lat)
    quiet = res.active if recent is None else res.active | recent
    if quiet.any():
        st = forget_transition(st, np.flatnonzero(quiet))
    return st, np.where(res.active[:, None], u, out.u_applied), res


__all__ = [
    "MAX_CONSTRAINTS",
    "MODELS",
    "SafetyOutput",
    "SafetyParams",
    "apply",
    "filter_commands",
    "lookahead_points",
    "point_radius",
    "point_velocity",
]
