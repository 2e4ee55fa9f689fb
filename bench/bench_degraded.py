"""Consensus over a degraded network: the 6-follower scenario, launched in real time (SITL +
7 agent processes over Zenoh), with each agent's published states lost, or delayed, by the
seeded ``transports.degraded`` wrapper ([swarm] link_loss / link_delay_s).

Prints and writes (``runs/degraded/degraded.csv``) consensus time and steady-state errors for
0 %, 5 %, 10 % and 20 % loss and 20 ms and 100 ms delay. Neighbour data up to 0.25 s old is
used (swarm.max_neighbour_age_s), so that a 100 ms delay degrades the data rather than
removing it. Run: python bench/bench_degraded.py [--duration S] [--out DIR]
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from swarm_ctl import config, report
from swarm_ctl.launch import launch

CONDITIONS = (
    ("none", {}),
    ("5 % loss", {"link_loss": 0.05}),
    ("10 % loss", {"link_loss": 0.10}),
    ("20 % loss", {"link_loss": 0.20}),
    ("20 ms delay", {"link_delay_s": 0.020}),
    ("100 ms delay", {"link_delay_s": 0.100}),
)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=20.0, help="simulated seconds per run")
    ap.add_argument("--out", type=Path, default=Path("runs/degraded"))
    args = ap.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    with open(config.resolve("six_followers"), "rb") as fh:
        base = tomllib.load(fh)
    header = ["condition", "consensus time (s)", "steady pos error (m)", "steady ori error (rad)",
              "missed agent-ticks (%)", "ticks with a neighbour missing (%)", "dropped msgs"]  # fmt: skip
    rows = []
    for i, (label, link) in enumerate(CONDITIONS):
        data = config.merge(base, {
            "vehicle": {"altitude_m": 2.0},
            "swarm": {"start_s": 5.0, "max_neighbour_age_s": 0.25, "link_seed": 1, **link},
        })  # fmt: skip
        sc_path = args.out / f"scenario_{i}.toml"
        sc_path.write_text(config.dump_toml(data))
        m = launch(sc_path, args.out / f"run{i}", realtime=True, duration_s=args.duration,
                   port_offset=4000 + 100 * i, figures=False, quiet=True)  # fmt: skip
        if m["failed"] or "consensus_metrics" not in m:
            rows.append([label, "failed", str(m["failed"]), "", "", "", ""])
            continue
        c = m["consensus_metrics"]
        agents = [a for k, a in m["agents"].items() if k != "0"]
        missed = sum(a["missed_ticks"] for a in agents)
        steps = sum(a["steps"] for a in agents)
        miss_nb = sum(a["missing_neighbour_ticks"] for a in agents)
        dropped = sum(sum(a["transport"]["dropped"].values()) for a in agents)
        rows.append([label, f"{c['conv_s']:.2f}", f"{c['ss_pos_m']:.4f}", f"{c['ss_ori_rad']:.4f}",
                     f"{100 * missed / max(1, missed + steps):.1f}",
                     f"{100 * miss_nb / max(1, steps):.1f}", str(dropped)])  # fmt: skip
        print(rows[-1], flush=True)
    print(report.format_table(
        f"six_followers, real time, {args.duration:g} s, 7 processes on this machine", header, rows
    ))  # fmt: skip
    report.write_csv(args.out / "degraded.csv", header, rows)
    return 0


if __name__ == "__main__":
    sys.exit(main())
