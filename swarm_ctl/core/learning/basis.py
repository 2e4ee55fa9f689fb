"""The function approximators (35), (39): features z of the consensus error, the critic's
quadratic basis φ_c and its gradients, the actor's linear policy, and the map between critic
weights and the symmetric matrix P of Ĵ = zᵀ P z.

Shapes: e, z (N, 3); w_c (N, 6); w_a (N, 3, 2); θ (N,) rad."""

from __future__ import annotations

import numpy as np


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


def p_to_wc(pm: np.ndarray) -> np.ndarray:
    """Critic weights (6,) of the quadratic zᵀ P z in the basis φ_c (35)."""
    return np.array([pm[0, 0], pm[1, 1], pm[2, 2], 2 * pm[0, 1], 2 * pm[0, 2], 2 * pm[1, 2]])


def wc_to_p(w_c: np.ndarray) -> np.ndarray:
    """The symmetric P (..., 3, 3) with Ĵ = zᵀ P z for critic weights (..., 6)."""
    return 0.5 * (w_c[..., _MI] * _MS).reshape(*w_c.shape[:-1], 3, 3)
