"""A swarm agent in its own OS process, for the cross-process Zenoh tests.

Usage: python transport_peer_proc.py SWARM BASE_PORT AGENT_ID ALL_IDS IN_NEIGHBOURS [--forge]
(ids comma-separated). Opens its transport, waits for all peers, optionally sends forged and
malformed samples on the wire, publishes its state for tick 0, prints "ready", and then blocks
until stdin closes (the test kills it or closes stdin).
"""

from __future__ import annotations

import sys

from transports.codec import StateMsg, encode
from transports.zenoh_transport import open_local, state_key


def ids(text: str) -> list[int]:
    return [int(t) for t in text.split(",") if t]


def main(argv: list[str]) -> int:
    swarm, base, me, all_ids, nbrs = argv[0], int(argv[1]), int(argv[2]), ids(argv[3]), ids(argv[4])
    forge = "--forge" in argv
    with open_local(swarm, me, nbrs, base, all_ids) as t:
        others = set(all_ids) - {me}
        if t.wait_for_peers(others, timeout_s=15.0) != others:
            print("peers missing", flush=True)
            return 2
        if forge:
            s = t.session
            own = state_key(swarm, me)
            s.put(own, encode(StateMsg(0, 50, 0.0, 9.0, 9.0, 0.0)), express=True)  # claims 0
            s.put(own, b"\x00garbage", express=True)
            s.put(state_key(swarm, 3), encode(StateMsg(0, 50, 0.0, 9.0, 9.0, 0.0)), express=True)
        t.publish(StateMsg(me, 0, 0.0, float(me), -float(me), 0.5))
        print("ready", flush=True)
        sys.stdin.read()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
