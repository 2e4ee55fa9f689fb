"""A Zenoh router for multi-host runs: ``python -m transports.router [--listen ENDPOINT]``.

``zenohd`` is not on PyPI; ``zenoh.open()`` with ``mode: "router"`` is a full router (without
plugins). Multicast scouting is off: clients and peers connect to the explicit endpoint.
Stops on SIGINT/SIGTERM, closing the session.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from collections.abc import Sequence
from pathlib import Path

import zenoh

DEFAULT_LISTEN = "tcp/127.0.0.1:7447"


def router_config(listen: Sequence[str], config_file: str | Path | None = None) -> zenoh.Config:
    """Router config: ``config_file`` (JSON5) if given, else defaults; ``listen`` endpoints
    (if any) override the file's; router mode and multicast scouting off are always set."""
    conf = zenoh.Config.from_file(str(config_file)) if config_file else zenoh.Config()
    conf.insert_json5("mode", json.dumps("router"))
    conf.insert_json5("scouting/multicast/enabled", "false")
    if listen:
        conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
    return conf


def run(conf: zenoh.Config, stop: threading.Event) -> None:
    """Run a router with ``conf`` until ``stop`` is set; the session is always closed."""
    with zenoh.open(conf) as session:
        print(f"router {session.zid()} up", flush=True)
        stop.wait()
    print("router closed", flush=True)


def main(argv: Sequence[str] | None = None) -> int:
    """CLI entry point."""
    p = argparse.ArgumentParser(prog="python -m transports.router", description=__doc__)
    p.add_argument(
        "--listen",
        action="append",
        default=None,
        help=f"endpoint to listen on, repeatable (default {DEFAULT_LISTEN}, or the file's)",
    )
    p.add_argument("--config", default=None, help="Zenoh JSON5 config file (router mode)")
    args = p.parse_args(argv)
    listen = args.listen or ([] if args.config else [DEFAULT_LISTEN])
    conf = router_config(listen, args.config)
    stop = threading.Event()

    def on_signal(signum: int, _frame: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    run(conf, stop)
    return 0


if __name__ == "__main__":
    sys.exit(main())
