"""The launched swarm (SITL + one process per agent over MAVLink/UDP and Zenoh) on this machine.

Prints the lock-step real-time factor for 4, 8 and 16 vehicles (leader included), and for 8
agents in real-time mode the missed ticks and the p50/p99 neighbour-data age and control
latency. Run: python bench/bench_swarm.py [--duration S]

The swarm with N vehicles: the paper's settings, followers on a chain from the pinned
follower 1 plus one seeded redundant edge each (as bench_core.py), 2 m flight altitude.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

from swarm_ctl import config
from swarm_ctl.launch import launch
from swarm_ctl.logio import read_csv


def scenario_file(vehicles: int, directory: Path) -> Path:
    """Write a scenario with ``vehicles − 1`` followers; returns its path."""
    with open(config.DEFAULT_CONFIG, "rb") as fh:
        d = tomllib.load(fh)
    n = vehicles - 1
    rng = np.random.default_rng(n)
    d["name"] = f"bench{vehicles}"
    d["followers"] = [
        {"id": i, "initial": [float(-i), float(rng.uniform(-2, 2)), float(rng.uniform(-0.5, 0.5))]}
        for i in range(1, n + 1)
    ]
    edges = [[i, i - 1, 1.0] for i in range(2, n + 1)]
    edges += [[i, int(rng.integers(1, i - 1)), 0.5] for i in range(3, n + 1)]
    d["graph"] = {"edges": edges, "pins": [[1, 1.0]]}
    d["vehicle"] = {**d.get("vehicle", {}), "altitude_m": 2.0}
    # api ports 14540+i would run into the GCS port 14550 beyond 10 vehicles
    d["swarm"] = {"start_s": 6.0, "setup_timeout_s": 120.0, "api_port_base": 14600,
                  "sitl_port_base": 14700}  # fmt: skip
    p = directory / f"bench{vehicles}.toml"
    p.write_text(config.dump_toml(d))
    return p


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per run")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmpd = Path(tmp)
        print(f"lock-step, {args.duration:g} s simulated per run, T = 5 ms")
        print(f"{'vehicles':>8} {'RTF':>7} {'wall s':>7} {'ticks/s':>8} {'p50 lat ms':>10}")
        for i, nv in enumerate((4, 8, 16)):
            sc_path = scenario_file(nv, tmpd)
            m = launch(sc_path, tmpd / f"run{nv}", duration_s=args.duration,
                       port_offset=3000 + 100 * i, figures=False, quiet=True)  # fmt: skip
            if m["failed"]:
                print(f"{nv:>8} failed: {m['failed']}", file=sys.stderr)
                continue
            lat = np.median([a["latency_p50_s"] for a in m["agents"].values()]) * 1e3
            ticks = m["steps"] / m["loop_wall_s"]
            print(f"{nv:>8} {m['real_time_factor']:>6.2f}x {m['loop_wall_s']:>7.1f} "
                  f"{ticks:>8.0f} {lat:>10.2f}")  # fmt: skip
        print(f"\nreal time, 8 vehicles, {args.duration:g} s")
        sc_path = scenario_file(8, tmpd)
        out = tmpd / "rt8"
        m = launch(sc_path, out, duration_s=args.duration, realtime=True, port_offset=3500,
                   figures=False, quiet=True)  # fmt: skip
        if m["failed"]:
            print(f"failed: {m['failed']}", file=sys.stderr)
            return 1
        missed = sum(a["missed_ticks"] for a in m["agents"].values())
        steps = sum(a["steps"] for a in m["agents"].values())
        ages, lats = [], []
        for i in range(1, 8):
            cols, rows = read_csv(out / f"agent{i}.csv")
            ages.append(rows[:, cols.index("max_nbr_age_s")])
            lats.append(rows[:, cols.index("latency_s")])
        ages, lats = np.concatenate(ages), np.concatenate(lats)
        print(f"  missed ticks {missed} of {missed + steps} agent-ticks "
              f"({100 * missed / max(1, missed + steps):.2f} %)")  # fmt: skip
        print(f"  neighbour-data age p50 {np.percentile(ages, 50) * 1e3:.1f} ms, "
              f"p99 {np.percentile(ages, 99) * 1e3:.1f} ms (simulated time between the "
              "agent's tick and the newest neighbour state used)")  # fmt: skip
        print(f"  control latency p50 {np.percentile(lats, 50) * 1e3:.2f} ms, "
              f"p99 {np.percentile(lats, 99) * 1e3:.2f} ms (sample received -> setpoint sent)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
