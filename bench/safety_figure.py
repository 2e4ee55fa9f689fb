"""docs/img/safety-min-distance.png (+ .csv): the smallest pairwise distance over time, with
the separation layer on (r = 1 m) and off, in the paper's scenario (60 s) and in a 16-follower
``--count`` swarm sent onto the leader (``--formation none``, 30 s): docs/safety.md.

    python bench/safety_figure.py [--quick]
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from swarm_ctl import config, report, sim
from swarm_ctl.launch import scenario_data

OUT = Path(__file__).resolve().parent.parent / "docs" / "img"
R = 1.0


def min_distance(res) -> np.ndarray:
    """(S,) the smallest 3-D distance between any two vehicles at each step (m)."""
    sc = res.scenario
    pos = np.concatenate(
        [res.pose[:, 0, :, :2], np.broadcast_to(sc.altitudes(), (*res.pose.shape[:1], sc.n + 1))[..., None]],
        axis=-1,
    )  # fmt: skip
    i, j = np.triu_indices(sc.n + 1, 1)
    return np.linalg.norm(pos[:, i] - pos[:, j], axis=-1).min(axis=1)


def scenarios(quick: bool) -> dict:
    """name -> function of r giving the Scenario."""
    paper_s, count_s = (8.0, 6.0) if quick else (60.0, 30.0)

    def paper(r: float):
        over = {"safety": {"min_separation_m": r}, "timing": {"duration_s": paper_s}}
        return config.load(None, over)

    def count16(r: float):
        over = {"safety": {"min_separation_m": r}, "timing": {"duration_s": count_s}}
        _, data = scenario_data(None, count=16, topology="random", formation="none",
                                overrides=over)  # fmt: skip
        return config.parse(data)

    return {"paper (3 followers, δ = 0)": paper, "--count 16 --formation none": count16}


def main() -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs (a smoke test)")
    args = ap.parse_args()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=False)
    rows = []
    for ax, (name, make) in zip(axes, scenarios(args.quick).items(), strict=True):
        for r, style in ((R, "-"), (0.0, "--")):
            t0 = time.perf_counter()
            res = sim.simulate(make(r))
            wall = time.perf_counter() - t0
            d = min_distance(res)
            m = report.run_metrics(res)
            label = f"layer on (r = {R:g} m)" if r else "layer off"
            ax.plot(res.t_s, d, style, label=label)
            sf = m["safety"]
            rows.append({
                "scenario": name, "r_m": r, "min_m": float(d.min()),
                "active_pct": sf.get("active_pct", 0.0), "du_mean": sf.get("du_mean", 0.0),
                "du_max": sf.get("du_max", 0.0), "infeasible": sf.get("infeasible_ticks", 0),
                "us_per_tick": sf.get("us_per_tick", 0.0), "wall_s": wall,
                "verdict": report.verdict_line(m),
            })  # fmt: skip
            print(rows[-1])
        ax.axhline(R, color="k", lw=0.8, ls=":", label="r")
        ax.set_title(name)
        ax.set_xlabel("t (s)")
        ax.set_ylabel("smallest pairwise distance (m)")
        ax.set_ylim(0, None)
        ax.legend()
    fig.tight_layout()
    suffix = "-quick" if args.quick else ""
    fig.savefig(OUT / f"safety-min-distance{suffix}.png", dpi=110)
    with open(OUT / f"safety-min-distance{suffix}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


if __name__ == "__main__":
    main()
