"""Ping-pong latency through the Transport API: ``python bench/bench_transport.py [--kind zenoh]``.

Agent 0 publishes tick k, agent 1 (a thread, or another process with ``--procs``) waits for it
with ``wait_for_tick`` and publishes tick k back; agent 0 waits for it. The round trip covers
encode, Zenoh (tcp/127.0.0.1, peer mode), decode, the store and the condition wake-up, so half
of it bounds the one-way latency an agent sees in lock-step mode.
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import threading
import time
from collections.abc import Sequence

from transports import MemoryBus, StateMsg, Transport, make_transport


def _free_port_pair() -> int:
    for _ in range(100):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            base = s.getsockname()[1]
        if base < 65535:
            try:
                with socket.socket() as s2:
                    s2.bind(("127.0.0.1", base + 1))
                return base
            except OSError:
                continue
    raise RuntimeError("no free port pair")


def ping_pong(a: Transport, b: Transport, n: int, timeout_s: float = 2.0) -> list[float]:
    """Round-trip times (s) of ``n`` ping-pongs between ``a`` (agent 0) and ``b`` (agent 1)."""
    stop = threading.Event()

    def echo() -> None:
        k = 0
        while not stop.is_set() and k < n:
            got = b.wait_for_tick(k, timeout_s)
            if 0 in got and got[0].tick >= k:
                b.publish(StateMsg(1, got[0].tick, 0.0, 0.0, 0.0, 0.0))
                k = got[0].tick + 1

    th = threading.Thread(target=echo, daemon=True)
    th.start()
    rtts: list[float] = []
    try:
        for k in range(n):
            t0 = time.perf_counter()
            a.publish(StateMsg(0, k, 0.0, 0.0, 0.0, 0.0))
            got = a.wait_for_tick(k, timeout_s)
            if 1 in got and got[1].tick >= k:
                rtts.append(time.perf_counter() - t0)
    finally:
        stop.set()
        th.join(timeout=timeout_s + 1)
    return rtts


def main(argv: Sequence[str] | None = None) -> int:
    """CLI: print median and p99 round trip and half round trip in microseconds."""
    p = argparse.ArgumentParser(prog="bench/bench_transport.py", description=__doc__)
    p.add_argument("--kind", choices=["memory", "zenoh"], default="zenoh")
    p.add_argument("-n", type=int, default=2000)
    args = p.parse_args(argv)
    if args.kind == "memory":
        bus = MemoryBus()
        a = make_transport("memory", bus=bus, agent_id=0, in_neighbours=[1])
        b = make_transport("memory", bus=bus, agent_id=1, in_neighbours=[0])
    else:
        base = _free_port_pair()
        common = {"swarm_id": "bench", "base_port": base, "agent_ids": [0, 1]}
        a = make_transport("zenoh", agent_id=0, in_neighbours=[1], **common)
        b = make_transport("zenoh", agent_id=1, in_neighbours=[0], **common)
    with a, b:
        if a.wait_for_peers({1}, 10.0) != {1} or b.wait_for_peers({0}, 10.0) != {0}:
            print("peers not connected", file=sys.stderr)
            return 1
        ping_pong(a, b, 100)  # warm-up
        rtts = sorted(ping_pong(a, b, args.n))
    if not rtts:
        print("no round trip completed", file=sys.stderr)
        return 1
    med, p99 = statistics.median(rtts), rtts[int(0.99 * (len(rtts) - 1))]
    print(
        f"{args.kind}: {len(rtts)}/{args.n} round trips, RTT median {med * 1e6:.0f} us, "
        f"p99 {p99 * 1e6:.0f} us; one-way ~{med * 5e5:.0f} us"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
