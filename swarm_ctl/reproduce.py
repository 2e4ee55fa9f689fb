"""``swarm-ctl reproduce``: the paper's two comparisons beside our own numbers.

Table 1 (INESO vs LESO, UAV1): the observer as printed (explicit scheme, "literal") and with
the semi-implicit fix ("corrected"), each closing the loop with the corrected controller (the
estimation-error dynamics do not depend on u, only on the heading trajectory).
Table 2 (SGACN vs MAACN): the whole algorithm as printed ("literal" preset) and corrected, plus
the two controls docs/paper.md §3 asks for: standard gradient at 2ρ and heavy-ball momentum, and
the corrected algorithm started from zero weights instead of the Riccati solution.
Learning table: five starts (the optimum, two admissible non-optimal actors with their own
value, the optimal critic with a zero actor, zero with probing) × learned/frozen × the
neighbours' or the leader's feed-forward, with a Kanayama-type tracking law as the classical
baseline; and the optimiser ablation from a non-optimal start (docs/learning.md).
All configurations run on ``sweep.run_configs`` (a local Dask cluster by default).
Every configuration runs over the same seeded, randomised initial states (all trials in one
batch); a cell is mean ± standard deviation over the trials that stayed finite, and says how
many diverged. Nothing is tuned toward the paper's values.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarm_ctl import config, report

PAPER_T1 = {
    "leso": {"mse": 0.041, "max": 0.072, "steady": 0.046, "conv_s": 4.95},
    "ineso": {"mse": 0.028, "max": 0.050, "steady": 0.031, "conv_s": 2.84},
}
PAPER_T2 = {
    "sgd": {"conv_s": 22.13, "conv_steps": 4426, "ss_pos_m": 0.075, "ss_ori_rad": 0.038,
            "overshoot_pct": 12.3},
    "paper_momentum": {"conv_s": 19.30, "conv_steps": 3860, "ss_pos_m": 0.058,
                       "ss_ori_rad": 0.022, "overshoot_pct": 9.5},
}  # fmt: skip
T1_ROWS = (("mse", "MSE"), ("max", "max error (t>10 s)"), ("steady", "steady RMS (t>10 s)"),
           ("conv_s", "convergence time (s)"))  # fmt: skip
T2_ROWS = (
    ("conv_s", "convergence time (s)"), ("conv_steps", "convergence steps"),
    ("ss_pos_m", "steady pos error (m)"), ("ss_ori_rad", "steady ori error (rad)"),
    ("overshoot_pct", "overshoot (%)"), ("J_disc", "cost (30), discounted"),
    ("J_undisc", "cost (30), undiscounted"), ("peak_v", "peak |v| (m/s)"),
    ("peak_w", "peak |w| (rad/s)"),
)  # fmt: skip


@dataclass
class Cell:
    """Statistics of one metric over trials."""

    mean: float
    std: float
    n_ok: int
    n: int

    def text(self, digits: int = 3) -> str:
        """'mean ± std', with the diverged count when any trial diverged."""
        if self.n_ok == 0:
            return f"diverged ({self.n}/{self.n})"
        s = f"{self.mean:.{digits}g} ± {self.std:.2g}"
        if self.n_ok < self.n:
            s += f" [{self.n - self.n_ok}/{self.n} div.]"
        return s


def cell(values: list[float]) -> Cell:
    """Mean and spread of the finite values."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)])
    if v.size == 0:
        return Cell(math.nan, math.nan, 0, len(values))
    return Cell(float(v.mean()), float(v.std()), int(v.size), len(values))


def _stat(rows: list[dict], key: str) -> Cell:
    return cell([r[key] for r in rows])


# Learning table: starts × {learned, frozen} × feed-forward (docs/learning.md)
STARTS: dict[str, dict[str, object]] = {
    "riccati": {"init": "riccati", "actor_gain_scale": 1.0},
    "own_x0.3": {"init": "own_value", "actor_gain_scale": 0.3},
    "own_x3": {"init": "own_value", "actor_gain_scale": 3.0},
    "critic*_actor0": {"init": "riccati", "actor_gain_scale": 0.0},
    "zero_probe": {"init": "zero", "probe_amplitude": [0.2, 0.2]},
}
START_LABELS = {
    "riccati": "Riccati (optimum)", "own_x0.3": "actor ×0.3, own value",
    "own_x3": "actor ×3, own value", "critic*_actor0": "critic at optimum, actor 0",
    "zero_probe": "zero, probing 0.2",
}  # fmt: skip
FEEDFORWARD_ROWS = ("neighbours", "leader")
# Policy iteration with windowed off-policy LSTD evaluation and a Hewer step per window
# (``actor = "hewer"``, docs/learning.md §3): the measured alternative to the default's
# TD critic, from the non-trivial starts, the default feed-forward
HEWER: dict[str, object] = {"critic": "lstd", "actor": "hewer", "lstd_offpolicy": True, "lstd_window_s": 2.0,
         "lstd_eps": 1e-2, "lstd_reg": 1e-4}  # fmt: skip
HEWER_STARTS = ("own_x0.3", "own_x3", "critic*_actor0", "zero_probe")
ABLATION: dict[str, dict[str, object]] = {
    "sgd": {"optimizer": "sgd"},
    "sgd_2rho": {"optimizer": "sgd", "rho_critic": 0.2, "rho_actor": 0.2},
    "paper_momentum": {"optimizer": "paper_momentum"},
    "heavy_ball": {"optimizer": "heavy_ball"},
}
L_COLS = (
    ("conv_s", "consensus (s)"), ("ss_pos_m", "steady pos (m)"), ("ss_ori_rad", "steady ori (rad)"),
    ("J_undisc", "J undisc."), ("J_disc", "J (30) disc."), ("J_ff_disc", "J rel. u_ff disc."),
    ("actor_dist_mean", "actor dist"),
    ("critic_dist_mean", "critic dist"), ("excess_cost_max", "excess cost (max)"),
)  # fmt: skip


def learning_configs(base_preset: str) -> dict[str, dict]:
    """Overrides of the learning table, the optimiser ablation and the Kanayama baseline."""
    out: dict[str, dict] = {}
    for ff in FEEDFORWARD_ROWS:
        for start, ov in STARTS.items():
            for mode in ("learned", "frozen"):
                lo = {**ov, "feedforward": ff, "enabled": mode == "learned"}
                out[f"L/{ff}/{start}/{mode}"] = {"learning": lo}
        out[f"L/{ff}/kanayama/baseline"] = {
            "controller": {"applied": "kanayama"},
            "learning": {"feedforward": ff, "enabled": False},
        }
    for start in HEWER_STARTS:
        out[f"P/{start}"] = {"learning": {**STARTS[start], **HEWER, "feedforward": "neighbours"}}
    # the optimiser ablation, from a non-optimal start, with the gradient actor where the
    # optimiser acts on both critic and actor ("corrected"), and with the default preset
    for preset in dict.fromkeys(("corrected", base_preset)):
        for name, ov in ABLATION.items():
            out[f"A/{preset}/{name}"] = {
                "controller": {"preset": preset},
                "learning": {**STARTS["own_x0.3"], **ov},
            }
    return out


def within(rows: list[dict], ref: list[dict], frac: float = 0.10) -> tuple[int, int]:
    """Trials whose consensus time and undiscounted cost are both within ``frac`` of (or
    better than) the reference configuration's same trial (same initial state)."""
    ok = 0
    for r, q in zip(rows, ref, strict=True):
        good = all(
            math.isfinite(r[k]) and math.isfinite(q[k]) and r[k] <= (1 + frac) * q[k]
            for k in ("conv_s", "J_undisc")
        )
        ok += good
    return ok, len(rows)


def learning_table(results: dict[str, dict], n_trials: int) -> tuple[str, list[list]]:
    """The learning table (text) and its CSV rows."""
    header = ["feed-forward", "start", "mode", *[c[1] for c in L_COLS], "converged",
              "≤10 % of frozen Riccati"]  # fmt: skip
    rows, csv_rows = [], []
    for ff in FEEDFORWARD_ROWS:
        ref = results[f"L/{ff}/riccati/frozen"]["rows"]
        keys = [(s, m) for s in STARTS for m in ("learned", "frozen")] + [("kanayama", "baseline")]
        for start, mode in keys:
            rs = results[f"L/{ff}/{start}/{mode}"]["rows"]
            label = START_LABELS.get(start, "Kanayama-type tracking law")
            row = [ff, label, mode]
            for k, _ in L_COLS:
                c = _stat(rs, k)
                row.append("—" if (k.endswith(("_mean", "_max")) and start == "kanayama")
                           else c.text())  # fmt: skip
                csv_rows.append([ff, start, mode, k, c.mean, c.std, c.n_ok, c.n])
            conv = sum(bool(r["converged"]) for r in rs)
            w_ok, w_n = within(rs, ref)
            row += [f"{conv}/{len(rs)}", f"{w_ok}/{w_n}"]
            csv_rows.append([ff, start, mode, "converged", conv, math.nan, len(rs), len(rs)])
            csv_rows.append([ff, start, mode, "within10_of_frozen_riccati", w_ok, math.nan,
                             w_n, w_n])  # fmt: skip
            rows.append(row)
    text = report.format_table(
        f"Learning — starts × learned/frozen × feed-forward ({n_trials} trials, mean ± std; "
        "distances ‖W − W*‖/‖W*‖ at the end, mean over followers; excess cost "
        "λmax(P*⁻¹P_K) − 1 of the final actor, worst follower)",
        header, rows,
    )  # fmt: skip
    return text, csv_rows


def hewer_table(results: dict[str, dict], n_trials: int) -> tuple[str, list[list]]:
    """Policy iteration with LSTD evaluation (``HEWER``) from the non-trivial starts, beside
    the default learner from the same start (text, CSV rows)."""
    header = ["start", "learner", *[c[1] for c in L_COLS], "converged",
              "≤10 % of frozen Riccati"]  # fmt: skip
    ref = results["L/neighbours/riccati/frozen"]["rows"]
    rows, csv_rows = [], []
    for start in HEWER_STARTS:
        for learner, key in (("LSTD + Hewer", f"P/{start}"),
                             ("default (TD + greedy)", f"L/neighbours/{start}/learned")):  # fmt: skip
            rs = results[key]["rows"]
            row = [START_LABELS[start], learner]
            for k, _ in L_COLS:
                c = _stat(rs, k)
                row.append(c.text())
                csv_rows.append(["hewer", start, learner, k, c.mean, c.std, c.n_ok, c.n])
            conv = sum(bool(r["converged"]) for r in rs)
            w_ok, w_n = within(rs, ref)
            row += [f"{conv}/{len(rs)}", f"{w_ok}/{w_n}"]
            csv_rows.append(["hewer", start, learner, "converged", conv, math.nan, len(rs),
                             len(rs)])  # fmt: skip
            rows.append(row)
    text = report.format_table(
        f"Policy iteration with LSTD evaluation (2-s windows, off-policy, Hewer step per window)"
        f" vs the default learner — neighbours' feed-forward ({n_trials} trials)",
        header, rows,
    )  # fmt: skip
    return text, csv_rows


def ablation_table(results: dict[str, dict], n_trials: int) -> tuple[str, list[list]]:
    """The optimiser ablation from actor ×0.3 with its own value (text, CSV rows)."""
    header = ["preset", "optimiser", *[c[1] for c in L_COLS], "converged"]
    rows, csv_rows = [], []
    for key in (k for k in results if k.startswith("A/")):
        _, preset, opt = key.split("/")
        rs = results[key]["rows"]
        row = [preset, opt]
        for k, _ in L_COLS:
            c = _stat(rs, k)
            row.append(c.text())
            csv_rows.append(["ablation", preset, opt, k, c.mean, c.std, c.n_ok, c.n])
        row.append(f"{sum(bool(r['converged']) for r in rs)}/{len(rs)}")
        rows.append(row)
    text = report.format_table(
        f"Optimiser ablation — from actor ×0.3 with its own value, learning on ({n_trials} "
        "trials; SG at 2ρ is the paper's momentum at steady state)",
        header, rows,
    )  # fmt: skip
    return text, csv_rows


def _paper_figures(results: dict[str, dict], out: Path) -> None:
    """Figures 3–8 of the paper from the kept trial-0 results."""
    r_in = results["t1/ineso/corrected"]["result"]
    t = r_in.t_s
    report.fig_disturbance(t, r_in.d[:, 0, 1:], r_in.d_hat[:, 0], out / "fig3_disturbance.png",
                           "Fig. 3 — d and d̂ (INESO, semi-implicit)")  # fmt: skip
    curves = {}
    for kind in ("leso", "ineso"):
        for variant, scheme in (("literal", "explicit"), ("corrected", "semi-implicit")):
            r = results[f"t1/{kind}/{variant}"]["result"]
            curves[f"{kind.upper()} {scheme}"] = np.linalg.norm(
                r.d[:, 0, 1] - r.d_hat[:, 0, 0], axis=-1
            )
    report.fig_observer_compare(t, curves, out / "fig4_ineso_vs_leso.png",
                                "Fig. 4 — estimation error of UAV1, INESO vs LESO")  # fmt: skip
    r_ma = results["t2/corrected/paper_momentum"]["result"]
    report.fig_weights(t, r_ma.wc_norm[:, 0], r_ma.wa_norm[:, 0], out / "fig5_weights.png",
                       "Fig. 5 — weight norms (corrected MAACN)")  # fmt: skip
    report.fig_cost(t, r_ma.j_hat[:, 0], out / "fig6_cost.png",
                    "Fig. 6 — critic estimate Ĵ_i (corrected MAACN)")  # fmt: skip
    report.fig_state_errors(t, r_ma.pose[:, 0], out / "fig7_state_errors.png",
                            "Fig. 7 — state errors to the leader (corrected MAACN)")  # fmt: skip
    report.fig_trajectories(
        {
            "literal SGACN": results["t2/literal/sgd"]["result"].pose[:, 0],
            "literal MAACN": results["t2/literal/paper_momentum"]["result"].pose[:, 0],
            "corrected SGACN": results["t2/corrected/sgd"]["result"].pose[:, 0],
            "corrected MAACN": r_ma.pose[:, 0],
        },
        out / "fig8_trajectories.png",
        "Fig. 8 — 2-D trajectories, standard gradient vs momentum",
    )


def reproduce(
    cfg: str | Path | None = None,
    out: Path | None = None,
    trials: int | None = None,
    progress: bool = True,
    duration_s: float | None = None,
    scheduler: str | None = None,
    workers: int | None = None,
    learning: bool = True,
    paper: bool = True,
) -> dict:
    """Run every comparison (on ``sweep.run_configs``: a local Dask cluster by default), print
    and write Tables 1–2, the learning table and its ablation (text + CSV), Figures 3–8 and the
    weight-distance figure (``learning=False``: Tables 1–2 and Figures 3–8 only;
    ``paper=False``: the learning table, its ablation and figure only).

    ``out`` None: a new ``runs/reproduce/<scenario>/<UTC time>/`` folder (and ``latest``);
    either way the folder is locked for the run (swarm_ctl.runs)."""
    from swarm_ctl import runs

    over: dict = {}
    if duration_s is not None:
        over["timing"] = {"duration_s": duration_s}
    base = config.load(cfg, over)  # a bad scenario fails before any folder is made
    out, lock = runs.open_run_dir(out, base.name, root=runs.RUNS_ROOT / "reproduce")
    try:
        summary = _reproduce_in(out, cfg, over, base, trials, progress, scheduler, workers,
                                learning, paper)  # fmt: skip
    finally:
        lock.release()
    return summary


def _reproduce_in(out: Path, cfg, over: dict, base, trials, progress, scheduler, workers,
                  learning: bool, paper: bool) -> dict:  # fmt: skip
    """``reproduce`` in the run folder ``out`` (already made and locked)."""
    from swarm_ctl import sweep

    t_start = time.perf_counter()
    n_trials = trials or base.trials.count

    configs: dict[str, dict] = {}
    if paper:
        # Table 1: observer kind × scheme (corrected controller closes the loop)
        for kind in ("leso", "ineso"):
            for variant, scheme in (("literal", "explicit"), ("corrected", "semi_implicit")):
                configs[f"t1/{kind}/{variant}"] = {"observer": {"kind": kind, "scheme": scheme}}
        # Table 2: whole algorithm, literal and corrected, and the controls
        rho = base.learning.rho_critic, base.learning.rho_actor
        t2 = {
            "literal/sgd": {"controller": {"preset": "literal"}, "learning": {"optimizer": "sgd"},
                            "observer": {"scheme": "explicit"}},
            "literal/paper_momentum": {"controller": {"preset": "literal"},
                                       "learning": {"optimizer": "paper_momentum"},
                                       "observer": {"scheme": "explicit"}},
            "corrected/sgd": {"controller": {"preset": "corrected"}, "learning": {"optimizer": "sgd"}},
            "corrected/paper_momentum": {"controller": {"preset": "corrected"},
                                         "learning": {"optimizer": "paper_momentum"}},
            "corrected/sgd_2rho": {"controller": {"preset": "corrected"},
                                   "learning": {"optimizer": "sgd", "rho_critic": 2 * rho[0],
                                                "rho_actor": 2 * rho[1]}},
            "corrected/heavy_ball": {"controller": {"preset": "corrected"},
                                     "learning": {"optimizer": "heavy_ball"}},
            "zero_init/sgd": {"controller": {"preset": "corrected"},
                              "learning": {"optimizer": "sgd", "init": "zero"}},
            "zero_init/paper_momentum": {"controller": {"preset": "corrected"},
                                         "learning": {"optimizer": "paper_momentum", "init": "zero"}},
        }  # fmt: skip
        for key, ov in t2.items():
            configs[f"t2/{key}"] = ov
    if learning:
        configs.update(learning_configs(base.preset))
    keep = {"t1/ineso/corrected", "t1/ineso/literal", "t1/leso/literal", "t1/leso/corrected",
            "t2/literal/sgd", "t2/literal/paper_momentum", "t2/corrected/sgd",
            "t2/corrected/paper_momentum"}  # fmt: skip
    results = sweep.run_configs(
        None if cfg is None else str(cfg),
        [(k, config.merge(over, v)) for k, v in configs.items()],
        n_trials, scheduler=scheduler, workers=workers, keep=keep, progress=progress,
        label="reproduce",
    )  # fmt: skip
    sim_s = time.perf_counter() - t_start
    t1_csv: list = []
    t2_csv: list = []

    if paper:
        # ---- Table 1
        t1_header = [
            "observer",
            "metric",
            "paper",
            "literal (explicit)",
            "corrected (semi-implicit)",
        ]
        t1_rows, t1_csv = [], []
        for kind in ("leso", "ineso"):
            for key, label in T1_ROWS:
                row = [kind.upper(), label, f"{PAPER_T1[kind][key]:g}"]
                for variant in ("literal", "corrected"):
                    c = _stat(results[f"t1/{kind}/{variant}"]["rows"], f"uav1_obs_{key}")
                    row.append(c.text())
                    t1_csv.append(
                        [kind, key, variant, c.mean, c.std, c.n_ok, c.n, PAPER_T1[kind][key]]
                    )
                t1_rows.append(row)
        t1_text = report.format_table(
            f"Table 1 — disturbance estimation, UAV1, e = d − d̂ ({n_trials} trials, mean ± std)",
            t1_header, t1_rows,
        )  # fmt: skip

        # ---- Table 2
        cols = [("literal/sgd", "literal SGACN"), ("literal/paper_momentum", "literal MAACN"),
                ("corrected/sgd", "corrected SGACN"), ("corrected/paper_momentum", "corrected MAACN"),
                ("corrected/sgd_2rho", "corrected SG 2ρ"),
                ("corrected/heavy_ball", "corrected heavy-ball"),
                ("zero_init/sgd", "corr. zero-init SGACN"),
                ("zero_init/paper_momentum", "corr. zero-init MAACN")]  # fmt: skip
        t2_header = ["metric", "paper SGACN", "paper MAACN", *[c[1] for c in cols]]
        t2_rows, t2_csv = [], []
        for key, label in T2_ROWS:
            row = [label]
            for opt in ("sgd", "paper_momentum"):
                pv = PAPER_T2[opt].get(key)
                row.append("—" if pv is None else f"{pv:g}")
            for ck, _ in cols:
                c = _stat(results[f"t2/{ck}"]["rows"], key)
                row.append(c.text())
                pv = PAPER_T2.get(ck.split("/")[1], {}).get(key)
                t2_csv.append([key, ck, c.mean, c.std, c.n_ok, c.n, pv])
            t2_rows.append(row)
        div_row = ["trials diverged (non-finite)", "—", "—"]
        for ck, _ in cols:
            rs = results[f"t2/{ck}"]["rows"]
            first = [r["diverged_at_s"] for r in rs if r["diverged_at_s"] is not None]
            txt = f"{len(first)}/{len(rs)}"
            if first:
                txt += f" (first at {min(first):.1f} s)"
            div_row.append(txt)
        t2_rows.append(div_row)
        t2_text = report.format_table(
            f"Table 2 — consensus, X_i − X_0 ({n_trials} trials, mean ± std over finite trials)",
            t2_header, t2_rows,
        )  # fmt: skip

    # ---- learning table and ablation
    l_text, l_csv = learning_table(results, n_trials) if learning else ("", [])
    a_text, a_csv = ablation_table(results, n_trials) if learning else ("", [])
    h_text, h_csv = hewer_table(results, n_trials) if learning else ("", [])

    if paper:
        report.write_csv(
            out / "table1.csv",
            ["observer", "metric", "variant", "mean", "std", "n_ok", "n", "paper"],
            t1_csv,
        )
        t2_cols = ["metric", "variant", "mean", "std", "n_ok", "n", "paper"]
        report.write_csv(out / "table2.csv", t2_cols, t2_csv)
        _paper_figures(results, out)
    if learning:
        report.write_csv(out / "learning.csv",
                         ["feedforward", "start", "mode", "metric", "mean", "std", "n_ok", "n"],
                         l_csv + a_csv + h_csv)  # fmt: skip
    sweep.write_rows_csv(results, out / "trials.csv", configs)
    texts = ((t1_text, t2_text) if paper else ()) + ((l_text, a_text, h_text) if learning else ())
    (out / "tables.txt").write_text("\n\n".join(texts) + "\n")

    wd = {}
    for ff in FEEDFORWARD_ROWS if learning else ():
        for start in STARTS:
            cv = results[f"L/{ff}/{start}/learned"]["curves"]
            wd[f"{START_LABELS[start]} ({ff})"] = (cv["actor_dist"], cv["critic_dist"])
    if learning:
        report.fig_weight_distance(cv["t_s"], wd, out / "fig_weight_distance.png",
                                   "Learned weights vs the Riccati optimum (mean over "
                                   "followers and trials)")  # fmt: skip
    total_s = time.perf_counter() - t_start
    summary = {
        "trials": n_trials,
        "config": str(config.resolve(cfg)),
        "preset": base.preset,
        "simulation_s": sim_s,
        "total_s": total_s,
        "out": str(out),
        "table1": t1_csv,
        "table2": t2_csv,
        "learning": l_csv,
        "ablation": a_csv,
        "hewer": h_csv,
    }
    report.write_json(summary, out / "reproduce.json")
    width = report.terminal_width()  # the terminal gets column blocks that fit; the files all
    print("\n\n".join(t.fit(width) if isinstance(t, report.TextTable) else t for t in texts))
    print(f"\n{n_trials} trials, initial states ± {base.trials.position_spread_m} m / "
          f"± {base.trials.heading_spread_rad} rad around the paper's (seed {base.trials.seed}); "
          f"{len(configs)} configurations, simulation {sim_s:.1f} s, total {total_s:.1f} s. "
          f"Written to {out}/")  # fmt: skip
    return summary
