"""``sitl-sim [CONFIG] [--count N] [--personality ardupilot|px4] [--speedup S] [--lockstep]``.

The clock free-runs at S x real time (default 1); ``--lockstep`` opts every vehicle into the
lock-step contract (the clock waits for their stamped setpoints, see sitl_sim.core);
``--realtime`` is the same as the default free-running clock.

CONFIG is a TOML file whose ``[sitl]`` table is described in sitl_sim.config. Prints the
endpoints on start; Ctrl-C or SIGTERM stops the loop and closes the logs cleanly. Bad
configuration gives a one-line error and exit status 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys

from sitl_sim.config import PERSONALITIES, ConfigError, SitlConfig, load_config
from sitl_sim.server import Sitl


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sitl-sim", description="MAVLink 2 SITL for N vehicles")
    ap.add_argument("config", nargs="?", help="TOML file with a [sitl] table")
    ap.add_argument("--count", type=int, help="number of vehicles")
    ap.add_argument("--personality", choices=PERSONALITIES, help="autopilot of every vehicle")
    clock = ap.add_mutually_exclusive_group()
    clock.add_argument("--lockstep", dest="clock", action="store_const", const="lockstep")
    clock.add_argument("--realtime", dest="clock", action="store_const", const="free")
    ap.add_argument(
        "--speedup", type=float, metavar="S", help="free-running pace, S x real time (default 1)"
    )
    ap.add_argument("--log-dir", help="write one .tlog per vehicle and plant.csv here")
    ap.add_argument("--max-ticks", type=int, help="stop after this many ticks")
    return ap


def make_config(args: argparse.Namespace) -> SitlConfig:
    base = load_config(args.config) if args.config else SitlConfig()
    return base.with_overrides(
        count=args.count,
        personality=args.personality,
        clock=args.clock,
        speed_factor=args.speedup,
        log_dir=args.log_dir,
        max_ticks=args.max_ticks,
    )


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        cfg = make_config(args)
        sitl = Sitl(cfg)
        sitl.bind()
    except ConfigError as exc:
        print(f"sitl-sim: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"sitl-sim: error: cannot bind: {exc}", file=sys.stderr)
        return 2

    def _stop(signum, frame):
        sitl.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    for line in sitl.endpoints():
        print(line, flush=True)
    sitl.run()
    print("sitl-sim: stopped " + json.dumps(sitl.core.stats(), sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
