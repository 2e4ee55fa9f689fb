"""The unicycle model of the paper, (5)/(6), in the paper's planar frame.

x east, y north in metres; θ counter-clockwise from +x in radians; u = (v m/s along the
heading, w rad/s). Shapes carry a leading agent axis N. The plant in ``swarm_common.vehicle``
integrates with these very functions, so the controller's model and the simulated vehicle
cannot drift apart.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np

_PI = math.pi
_TWO_PI = 2.0 * math.pi
_A = TypeVar("_A", float, np.ndarray)


def wrap_angle(a: _A) -> _A:
    """Wrap radians to (−π, π]: π − mod(π − a, 2π), elementwise for an array, a float for a
    float (Python's float ``%`` and numpy's ``mod`` round alike, so both give the same bits;
    the float form costs no numpy call on the agent's per-tick path)."""
    return _PI - ((_PI - a) % _TWO_PI)


def lambda_matrix(theta: np.ndarray) -> np.ndarray:
    """Λ(θ) of (5): shape (..., 3, 2), columns (cos θ, sin θ, 0) and (0, 0, 1)."""
    theta = np.asarray(theta, dtype=float)
    lam = np.zeros((*theta.shape, 3, 2))
    lam[..., 0, 0] = np.cos(theta)
    lam[..., 1, 0] = np.sin(theta)
    lam[..., 2, 1] = 1.0
    return lam


def apply_lambda(theta: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Λ(θ) u for a batch: theta (N,), u (N, 2) -> (N, 3)."""
    out = np.empty((u.shape[0], 3))
    out[:, 0] = u[:, 0] * np.cos(theta)
    out[:, 1] = u[:, 0] * np.sin(theta)
    out[:, 2] = u[:, 1]
    return out


def apply_lambda_t(theta: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Λ(θ)ᵀ x for a batch: theta (N,), x (N, 3) -> (N, 2)."""
    out = np.empty((x.shape[0], 2))
    out[:, 0] = x[:, 0] * np.cos(theta) + x[:, 1] * np.sin(theta)
    out[:, 1] = x[:, 2]
    return out


def unicycle_step(pose: np.ndarray, u: np.ndarray, dt_s: float) -> np.ndarray:
    """X(k+1) = X(k) + T Λ(θ(k)) u(k): pose (N, 3), u (N, 2) (disturbance already added)."""
    return pose + dt_s * apply_lambda(pose[:, 2], u)
