"""``swarm-ctl reproduce``: the paper's two comparisons beside our own numbers.

Table 1 (INESO vs LESO, UAV1): the observer as printed (explicit scheme, "literal") and with
the semi-implicit fix ("corrected"), each closing the loop with the corrected controller (the
estimation-error dynamics do not depend on u, only on the heading trajectory).
Table 2 (SGACN vs MAACN): the whole algorithm as printed ("literal" preset) and corrected, plus
the two controls docs/paper.md §3 asks for: standard gradient at 2ρ and heavy-ball momentum, and
the corrected algorithm started from zero weights instead of the Riccati solution (to show
what the learning itself achieves).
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

from swarm_ctl import config, report, sim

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


def run_batch(
    sc: config.Scenario, poses0: np.ndarray, progress: bool | str
) -> tuple[sim.SimResult, list[dict]]:
    """Simulate all trials in one batch; per-trial metrics."""
    res = sim.simulate(sc, poses0, progress=progress)
    return res, [report.run_metrics(res, m) for m in range(poses0.shape[0])]


def reproduce(
    cfg: str | Path | None = None,
    out: Path = Path("runs/reproduce"),
    trials: int | None = None,
    progress: bool = True,
    duration_s: float | None = None,
) -> dict:
    """Run both comparisons, print and write Tables 1–2 (text + CSV) and Figures 3–8."""
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    over: dict = {}
    if duration_s is not None:
        over["timing"] = {"duration_s": duration_s}
    base = config.load(cfg, over)
    n_trials = trials or base.trials.count
    poses0 = sim.initial_poses(base, n_trials, randomise=True)
    results: dict[str, tuple] = {}

    n_configs = 12  # 4 of Table 1, 8 of Table 2

    def run(key: str, overrides: dict) -> None:
        sc = config.load(cfg, config.merge(over, overrides))
        label = f"[{len(results) + 1}/{n_configs}] {key}"
        results[key] = run_batch(sc, poses0, label if progress else False)

    # Table 1: observer kind × scheme (corrected controller closes the loop)
    for kind in ("leso", "ineso"):
        for variant, scheme in (("literal", "explicit"), ("corrected", "semi_implicit")):
            run(f"t1/{kind}/{variant}", {"observer": {"kind": kind, "scheme": scheme}})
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
        run(f"t2/{key}", ov)
    sim_s = time.perf_counter() - t_start

    # ---- Table 1
    t1_header = ["observer", "metric", "paper", "literal (explicit)", "corrected (semi-implicit)"]
    t1_rows, t1_csv = [], []
    for kind in ("leso", "ineso"):
        for key, label in T1_ROWS:
            row = [kind.upper(), label, f"{PAPER_T1[kind][key]:g}"]
            for variant in ("literal", "corrected"):
                c = cell(
                    [m["observer_metrics"]["1"][key] for m in results[f"t1/{kind}/{variant}"][1]]
                )
                row.append(c.text())
                t1_csv.append([kind, key, variant, c.mean, c.std, c.n_ok, c.n, PAPER_T1[kind][key]])
            t1_rows.append(row)
    t1_args = (
        f"Table 1 — disturbance estimation, UAV1, e = d − d̂ ({n_trials} trials, mean ± std)",
        t1_header, t1_rows,
    )  # fmt: skip
    t1_text = report.format_table(*t1_args)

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
            c = cell([m["consensus_metrics"][key] for m in results[f"t2/{ck}"][1]])
            row.append(c.text())
            pv = PAPER_T2.get(ck.split("/")[1], {}).get(key)
            t2_csv.append([key, ck, c.mean, c.std, c.n_ok, c.n, pv])
        t2_rows.append(row)
    div_row = ["trials diverged (non-finite)", "—", "—"]
    for ck, _ in cols:
        ms = results[f"t2/{ck}"][1]
        first = [m["diverged_at_s"] for m in ms if m["diverged_at_s"] is not None]
        txt = f"{len(first)}/{len(ms)}"
        if first:
            txt += f" (first at {min(first):.1f} s)"
        div_row.append(txt)
    t2_rows.append(div_row)
    t2_args = (
        f"Table 2 — consensus, X_i − X_0 ({n_trials} trials, mean ± std over finite trials)",
        t2_header, t2_rows,
    )  # fmt: skip
    t2_text = report.format_table(*t2_args)

    report.write_csv(
        out / "table1.csv",
        ["observer", "metric", "variant", "mean", "std", "n_ok", "n", "paper"],
        t1_csv,
    )
    t2_cols = ["metric", "variant", "mean", "std", "n_ok", "n", "paper"]
    report.write_csv(out / "table2.csv", t2_cols, t2_csv)
    (out / "tables.txt").write_text(t1_text + "\n\n" + t2_text + "\n")

    # ---- Figures 3–8 (trial 0 = the paper's initial states)
    r_in = results["t1/ineso/corrected"][0]
    t = r_in.t_s
    report.fig_disturbance(t, r_in.d[:, 0, 1:], r_in.d_hat[:, 0], out / "fig3_disturbance.png",
                           "Fig. 3 — d and d̂ (INESO, semi-implicit)")  # fmt: skip
    curves = {}
    for kind in ("leso", "ineso"):
        for variant, scheme in (("literal", "explicit"), ("corrected", "semi-implicit")):
            r = results[f"t1/{kind}/{variant}"][0]
            curves[f"{kind.upper()} {scheme}"] = np.linalg.norm(
                r.d[:, 0, 1] - r.d_hat[:, 0, 0], axis=-1
            )
    report.fig_observer_compare(t, curves, out / "fig4_ineso_vs_leso.png",
                                "Fig. 4 — estimation error of UAV1, INESO vs LESO")  # fmt: skip
    r_ma = results["t2/corrected/paper_momentum"][0]
    report.fig_weights(t, r_ma.wc_norm[:, 0], r_ma.wa_norm[:, 0], out / "fig5_weights.png",
                       "Fig. 5 — weight norms (corrected MAACN)")  # fmt: skip
    report.fig_cost(t, r_ma.j_hat[:, 0], out / "fig6_cost.png",
                    "Fig. 6 — critic estimate Ĵ_i (corrected MAACN)")  # fmt: skip
    report.fig_state_errors(t, r_ma.pose[:, 0], out / "fig7_state_errors.png",
                            "Fig. 7 — state errors to the leader (corrected MAACN)")  # fmt: skip
    report.fig_trajectories(
        {
            "literal SGACN": results["t2/literal/sgd"][0].pose[:, 0],
            "literal MAACN": results["t2/literal/paper_momentum"][0].pose[:, 0],
            "corrected SGACN": results["t2/corrected/sgd"][0].pose[:, 0],
            "corrected MAACN": r_ma.pose[:, 0],
        },
        out / "fig8_trajectories.png",
        "Fig. 8 — 2-D trajectories, standard gradient vs momentum",
    )
    total_s = time.perf_counter() - t_start
    summary = {
        "trials": n_trials,
        "config": str(config.resolve(cfg)),
        "simulation_s": sim_s,
        "total_s": total_s,
        "table1": t1_csv,
        "table2": t2_csv,
    }
    report.write_json(summary, out / "reproduce.json")
    width = report.terminal_width()  # the terminal gets blocks that fit; tables.txt all of it
    print(report.format_table(*t1_args, width=width))
    print()
    print(report.format_table(*t2_args, width=width))
    print(f"\n{n_trials} trials, initial states ± {base.trials.position_spread_m} m / "
          f"± {base.trials.heading_spread_rad} rad around the paper's (seed {base.trials.seed}); "
          f"simulation {sim_s:.1f} s, total {total_s:.1f} s. Written to {out}/")  # fmt: skip
    return summary
