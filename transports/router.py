"""A Zenoh router for multi-host runs: ``python -m transports.router [--listen ENDPOINT]``.

``--tls-dir DIR --swarm-id ID --agents N --listen tls/ADDR:PORT``: the swarm's router with
mutual TLS and its ACL (what ``swarm-ctl launch`` starts itself), for a router run by hand and
named by ``[swarm] zenoh_router``.

``zenohd`` is not on PyPI; ``zenoh.open()`` with ``mode: "router"`` is a full router (without
plugins). Multicast scouting is off: clients and peers connect to the explicit endpoint.
Stops on SIGINT/SIGTERM, closing the session.
"""

from __future__ import annotations

import argparse
import json
import threading
from collections.abc import Iterable, Sequence
from pathlib import Path

import zenoh

from swarm_common.schema import check_endpoint
from swarm_common.stopping import StopOnSignal
from transports.zenoh_config import OPEN_TIMEOUT_MS
from transports.zenoh_security import TlsFiles, acl_config, tls_block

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


def router_dict(
    listen: Sequence[str],
    *,
    lease_ms: int = 1000,
    swarm_id: str | None = None,
    agent_ids: Iterable[int] = (),
    tls: TlsFiles | None = None,
    acl: bool = True,
) -> dict:
    """The swarm router's Zenoh config as a JSON-able dict (the launcher writes it to the run
    folder as ``router.json5``): router mode listening on ``listen`` only, multicast scouting
    and gossip off, the agents' lease. With ``tls`` (the router's certificate from the swarm
    CA): mutual TLS is the only protocol and the swarm ACL of ``agent_ids`` applies to every
    client, as each peer of the TLS mesh applies it (``zenoh_security.acl_config``; ``acl=False``
    leaves it out: tests' negative controls)."""
    eps = [check_endpoint(e, "router listen endpoint") for e in listen]
    d: dict = {
        "mode": "router",
        "listen": {"endpoints": eps},
        "connect": {"endpoints": []},
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}, "delay": 0},
        "transport": {
            "link": {"tx": {"lease": int(lease_ms)}},
            "unicast": {"open_timeout": OPEN_TIMEOUT_MS, "accept_timeout": OPEN_TIMEOUT_MS},
        },
    }
    if tls is not None:
        if swarm_id is None:
            raise ValueError("router_dict: tls needs swarm_id (for the ACL)")
        if any(not e.startswith("tls/") for e in eps):
            raise ValueError(f"router listen endpoints {eps}: with TLS every one must be tls/...")
        d["transport"]["link"]["protocols"] = ["tls"]
        d["transport"]["link"]["tls"] = tls_block(tls)
        if acl:
            d["access_control"] = acl_config(swarm_id, agent_ids)
    return d


def write_router_config(path: str | Path, conf: dict) -> Path:
    """Write ``router_dict``'s result as JSON (valid JSON5) to ``path``."""
    p = Path(path)
    p.write_text("// swarm router, written by swarm-ctl launch\n" + json.dumps(conf, indent=2))
    return p


def run(conf: zenoh.Config, stop: threading.Event, watch_swarm: str | None = None) -> None:
    """Run a router with ``conf`` until ``stop`` is set; the session is always closed.

    ``watch_swarm``: also print ``router: agents alive [ids]`` whenever the set of agents of
    that swarm holding a liveliness token changes (a launcher on the router's host waits for
    the other hosts' agents to finish before it stops the router)."""
    from transports.zenoh_keys import parse_agent_key

    alive: set[int] = set()
    lock = threading.Lock()

    def on_alive(sample: zenoh.Sample) -> None:
        a = parse_agent_key(str(sample.key_expr), watch_swarm or "", "alive")
        if a is None:
            return
        with lock:
            (alive.add if sample.kind == zenoh.SampleKind.PUT else alive.discard)(a)
            print(f"router: agents alive {sorted(alive)}", flush=True)

    with zenoh.open(conf) as session:
        if watch_swarm:
            session.liveliness().declare_subscriber(
                f"swarm/{watch_swarm}/agent/*/alive", on_alive, history=True
            )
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
    p.add_argument("--watch-swarm", default=None, metavar="SWARM_ID",
                   help="print the swarm's live agents whenever they change")  # fmt: skip
    p.add_argument("--tls-dir", default=None, metavar="DIR",
                   help="mutual TLS + the swarm ACL with DIR's ca.crt, router.crt, router.key "
                   "(needs --swarm-id, --agents, tls/ --listen endpoints)")  # fmt: skip
    p.add_argument("--swarm-id", default=None, help="the swarm of the ACL (with --tls-dir)")
    p.add_argument("--agents", type=int, default=None, help="agents 0..N-1 (with --tls-dir)")
    args = p.parse_args(argv)
    listen = args.listen or ([] if args.config else [DEFAULT_LISTEN])
    if args.tls_dir is not None:  # a router run by hand for [swarm] zenoh_router + zenoh_tls
        from transports.zenoh_security import router_tls_files

        if args.config or args.swarm_id is None or args.agents is None or args.agents < 1:
            p.error("--tls-dir needs --swarm-id and --agents N >= 1 (and no --config)")
        try:
            d = router_dict(listen, swarm_id=args.swarm_id, agent_ids=range(args.agents),
                            tls=router_tls_files(args.tls_dir))  # fmt: skip
        except (ValueError, OSError) as exc:
            p.error(str(exc))
        conf = zenoh.Config.from_json5(json.dumps(d))
    else:
        conf = router_config(listen, args.config)
    # not a plain handler + Event: a signal the kernel hands to one of Zenoh's threads never
    # wakes a main thread blocked in Event.wait() (a router left behind by a killed launcher,
    # seen); StopOnSignal's watching thread sets the event whichever thread got the signal,
    # and ends the process if closing the session takes longer than its deadline
    stopper = StopOnSignal("router").install()
    run(conf, stopper.event, args.watch_swarm)
    return 0


if __name__ == "__main__":
    from swarm_common.stopping import exit_process

    exit_process(main())  # without the interpreter's finalization (see there)
