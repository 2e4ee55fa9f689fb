"""The paper's tables on a multicopter (docs/multicopter.md §6), from a sweep's CSV.

Input: the ``sweep.csv`` of ``swarm-ctl sweep docs/sweeps/multicopter_lags.toml`` (configurations
named ``lag=<τ>/<ineso|leso|none>``, 20 seeded trials each). Output, beside the CSV:
``multicopter_lags.txt`` (per lag and observer: trials that reached consensus, consensus time,
steady position error, overshoot, UAV1's observer error against the wind's true effect, each
mean ± std over the trials; and whether compensating beat not compensating) and
``multicopter_lags.png``.

Run: python bench/multicopter_tables.py docs/sweeps/multicopter_lags/sweep.csv
"""

from __future__ import annotations

import csv
import math
import sys
from pathlib import Path

import numpy as np

KINDS = ("ineso", "leso", "none")
COLUMNS = (
    ("conv_s", "consensus time (s)"),
    ("ss_pos_m", "steady error (m)"),
    ("overshoot_pct", "overshoot (%)"),
    ("uav1_obs_steady", "UAV1 observer steady RMS ‖d − d̂‖"),
)


def _f(x: str) -> float:
    try:
        return float(x)
    except ValueError:
        return math.nan


def load(path: Path) -> dict[tuple[float, str], list[dict]]:
    """Rows grouped by (lag, kind)."""
    out: dict[tuple[float, str], list[dict]] = {}
    with open(path, newline="") as fh:
        for r in csv.DictReader(fh):
            lag_s, kind = r["config"].split("/")
            out.setdefault((float(lag_s.split("=")[1]), kind), []).append(r)
    return out


def stat(rows: list[dict], key: str) -> tuple[float, float]:
    v = np.array([_f(r[key]) for r in rows])
    v = v[np.isfinite(v)]
    return (float(v.mean()), float(v.std())) if v.size else (math.nan, math.nan)


def main(argv: list[str]) -> int:
    src = Path(argv[1])
    groups = load(src)
    lags = sorted({k[0] for k in groups})
    lines = [
        "Multicopter frame, paper scenario, paper wind as air velocity, 60 s, 20 seeded trials",
        "per cell (initial states ± 0.2 m, ± 0.1 rad); observer model lag = vehicle lag; mean ± std",
        "over trials (consensus time over the trials that reached it). 'none' = compensate = false.",
        "",
    ]
    head = f"{'lag':>5} {'observer':8} {'reached':>8} " + " ".join(f"{h:>24}" for _, h in COLUMNS)
    lines.append(head)
    for lag in lags:
        ss_none = stat(groups.get((lag, "none"), []), "ss_pos_m")[0]
        for kind in KINDS:
            rows = groups.get((lag, kind))
            if not rows:
                continue
            reached = [r for r in rows if r["converged"] == "True"]
            cells = []
            for key, _ in COLUMNS:
                m, s = stat(reached if key == "conv_s" else rows, key)
                cells.append(f"{m:>13.4g} ± {s:<8.2g}")
            note = ""
            if kind != "none" and math.isfinite(ss_none):
                ss = stat(rows, "ss_pos_m")[0]
                note = ("  compensation helps" if ss < ss_none
                        else "  COMPENSATION HURTS (steady error above none's)")  # fmt: skip
            lines.append(f"{lag:>5g} {kind:8} {len(reached):>4}/{len(rows):<3} "
                         + " ".join(cells) + note)  # fmt: skip
    text = "\n".join(lines) + "\n"
    (src.parent / "multicopter_lags.txt").write_text(text)
    print(text, end="")

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for kind, mk in zip(KINDS, ("o-", "s--", "^:"), strict=True):
        sts = [stat(groups.get((lag, kind), []), "ss_pos_m") for lag in lags]
        ob = [stat(groups.get((lag, kind), []), "uav1_obs_steady") for lag in lags]
        axes[0].errorbar(lags, [m for m, _ in sts], yerr=[s for _, s in sts], fmt=mk, capsize=3,
                         label=kind)  # fmt: skip
        axes[1].errorbar(lags, [m for m, _ in ob], yerr=[s for _, s in ob], fmt=mk, capsize=3,
                         label=kind)  # fmt: skip
    axes[0].set_ylabel("steady position error (m), last 10 s")
    axes[1].set_ylabel("UAV1 observer steady RMS ‖d − d̂‖ (m/s, rad/s)")
    for ax in axes:
        ax.set_xlabel("velocity lag τ = τ_m (s)")
        ax.set_yscale("log")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend()
    fig.suptitle("paper scenario on multicopters, paper wind, 20 trials per point (mean ± std)")
    fig.tight_layout()
    fig.savefig(src.parent / "multicopter_lags.png", dpi=110)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
