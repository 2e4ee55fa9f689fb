"""A run's data files: the trajectory CSV (one row per step and agent), the weight
checkpoints, the metrics (``metrics.json``, docs/metrics.md) and atomic JSON."""

from __future__ import annotations

import json
import math
import os
from pathlib import Path

import numpy as np

from swarm_common import multicopter
from swarm_ctl import metrics
from swarm_ctl.core import learning

TRAJECTORY_COLUMNS = (
    "step",
    "t_s",
    "agent",
    "x",
    "y",
    "theta",
    "v",
    "w",
    "d1",
    "d2",
    "x_hat",
    "y_hat",
    "theta_hat",
    "d1_hat",
    "d2_hat",
    "e_x",
    "e_y",
    "e_theta",
    "J_hat",
    "wc_norm",
    "wa_norm",
)


def trajectory_table(res, trial: int = 0) -> np.ndarray:
    """(S·(n+1), 21) array in TRAJECTORY_COLUMNS order; the leader's estimator columns are NaN."""
    s, na = res.pose.shape[0], res.pose.shape[2]
    out = np.full((s, na, len(TRAJECTORY_COLUMNS)), np.nan)
    out[:, :, 0] = np.arange(s)[:, None]
    out[:, :, 1] = res.t_s[:, None]
    out[:, :, 2] = np.arange(na)[None, :]
    out[:, :, 3:6] = res.pose[:, trial]
    out[:, :, 6:8] = res.u[:, trial]
    out[:, :, 8:10] = res.d[:, trial]
    out[:, 1:, 10:13] = res.x_hat[:, trial]
    out[:, 1:, 13:15] = res.d_hat[:, trial]
    out[:, 1:, 15:18] = res.e[:, trial]
    out[:, 1:, 18] = res.j_hat[:, trial]
    out[:, 1:, 19] = res.wc_norm[:, trial]
    out[:, 1:, 20] = res.wa_norm[:, trial]
    return out.reshape(s * na, -1)


def write_trajectory_csv(table: np.ndarray, path: Path) -> None:
    """Write the trajectory with floats at round-trip precision (repr), integers as integers."""
    tmp = Path(str(path) + ".part")
    with open(tmp, "w", newline="") as fh:
        fh.write(",".join(TRAJECTORY_COLUMNS) + "\n")
        fmt = "%d,%r,%d" + ",%r" * (len(TRAJECTORY_COLUMNS) - 3) + "\n"
        rows = table.tolist()
        fh.writelines(fmt % (int(r[0]), r[1], int(r[2]), *r[3:]) for r in rows)
    os.replace(tmp, path)


def read_trajectory_csv(path: Path) -> np.ndarray:
    """Read a trajectory CSV back into the (rows, 21) array (exact round trip)."""
    return np.genfromtxt(path, delimiter=",", skip_header=1)


def recorded_ticks(res, trial: int = 0) -> np.ndarray:
    """(S,) bool: the ticks with every record present. A real-time launch may skip ticks (an
    agent acted on a later sample): their rows are NaN and the metrics leave them out."""
    tr = (slice(None), trial)
    ok = np.ones(res.t_s.size, dtype=bool)
    for a in (res.pose, res.u, res.d, res.x_hat, res.d_hat, res.e, res.u_nom):
        ok &= np.isfinite(a[tr]).reshape(res.t_s.size, -1).all(axis=1)
    return ok


def checkpoint_weights(out: Path, n: int) -> tuple[np.ndarray, np.ndarray]:
    """(w_c (n, 6), w_a (n, 3, 2)): the followers' last weight checkpoints
    ``agent<i>.weights.npz`` in a launched run's folder (each agent writes one every 200
    ticks and at its last tick); NaN rows for a follower without one."""
    w_c = np.full((n, 6), np.nan)
    w_a = np.full((n, 3, 2), np.nan)
    for i in range(1, n + 1):
        p = Path(out) / f"agent{i}.weights.npz"
        if not p.exists():
            continue
        try:
            with np.load(p) as z:
                w_c[i - 1], w_a[i - 1] = z["w_c"][0], z["w_a"][0]
        except (OSError, ValueError, KeyError):
            continue  # a damaged checkpoint: no weights for that follower
    return w_c, w_a


def learning_metrics(res, trial: int = 0) -> dict[str, dict[str, float]]:
    """Per follower: final actor/critic distance to the Riccati weights, the final actor's
    excess cost λmax(P*⁻¹P_K) − 1 on the linearised model, and the run's cost (30) discounted
    and undiscounted, as printed and relative to the feed-forward (metrics module docstring).
    A launched run has the agents' final weights (``checkpoint_weights``) but no feed-forward
    log: its costs are those as printed only (no J_ff_*); a follower without weights has NaN
    distances. Empty if there are no weights at all."""
    sc = res.scenario
    has_w = np.isfinite(res.final_w_c[trial]).all(axis=1) & np.isfinite(res.final_w_a[trial]).all(
        axis=(1, 2)
    )
    if getattr(res, "wc_dist", None) is None and not has_w.any():
        return {}
    idx, _, isf = sc.graph.neighbour_table()
    lp = sc.learner_params()
    v0, w0 = sc.leader_command
    finite = bool(np.isfinite(res.pose[:, trial]).all())
    costs = (
        metrics.follower_costs(
            res.e[:, trial],
            res.u_nom[:, trial],
            res.u[:, trial, 0],
            idx,
            isf,
            lp.s_ii,
            lp.r_ii,
            lp.r_ij,
            lp.mu,
            None if res.u_ff is None else res.u_ff[:, trial],
        )
        if finite
        else {}
    )
    with np.errstate(all="ignore"):
        pr = learning.policy_report(
            res.final_w_c[trial],
            res.final_w_a[trial],
            sc.graph.gain,
            v0,
            w0,
            res.pose[-1, trial, 1:, 2],
            lp,
            sc.dt_s,
        )
    out = {}
    for i in range(sc.n):
        out[str(i + 1)] = {
            "actor_dist": float(pr.actor_dist[i]),
            "critic_dist": float(pr.critic_dist[i]),
            "excess_cost": float(pr.excess_cost[i]),
            **{k: float(v[i]) for k, v in costs.items()},
        }
    return out


def run_metrics(res, trial: int = 0) -> dict:
    """Table-1 metrics for every follower, Table-2 metrics and the learning metrics of one
    trial of a SimResult, the consensus verdict, the minimum inter-vehicle distance and the
    ticks left out.

    Consensus is measured in the formation frame (X_i − δ_i, metrics.consensus_verdict; with
    formation.frame = "leader" X_i − R(θ_0) δ_i and θ_i − φ_i, the leader's true heading); the
    separation on the true positions, in 3-D when the vehicles fly at different altitudes."""
    sc = res.scenario
    idx, _, isf = sc.graph.neighbour_table()
    lp = sc.learner_params()
    div = int(res.diverged_step[trial])
    # a diverged run keeps every row (its metrics are NaN and say so); otherwise ticks that
    # were not recorded are skipped and counted
    ok = np.ones(res.t_s.size, dtype=bool) if div >= 0 else recorded_ticks(res, trial)
    t = res.t_s[ok]
    pose = res.pose[ok, trial].copy()
    if sc.formation.frame == "leader":  # the true slots: δ turned by the leader's heading
        from swarm_ctl.core.consensus import rotate_offsets

        th0 = pose[:, :1, 2]
        pose[:, :, :2] -= rotate_offsets(sc.formation.offset_array(sc.n)[None], th0)
        pose[:, :, 2] -= sc.formation.heading_array(sc.n, sc.leader_command)
    else:
        pose[:, :, :2] -= sc.formation.offset_array(sc.n)  # the formation frame X − δ
    d_true = res.d[ok, trial, 1:]
    if sc.vehicle.frame == "multicopter":  # d is air velocity: its effect in d̂'s channels
        mp = multicopter.MulticopterParams.from_limits(sc.vehicle.limits)
        d_true = multicopter.wind_effect(d_true, res.pose[ok, trial, 1:, 2], sc.dt_s, mp)[..., :2]
    obs = {
        str(i + 1): metrics.observer_metrics(t, d_true[:, i], res.d_hat[ok, trial, i])
        for i in range(sc.n)
    }
    u_ff = getattr(res, "u_ff", None)
    cons = metrics.consensus_metrics(
        t,
        pose,
        res.u[ok, trial],
        res.e[ok, trial],
        res.u_nom[ok, trial],
        idx,
        isf,
        lp.s_ii,
        lp.r_ii,
        lp.r_ij,
        lp.mu,
        sc.dt_s,
        None if u_ff is None else u_ff[ok, trial],
    )
    verdict = metrics.consensus_verdict(t, pose)
    away_m = metrics.runaway_limit_m(pose)
    away = metrics.flew_away_step(pose, away_m)
    alt = getattr(res, "alt_m", None)
    alt = (
        np.broadcast_to(sc.altitudes(), (res.pose.shape[0], sc.n + 1))
        if alt is None
        else alt[:, trial]
    )
    pos = np.concatenate([res.pose[:, trial, :, :2], alt[..., None]], axis=-1)
    d_min, k_min, pair = metrics.min_separation(pos)
    radius = sc.safety.min_separation_m if sc.safety.enabled else sc.formation.min_separation_m
    guard = res.guard_count[trial].tolist() if res.guard_count is not None else [0] * sc.n
    lc = sc.learning
    return {
        "scenario": sc.name,
        "preset": sc.preset,
        "observer": {"kind": sc.observer.kind, "scheme": sc.observer.scheme},
        "optimizer": sc.learning.optimizer,
        "learning": {
            "enabled": lc.learn,
            "init": lc.init,
            "actor_gain_scale": lc.actor_gain_scale,
            "critic_scale": lc.critic_scale,
            "critic": lc.critic,
            "feedforward": lc.feedforward,
        },
        "steps": int(res.t_s.size),
        "missed_ticks": int((~ok).sum()),
        "dt_s": sc.dt_s,
        "diverged_at_s": None if div < 0 else div * sc.dt_s,
        # a finite run that left the controller's domain (metrics.runaway_limit_m)
        "flew_away_at_s": None if away < 0 else float(t[away]),
        "flew_away_limit_m": away_m,
        "consensus": verdict,
        "formation": {
            "preset": sc.formation.preset,
            "frame": sc.formation.frame,
            "follower_cycles": sc.graph.follower_cycles(),
            "offsets_m": [list(o) for o in sc.formation.offsets] or "none (δ = 0)",
            "layers": sc.formation.layers,
            "layer_step_m": sc.formation.layer_step_m,
        },
        "separation": {
            "min_m": d_min,
            "at_s": k_min * sc.dt_s,
            "pair": list(pair),
            "radius_m": radius,
            "below_radius": bool(d_min < radius),
        },
        "observer_metrics": obs,
        "consensus_metrics": cons,
        "learning_metrics": learning_metrics(res, trial),
        "guard_resets": guard,
        "loop_s": float(res.loop_s) if math.isfinite(res.loop_s) else 0.0,
        "safety": safety_metrics(res, trial, ok, d_min),
    }


def slot_separation(sc) -> float:
    """The smallest distance (m, 3-D with the altitude layers) between two slots of the
    formation (the leader's at 0, follower i's at δ_i): where the swarm would be at exact
    consensus. inf with fewer than two vehicles."""
    pos = np.concatenate([sc.formation.offset_array(sc.n), sc.altitudes()[:, None]], axis=1)
    return metrics.min_separation(pos[None])[0]


def safety_metrics(res, trial: int, ok: np.ndarray, d_min: float) -> dict:
    """The separation layer's record of one trial (docs/safety.md, docs/metrics.md):
    ``enabled``; r and the slots' own separation; how often it changed a command (ticks, % of
    follower ticks), by how much (mean over its interventions and max of ‖Δu‖), ticks with no
    feasible command, its cost per tick (µs per agent step) and whether it held r."""
    sc = res.scenario
    sp = sc.safety
    out: dict = {"enabled": sp.enabled, "radius_m": sp.min_separation_m}
    if not sp.enabled:
        return out
    act = getattr(res, "safety_active", None)
    slots = slot_separation(sc)
    out.update(
        {
            "horizon_s": sp.horizon_s,
            "margin_m": sp.margin_m,
            "lookahead_m": sp.lookahead_m,
            "slot_separation_m": slots,
            "held": bool(d_min >= sp.min_separation_m),
        }
    )
    out["applied"] = act is not None
    if act is None:  # a launched swarm whose agents' logs hold no record of the layer
        return out
    a = act[ok, trial]
    du = res.safety_du[ok, trial]
    steps = res.t_s.size * sc.n
    out.update(
        {
            "active_ticks": int(a.sum()),
            "active_pct": float(100.0 * a.mean()) if a.size else 0.0,
            "du_mean": float(du[a].mean()) if a.any() else 0.0,
            "du_max": float(du.max()) if du.size else 0.0,
            "infeasible_ticks": int(res.safety_infeasible[ok, trial].sum()),
            "us_per_tick": float(1e6 * res.safety_s / max(steps, 1)),
        }
    )
    return out


def write_json(obj: dict, path: Path) -> None:
    """Write JSON atomically (a crash leaves the old file or the new one, never half)."""

    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, np.generic):
            return clean(x.item())
        return x

    tmp = Path(str(path) + ".part")
    tmp.write_text(json.dumps(clean(obj), indent=2) + "\n")
    os.replace(tmp, path)
