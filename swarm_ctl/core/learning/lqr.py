"""The Riccati references of the linearised error dynamics: the model (A, B), the discounted
LQR (one follower, or all followers stacked), the exact value of a linear policy, the initial
weights built from them and the report of learned weights against them.

These use scipy.linalg, imported only when called (the control step needs numpy alone)."""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from swarm_ctl.core.learning.basis import p_to_wc
from swarm_ctl.core.learning.types import LearnerParams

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
