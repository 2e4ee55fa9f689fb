"""The figures of a run (matplotlib, Agg backend: no display needed): disturbance estimates,
observer comparisons, weights, cost, state errors, trajectories."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from swarm_common.model import wrap_angle


def _plt():
    from swarm_ctl.extras import require

    matplotlib = require("figures", "matplotlib")
    matplotlib.use("Agg")
    plt = require("figures", "matplotlib.pyplot")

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
    paths = [
        out / f"{prefix}{stem}.png"
        for stem in ("disturbance", "weights", "cost", "state_errors", "trajectory")
    ]
    if getattr(res, "wa_dist", None) is not None:
        paths.append(out / f"{prefix}weight_distance.png")
        curves = {
            f"UAV{i + 1}": (res.wa_dist[:, trial, i], res.wc_dist[:, trial, i])
            for i in range(res.wa_dist.shape[2])
        }
        fig_weight_distance(t, curves, paths[-1], f"{name}: weights vs Riccati optimum")
    fig_disturbance(t, res.d[:, trial, 1:], res.d_hat[:, trial], paths[0], f"{name}: d vs d̂")
    fig_weights(t, res.wc_norm[:, trial], res.wa_norm[:, trial], paths[1], f"{name}: weights")
    fig_cost(t, res.j_hat[:, trial], paths[2], f"{name}: critic cost estimate")
    fig_state_errors(t, res.pose[:, trial], paths[3], f"{name}: errors to the leader")
    fig_trajectories({name: res.pose[:, trial]}, paths[4], f"{name}: trajectories")
    return paths
