"""One actor–critic step (36)–(43), run at tick k for step k−1: the actor target u* (40),
the critic and actor gradients, the optimisers (sgd, paper_momentum, heavy_ball) and the
alternatives the settings select (LSTD critic, greedy and Hewer actors)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarm_ctl.core.learning.basis import actor, critic_grad_z, phi_c
from swarm_ctl.core.learning.lstd import lstd_step
from swarm_ctl.core.learning.types import LearnerParams, LearnerState

_add = np.add.reduce  # what ndarray.sum calls: the same sums, without its Python layer


def optimal_command(
    w_c: np.ndarray,
    z_next: np.ndarray,
    theta_next: np.ndarray,
    theta: np.ndarray,
    gain: np.ndarray,
    p: LearnerParams,
    dt_s: float,
) -> np.ndarray:
    """u* of (33)/(40) with the critic's gradient at e(k+1): −(μT/2)(d_i+a_i0) R⁻¹ Λ(θ(k))ᵀ ∇Ĵ.

    z_next, theta_next: features and heading at k+1 (the critic is evaluated there); theta: θ(k),
    the heading through which u(k) acted; gain (N,) = d_i + a_i0.
    """
    gz = critic_grad_z(w_c, z_next)
    # Λ(θ)ᵀ ∂Ĵ/∂e; with body features ∂Ĵ/∂e_xy = R(θ_next) ∂Ĵ/∂z_xy, so the product only needs
    # the angle θ − θ_next.
    a = theta - theta_next if p.features == "body" else theta
    c, s = np.cos(a), np.sin(a)
    lt = np.empty((gz.shape[0], 2))
    lt[:, 0] = c * gz[:, 0] + s * gz[:, 1]
    lt[:, 1] = gz[:, 2]
    # R⁻¹ Λᵀ∇Ĵ elementwise, not a BLAS gemm (whose bits depend on the batch size)
    if p.r_ii_inv_diag is not None:
        rl = lt * p.r_ii_inv_diag
    else:
        ri = p.r_ii_inv
        rl = lt[:, 0, None] * ri[:, 0] + lt[:, 1, None] * ri[:, 1]
    return ((-0.5 * p.mu * dt_s) * gain)[:, None] * rl


@dataclass(frozen=True)
class UpdateInfo:
    """Diagnostics of one update: critic and actor errors (N,) / (N, 2), actor target (N, 2)."""

    e_c: np.ndarray
    e_a: np.ndarray
    u_star: np.ndarray


def update(
    s: LearnerState,
    z_prev: np.ndarray,
    z: np.ndarray,
    theta_prev: np.ndarray,
    theta: np.ndarray,
    cost_prev: np.ndarray,
    gain: np.ndarray,
    p: LearnerParams,
    dt_s: float,
    f_prev: np.ndarray | None = None,
    f: np.ndarray | None = None,
    du_prev: np.ndarray | None = None,
) -> tuple[LearnerState, UpdateInfo]:
    """One critic and one actor step for step k−1, run at tick k.

    z_prev = z(k−1), z = z(k); theta_prev = θ(k−1), theta = θ(k); cost_prev = C_i(k−1) (N,).
    f_prev, f: φ_c(z_prev), φ_c(z) if the caller has them. du_prev (N, 2): the input flown at
    k−1 relative to the feed-forward (actor + probe), needed by ``lstd_offpolicy``. Both
    gradients use the weights before this update.
    """
    f_prev = phi_c(z_prev) if f_prev is None else f_prev
    f = phi_c(z) if f is None else f
    j_prev = _add(s.w_c * f_prev, axis=1)
    j_next = _add(s.w_c * f, axis=1)
    e_c = j_prev - (cost_prev + p.mu * j_next)
    g_c = e_c[:, None] * f_prev
    u_star = optimal_command(s.w_c, z, theta, theta_prev, gain, p, dt_s)
    e_a = actor(s.w_a, z_prev) - u_star
    g_a = z_prev[:, :, None] * e_a[:, None, :]
    if p.normalized:
        g_c = g_c / (p.critic_eps + _add(f_prev * f_prev, axis=1))[:, None]
        g_a = g_a / (p.actor_eps + _add(z_prev * z_prev, axis=1))[:, None, None]
    lm, lb, ln, lg = s.lm, s.lb, s.ln, s.lg
    if p.critic == "lstd":
        # no critic gradient: the critic jumps to the window's least-squares solution below
        g_c = np.zeros_like(g_c)
    if p.optimizer == "sgd":
        w_c = s.w_c - p.rho_critic * g_c
        w_a = s.w_a - p.rho_actor * g_a
        m_c, m_a = s.m_c, s.m_a
    elif p.optimizer == "paper_momentum":
        w_c = s.w_c - p.rho_critic * (g_c + s.m_c)
        w_a = s.w_a - p.rho_actor * (g_a + s.m_a)
        m_c, m_a = g_c, g_a
    else:  # heavy_ball
        m_c = p.momentum_beta * s.m_c + g_c
        m_a = p.momentum_beta * s.m_a + g_a
        w_c = s.w_c - p.rho_critic * m_c
        w_a = s.w_a - p.rho_actor * m_a
    if p.critic == "lstd":
        if p.lstd_offpolicy and du_prev is not None:
            f, cost_prev = _on_policy_sample(s.w_a, z_prev, du_prev, z, cost_prev, gain, p, dt_s)
        w_c_old = s.w_c
        w_c, lm, lb, ln, lg = lstd_step(s, f_prev, f, cost_prev, p)
        if p.actor == "hewer":
            # Hewer/Kleinman policy iteration: the actor is held during an evaluation window
            # and jumps to the greedy policy of the newly evaluated critic when it closes
            new_c = np.any(w_c != w_c_old, axis=1)
            if new_c.any():
                w_a = np.where(new_c[:, None, None], greedy_actor(w_c, gain, p, dt_s), s.w_a)
            else:
                w_a = s.w_a
            m_a = s.m_a
    elif p.actor == "hewer":
        w_a, m_a = s.w_a, s.m_a  # needs the windowed critic (config refuses it otherwise)
    if p.actor == "greedy":
        # policy improvement in closed form: the actor relaxes (rate ρ_a per step) toward the
        # critic's greedy linear policy, K = μ (R + μ BᵀP̂B)⁻¹ BᵀP̂ with B = (d_i + a_i0) T E
        # (the input model (33) already uses; A ≈ I, an O(T v0) approximation)
        w_a = s.w_a - p.rho_actor * (s.w_a - greedy_actor(w_c, gain, p, dt_s))
        m_a = s.m_a
    new = LearnerState(w_c=w_c, w_a=w_a, m_c=m_c, m_a=m_a, lm=lm, lb=lb, ln=ln, lg=lg)
    return new, UpdateInfo(e_c, e_a, u_star)


def greedy_actor(w_c: np.ndarray, gain: np.ndarray, p: LearnerParams, dt_s: float) -> np.ndarray:
    """The actor weights (N, 3, 2) of the critic's greedy policy in body features:
    W_a = −Kᵀ, K = μ (R + μ BᵀP̂B)⁻¹ BᵀP̂, B = (d_i + a_i0) T [[1, 0], [0, 0], [0, 1]]."""
    # Bᵀ P̂ / (c T) = rows 1 and 3 of P̂: (w1, w4/2, w5/2) and (w5/2, w6/2, w3), as one (N, 6)
    # array r0 | r2 (each element the product it was as two rows: x · 1.0 is x)
    ct = gain * dt_s
    n = w_c.shape[0]
    rr = (w_c[:, _R_COLS] * _R_HALF) * ct[:, None]
    # M = R + μ BᵀP̂B (2×2), inverted in closed form: m00, m01, m10, m11 = r_ii + μ c T (...)
    m = p.r_ii.reshape(4) + (p.mu * ct)[:, None] * rr[:, _M_COLS]
    f = p.mu / (m[:, 0] * m[:, 3] - m[:, 1] * m[:, 2])
    fm = f[:, None] * m[:, _F_COLS]  # f m11, f m00 | f m01, f m10
    x = rr.reshape(n, 2, 3)  # (r0, r2); x[:, ::-1] is (r2, r0)
    # K's rows: (f m11) r0 − (f m01) r2 and (f m00) r2 − (f m10) r0
    k = fm[:, :2, None] * x - fm[:, 2:, None] * x[:, ::-1]
    return -np.swapaxes(k, 1, 2)


_R_COLS = np.array([0, 3, 4, 4, 5, 2])  # greedy_actor's r0 | r2 from w_c ...
_R_HALF = np.array([1.0, 0.5, 0.5, 0.5, 0.5, 1.0])  # ... and their factors
_M_COLS = np.array([0, 2, 3, 5])  # the entries of r0 | r2 in M = R + μ BᵀP̂B
_F_COLS = np.array([3, 0, 1, 2])  # m11, m00, m01, m10


def _on_policy_sample(
    w_a: np.ndarray,
    z_prev: np.ndarray,
    du_prev: np.ndarray,
    z: np.ndarray,
    cost_prev: np.ndarray,
    gain: np.ndarray,
    p: LearnerParams,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(φ_c(z_on), C_on): the transition as the actor alone would have made it.

    The flown input was the actor's û = W_aᵀ z(k−1) plus n (the probe): through the input
    model z(k) = A z + B δu, B = (d_i + a_i0) T [[1, 0], [0, 0], [0, 1]], the actor's
    successor is z(k) − B n, and its stage cost charges û instead of û + n. With this, the
    probe excites every direction of φ_c without biasing the value toward that of "actor +
    probe" (an off-policy correction through the same input model as the greedy step).
    """
    u_a = actor(w_a, z_prev)
    n = du_prev - u_a
    ct = gain * dt_s
    z_on = z.copy()
    z_on[:, 0] -= ct * n[:, 0]
    z_on[:, 2] -= ct * n[:, 1]
    r = p.r_ii
    own_flown = np.einsum("ni,ij,nj->n", du_prev, r, du_prev)
    own_actor = np.einsum("ni,ij,nj->n", u_a, r, u_a)
    return phi_c(z_on), cost_prev - own_flown + own_actor
