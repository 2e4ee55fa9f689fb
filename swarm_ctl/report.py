"""Run outputs: trajectory CSV, metrics JSON, text/CSV tables and the figures.

Shared by ``simulate``, ``reproduce`` and the launcher, so that every run directory has the
same shape. Figures are written with matplotlib's Agg backend (no display needed).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from swarm_common import multicopter
from swarm_common.model import wrap_angle
from swarm_ctl import metrics
from swarm_ctl.core import learning

TRAJECTORY_COLUMNS = (
    "step", "t_s", "agent", "x", "y", "theta", "v", "w", "d1", "d2", "x_hat", "y_hat",
    "theta_hat", "d1_hat", "d2_hat", "e_x", "e_y", "e_theta", "J_hat", "wc_norm", "wa_norm",
)  # fmt: skip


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
            res.final_w_c[trial], res.final_w_a[trial], sc.graph.gain, v0, w0,
            res.pose[-1, trial, 1:, 2], lp, sc.dt_s,
        )  # fmt: skip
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

    Consensus is measured in the formation frame (X_i − δ_i, metrics.consensus_verdict); the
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
        t, pose, res.u[ok, trial], res.e[ok, trial], res.u_nom[ok, trial],
        idx, isf, lp.s_ii, lp.r_ii, lp.r_ij, lp.mu, sc.dt_s,
        None if u_ff is None else u_ff[ok, trial],
    )  # fmt: skip
    verdict = metrics.consensus_verdict(t, pose)
    away = metrics.flew_away_step(pose)
    alt = getattr(res, "alt_m", None)
    alt = (
        np.broadcast_to(sc.altitudes(), (res.pose.shape[0], sc.n + 1))
        if alt is None
        else alt[:, trial]
    )
    pos = np.concatenate([res.pose[:, trial, :, :2], alt[..., None]], axis=-1)
    d_min, k_min, pair = metrics.min_separation(pos)
    radius = sc.formation.min_separation_m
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
        # a finite run that left the controller's domain (metrics.RUNAWAY_M from the leader)
        "flew_away_at_s": None if away < 0 else float(t[away]),
        "consensus": verdict,
        "formation": {
            "preset": sc.formation.preset,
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
    }


def diverged(m: dict) -> bool:
    """The run diverged: its state became non-finite, or the swarm flew away (exit status 3)."""
    return m.get("diverged_at_s") is not None or m.get("flew_away_at_s") is not None


def verdict_line(m: dict) -> str:
    """The run's last line: ``consensus: reached at 22.96 s (band 5 %)`` or ``consensus: NOT
    reached (worst error 2.4 m at the end)`` (or why there is no verdict, or that it
    diverged)."""
    if m.get("diverged_at_s") is not None:
        return (
            f"consensus: NOT reached (diverged: state non-finite at t = {m['diverged_at_s']:.3f} s)"
        )
    v = m["consensus"]
    if m.get("flew_away_at_s") is not None:
        resets = sum(m.get("guard_resets") or [])
        return (
            f"consensus: NOT reached (diverged: flew away, a follower {metrics.RUNAWAY_M:g} m "
            f"from the leader at t = {m['flew_away_at_s']:.2f} s; worst error "
            f"{v['worst_pos_m']:.3g} m at the end, {resets} guard resets)"
        )
    if v["reached"]:
        return f"consensus: reached at {v['at_s']:.2f} s (band {v['band_pct']:g} %)"
    return f"consensus: NOT reached (worst error {v['worst_pos_m']:.2g} m at the end)"


def separation_line(m: dict) -> str:
    """``min separation 2.31 m (UAV1–UAV3 at 4.20 s), radius 1 m`` with a WARNING below it."""
    s = m["separation"]
    i, j = s["pair"]
    name = lambda a: "leader" if a == 0 else f"UAV{a}"  # noqa: E731
    line = (f"min separation {s['min_m']:.2f} m ({name(i)}–{name(j)} at {s['at_s']:.2f} s), "
            f"radius {s['radius_m']:g} m")  # fmt: skip
    return ("WARNING: " + line + " — below the radius") if s["below_radius"] else line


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


class TextTable(str):
    """A rendered text table (``format_table``'s result) that can render itself again to fit
    a terminal: ``table.fit(width)``."""

    args: tuple = ()

    def fit(self, width: int | None) -> str:
        """The same table no wider than ``width`` characters."""
        return format_table(*self.args, width=width)


def format_table(
    title: str, header: Sequence[str], rows: Sequence[Sequence[str]], width: int | None = None
) -> TextTable:
    """A text table (tabulate) no wider than ``width`` characters (None: as wide as it is).

    A table wider than that is cut into blocks of whole columns, each repeating the first
    (label) column, as pandas prints a wide frame: no cell is wrapped or truncated. The full
    table always goes to the CSV beside it."""
    table = TextTable(_render_table(title, header, rows, width))
    table.args = (title, header, rows)
    return table


def _render_table(title, header, rows, width) -> str:
    from tabulate import tabulate

    def render(cols: list[int]) -> str:
        return tabulate([[r[c] for c in cols] for r in rows], headers=[header[c] for c in cols],
                        tablefmt="simple", disable_numparse=True)  # fmt: skip

    full = render(list(range(len(header))))
    if width is None or max(len(ln) for ln in full.splitlines()) <= width:
        return f"{title}\n{full}"
    blocks, cur = [], [0]
    for c in range(1, len(header)):
        if max(len(ln) for ln in render([*cur, c]).splitlines()) > width and len(cur) > 1:
            blocks.append(cur)
            cur = [0]
        cur.append(c)
    blocks.append(cur)
    return "\n\n".join([title, *(render(b) for b in blocks)])


def terminal_width() -> int:
    """The terminal's width in characters (COLUMNS, else the tty's, else 100)."""
    import shutil

    return shutil.get_terminal_size((100, 24)).columns


def write_csv(path: Path, header: Sequence[str], rows: Sequence[Sequence]) -> None:
    """Write rows as CSV."""
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


# ----------------------------------------------------------------------------------- figures


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(plt, fig, path: Path, suptitle: str | None = None) -> None:
    """Title, lay out, write the PNG and free the figure."""
    if suptitle is not None:
        fig.suptitle(suptitle)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig_disturbance(t, d, d_hat, path: Path, title: str) -> None:
    """Figure 3: true disturbance vs estimate per channel, every follower. d, d_hat (S, n, 2)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    labels = ("d1 (m/s, speed channel)", "d2 (rad/s, yaw-rate channel)")
    for c, ax in enumerate(axes):
        ax.plot(t, d[:, 0, c], "k-", lw=2.5, label="d (all followers)")
        for i in range(d_hat.shape[1]):
            ax.plot(t, d_hat[:, i, c], "--", lw=1.2, label=f"d̂ UAV{i + 1}")
        ax.set_ylabel(labels[c])
        ax.grid(alpha=0.3)
        ax.legend(loc="upper right", fontsize=8, ncol=2)
    axes[-1].set_xlabel("t (s)")
    _save(plt, fig, path, suptitle=title)


def fig_observer_compare(t, curves: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Figure 4: ‖d − d̂‖ of UAV1 for several observers (log scale)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for label, err in curves.items():
        ax.semilogy(t, np.maximum(err, 1e-6), lw=1.2, label=label)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("‖d − d̂‖ (UAV1)")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    ax.set_title(title)
    _save(plt, fig, path)


def fig_weights(t, wc, wa, path: Path, title: str) -> None:
    """Figure 5: ‖W_c‖ and ‖W_a‖ per follower. wc, wa (S, n)."""
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    for i in range(wc.shape[1]):
        axes[0].plot(t, wc[:, i], label=f"UAV{i + 1}")
        axes[1].plot(t, wa[:, i], label=f"UAV{i + 1}")
    axes[0].set_ylabel("‖W_c‖ (critic)")
    axes[1].set_ylabel("‖W_a‖ (actor)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(plt, fig, path, suptitle=title)


def fig_weight_distance(
    t, curves: dict[str, tuple[np.ndarray, np.ndarray]], path: Path, title: str
) -> None:
    """Relative distance of the actor and critic weights to the Riccati weights over time.

    curves: label -> (actor distance (S,), critic distance (S,)), e.g. the mean over followers.
    """
    plt = _plt()
    fig, axes = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    for label, (ad, cd) in curves.items():
        axes[0].plot(t, ad, lw=1.2, label=label)
        axes[1].plot(t, cd, lw=1.2, label=label)
    axes[0].set_ylabel("‖W_a − W_a*‖ / ‖W_a*‖")
    axes[1].set_ylabel("‖W_c − W_c*‖ / ‖W_c*‖")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        ax.axhline(0.1, color="k", lw=0.6, ls=":")
        ax.set_yscale("log")
        ax.grid(alpha=0.3, which="both")
    axes[0].legend(fontsize=7, ncol=2)
    _save(plt, fig, path, suptitle=title)


def fig_cost(t, j_hat, path: Path, title: str) -> None:
    """Figure 6: the critic's estimate Ĵ_i(e_i(k)) per follower. j_hat (S, n)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for i in range(j_hat.shape[1]):
        ax.plot(t, j_hat[:, i], label=f"Ĵ UAV{i + 1}")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("Ĵ_i = W_cᵀ φ_c(e_i)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title(title)
    _save(plt, fig, path)


def fig_state_errors(t, pose, path: Path, title: str) -> None:
    """Figure 7: x_i − x_0, y_i − y_0, θ_i − θ_0 (wrapped). pose (S, n+1, 3)."""
    plt = _plt()
    rel = pose[:, 1:] - pose[:, :1]
    rel[..., 2] = wrap_angle(rel[..., 2])
    fig, axes = plt.subplots(3, 1, figsize=(9, 7.5), sharex=True)
    names = ("x_i − x_0 (m)", "y_i − y_0 (m)", "θ_i − θ_0 (rad)")
    for c, ax in enumerate(axes):
        for i in range(rel.shape[1]):
            ax.plot(t, rel[:, i, c], label=f"UAV{i + 1}")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_ylabel(names[c])
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t (s)")
    _save(plt, fig, path, suptitle=title)


def fig_trajectories(runs: dict[str, np.ndarray], path: Path, title: str) -> None:
    """Figure 8: 2-D trajectories, one panel per run. Each value: pose (S, n+1, 3)."""
    plt = _plt()
    cols = 2 if len(runs) > 2 else len(runs)
    rows = (len(runs) + cols - 1) // cols
    fig, axes = plt.subplots(rows, cols, figsize=(6.5 * cols, 5.5 * rows), squeeze=False)
    for ax in axes.flat[len(runs) :]:
        ax.set_visible(False)
    for ax, (label, pose) in zip(axes.flat, runs.items(), strict=False):
        # draw up to the first step that is non-finite or runs away (> 1 km): a diverged run
        good = np.isfinite(pose).all(axis=(1, 2)) & (np.abs(pose[..., :2]) < 1e3).all(axis=(1, 2))
        stop = good.size if good.all() else int(np.argmin(good))
        ok = np.arange(good.size) < stop
        p = pose[ok]
        ax.plot(p[:, 0, 0], p[:, 0, 1], "k-", lw=2.5, label="leader")
        for i in range(1, p.shape[1]):
            ax.plot(p[:, i, 0], p[:, i, 1], lw=1.2, label=f"UAV{i}")
            ax.plot(p[0, i, 0], p[0, i, 1], "o", ms=5, color=ax.lines[-1].get_color())
        ax.plot(p[0, 0, 0], p[0, 0, 1], "ks", ms=6)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m, east)")
        ax.set_ylabel("y (m, north)")
        note = "" if ok.all() else f" (diverged after {ok.sum()} steps)"
        ax.set_title(label + note, fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    _save(plt, fig, path, suptitle=title)


def run_figures(res, out: Path, trial: int = 0, prefix: str = "") -> list[Path]:
    """The standard figures of one run (disturbance, weights, cost, errors, trajectory)."""
    t = res.t_s
    name = res.scenario.name
    paths = [out / f"{prefix}{stem}.png" for stem in
             ("disturbance", "weights", "cost", "state_errors", "trajectory")]  # fmt: skip
    if getattr(res, "wa_dist", None) is not None:
        paths.append(out / f"{prefix}weight_distance.png")
        curves = {f"UAV{i + 1}": (res.wa_dist[:, trial, i], res.wc_dist[:, trial, i])
                  for i in range(res.wa_dist.shape[2])}  # fmt: skip
        fig_weight_distance(t, curves, paths[-1], f"{name}: weights vs Riccati optimum")
    fig_disturbance(t, res.d[:, trial, 1:], res.d_hat[:, trial], paths[0], f"{name}: d vs d̂")
    fig_weights(t, res.wc_norm[:, trial], res.wa_norm[:, trial], paths[1], f"{name}: weights")
    fig_cost(t, res.j_hat[:, trial], paths[2], f"{name}: critic cost estimate")
    fig_state_errors(t, res.pose[:, trial], paths[3], f"{name}: errors to the leader")
    fig_trajectories({name: res.pose[:, trial]}, paths[4], f"{name}: trajectories")
    return paths


LOCKOUT_FRACTION = 0.5  # a follower without fresh neighbour state this often is locked out


def lockout_line(m: dict) -> str:
    """'' or one line naming the followers that flew most ticks without any usable neighbour
    state (≥ LOCKOUT_FRACTION of their ticks), with the neighbour states dropped by reason."""
    agents = m.get("agents") or {}
    locked = []
    for aid, a in sorted(agents.items(), key=lambda kv: int(kv[0])):
        steps = a.get("steps") or 0
        if int(aid) > 0 and steps and a.get("hold_ticks", 0) >= LOCKOUT_FRACTION * steps:
            locked.append(f"UAV{aid} ({100 * a['hold_ticks'] / steps:.0f} % of ticks)")
    if not locked:
        return ""
    drops = m.get("neighbour_drops") or {}
    why = ", ".join(f"{k} {v}" for k, v in sorted(drops.items()) if v) or "none counted"
    return f"WARNING: neighbours locked out: {', '.join(locked)} held without neighbour state; dropped states: {why}"


def lockstep_line(m: dict) -> str:
    """'' (real time, or no counters) or whether a lock-step launch flew the deterministic run,
    naming what broke it."""
    c = m.get("lockstep")
    if not c or not c.get("sitl_counted"):
        return ""
    if c["deterministic"]:
        frame = c.get("frame", "unicycle")
        ref = (f"the run simulate --wire-float32 computes, {frame} frame" if c.get("reference", True)
               else f"no reference simulation models the {frame} frame")  # fmt: skip
        return (
            f"lock-step: every tick answered by every vehicle with every neighbour's state ({ref})"
        )
    why = [f"{k.replace('_', ' ')} {c[k]}" for k in ("tick_timeouts", "barrier_timeouts",
           "vehicles_dropped", "missing_neighbour_ticks", "missed_ticks") if c[k]]  # fmt: skip
    return "lock-step: NOT the reference run (" + ", ".join(why) + ")"


def cpu_ceiling_rtf(total_us: float, dt_s: float, cpus: int | None = None) -> float:
    """The RTF no lock-step run can beat when all its processes need ``total_us`` µs of CPU
    per tick of ``dt_s`` s on ``cpus`` CPUs (default: those this process may use) that never
    idle: cpus × T / CPU per tick. In real time, its inverse is the share of them busy."""
    if cpus is None:
        from swarm_common.cpus import usable_cpus

        cpus = usable_cpus()
    return cpus * dt_s * 1e6 / total_us if total_us > 0 else math.nan


def cpu_line(m: dict, cpus: int | None = None) -> str:
    """'' (no ``cpu_per_tick``: not Linux, or too short a flight) or the launch's CPU per tick
    by process kind and what it allows on this machine's ``cpus`` (default: the CPUs this
    process may use): in lock-step the RTF no schedule can beat, in real time how many of the
    CPUs a tick every T keeps busy (docs/scale.md)."""
    b = m.get("cpu_per_tick")
    dt = m.get("dt_s")
    if not b or not b.get("total_us") or not dt:
        return ""
    if cpus is None:
        from swarm_common.cpus import usable_cpus

        cpus = usable_cpus()
    per = b["processes"]
    agents = sum(v for k, v in per.items() if k.startswith("agent"))
    parts = [f"{name} {per[key] / 1e3:.2f}" for name, key in (("SITL", "sitl"),
             ("router", "router")) if key in per] + [f"agents {agents / 1e3:.2f}"]  # fmt: skip
    ceiling = cpu_ceiling_rtf(b["total_us"], dt, cpus)
    head = f"cpu: {b['total_us'] / 1e3:.2f} ms per tick ({', '.join(parts)}) on {cpus} CPU(s)"
    if m.get("realtime"):
        return f"{head}: {cpus / ceiling:.2f} of them busy at 1x"
    return f"{head}: no faster than {ceiling:.2f}x"


def uncontrolled_line(m: dict) -> str:
    """'' or one line naming the vehicles that flew their autopilot's own mode (a failsafe or
    an operator took them out of OFFBOARD / GUIDED) for some ticks, with how many."""
    agents = m.get("agents") or {}
    out = []
    for aid, a in sorted(agents.items(), key=lambda kv: int(kv[0])):
        n, steps = a.get("uncontrolled_ticks") or 0, a.get("steps") or 0
        if n:
            out.append(f"UAV{aid} {n} ticks ({100 * n / max(steps, 1):.0f} %)")
    if not out:
        return ""
    return ("WARNING: vehicles out of velocity control (failsafe or operator; not flying the "
            f"consensus command): {', '.join(out)}")  # fmt: skip


def attacks_line(m: dict) -> str:
    """``refused: MAVLink frames sitl unsigned 12 …; neighbour states future 5000 …`` (or
    ``refused: nothing``), from a launch's attack counters."""
    r = m.get("rejected_mavlink") or {}
    parts = []
    for who in ("by_sitl", "by_agents"):
        got = {k: v for k, v in (r.get(who) or {}).items() if v}
        if got:
            name = "SITL" if who == "by_sitl" else "agents"
            parts.append(
                f"MAVLink frames at the {name}: "
                + ", ".join(f"{k} {v}" for k, v in sorted(got.items()))
            )
    drops = {k: v for k, v in (m.get("neighbour_drops") or {}).items() if v}
    if drops:
        parts.append("neighbour states: " + ", ".join(f"{k} {v}" for k, v in sorted(drops.items())))
    return "refused: " + (
        "; ".join(parts) if parts else "nothing (no rejected frame, no dropped state)"
    )
