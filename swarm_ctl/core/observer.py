"""Disturbance observers: the INESO (10)–(12) and the LESO (48) as its linear special case.

With ξ = X − X̂ (θ component wrapped) and the signs restored as in docs/paper.md §2:

    X̂(k+1) = X̂(k) + T Λ(θ(k)) (u(k) + d̂(k)) + T α h(‖ξ(k)‖) ξ(k)
    d̂(k+1) = d̂(k) + T ζ Λ(θ(k))ᵀ g(‖ξ*‖) ξ*
    h(r) = r^(γ−1) + β if r > ς else ς^(γ−1) + β      (inner reading "gamma_minus_1")
    g(r) = r^(η−1) + χ if r > λ else λ^(η−1) + χ

where ξ* = ξ(k) in the scheme printed in the paper ("explicit") and ξ* = ξ(k+1) =
X(k+1) − X̂(k+1), computed after the state prediction, in the "semi_implicit" scheme. The
explicit scheme is unstable at the paper's gains and T (spectral radius of the linearised error
matrix just above 1); the semi-implicit one is the minimal causal fix. The alternative inner
reading "one_minus_gamma" uses ς^(1−γ) and λ^(1−η), as the extracted text reads (discontinuous).
The LESO is h = g = 1 (γ = η = 1, β = χ = 0): the same code.

Velocity-loop model (``model_lag_s`` τ_m > 0; docs/multicopter.md). A real vehicle flies its
command through a velocity loop; the observer then predicts with the modelled *achieved*
velocity ū instead of the command u, with a_m = 1 − e^(−T/τ_m):

    unicycle:    ū(k+1) = ū(k) + a_m (u(k) − ū(k)),  ū = (v̄, w̄)
                 X̂(k+1) = X̂(k) + T Λ(θ(k)) (ū(k+1) + d̂(k)) + T α h ξ(k)          (d̂ as in (11))
    multicopter: V̄(k+1) = V̄(k) + a_m (R(θ(k)) (v(k), v_r(k)) − V̄(k)),  V̄ world (east, north)
                 X̂(k+1) = X̂(k) + T [V̄(k+1) + D̂(k); w(k) + d̂_w(k)] + T α h ξ(k)
                 [D̂; d̂_w](k) = [D̂; d̂_w](k−1) + T ζ g ξ*                          (Λ → I₃)

each the exact discretisation of its plant's lag (swarm_common.vehicle / .multicopter) with τ_m
for τ; a multicopter whose loop also limits acceleration or jerk (``model_accel_m_s2``,
``model_jerk_m_s3``: ArduCopter's WPNAV_ACCEL, PSC_JERK_XY) is predicted with the plant's own
velocity update under those limits. R(θ) = [[cos θ, −sin θ], [sin θ, cos θ]] maps (forward, left) to world; the multicopter's
lateral channel v_r (body left, m/s) is free: the disturbance is estimated in all three world
channels (D̂ east, north m/s; d̂_w rad/s), and reported as d̂ = (D̂ · (cos θ, sin θ), d̂_w) in the
paper's channels plus the lateral part D̂ · (−sin θ, cos θ), which only v_r can reject.
With τ_m = τ the residual ξ no longer depends on the command (the error dynamics are exactly
those of ``error_matrix``), so compensating with d̂ closes no loop through the lag; a mismatch
leaves Δ = 1/(τ s + 1) − 1/(τ_m s + 1), ‖Δ‖∞ = |τ − τ_m|/(τ + τ_m), in that loop.
τ_m = 0 is the paper's (10) itself, computed by the same operations as without the model.

Timing, so that a real-time agent can run it: at tick k the agent measures X(k) and calls
``correct`` (which yields d̂(k)), computes its command u(k) = u* − d̂(k), then calls
``predict`` with u(k). Units: metres, radians, m/s and rad/s in the paper's frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from swarm_common import multicopter
from swarm_common.model import apply_lambda, apply_lambda_t, wrap_angle

SCHEMES = ("explicit", "semi_implicit")
INNER_GAINS = ("gamma_minus_1", "one_minus_gamma")
KINDS = ("ineso", "leso")
MODEL_FRAMES = ("unicycle", "multicopter")  # which velocity the model's lag acts on


@dataclass(frozen=True)
class ObserverParams:
    """Gains of (10)–(12) (paper §5: α 1.5, ζ 100, γ 0.1, ς 0.5, λ 0.1, β 0.1, χ 0.1, η 0.01)."""

    alpha: float = 1.5
    zeta: float = 100.0
    gamma: float = 0.1
    varsigma: float = 0.5
    lam: float = 0.1
    beta: float = 0.1
    chi: float = 0.1
    eta: float = 0.01
    kind: str = "ineso"
    scheme: str = "semi_implicit"
    inner_gain: str = "gamma_minus_1"
    model_lag_s: float = 0.0  # τ_m: the velocity-loop lag the prediction assumes (0: none)
    model_frame: str = "unicycle"  # the lag on (v, w), or on the world ground velocity
    # the multicopter's acceleration and jerk limits the model assumes (m/s², m/s³; inf: none)
    model_accel_m_s2: float = math.inf
    model_jerk_m_s3: float = math.inf

    def effective(self) -> ObserverParams:
        """The gains actually used: the LESO is the INESO with γ = η = 1 and β = χ = 0."""
        if self.kind == "leso":
            return replace(self, gamma=1.0, eta=1.0, beta=0.0, chi=0.0, kind="ineso")
        return self


@dataclass(frozen=True)
class ObserverState:
    """x_hat (N, 3) = X̂(k); d_hat (N, 2) = d̂(k) once corrected at tick k; theta_prev (N,) and
    xi_prev (N, 3) are θ(k−1) and ξ(k−1), which the next correction needs. With a velocity-loop
    model (else None): u_bar (N, 2) the modelled achieved velocity ū(k+1) ((v̄, w̄); the
    multicopter's (V̄_east, V̄_north)); multicopter only, d_world (N, 3) = (D̂_east, D̂_north,
    d̂_w) and d_lat (N,) its lateral part at θ(k) (m/s, body left)."""

    x_hat: np.ndarray
    d_hat: np.ndarray
    theta_prev: np.ndarray
    xi_prev: np.ndarray
    u_bar: np.ndarray | None = None
    d_world: np.ndarray | None = None
    d_lat: np.ndarray | None = None
    a_bar: np.ndarray | None = None  # (N, 2) the model's last acceleration (its jerk limit)
    shaped: np.ndarray | None = None  # (N,) bool: the limits, not the lag, set ū(k+1)


def init_observer(pose: np.ndarray, d_hat0: np.ndarray | None = None) -> ObserverState:
    """Start with X̂(0) = X(0) (measured) and d̂(0) = d_hat0 (default 0); a velocity-loop model
    starts from rest (u_bar None reads as ū = 0)."""
    n = pose.shape[0]
    d0 = np.zeros((n, 2)) if d_hat0 is None else np.array(d_hat0, dtype=float)
    return ObserverState(
        x_hat=np.array(pose, dtype=float),
        d_hat=d0,
        theta_prev=np.array(pose[:, 2], dtype=float),
        xi_prev=np.zeros((n, 3)),
    )


def model_gain(p: ObserverParams, dt_s: float) -> float:
    """a_m = 1 − e^(−T/τ_m) of the velocity-loop model (0 without one)."""
    return -math.expm1(-dt_s / p.model_lag_s) if p.model_lag_s > 0.0 else 0.0


def gain(r: np.ndarray, exponent: float, threshold: float, offset: float, inner: str) -> np.ndarray:
    """h or g of (11)/(12): r^(exponent−1) + offset above the threshold, the inner branch below."""
    outer = np.maximum(r, threshold) ** (exponent - 1.0)
    if inner == "one_minus_gamma":
        outer = np.where(r > threshold, outer, threshold ** (1.0 - exponent))
    return outer + offset


def residual(state: ObserverState, pose: np.ndarray) -> np.ndarray:
    """ξ = X − X̂ with the θ component wrapped, shape (N, 3)."""
    xi = pose - state.x_hat
    xi[:, 2] = wrap_angle(xi[:, 2])
    return xi


def correct(
    state: ObserverState, pose: np.ndarray, p: ObserverParams, dt_s: float
) -> tuple[ObserverState, np.ndarray]:
    """Tick k: from the measured X(k), the disturbance estimate d̂(k). Returns (state, ξ(k))."""
    p = p.effective()
    xi = residual(state, pose)
    xs = state.xi_prev if p.scheme == "explicit" else xi
    r = np.sqrt((xs * xs).sum(axis=1))
    g = gain(r, p.eta, p.lam, p.chi, p.inner_gain)
    if holonomic(p):
        dw = state.d_world if state.d_world is not None else np.zeros((xs.shape[0], 3))
        dw = dw + (dt_s * p.zeta) * g[:, None] * xs
        th = pose[:, 2]
        c, s = np.cos(th), np.sin(th)
        d_hat = np.stack([dw[:, 0] * c + dw[:, 1] * s, dw[:, 2]], axis=1)
        d_lat = dw[:, 1] * c - dw[:, 0] * s
        return replace(state, d_hat=d_hat, d_world=dw, d_lat=d_lat), xi
    d_hat = state.d_hat + (dt_s * p.zeta) * g[:, None] * apply_lambda_t(state.theta_prev, xs)
    return replace(state, d_hat=d_hat), xi


def compensation(
    prev: ObserverState,
    new: ObserverState,
    pose: np.ndarray,
    p: ObserverParams,
    dt_s: float,
    fresh: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """What the command subtracts at tick k: (c (N, 2) in the (v, w) channels, c_lat (N,) or
    None, m/s body left), from the observer before (``prev``, tick k−1) and after (``new``)
    this tick's correction.

    Without a velocity-loop model c = d̂(k) (34). With one, the estimate is of a disturbance
    after the lag while the command acts before it, so the compensation inverts the modelled
    lag to first order: c = d̂(k) + τ_m (d̂(k) − d̂(k−1)) / T (a lead, on the lagged channels
    only: the multicopter's yaw has no lag), so that what the vehicle achieves, lag(c),
    follows d̂ instead of trailing it by τ. ``fresh`` (N,) bool: rows whose observer restarted
    this tick (no lead). docs/multicopter.md §3 bounds the loop this closes under mismatch."""
    if p.model_lag_s <= 0.0:
        return new.d_hat, None
    k = p.model_lag_s / dt_s
    if holonomic(p):
        z = np.zeros((pose.shape[0], 3))
        dw = new.d_world if new.d_world is not None else z
        dw_prev = prev.d_world if prev.d_world is not None else z
        lead = dw + k * (dw - dw_prev)
        lead[:, 2] = dw[:, 2]
        if fresh is not None:
            lead = np.where(fresh[:, None], dw, lead)
        th = pose[:, 2]
        c, s = np.cos(th), np.sin(th)
        comp = np.stack([lead[:, 0] * c + lead[:, 1] * s, lead[:, 2]], axis=1)
        return comp, lead[:, 1] * c - lead[:, 0] * s
    lead = new.d_hat + k * (new.d_hat - prev.d_hat)
    if fresh is not None:
        lead = np.where(fresh[:, None], new.d_hat, lead)
    return lead, None


def holonomic(p: ObserverParams) -> bool:
    """The multicopter model: disturbance in all three world channels, lateral command."""
    return p.model_lag_s > 0.0 and p.model_frame == "multicopter"


def predict(
    state: ObserverState,
    pose: np.ndarray,
    u: np.ndarray,
    xi: np.ndarray,
    p: ObserverParams,
    dt_s: float,
    u_lat: np.ndarray | None = None,
) -> ObserverState:
    """Tick k, after the command u(k) (as applied, before the disturbance) is known: X̂(k+1).
    u_lat (N,): the multicopter's lateral command v_r (m/s, body left; None = 0)."""
    p = p.effective()
    r = np.sqrt((xi * xi).sum(axis=1))
    h = gain(r, p.gamma, p.varsigma, p.beta, p.inner_gain)
    theta = pose[:, 2]
    if p.model_lag_s > 0.0:
        if model_limited(p):
            u_bar, a_bar, rate, shaped = _achieved_limited(state, theta, u, p, dt_s, u_lat)
            state = replace(state, a_bar=a_bar, shaped=shaped)
        else:
            u_bar, rate = _achieved(state, theta, u, p, model_gain(p, dt_s), u_lat)
        if holonomic(p):
            dw = state.d_world if state.d_world is not None else np.zeros((xi.shape[0], 3))
            dist = dw
        else:
            dist = apply_lambda(theta, state.d_hat)
        x_hat = state.x_hat + dt_s * (rate + dist) + (dt_s * p.alpha) * h[:, None] * xi
        return replace(state, x_hat=x_hat, theta_prev=theta.copy(), xi_prev=xi, u_bar=u_bar)
    x_hat = (
        state.x_hat
        + dt_s * apply_lambda(theta, u + state.d_hat)
        + (dt_s * p.alpha) * h[:, None] * xi
    )
    return ObserverState(x_hat=x_hat, d_hat=state.d_hat, theta_prev=theta.copy(), xi_prev=xi)


def _achieved(
    state: ObserverState,
    theta: np.ndarray,
    u: np.ndarray,
    p: ObserverParams,
    a_m: float,
    u_lat: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The model's ū(k+1) (N, 2) from ū(k) and the command u(k) (N, 2) (and the lateral
    command, N), and the pose rate (N, 3) it gives, (ẋ, ẏ, θ̇) without the disturbance."""
    ub = state.u_bar if state.u_bar is not None else np.zeros_like(u)
    if p.model_frame == "multicopter":
        c, s = np.cos(theta), np.sin(theta)
        if u_lat is None:
            target = np.stack([u[:, 0] * c, u[:, 0] * s], axis=1)
        else:
            target = np.stack([u[:, 0] * c - u_lat * s, u[:, 0] * s + u_lat * c], axis=1)
        u_bar = ub + a_m * (target - ub)
        rate = np.stack([u_bar[:, 0], u_bar[:, 1], u[:, 1]], axis=1)
    else:
        u_bar = ub + a_m * (u - ub)
        rate = apply_lambda(theta, u_bar)
    return u_bar, rate


def model_limited(p: ObserverParams) -> bool:
    """The multicopter model with acceleration or jerk limits (the plant's own step)."""
    return holonomic(p) and (p.model_accel_m_s2 != math.inf or p.model_jerk_m_s3 != math.inf)


SHAPED_M_S = 1e-9  # a limit moved V̄(k+1) by more than rounding (m/s)


def _achieved_limited(
    state: ObserverState,
    theta: np.ndarray,
    u: np.ndarray,
    p: ObserverParams,
    dt_s: float,
    u_lat: np.ndarray | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``_achieved`` for a multicopter whose velocity loop limits acceleration and jerk: V̄ is
    stepped by the plant's own velocity update (swarm_common.multicopter.step, still air) with
    τ_m and those limits, so that the prediction stays exact where the vehicle's shaping (not
    its lag) sets the response. Returns (V̄(k+1), Ā(k), rate, shaped), shapes (N, 2), (N, 2),
    (N, 3), (N,): shaped where the limits moved V̄(k+1) from the lag's own response by more
    than SHAPED_M_S (the command was not flown as the lag model says)."""
    n = u.shape[0]
    c, s = np.cos(theta), np.sin(theta)
    lat = np.zeros(n) if u_lat is None else u_lat
    target = np.stack([u[:, 0] * c - lat * s, u[:, 0] * s + lat * c], axis=1)
    st = multicopter.MulticopterState(
        pose=np.zeros((n, 3)),
        vel=state.u_bar if state.u_bar is not None else np.zeros((n, 2)),
        acc=state.a_bar if state.a_bar is not None else np.zeros((n, 2)),
    )
    mp = multicopter.MulticopterParams(
        velocity_lag_s=p.model_lag_s,
        max_accel_m_s2=p.model_accel_m_s2,
        max_jerk_m_s3=p.model_jerk_m_s3,
    )
    new = multicopter.step(st, target, u[:, 1], np.zeros((n, 2)), dt_s, mp)
    rate = np.stack([new.vel[:, 0], new.vel[:, 1], u[:, 1]], axis=1)
    lag_only = target + (st.vel - target) * math.exp(-dt_s / p.model_lag_s)
    off = new.vel - lag_only
    shaped = np.sqrt((off * off).sum(axis=1)) > SHAPED_M_S
    return new.vel, new.acc, rate, shaped


def amend(
    state: ObserverState,
    rows: np.ndarray,
    du: np.ndarray,
    dt_s: float,
    p: ObserverParams | None = None,
    du_lat: np.ndarray | None = None,
) -> ObserverState:
    """The last ``predict`` of agents ``rows`` redone for the command actually flown, when it
    differs from the one predicted with: X̂(k+1) += T Λ(θ(k)) (u_flown − u), du = (len(rows),
    2) (u enters (10) linearly, so this is that prediction; with a velocity-loop model it
    enters through a_m, linearly too, with the lateral command's change du_lat (len(rows),)
    m/s body left, the multicopter model). Other rows keep their bits."""
    x_hat = state.x_hat.copy()
    if p is None or p.model_lag_s <= 0.0 or state.u_bar is None:
        x_hat[rows] += dt_s * apply_lambda(state.theta_prev[rows], du)
        return replace(state, x_hat=x_hat)
    a_m = model_gain(p, dt_s)
    th = state.theta_prev[rows]
    zero = ObserverState(x_hat, state.d_hat, state.theta_prev, state.xi_prev,
                         np.zeros((len(rows), 2)))  # fmt: skip
    dub, rate = _achieved(zero, th, du, p, a_m, du_lat)
    u_bar = state.u_bar.copy()
    u_bar[rows] += dub
    x_hat[rows] += dt_s * rate
    return replace(state, x_hat=x_hat, u_bar=u_bar)


def error_matrix(p: ObserverParams, dt_s: float, r: float = 0.0, theta: float = 0.0) -> np.ndarray:
    """The 5×5 linearised estimation-error matrix Γ(k+1) = A Γ(k) at residual norm r.

    Γ = (ξ, φ), φ = d − d̂. Used to show which scheme is stable (spectral radius < 1).
    """
    p = p.effective()
    h = float(gain(np.array([r]), p.gamma, p.varsigma, p.beta, p.inner_gain)[0])
    g = float(gain(np.array([r]), p.eta, p.lam, p.chi, p.inner_gain)[0])
    lam = np.array([[np.cos(theta), 0.0], [np.sin(theta), 0.0], [0.0, 1.0]])
    a11 = (1.0 - dt_s * p.alpha * h) * np.eye(3)
    a12 = dt_s * lam
    if p.scheme == "explicit":
        a21 = -dt_s * p.zeta * g * lam.T
        a22 = np.eye(2)
    else:  # φ(k+1) = φ(k) − Tζg Λᵀ ξ(k+1)
        a21 = -dt_s * p.zeta * g * lam.T @ a11
        a22 = np.eye(2) - dt_s * p.zeta * g * lam.T @ a12
    return np.block([[a11, a12], [a21, a22]])
