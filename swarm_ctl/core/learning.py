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
critic_eps + ‖φ_c‖² resp. actor_eps + ‖z‖² (docs/paper.md §4.1 uses 1 for both; a small eps
makes the step scale-invariant). Optimisers (m is the stored memory):
    sgd:            W ← W − ρ g
    paper_momentum: W ← W − ρ g(k) − ρ g(k−1)   ((38)/(43); doubles ρ at steady state)
    heavy_ball:     m ← β m + g;  W ← W − ρ m
Alternatives (docs/learning.md says which is used and why): ``critic = "lstd"`` replaces the
critic step by windowed least-squares policy evaluation (``lstd_offpolicy``: of the actor
alone, the probe taken out through the input model); ``actor = "greedy"`` relaxes the actor
toward the critic's greedy linear policy in closed form (``greedy_actor``) instead of the
regression onto u*; ``actor = "hewer"`` holds it during an LSTD window and sets it to that
greedy policy when the window closes (Hewer/Kleinman policy iteration);
``lstd_min_excitation`` extends a window whose data do not identify all six critic weights;
``neighbour_cost = False`` leaves the neighbours' inputs out of the learner's stage cost (they
are not a function of z, so they bias the evaluation: docs/learning.md §3c).

Initial policies and the yardsticks of the reports live here too: the discounted Riccati
solution of the linearised error dynamics (``riccati``; ``coupled_riccati`` for all followers
stacked), the exact value of a linear policy
(``policy_value``), and the distance / excess cost of learned weights (``policy_report``);
those use scipy.linalg, imported only when called (the control step needs numpy alone).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

OPTIMIZERS = ("sgd", "paper_momentum", "heavy_ball")
FEATURES = ("global", "body")
CRITICS = ("gradient", "lstd")
ACTORS = ("gradient", "greedy", "hewer")


# the default of LearnerParams' weight matrices: None, which __post_init__ replaces by the
# identity (typed Any so that the fields can say what they hold once built)
_IDENTITY: Any = None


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
    s_ii: np.ndarray = _IDENTITY  # (3, 3)
    r_ii: np.ndarray = _IDENTITY  # (2, 2)
    r_ij: np.ndarray = _IDENTITY  # (2, 2)
    critic: str = "gradient"  # "gradient": (36)–(38) step; "lstd": windowed least squares
    actor_eps: float = 1.0  # actor gradient normalised by actor_eps + ‖z‖² (m²)
    critic_eps: float = 1.0  # critic gradient normalised by critic_eps + ‖φ_c‖² (m⁴)
    actor: str = "gradient"  # "gradient": regression onto u* (39)–(43); "greedy": see update
    lstd_window: int = 200  # steps per LSTD policy-evaluation window
    lstd_eps: float = 1e-4  # sample weight 1/(lstd_eps + ‖φ_c‖²) (m⁴)
    lstd_reg: float = 1e-3  # ridge toward the previous critic, per sample of the window
    lstd_offpolicy: bool = False  # evaluate the actor, not actor + probe (see _lstd_step)
    # persistence of excitation: a window whose normalised Gram matrix Σ ω φφᵀ has
    # λmin/λmax below this is not solved but extended by another window (0: off)
    lstd_min_excitation: float = 0.0
    # the learner's stage cost charges the in-neighbours' inputs (30); False: only its own
    # error and input, the part of (30) its policy can change (docs/learning.md §3c)
    neighbour_cost: bool = True
    if TYPE_CHECKING:  # derived by __post_init__, not fields: R⁻¹, and its diagonal if R is
        r_ii_inv: np.ndarray = field(init=False)
        r_ii_inv_diag: np.ndarray | None = field(init=False)

    def __post_init__(self) -> None:
        for name, n in (("s_ii", 3), ("r_ii", 2), ("r_ij", 2)):
            if getattr(self, name) is None:
                object.__setattr__(self, name, np.eye(n))
        object.__setattr__(self, "r_ii_inv", np.linalg.inv(self.r_ii))
        ri = self.r_ii_inv
        object.__setattr__(self, "r_ii_inv_diag", None if ri[0, 1] or ri[1, 0] else np.diag(ri))


@dataclass(frozen=True)
class LearnerState:
    """w_c (N, 6), w_a (N, 3, 2) and the optimiser memories m_c, m_a of the same shapes."""

    w_c: np.ndarray
    w_a: np.ndarray
    m_c: np.ndarray
    m_a: np.ndarray
    # LSTD accumulators of the current evaluation window (critic = "lstd"), ψ = (φ_c, 1):
    # lm (N, 7, 7) = Σ ω ψ(k)(ψ(k) − μ ψ(k+1))ᵀ, lb (N, 7) = Σ ω ψ(k) C(k), ln (N,) samples
    lm: np.ndarray
    lb: np.ndarray
    ln: np.ndarray
    # lg (N, 6, 6) = Σ ω φ_c(k) φ_c(k)ᵀ, the window's excitation (lstd_min_excitation)
    lg: np.ndarray


def init_learner(w_c: np.ndarray, w_a: np.ndarray) -> LearnerState:
    """A learner with the given initial weights and empty optimiser memory."""
    w_c = np.array(w_c, dtype=float)
    w_a = np.array(w_a, dtype=float)
    n = w_c.shape[0]
    return LearnerState(
        w_c=w_c,
        w_a=w_a,
        m_c=np.zeros_like(w_c),
        m_a=np.zeros_like(w_a),
        lm=np.zeros((n, 7, 7)),
        lb=np.zeros((n, 7)),
        ln=np.zeros(n, dtype=np.int64),
        lg=np.zeros((n, 6, 6)),
    )


def restore(s: LearnerState, mask: np.ndarray, w_c: np.ndarray, w_a: np.ndarray) -> LearnerState:
    """The learner with agents ``mask`` (N,) bool set to weights w_c (N, 6), w_a (N, 3, 2) and
    their optimiser memory and LSTD window emptied (the others unchanged)."""
    fresh = init_learner(w_c, w_a)
    m1, m2, m3 = mask[:, None], mask[:, None, None], mask
    return LearnerState(
        w_c=np.where(m1, fresh.w_c, s.w_c),
        w_a=np.where(m2, fresh.w_a, s.w_a),
        m_c=np.where(m1, 0.0, s.m_c),
        m_a=np.where(m2, 0.0, s.m_a),
        lm=np.where(m2, 0.0, s.lm),
        lb=np.where(m1, 0.0, s.lb),
        ln=np.where(m3, 0, s.ln),
        lg=np.where(m2, 0.0, s.lg),
    )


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
    # elementwise, not np.matmul: a stacked matmul's bits depend on the batch size (numpy picks
    # BLAS or its own loop by shape), and an agent's row must not depend on its batch
    return m[:, :, 0] * z[:, 0, None] + m[:, :, 1] * z[:, 1, None] + m[:, :, 2] * z[:, 2, None]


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
    j_prev = (s.w_c * f_prev).sum(axis=1)
    j_next = (s.w_c * f).sum(axis=1)
    e_c = j_prev - (cost_prev + p.mu * j_next)
    g_c = e_c[:, None] * f_prev
    u_star = optimal_command(s.w_c, z, theta, theta_prev, gain, p, dt_s)
    e_a = actor(s.w_a, z_prev) - u_star
    g_a = z_prev[:, :, None] * e_a[:, None, :]
    if p.normalized:
        g_c = g_c / (p.critic_eps + (f_prev * f_prev).sum(axis=1))[:, None]
        g_a = g_a / (p.actor_eps + (z_prev * z_prev).sum(axis=1))[:, None, None]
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
        w_c, lm, lb, ln, lg = _lstd_step(s, f_prev, f, cost_prev, p)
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
    # Bᵀ P̂ / (c T) = rows 1 and 3 of P̂: (w1, w4/2, w5/2) and (w5/2, w6/2, w3)
    ct = gain * dt_s
    r0 = np.stack([w_c[:, 0], 0.5 * w_c[:, 3], 0.5 * w_c[:, 4]], axis=1) * ct[:, None]
    r2 = np.stack([0.5 * w_c[:, 4], 0.5 * w_c[:, 5], w_c[:, 2]], axis=1) * ct[:, None]
    # M = R + μ BᵀP̂B (2×2), inverted in closed form
    m00 = p.r_ii[0, 0] + p.mu * ct * r0[:, 0]
    m01 = p.r_ii[0, 1] + p.mu * ct * r0[:, 2]
    m10 = p.r_ii[1, 0] + p.mu * ct * r2[:, 0]
    m11 = p.r_ii[1, 1] + p.mu * ct * r2[:, 2]
    f = p.mu / (m00 * m11 - m01 * m10)
    k = np.empty((w_c.shape[0], 2, 3))
    k[:, 0] = (f * m11)[:, None] * r0 - (f * m01)[:, None] * r2
    k[:, 1] = (f * m00)[:, None] * r2 - (f * m10)[:, None] * r0
    return -np.swapaxes(k, 1, 2)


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


def _lstd_step(
    s: LearnerState, f_prev: np.ndarray, f: np.ndarray, cost_prev: np.ndarray, p: LearnerParams
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Accumulate one LSTD sample; at the end of a window solve for the critic.

    Policy evaluation of the actor flown during the window: (W_c, b) solves
    Σ ω ψ(k) (ψ(k) − μ ψ'(k+1))ᵀ (W_c, b) = Σ ω ψ(k) C(k) with ψ = (φ_c, 1), ψ' = (φ_c, 1)
    (the Bellman equation (31) projected on the features, LSTD). The constant b absorbs the
    cost that noise (the observer's residual, the neighbours' moves) adds to every value,
    μ tr(PΣ)/(1 − μ), which would otherwise bend the quadratic; it is not kept. The sample
    weight ω = 1/(ε + ‖φ(k)‖²) makes small and large errors count alike; a ridge
    δ (W_c − W_c,old) keeps a window without excitation from moving the critic. A solution
    that is not finite, or (``lstd_offpolicy``) whose quadratic is not positive definite, is
    refused (the old critic stays).

    Persistence of excitation (``lstd_min_excitation`` > 0): a window whose Gram matrix
    G = Σ ω φφᵀ has λmin(G)/λmax(G) below the threshold does not identify all six weights; it
    is not solved, its sums are kept and the window is extended by another ``lstd_window``
    steps (the actor is held meanwhile with ``actor = "hewer"``, so the data stay on-policy).

    Returns (w_c, lm, lb, ln, lg); lm (N, 7, 7), lb (N, 7), lg (N, 6, 6).
    """
    n = f_prev.shape[0]
    one = np.ones((n, 1))
    x = np.concatenate([f_prev, one], axis=1)
    psi = x - p.mu * np.concatenate([f, one], axis=1)
    om = 1.0 / (p.lstd_eps + (f_prev * f_prev).sum(axis=1))
    wf = om[:, None] * x
    lm = s.lm + wf[:, :, None] * psi[:, None, :]
    lb = s.lb + wf * cost_prev[:, None]
    lg = s.lg + wf[:, :6, None] * f_prev[:, None, :]
    ln = s.ln + 1
    done = (ln >= p.lstd_window) & (ln % p.lstd_window == 0)
    if not done.any():
        return s.w_c, lm, lb, ln, lg
    if p.lstd_min_excitation > 0.0:
        done &= excitation(lg) >= p.lstd_min_excitation
        if not done.any():
            return s.w_c, lm, lb, ln, lg
    delta = p.lstd_reg * ln[:, None, None] * np.eye(7)
    old = np.concatenate([s.w_c, np.zeros((n, 1))], axis=1)
    with np.errstate(all="ignore"):
        try:
            rhs = lb + (delta @ old[:, :, None])[:, :, 0]
            w_new = np.linalg.solve(lm + delta, rhs[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            w_new = np.full((n, 7), np.nan)
    w_new = w_new[:, :6]
    ok = done & np.isfinite(w_new).all(axis=1)
    if p.lstd_offpolicy:
        ok &= _positive_definite(w_new)
    w_c = np.where(ok[:, None], w_new, s.w_c)
    lm = np.where(done[:, None, None], 0.0, lm)
    lb = np.where(done[:, None], 0.0, lb)
    lg = np.where(done[:, None, None], 0.0, lg)
    ln = np.where(done, 0, ln)
    return w_c, lm, lb, ln, lg


def excitation(g: np.ndarray) -> np.ndarray:
    """λmin/λmax of Gram matrices g (N, 6, 6) (0 where not finite or all zero): how well a
    window's data identify every critic weight (1: all directions alike, 0: some unseen)."""
    with np.errstate(all="ignore"):
        ok = np.isfinite(g).all(axis=(1, 2))
        ev = np.linalg.eigvalsh(np.where(ok[:, None, None], g, 0.0))
        r = ev[:, 0] / ev[:, -1]
    return np.where(ok & (ev[:, -1] > 0), np.maximum(np.nan_to_num(r), 0.0), 0.0)


def _positive_definite(w_c: np.ndarray) -> np.ndarray:
    """(N,) bool: the critic's quadratic zᵀ P z is positive definite (NaN: False)."""
    pm = wc_to_p(np.nan_to_num(w_c, nan=0.0))
    ok = np.isfinite(w_c).all(axis=1)
    with np.errstate(all="ignore"):
        # Sylvester's criterion on the 3×3 P
        d1 = pm[:, 0, 0]
        d2 = pm[:, 0, 0] * pm[:, 1, 1] - pm[:, 0, 1] ** 2
        d3 = np.linalg.det(pm)
    return ok & (d1 > 0) & (d2 > 0) & (d3 > 0)


INITS = ("riccati", "zero", "own_value")
_E32 = np.array([[1.0, 0.0], [0.0, 0.0], [0.0, 1.0]])


def linear_model(gain: float, v0_m_s: float, w0_rad_s: float, dt_s: float):
    """(A, B) of the error dynamics linearised about the leader's motion (v0, w0), body frame.

    z(k+1) = A z(k) + B δu(k), A = I + T[[0, w0, 0], [−w0, 0, v0], [0, 0, 0]],
    B = (d_i + a_i0) T [[1, 0], [0, 0], [0, 1]]; δu is the input relative to the feed-forward.
    """
    a = np.eye(3) + dt_s * np.array([[0.0, w0_rad_s, 0.0], [-w0_rad_s, 0.0, v0_m_s], [0, 0, 0]])
    return a, gain * dt_s * _E32


def riccati(a: np.ndarray, b: np.ndarray, p: LearnerParams) -> tuple[np.ndarray, np.ndarray]:
    """Discounted LQR: P* and K* (u = −K* z) for Σ μ^k (zᵀ S z + uᵀ R u).

    ``scipy.linalg.solve_discrete_are`` with the discount folded into the model (√μ A, √μ B);
    K* = μ (R + μ BᵀP*B)⁻¹ BᵀP*A.
    """
    import scipy.linalg  # only the initialisation and reports need it, not the control step

    sq = np.sqrt(p.mu)
    pm = scipy.linalg.solve_discrete_are(sq * a, sq * b, p.s_ii, p.r_ii)
    pm = 0.5 * (pm + pm.T)
    k = p.mu * np.linalg.solve(p.r_ii + p.mu * b.T @ pm @ b, b.T @ pm @ a)
    return pm, k


def coupled_riccati(
    adjacency: np.ndarray,
    pins: np.ndarray,
    v0_m_s: float,
    w0_rad_s: float,
    p: LearnerParams,
    dt_s: float,
    feedforward: str = "neighbours",
) -> tuple[np.ndarray, np.ndarray]:
    """The yardstick of the whole swarm: the discounted LQR of all followers' errors stacked.

    z = (z_1, …, z_n) (3n) and δu = (û_1, …, û_n) (2n), linearised about the leader's motion
    at consensus (all headings equal): z(k+1) = (I ⊗ A) z + B_s δu with A of
    ``linear_model`` and B1 = T [[1, 0], [0, 0], [0, 1]]. With ``feedforward = "neighbours"``
    each follower adds its in-neighbours' nominal commands, which cancels their inputs in its
    error: B_s = diag(d_i + a_i0) ⊗ B1 (the one-step relay delay neglected), so the optimum is
    block diagonal, each block the decoupled ``riccati``. With ``"leader"`` a neighbour's input
    moves i's error: B_s = (L + A0) ⊗ B1, and the optimum needs the neighbours' errors.
    Cost Σ_k μ^k Σ_i (z_iᵀ S z_i + û_iᵀ R û_i) (no R_ij: the neighbours' inputs are their own
    decisions). adjacency (n, n) a_ij (i receives from j), pins (n,) a_i0.
    Returns P (3n, 3n) and K (2n, 3n), δu = −K z.
    """
    import scipy.linalg

    adj = np.asarray(adjacency, dtype=float)
    n = adj.shape[0]
    gain = adj.sum(axis=1) + np.asarray(pins, dtype=float)
    a, b1 = linear_model(1.0, v0_m_s, w0_rad_s, dt_s)
    coupling = np.diag(gain) if feedforward == "neighbours" else np.diag(gain) - adj
    ab, bb = np.kron(np.eye(n), a), np.kron(coupling, b1)
    q, r = np.kron(np.eye(n), p.s_ii), np.kron(np.eye(n), p.r_ii)
    sq = np.sqrt(p.mu)
    pm = scipy.linalg.solve_discrete_are(sq * ab, sq * bb, q, r)
    pm = 0.5 * (pm + pm.T)
    k = p.mu * np.linalg.solve(r + p.mu * bb.T @ pm @ bb, bb.T @ pm @ ab)
    return pm, k


@functools.lru_cache(maxsize=256)
def _riccati_cached(c: float, v0: float, w0: float, dt_s: float, mu: float, s: tuple, r: tuple):
    """riccati() of linear_model(c, v0, w0, dt_s), memoised: a pure function of its arguments
    that every simulation, report and trial asks again (tens of ms per scipy call under load)."""
    p = LearnerParams(mu=mu, s_ii=np.array(s), r_ii=np.array(r))
    a, b = linear_model(c, v0, w0, dt_s)
    pm, k = riccati(a, b, p)
    pm.flags.writeable = False
    k.flags.writeable = False
    return pm, k


def riccati_of(c: float, v0_m_s: float, w0_rad_s: float, p: LearnerParams, dt_s: float):
    """(P*, K*) of the linearised model for gain c = d_i + a_i0 (memoised, read-only arrays)."""
    s = tuple(map(tuple, np.asarray(p.s_ii, dtype=float)))
    r = tuple(map(tuple, np.asarray(p.r_ii, dtype=float)))
    return _riccati_cached(float(c), float(v0_m_s), float(w0_rad_s), float(dt_s), float(p.mu), s, r)


def policy_value(a: np.ndarray, b: np.ndarray, k: np.ndarray, p: LearnerParams) -> np.ndarray:
    """P_K: the exact discounted value zᵀ P_K z of the linear policy u = −K z on (A, B).

    P_K = S + KᵀRK + μ (A − BK)ᵀ P_K (A − BK) (``scipy.linalg.solve_discrete_lyapunov``).
    Raises ValueError if the policy is not admissible (√μ ρ(A − BK) ≥ 1: infinite cost).
    """
    import scipy.linalg

    ac = np.sqrt(p.mu) * (a - b @ k)
    if np.max(np.abs(np.linalg.eigvals(ac))) >= 1.0:
        raise ValueError("policy not admissible: sqrt(mu) * spectral radius(A - BK) >= 1")
    pk = scipy.linalg.solve_discrete_lyapunov(ac.T, p.s_ii + k.T @ p.r_ii @ k)
    return 0.5 * (pk + pk.T)


def p_to_wc(pm: np.ndarray) -> np.ndarray:
    """Critic weights (6,) of the quadratic zᵀ P z in the basis φ_c (35)."""
    return np.array([pm[0, 0], pm[1, 1], pm[2, 2], 2 * pm[0, 1], 2 * pm[0, 2], 2 * pm[1, 2]])


def wc_to_p(w_c: np.ndarray) -> np.ndarray:
    """The symmetric P (..., 3, 3) with Ĵ = zᵀ P z for critic weights (..., 6)."""
    return 0.5 * (w_c[..., _MI] * _MS).reshape(*w_c.shape[:-1], 3, 3)


def _rotation(theta: float) -> np.ndarray:
    """z = rot e for body features (x, y rotated by −θ)."""
    ct, st = np.cos(theta), np.sin(theta)
    return np.array([[ct, st, 0.0], [-st, ct, 0.0], [0.0, 0.0, 1.0]])


def initial_policy(
    kind: str,
    gain: np.ndarray,
    v0_m_s: float,
    w0_rad_s: float,
    thetas: np.ndarray,
    p: LearnerParams,
    dt_s: float,
    actor_gain_scale: float = 1.0,
    critic_scale: float = 1.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Initial critic (N, 6) and actor (N, 3, 2) weights on the linearised model.

    "riccati": critic = critic_scale · P*, actor = actor_gain_scale · K* (u = −K z);
    "own_value": actor = actor_gain_scale · K*, critic = critic_scale · P_K, the exact value
    of that actor (Lyapunov); "zero": both 0. For "global" features P and K are rotated by the
    initial heading θ_i(0) (exact at t = 0 only). Raises ValueError if "own_value" is asked of
    a non-admissible actor.
    """
    n = gain.shape[0]
    w_c = np.zeros((n, 6))
    w_a = np.zeros((n, 3, 2))
    if kind == "zero":
        return w_c, w_a
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    for i in range(n):
        c = float(gain[i])
        if c not in cache:
            a, b = linear_model(c, v0_m_s, w0_rad_s, dt_s)
            pm, k = riccati_of(c, v0_m_s, w0_rad_s, p, dt_s)
            k = actor_gain_scale * k
            pm = policy_value(a, b, k, p) if kind == "own_value" else pm
            cache[c] = (critic_scale * pm, k)
        pm, k = cache[c]
        if p.features == "global":
            rot = _rotation(thetas[i])
            pm = rot.T @ pm @ rot
            k = k @ rot
        w_c[i] = p_to_wc(pm)
        w_a[i] = -k.T
    return w_c, w_a


def riccati_init(
    gain: np.ndarray,
    v0_m_s: float,
    w0_rad_s: float,
    thetas: np.ndarray,
    p: LearnerParams,
    dt_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Critic and actor at the discounted Riccati optimum (``initial_policy("riccati", …)``)."""
    return initial_policy("riccati", gain, v0_m_s, w0_rad_s, thetas, p, dt_s)


@dataclass(frozen=True)
class PolicyReport:
    """How far learned weights are from the optimum of the linearised model, per follower.

    actor_dist, critic_dist (N,): ‖W − W*‖_F / ‖W*‖_F; excess_cost (N,): λmax(P*⁻¹ P_K) − 1
    of the actor (the worst-case relative cost increase over initial errors; inf if the actor
    is not admissible).
    """

    actor_dist: np.ndarray
    critic_dist: np.ndarray
    excess_cost: np.ndarray


def policy_report(
    w_c: np.ndarray,
    w_a: np.ndarray,
    gain: np.ndarray,
    v0_m_s: float,
    w0_rad_s: float,
    thetas: np.ndarray,
    p: LearnerParams,
    dt_s: float,
) -> PolicyReport:
    """Distances of w_c (N, 6), w_a (N, 3, 2) to the Riccati weights and the actor's excess
    cost; thetas (N,) the headings at which "global" weights are compared (body: ignored)."""
    import scipy.linalg

    w_cs, w_as = initial_policy("riccati", gain, v0_m_s, w0_rad_s, thetas, p, dt_s)
    n = gain.shape[0]
    ad = np.linalg.norm((w_a - w_as).reshape(n, -1), axis=1) / np.linalg.norm(
        w_as.reshape(n, -1), axis=1
    )
    cd = np.linalg.norm(w_c - w_cs, axis=1) / np.linalg.norm(w_cs, axis=1)
    exc = np.full(n, np.inf)
    for i in range(n):
        a, b = linear_model(float(gain[i]), v0_m_s, w0_rad_s, dt_s)
        pstar, _ = riccati_of(float(gain[i]), v0_m_s, w0_rad_s, p, dt_s)
        k = -w_a[i].T
        if p.features == "global":
            k = k @ _rotation(thetas[i]).T
        if not np.all(np.isfinite(k)):
            continue
        try:
            pk = policy_value(a, b, k, p)
        except ValueError:
            continue
        exc[i] = float(np.max(scipy.linalg.eigvals(pk, pstar).real)) - 1.0
    return PolicyReport(ad, cd, exc)
