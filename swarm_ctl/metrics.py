"""The metrics of Tables 1 and 2 (docs/paper.md §5; the paper does not define them, these are ours).

Table 1 (observer, one follower, e = d − d̂ over both channels, ‖·‖ the 2-norm):
- MSE: mean ‖e‖² over the whole run (0–60 s);
- maximum: max ‖e‖ after 10 s;
- steady-state: RMS ‖e‖ after 10 s;
- convergence time: the last time ‖e‖ is above 5 % of ‖e(0)‖.

Table 2 (consensus, X_i − X_0 with the angle wrapped):
- convergence time (and steps): the last time the largest position error ‖(x_i−x_0, y_i−y_0)‖
  or the largest orientation error |θ_i−θ_0| over the followers is above 5 % of its initial
  value (the later of the two);
- steady-state position / orientation error: mean over the last 10 s, averaged over followers;
- overshoot: per component (x, y, θ of each follower) the largest excursion past zero relative
  to the initial error (components that start at zero are skipped), averaged, in %;
- cost (30) summed over followers along the closed-loop run, discounted (μ^k) and undiscounted,
  with u_i the nominal command u* (the disturbance-free system's input) and u_j the
  in-neighbours' ("J_disc" is the paper's discounted (30)); the same cost with every input
  taken relative to the follower's feed-forward u_ff (what the learner minimises; with
  feed-forward off the two agree): "J_ff_disc", "J_ff_undisc"; peak |v| and |w| of the
  commands sent to the vehicles.
Learning (per follower, ``learning_metrics``): relative distance ‖W − W*‖_F/‖W*‖_F of the final
actor and critic weights to the discounted Riccati weights of the linearised model, the final
actor's excess cost λmax(P*⁻¹ P_K) − 1 on that model (inf if it is not admissible), and the
per-follower costs above.
A run whose state became non-finite has no metrics: every value is NaN and ``diverged`` is set.
"""

from __future__ import annotations

import math

import numpy as np

from swarm_common.model import wrap_angle
from swarm_ctl.core.consensus import stage_cost

CONV_FRACTION = 0.05
STEADY_AFTER_S = 10.0
# A follower whose position error passes RUNAWAY_GROWTH × the swarm's initial worst error, and
# at least RUNAWAY_FLOOR_M, has flown away: the run diverged (docs/metrics.md)
RUNAWAY_GROWTH = 10.0
RUNAWAY_FLOOR_M = 100.0
STEADY_LAST_S = 10.0


def last_time_above(t_s: np.ndarray, x: np.ndarray, threshold: float) -> float:
    """The last time x(t) > threshold (0 if never, the end time if x is non-finite)."""
    if not np.all(np.isfinite(x)):
        return math.nan
    above = np.nonzero(x > threshold)[0]
    if above.size == 0:
        return 0.0
    k = above[-1]
    return float(t_s[min(k + 1, t_s.size - 1)])


def observer_metrics(t_s: np.ndarray, d: np.ndarray, d_hat: np.ndarray) -> dict[str, float]:
    """Table 1 metrics for one follower: d, d_hat (S, 2) true and estimated disturbance."""
    err = np.linalg.norm(d - d_hat, axis=-1)
    late = t_s >= STEADY_AFTER_S
    if err.size == 0 or not np.all(np.isfinite(err)):  # (no tick that every agent flew)
        return {"mse": math.nan, "max": math.nan, "steady": math.nan, "conv_s": math.nan}
    return {
        "mse": float(np.mean(err**2)),
        "max": float(np.max(err[late])) if late.any() else math.nan,
        "steady": float(np.sqrt(np.mean(err[late] ** 2))) if late.any() else math.nan,
        "conv_s": last_time_above(t_s, err, CONV_FRACTION * err[0]),
    }


def follower_costs(
    e: np.ndarray,
    u_nom: np.ndarray,
    u_lead: np.ndarray,
    nbr_index: np.ndarray,
    nbr_follower: np.ndarray,
    s_ii: np.ndarray,
    r_ii: np.ndarray,
    r_ij: np.ndarray,
    mu: float,
    u_ff: np.ndarray | None = None,
) -> dict[str, np.ndarray]:
    """Cost (30) per follower over the run (``consensus.stage_cost``, the learner's function).

    e (S, n, 3); u_nom (S, n, 2); u_lead (S, 2) the leader's command; u_ff (S, n, 2) or None.
    Returns J_disc, J_undisc (inputs as printed) and, with u_ff, J_ff_disc, J_ff_undisc (every
    input relative to the follower's feed-forward), each (n,).
    """
    u_all = np.concatenate([u_lead[:, None, :], u_nom], axis=1)  # leader at index 0
    nbr_u = u_all[:, nbr_index, :]  # (S, n, K, 2)
    disc = mu ** np.arange(e.shape[0])
    c = stage_cost(e, u_nom, nbr_u, nbr_follower, s_ii, r_ii, r_ij)  # (S, n)
    out = {"J_disc": disc @ c, "J_undisc": c.sum(axis=0)}
    if u_ff is not None:
        cf = stage_cost(
            e, u_nom - u_ff, nbr_u - u_ff[:, :, None, :], nbr_follower, s_ii, r_ii, r_ij
        )
        out["J_ff_disc"], out["J_ff_undisc"] = disc @ cf, cf.sum(axis=0)
    return out


def consensus_metrics(
    t_s: np.ndarray,
    pose: np.ndarray,
    u: np.ndarray,
    e: np.ndarray,
    u_nom: np.ndarray,
    nbr_index: np.ndarray,
    nbr_follower: np.ndarray,
    s_ii: np.ndarray,
    r_ii: np.ndarray,
    r_ij: np.ndarray,
    mu: float,
    dt_s: float,
    u_ff: np.ndarray | None = None,
) -> dict[str, float]:
    """Table 2 metrics for one run.

    pose (S, n+1, 3) with the leader at 0; u (S, n+1, 2) applied commands; e (S, n, 3)
    consensus errors (7); u_nom (S, n, 2) nominal commands; nbr_index / nbr_follower from
    ``Graph.neighbour_table`` (agent ids, follower mask); u_ff (S, n, 2) the feed-forward.
    """
    keys = (
        "conv_s",
        "conv_steps",
        "ss_pos_m",
        "ss_ori_rad",
        "overshoot_pct",
        "J_disc",
        "J_undisc",
        "J_ff_disc",
        "J_ff_undisc",
        "peak_v",
        "peak_w",
    )
    if not (np.all(np.isfinite(pose)) and np.all(np.isfinite(u))):
        return {**dict.fromkeys(keys, math.nan), "diverged": 1.0}
    rel = pose[:, 1:, :] - pose[:, :1, :]
    rel[..., 2] = wrap_angle(rel[..., 2])
    pos = np.linalg.norm(rel[..., :2], axis=-1)  # (S, n)
    ori = np.abs(rel[..., 2])
    pmax, omax = pos.max(axis=1), ori.max(axis=1)
    t_conv = max(
        last_time_above(t_s, pmax, CONV_FRACTION * pmax[0]),
        last_time_above(t_s, omax, CONV_FRACTION * omax[0]),
    )
    last = t_s >= t_s[-1] - STEADY_LAST_S + 0.5 * dt_s
    e0 = rel[0]  # (n, 3)
    over = []
    for i in range(rel.shape[1]):
        for c in range(3):
            if abs(e0[i, c]) > 1e-9:
                past = -np.sign(e0[i, c]) * rel[:, i, c]
                over.append(max(0.0, float(past.max())) / abs(e0[i, c]))
    costs = follower_costs(
        e, u_nom, u[:, 0, :], nbr_index, nbr_follower, s_ii, r_ii, r_ij, mu, u_ff
    )
    out = {
        "conv_s": t_conv,
        "conv_steps": t_conv / dt_s,
        "ss_pos_m": float(pos[last].mean()),
        "ss_ori_rad": float(ori[last].mean()),
        "overshoot_pct": 100.0 * float(np.mean(over)) if over else 0.0,
        **{k: float(v.sum()) for k, v in costs.items()},
        "peak_v": float(np.abs(u[:, 1:, 0]).max()),
        "peak_w": float(np.abs(u[:, 1:, 1]).max()),
        "diverged": 0.0,
    }
    return out


def runaway_limit_m(pose: np.ndarray) -> float:
    """The error (m) past which a follower has flown away: max(RUNAWAY_FLOOR_M,
    RUNAWAY_GROWTH × the largest initial position error). pose (S, n+1, 3) in the formation
    frame, leader at 0. A consensus law that converges shrinks the error (the paper's
    overshoot is about 20 %), so ten times the start is no transient; the floor keeps a swarm
    that starts on its slots from being called diverged for a metre's drift."""
    d0 = np.linalg.norm(pose[0, 1:, :2] - pose[0, :1, :2], axis=-1)
    start = float(d0.max()) if d0.size and np.all(np.isfinite(d0)) else 0.0
    return max(RUNAWAY_FLOOR_M, RUNAWAY_GROWTH * start)


def flew_away_step(pose: np.ndarray, limit_m: float | None = None) -> int:
    """The first step at which some follower is more than ``limit_m`` (default
    ``runaway_limit_m(pose)``) from the leader, or −1.

    pose (S, n+1, 3) in the formation frame, leader at 0. A swarm this far off has left the
    controller's domain (each step still finite): the run diverged, as a non-finite one did."""
    limit = runaway_limit_m(pose) if limit_m is None else limit_m
    d = np.linalg.norm(pose[:, 1:, :2] - pose[:, :1, :2], axis=-1)
    with np.errstate(invalid="ignore"):
        away = (d > limit).any(axis=1)
    return int(np.argmax(away)) if away.any() else -1


def consensus_verdict(
    t_s: np.ndarray, pose: np.ndarray, fraction: float = CONV_FRACTION
) -> dict[str, float | bool | None]:
    """Whether consensus was reached: the run's last sample is inside the band.

    pose (S, n+1, 3) in the formation frame (X_i − δ_i; the leader at 0). Reached iff at the
    end the largest position error max_i ‖(x_i − x_0, y_i − y_0)‖ and the largest orientation
    error max_i |θ_i − θ_0| are both at most ``fraction`` of their initial values; ``at_s`` is
    then the convergence time of Table 2 (the last time either was above its band), else None.
    worst_pos_m / worst_ori_rad: the largest errors at the end.
    """
    if not np.all(np.isfinite(pose)):
        return {"reached": False, "at_s": None, "band_pct": 100 * fraction,
                "worst_pos_m": math.nan, "worst_ori_rad": math.nan}  # fmt: skip
    rel = pose[:, 1:, :] - pose[:, :1, :]
    rel[..., 2] = wrap_angle(rel[..., 2])
    pmax = np.linalg.norm(rel[..., :2], axis=-1).max(axis=1)
    omax = np.abs(rel[..., 2]).max(axis=1)
    reached = bool(pmax[-1] <= fraction * pmax[0] and omax[-1] <= fraction * omax[0])
    at = max(
        last_time_above(t_s, pmax, fraction * pmax[0]),
        last_time_above(t_s, omax, fraction * omax[0]),
    )
    return {
        "reached": reached,
        "at_s": at if reached else None,
        "band_pct": 100 * fraction,
        "worst_pos_m": float(pmax[-1]),
        "worst_ori_rad": float(omax[-1]),
    }


def min_separation(pos: np.ndarray) -> tuple[float, int, tuple[int, int]]:
    """The smallest distance between any two vehicles over a run.

    pos (S, N, D) positions in metres (D = 2, or 3 with the altitude). Returns (distance m,
    step index, (i, j) the pair); NaN rows (ticks not recorded) are skipped.
    """
    s, n = pos.shape[0], pos.shape[1]
    if n < 2 or s == 0:
        return math.inf, 0, (0, 0)
    i, j = np.triu_indices(n, 1)
    best, at, pair = math.inf, 0, (0, 0)
    for k0 in range(0, s, 2000):  # in chunks: S x pairs distances at once can be large
        with np.errstate(invalid="ignore"):  # a diverged run: inf − inf
            d = np.linalg.norm(pos[k0 : k0 + 2000, i] - pos[k0 : k0 + 2000, j], axis=-1)
        d = np.where(np.isfinite(d), d, np.inf)
        k = int(np.argmin(d))
        if d.flat[k] < best:
            step, p = divmod(k, d.shape[1])
            best, at, pair = float(d.flat[k]), k0 + step, (int(i[p]), int(j[p]))
    return best, at, pair
