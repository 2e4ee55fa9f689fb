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

Timing, so that a real-time agent can run it: at tick k the agent measures X(k) and calls
``correct`` (which yields d̂(k)), computes its command u(k) = u* − d̂(k), then calls
``predict`` with u(k). Units: metres, radians, m/s and rad/s in the paper's frame.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from swarm_common.model import apply_lambda, apply_lambda_t, wrap_angle

SCHEMES = ("explicit", "semi_implicit")
INNER_GAINS = ("gamma_minus_1", "one_minus_gamma")
KINDS = ("ineso", "leso")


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

    def effective(self) -> ObserverParams:
        """The gains actually used: the LESO is the INESO with γ = η = 1 and β = χ = 0."""
        if self.kind == "leso":
            return replace(self, gamma=1.0, eta=1.0, beta=0.0, chi=0.0, kind="ineso")
        return self


@dataclass(frozen=True)
class ObserverState:
    """x_hat (N, 3) = X̂(k); d_hat (N, 2) = d̂(k) once corrected at tick k; theta_prev (N,) and
    xi_prev (N, 3) are θ(k−1) and ξ(k−1), which the next correction needs."""

    x_hat: np.ndarray
    d_hat: np.ndarray
    theta_prev: np.ndarray
    xi_prev: np.ndarray


def init_observer(pose: np.ndarray, d_hat0: np.ndarray | None = None) -> ObserverState:
    """Start with X̂(0) = X(0) (measured) and d̂(0) = d_hat0 (default 0)."""
    n = pose.shape[0]
    d0 = np.zeros((n, 2)) if d_hat0 is None else np.array(d_hat0, dtype=float)
    return ObserverState(
        x_hat=np.array(pose, dtype=float),
        d_hat=d0,
        theta_prev=np.array(pose[:, 2], dtype=float),
        xi_prev=np.zeros((n, 3)),
    )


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
    d_hat = state.d_hat + (dt_s * p.zeta) * g[:, None] * apply_lambda_t(state.theta_prev, xs)
    return ObserverState(state.x_hat, d_hat, state.theta_prev, state.xi_prev), xi


def predict(
    state: ObserverState,
    pose: np.ndarray,
    u: np.ndarray,
    xi: np.ndarray,
    p: ObserverParams,
    dt_s: float,
) -> ObserverState:
    """Tick k, after the command u(k) (as applied, before the disturbance) is known: X̂(k+1)."""
    p = p.effective()
    r = np.sqrt((xi * xi).sum(axis=1))
    h = gain(r, p.gamma, p.varsigma, p.beta, p.inner_gain)
    theta = pose[:, 2]
    x_hat = (
        state.x_hat
        + dt_s * apply_lambda(theta, u + state.d_hat)
        + (dt_s * p.alpha) * h[:, None] * xi
    )
    return ObserverState(x_hat=x_hat, d_hat=state.d_hat, theta_prev=theta.copy(), xi_prev=xi)


def amend(state: ObserverState, rows: np.ndarray, du: np.ndarray, dt_s: float) -> ObserverState:
    """The last ``predict`` of agents ``rows`` redone for the command actually flown, when it
    differs from the one predicted with: X̂(k+1) += T Λ(θ(k)) (u_flown − u), du = (len(rows),
    2) (u enters (10) linearly, so this is that prediction). Other rows keep their bits."""
    x_hat = state.x_hat.copy()
    x_hat[rows] += dt_s * apply_lambda(state.theta_prev[rows], du)
    return replace(state, x_hat=x_hat)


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
