"""Consensus error (7)/(29) and the per-step cost C_i of (30).

e_i = Σ_j a_ij (X_i − X_j) + a_i0 (X_i − X_0), with the θ component of every difference
wrapped to (−π, π] (MAVLink yaw is wrapped, the paper's θ is not; docs/paper.md §1). The leader is
simply an in-neighbour with weight a_i0, so one weighted sum covers both terms.
"""

from __future__ import annotations

import numpy as np

from swarm_common.model import wrap_angle


def consensus_error(pose: np.ndarray, nbr_pose: np.ndarray, nbr_weight: np.ndarray) -> np.ndarray:
    """(7): pose (N, 3) own [x_m, y_m, θ_rad]; nbr_pose (N, K, 3); nbr_weight (N, K) -> (N, 3).

    Units: metres for e1, e2 (paper frame, x east, y north), radians for e3.
    """
    diff = pose[:, None, :] - nbr_pose
    diff[..., 2] = wrap_angle(diff[..., 2])
    return np.einsum("nk,nkc->nc", nbr_weight, diff)


def formation_frame(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """X − δ: the pose seen in the formation's frame, so that (7) on these poses is the
    formation form e_i = Σ_j a_ij ((X_i − δ_i) − (X_j − δ_j)) + a_i0 ((X_i − δ_i) − X_0).

    pose (..., 3) [x_m, y_m, θ_rad]; offset (..., 2) δ in metres (paper frame, fixed in the
    world; the leader's δ_0 = 0). θ is not offset. The unicycle, the observer and the learner
    are invariant to a constant translation, so the whole controller runs on these poses.
    """
    out = np.array(pose, dtype=float, copy=True)
    out[..., :2] -= offset
    return out


def stage_cost(
    e: np.ndarray,
    u: np.ndarray,
    nbr_u: np.ndarray,
    nbr_mask: np.ndarray,
    s_ii: np.ndarray,
    r_ii: np.ndarray,
    r_ij: np.ndarray,
) -> np.ndarray:
    """C_i of (30): eᵀ S e + uᵀ R_ii u + Σ_{j∈N_i} u_jᵀ R_ij u_j, shape (...,).

    e (..., 3); u (..., 2); nbr_u (..., K, 2) the in-neighbours' commands; nbr_mask (..., K)
    selects the follower neighbours j ∈ N_i (the leader is not in N_i). The one implementation
    of the stage cost: the learner passes inputs relative to its feed-forward, the metrics
    pass them as printed (both in m, rad, m/s, rad/s).
    """
    c = np.einsum("...i,ij,...j->...", e, s_ii, e) + np.einsum("...i,ij,...j->...", u, r_ii, u)
    cj = np.einsum("...ki,ij,...kj->...k", nbr_u, r_ij, nbr_u)
    return c + np.sum(cj * nbr_mask, axis=-1)
