"""``sitl-sim [CONFIG] [--count N] [--instance N] [--personality ardupilot|px4] [--speedup S] [--lockstep]``.

The clock free-runs at S x real time (default 1); ``--lockstep`` opts every vehicle into the
lock-step contract (the clock waits for their stamped setpoints, see sitl_sim.core);
``--realtime`` is the same as the default free-running clock.

CONFIG is a TOML file whose ``[sitl]`` table is described in sitl_sim.config. ``--instance N``
moves every configured port by 100 · N (ArduPilot's ``-I N`` moves its by 10 · N; a swarm
needs a block per instance; from 32 vehicles on 1000 · N, the wide layout of
``swarm_common.portmap``), the same step as ``swarm-ctl launch --instance N``. Prints the
endpoints on start; Ctrl-C or SIGTERM stops the loop and closes the logs cleanly. Bad
configuration, or a port that is taken (named in the message), gives a one-line error and
exit status 2.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
from dataclasses import replace
from typing import TypeVar

from sitl_sim.config import PERSONALITIES, ConfigError, SitlConfig, load_config
from sitl_sim.server import Sitl
from swarm_common import portmap

INSTANCE_STEP = portmap.INSTANCE_STEP  # the same layout as swarm-ctl launch's
_Port = TypeVar("_Port", int, int | None)  # a port, or None: not set


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="sitl-sim", description="MAVLink 2 SITL for N vehicles")
    ap.add_argument("config", nargs="?", help="TOML file with a [sitl] table")
    ap.add_argument("--count", type=int, help="number of vehicles")
    ap.add_argument("--instance", type=int, default=0, metavar="N",
                    help=f"run beside other SITLs: every port + {INSTANCE_STEP}·N (1000·N from 32 vehicles)")  # fmt: skip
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
    cfg = base.with_overrides(
        count=args.count,
        personality=args.personality,
        clock=args.clock,
        speed_factor=args.speedup,
        log_dir=args.log_dir,
        max_ticks=args.max_ticks,
    )
    return with_instance(wide_ports(cfg), args.instance)


def wide_ports(cfg: SitlConfig) -> SitlConfig:
    """From 32 vehicles on, the default ports of the wide layout (``swarm_common.portmap``):
    vehicle i binds 14800 + i (14580 + i would run into the agents' 14540 + i), the GCS
    stream goes to 15100; ports the configuration sets are kept."""
    d = SitlConfig()
    if not portmap.is_wide(cfg.count):
        return cfg
    api = cfg.api_remote_port_base
    local, gcs = cfg.api_local_port_base, cfg.gcs_remote_port
    if local == d.api_local_port_base:
        local = api + portmap.WIDE_SITL_OFFSET
    if gcs == d.gcs_remote_port:
        gcs = api + portmap.WIDE_GCS_OFFSET
    return replace(cfg, api_local_port_base=local, gcs_remote_port=gcs)


def with_instance(cfg: SitlConfig, instance: int) -> SitlConfig:
    """``cfg`` with every port moved by one instance step · instance (100, from 32 vehicles
    on 1000; 0 = OS-chosen stays 0)."""
    if instance < 0:
        raise ConfigError(f"--instance = {instance}: must be >= 0")
    off = portmap.instance_step(cfg.count) * instance
    if not off:
        return cfg

    def mv(port: _Port) -> _Port:
        return port if not port else port + off

    vehicles = tuple(
        replace(v, api_local_port=mv(v.api_local_port), api_remote_port=mv(v.api_remote_port))
        for v in cfg.vehicles
    )
    return replace(cfg, vehicles=vehicles, api_local_port_base=mv(cfg.api_local_port_base),
                   api_remote_port_base=mv(cfg.api_remote_port_base),
                   gcs_local_port=mv(cfg.gcs_local_port),
                   gcs_remote_port=mv(cfg.gcs_remote_port))  # fmt: skip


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
        print(f"sitl-sim: error: cannot bind {exc.filename or 'a port'}: {exc.strerror}; "
              f"another SITL running? use --instance {args.instance + 1}", file=sys.stderr)  # fmt: skip
        return 2

    def _stop(signum, frame):
        sitl.stop()

    signal.signal(signal.SIGINT, _stop)
    signal.signal(signal.SIGTERM, _stop)
    for line in sitl.endpoints():
        print(line, flush=True)
    sitl.run()
    print("sitl-sim: stopped " + json.dumps(sitl.stats(), sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
