"""The ``swarm-ctl`` command line: thin argparse shells over typed functions.

User mistakes (bad config, missing file) print one line and exit with status 2; no traceback.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from swarm_ctl.config import ConfigError


def simulate_main(
    cfg: str | None,
    out: Path,
    wire_float32: bool | None = None,
    duration_s: float | None = None,
    figures: bool = True,
    progress: bool = True,
) -> dict:
    """Run the reference simulation and write trajectory.csv, metrics.json and figures."""
    from swarm_ctl import config, report, sim

    over = {"timing": {"duration_s": duration_s}} if duration_s is not None else None
    sc = config.load(cfg, over)
    out.mkdir(parents=True, exist_ok=True)
    res = sim.simulate(sc, wire_float32=wire_float32, progress=progress)
    steps = res.t_s.size
    print(
        f"{sc.name}: {steps} steps x {sc.n} followers, simulation loop {res.loop_s:.3f} s "
        f"({steps * (sc.n + 1) / res.loop_s:,.0f} agent-steps/s)"
    )
    t0 = time.perf_counter()
    report.write_trajectory_csv(report.trajectory_table(res), out / "trajectory.csv")
    m = report.run_metrics(res)
    m["wire_float32"] = sc.wire_float32 if wire_float32 is None else wire_float32
    report.write_json(m, out / "metrics.json")
    if figures:
        report.run_figures(res, out)
    c = m["consensus_metrics"]
    if m["diverged_at_s"] is not None:
        print(f"  DIVERGED: state non-finite at t = {m['diverged_at_s']:.3f} s")
    else:
        print(
            f"  consensus time {c['conv_s']:.2f} s, steady error {c['ss_pos_m']:.4f} m / "
            f"{c['ss_ori_rad']:.4f} rad, overshoot {c['overshoot_pct']:.1f} %"
        )
        o = m["observer_metrics"]["1"]
        print(
            f"  UAV1 observer: MSE {o['mse']:.4f}, steady RMS {o['steady']:.4f}, "
            f"converged {o['conv_s']:.2f} s"
        )
    dt = time.perf_counter() - t0
    print(f"  wrote {out}/ (trajectory.csv, metrics.json, figures) in {dt:.1f} s")
    return m


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every sub-command."""
    ap = argparse.ArgumentParser(
        prog="swarm-ctl",
        description="Robust optimal consensus control (INESO + actor-critic) for UAV swarms.",
    )
    sub = ap.add_subparsers(dest="cmd", required=True)

    s = sub.add_parser("simulate", help="in-process reference simulation")
    s.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    s.add_argument("--out", type=Path, default=Path("runs/simulate"), help="output directory")
    s.add_argument("--wire-float32", action="store_true", default=None,
                   help="round measurements and commands to float32 as MAVLink does")  # fmt: skip
    s.add_argument("--duration", type=float, help="override the run length (s)")
    s.add_argument("--no-figures", action="store_true", help="skip the PNG figures")

    r = sub.add_parser("reproduce", help="Tables 1-2 and Figures 3-8 of the paper, beside ours")
    r.add_argument("config", nargs="?", help="scenario TOML (default configs/paper.toml)")
    r.add_argument("--out", type=Path, default=Path("runs/reproduce"), help="output directory")
    r.add_argument("--trials", type=int, help="number of seeded trials (default from config)")
    r.add_argument("--duration", type=float, help="override the run length (s)")
    return ap


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script."""
    args = build_parser().parse_args(argv)
    try:
        if args.cmd == "simulate":
            simulate_main(
                args.config, args.out, args.wire_float32, args.duration, not args.no_figures
            )
        elif args.cmd == "reproduce":
            from swarm_ctl.reproduce import reproduce

            if args.trials is not None and args.trials < 1:
                raise ConfigError(f"--trials = {args.trials}: must be >= 1")
            reproduce(args.config, args.out, args.trials, duration_s=args.duration)
    except ConfigError as exc:
        print(f"swarm-ctl: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("swarm-ctl: interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
