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


FORMATION_FRAMES = ("world", "leader")


def rotate_offsets(offset: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """δ turned by a heading: R(θ) δ, the formation offsets in the world frame of an agent
    whose estimate of the leader's heading is θ (``[formation] frame = "leader"``).

    offset (..., 2) δ in metres in the leader's frame as drawn for a leader heading east
    (x forward, y left: at θ = 0 the world frame's east and north); theta (...) radians ccw
    from east -> (..., 2) metres, paper frame: (cos θ δx − sin θ δy, sin θ δx + cos θ δy).
    Each agent turns its own δ by its own heading θ_i (docs/launch.md, "Formations in the
    leader's frame"): at consensus θ_i = θ_0, so follower i settles at X_0 + R(θ_0) δ_i.
    """
    c, s = np.cos(theta), np.sin(theta)
    dx, dy = offset[..., 0], offset[..., 1]
    return np.stack([c * dx - s * dy, s * dx + c * dy], axis=-1)


def reference_heading(nbr_theta: np.ndarray, ref_weight: np.ndarray) -> np.ndarray:
    """ψ_i: the heading of each follower's reference neighbour, its estimate of the leader's
    heading for ``frame = "leader"``. nbr_theta (N, K) rad (formation-frame headings θ_j −
    φ_j), ref_weight (N, K) one-hot (``Graph.reference_table``) -> (N,) rad, the selected
    heading itself (Σ_k w_k θ_k: exact, no atan2, so that an agent's float arithmetic
    computes the same value); all weights 0 gives 0."""
    return np.einsum("nk,nk->n", ref_weight, nbr_theta)


def turn_heading_offsets(offset: np.ndarray, v_m_s: float, w_rad_s: float) -> np.ndarray:
    """φ_i: the heading of formation slot δ_i relative to the leader's while the whole
    formation turns rigidly with the leader's steady command (v, w) about the leader's turn
    centre. offset (..., 2) δ (m, leader frame: x forward, y left) -> (...) rad:
    atan2(w δx, v − w δy) (the slot's velocity v − w δy forward, w δx left). 0 for w = 0 (a
    straight leader); a unicycle in slot i must fly this heading, so the consensus on θ is
    on θ_i − φ_i."""
    return np.arctan2(w_rad_s * offset[..., 0], v_m_s - w_rad_s * offset[..., 1])


def leader_frame_poses(
    pose: np.ndarray, offset: np.ndarray, phi: np.ndarray, nbr_pose: np.ndarray,
    nbr_offset: np.ndarray, nbr_phi: np.ndarray, ref_weight: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:  # fmt: skip
    """The formation frame of ``[formation] frame = "leader"``: follower i turns its own δ_i
    and its in-neighbours' δ_j by one heading ψ_i, the formation-frame heading θ_j − φ_j of
    its reference neighbour (``ref_weight``: ``Graph.reference_table``, the in-neighbour
    closest to the leader; the leader itself if pinned), and takes its own and their headings
    less their slot headings φ (``turn_heading_offsets``), so that (7) becomes
    e_i = Σ_j a_ij ((X_i − X_j) − R(ψ_i)(δ_i − δ_j), (θ_i − φ_i) − (θ_j − φ_j)) + a_i0 (...):
    the leader's heading relayed through the graph by the headings themselves (nothing more
    on the wire). ψ_i is no state of follower i's own: turning δ_i by its own heading θ_i
    feeds a heading error back as a lever-arm position error |δ| Δθ, and that swarm ran away;
    on graphs with cycles among followers this form runs away too (docs/launch.md,
    "Formations in the leader's frame": use it on trees and chains).

    pose (N, 3), offset (N, 2) δ_i, phi (N,) φ_i; nbr_pose (N, K, 3) measured (world) poses,
    nbr_offset (N, K, 2), nbr_phi (N, K) (0 for the leader), ref_weight (N, K) ->
    (own formation-frame pose (N, 3), the neighbours' (N, K, 3), ψ (N,) rad).
    """
    nbr_head = nbr_pose[..., 2] - nbr_phi
    psi = reference_heading(nbr_head, ref_weight)
    own = formation_frame(pose, rotate_offsets(offset, psi))
    own[:, 2] -= phi
    nbr = formation_frame(nbr_pose, rotate_offsets(nbr_offset, psi[:, None]))
    nbr[..., 2] = nbr_head
    return own, nbr, psi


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
