"""Actor–critic policy iteration (35)–(43) with the corrections of docs/paper.md §4.

Critic  Ĵ_i = W_cᵀ φ_c(z),  φ_c(z) = (z1², z2², z3², z1z2, z1z3, z2z3)           (35)
Actor   û_i = W_aᵀ z,       W_a ∈ R^{3×2}                                          (39)

z is the consensus error e_i (7) in the paper's global frame ("global" features) or rotated
into the agent's body frame, z = (R(−θ_i) e_xy, e_θ) ("body" features, docs/paper.md §4.3).

Both updates for step k need e(k+1), so they run at tick k+1 (docs/paper.md §3):
    critic error  e_c = Ĵ(z(k)) − [C_i(k) + μ Ĵ(z(k+1))]                           (36)
    actor target  u*(k) = −(μT/2)(d_i + a_i0) R_ii⁻¹ Λ(θ(k))ᵀ ∂Ĵ/∂e |_{e(k+1)}       (40)
    actor error   e_a = û(k) − u*(k)                                                 (41)
Gradients: ∇_{W_c} = e_c φ_c(z(k)), ∇_{W_a} = z(k) e_aᵀ; with ``normalized`` each is divided by
1 + ‖φ_c‖² resp. 1 + ‖z‖² (docs/paper.md §4.1). Optimisers (m is the stored memory):
    sgd:            W ← W − ρ g
    paper_momentum: W ← W − ρ g(k) − ρ g(k−1)   ((38)/(43); doubles ρ at steady state)
    heavy_ball:     m ← β m + g;  W ← W − ρ m
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OPTIMIZERS = ("sgd", "paper_momentum", "heavy_ball")
FEATURES = ("global", "body")


@dataclass(frozen=True)
class LearnerParams:
    """Learning rates, optimiser and cost weights of (30) (paper: S = I3, R = I2, μ = 0.99)."""

    rho_critic: float = 0.1
    rho_actor: float = 0.1
    optimizer: str = "paper_momentum"
    momentum_beta: float = 0.5
    normalized: bool = True
    features: str = "body"
    mu: float = 0.99
    s_ii: np.ndarray = None  # (3, 3)
    r_ii: np.ndarray = None  # (2, 2)
    r_ij: np.ndarray = None  # (2, 2)

    def __post_init__(self) -> None:
        for name, n in (("s_ii", 3), ("r_ii", 2), ("r_ij", 2)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.eye(n))
        object.__setattr__(self, "r_ii_inv", np.linalg.inv(self.r_ii))


@dataclass(frozen=True)
class LearnerState:
    """w_c (N, 6), w_a (N, 3, 2) and the optimiser memories m_c, m_a of the same shapes."""

    w_c: np.ndarray
    w_a: np.ndarray
    m_c: np.ndarray
    m_a: np.ndarray


def init_learner(w_c: np.ndarray, w_a: np.ndarray) -> LearnerState:
    """A learner with the given initial weights and empty optimiser memory."""
    w_c = np.array(w_c, dtype=float)
    w_a = np.array(w_a, dtype=float)
    return LearnerState(w_c=w_c, w_a=w_a, m_c=np.zeros_like(w_c), m_a=np.zeros_like(w_a))


def features(
    e: np.ndarray, theta: np.ndarray, kind: str, cs: tuple[np.ndarray, np.ndarray] | None = None
) -> np.ndarray:
    """z from e (N, 3): unchanged for "global", rotated by −θ (the agent's heading) for "body".

    cs optionally carries (cos θ, sin θ) already computed by the caller.
    """
    if kind == "global":
        return e
    c, s = (np.cos(theta), np.sin(theta)) if cs is None else cs
    z = np.empty_like(e)
    z[:, 0] = c * e[:, 0] + s * e[:, 1]
    z[:, 1] = -s * e[:, 0] + c * e[:, 1]
    z[:, 2] = e[:, 2]
    return z


_PI = np.array([0, 1, 2, 0, 0, 1])
_PJ = np.array([0, 1, 2, 1, 2, 2])
# ∂Ĵ/∂z = M z with M symmetric: M = [[2w1, w4, w5], [w4, 2w2, w6], [w5, w6, 2w3]]
_MI = np.array([0, 3, 4, 3, 1, 5, 4, 5, 2])
_MS = np.array([2.0, 1.0, 1.0, 1.0, 2.0, 1.0, 1.0, 1.0, 2.0])


def phi_c(z: np.ndarray) -> np.ndarray:
    """Critic features (35): (N, 3) -> (N, 6) = (z1², z2², z3², z1z2, z1z3, z2z3)."""
    return z[:, _PI] * z[:, _PJ]


def critic_grad_z(w_c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """∂Ĵ/∂z = (∂φ_c/∂z)ᵀ W_c, shape (N, 3)."""
    m = (w_c[:, _MI] * _MS).reshape(-1, 3, 3)
    return np.matmul(m, z[:, :, None])[:, :, 0]


def critic_grad_e(w_c: np.ndarray, z: np.ndarray, theta: np.ndarray, kind: str) -> np.ndarray:
    """∂Ĵ/∂e in the global frame (chain rule through the body rotation), shape (N, 3)."""
    gz = critic_grad_z(w_c, z)
    if kind == "global":
        return gz
    # z_xy = R(−θ) e_xy  =>  ∂Ĵ/∂e_xy = R(θ) ∂Ĵ/∂z_xy
    c, s = np.cos(theta), np.sin(theta)
    ge = np.empty_like(gz)
    ge[:, 0] = c * gz[:, 0] - s * gz[:, 1]
    ge[:, 1] = s * gz[:, 0] + c * gz[:, 1]
    ge[:, 2] = gz[:, 2]
    return ge


def value(w_c: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Ĵ = W_cᵀ φ_c(z), shape (N,)."""
    return (w_c * phi_c(z)).sum(axis=1)


def actor(w_a: np.ndarray, z: np.ndarray) -> np.ndarray:
    """û = W_aᵀ z, shape (N, 2)."""
    return z[:, 0, None] * w_a[:, 0] + z[:, 1, None] * w_a[:, 1] + z[:, 2, None] * w_a[:, 2]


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
    return ((-0.5 * p.mu * dt_s) * gain)[:, None] * (lt @ p.r_ii_inv.T)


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
) -> tuple[LearnerState, UpdateInfo]:
    """One critic and one actor step for step k−1, run at tick k.

    z_prev = z(k−1), z = z(k); theta_prev = θ(k−1), theta = θ(k); cost_prev = C_i(k−1) (N,).
    f_prev, f: φ_c(z_prev), φ_c(z) if the caller has them. Both gradients use the weights
    before this update.
    """
    f_prev = phi_c(z_prev) if f_prev is None else f_prev
    f = phi_c(z) if f is None else f
    j_prev = (s.w_c * f_prev).sum(axis=1)
    j_next = (s.w_c * f).sum(axis=1)
    e_c = j_prev - (cost_prev + p.mu * j_next)
    g_c = e_c[:, None] * f_prev
    u_star = optimal_command(s.w_c, z, theta, theta_prev, gain, p, dt_s)
    e_a = actor(s.w_a, z_prev) - u_star
    g_a = z_prev[:, :, None] * e_a[:, None, :]
    if p.normalized:
        g_c = g_c / (1.0 + (f_prev * f_prev).sum(axis=1))[:, None]
        g_a = g_a / (1.0 + (z_prev * z_prev).sum(axis=1))[:, None, None]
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
    return LearnerState(w_c=w_c, w_a=w_a, m_c=m_c, m_a=m_a), UpdateInfo(e_c, e_a, u_star)


def riccati_init(
    gain: np.ndarray,
    v0_m_s: float,
    w0_rad_s: float,
    thetas: np.ndarray,
    p: LearnerParams,
    dt_s: float,
    tol: float = 1e-12,
    max_iter: int = 200_000,
) -> tuple[np.ndarray, np.ndarray]:
    """Critic and actor weights from the discounted LQR of the linearised error dynamics.

    Linearised about the leader's motion (v0, w0) in the follower's body frame (docs/paper.md §3):
    z(k+1) = A z + B δu, A = I + T[[0, w0, 0], [−w0, 0, v0], [0, 0, 0]], B = (d_i+a_i0) T
    [[1, 0], [0, 0], [0, 1]], cost Σ μ^k (zᵀ S z + δuᵀ R δu). P solves the discounted Riccati
    equation, K = μ (R + μ BᵀPB)⁻¹ BᵀPA. For "global" features P and K are rotated by the
    initial heading θ_i(0) (a global-frame quadratic cannot follow the rotation; it is exact at
    t = 0 only). Returns w_c (N, 6) and w_a (N, 3, 2).
    """
    n = gain.shape[0]
    w_c = np.zeros((n, 6))
    w_a = np.zeros((n, 3, 2))
    a = np.eye(3) + dt_s * np.array([[0.0, w0_rad_s, 0.0], [-w0_rad_s, 0.0, v0_m_s], [0, 0, 0]])
    e32 = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for i in range(n):
        c = float(gain[i])
        if c not in cache:
            b = c * dt_s * e32
            pm = np.array(p.s_ii, dtype=float)
            for _ in range(max_iter):
                bpb = p.r_ii + p.mu * b.T @ pm @ b
                k = p.mu * np.linalg.solve(bpb, b.T @ pm @ a)
                pn = p.s_ii + p.mu * a.T @ pm @ (a - b @ k)
                pn = 0.5 * (pn + pn.T)
                if np.max(np.abs(pn - pm)) <= tol * max(1.0, np.max(np.abs(pn))):
                    pm = pn
                    break
                pm = pn
            k = p.mu * np.linalg.solve(p.r_ii + p.mu * b.T @ pm @ b, b.T @ pm @ a)
            cache[c] = (pm, k)
        pm, k = cache[c]
        if p.features == "global":
            ct, st = np.cos(thetas[i]), np.sin(thetas[i])
            rot = np.array([[ct, st, 0.0], [-st, ct, 0.0], [0.0, 0.0, 1.0]])  # z = rot e
            pm = rot.T @ pm @ rot
            k = k @ rot
        w_c[i] = [pm[0, 0], pm[1, 1], pm[2, 2], 2 * pm[0, 1], 2 * pm[0, 2], 2 * pm[1, 2]]
        w_a[i] = -k.T
    return w_c, w_a
