"""LSTD policy evaluation (``critic = "lstd"``): the critic of a window of samples in least
squares, the window's persistence of excitation, and the checks a solution must pass."""

from __future__ import annotations

import numpy as np

from swarm_ctl.core.learning.basis import wc_to_p
from swarm_ctl.core.learning.types import LearnerParams, LearnerState


def lstd_step(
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
