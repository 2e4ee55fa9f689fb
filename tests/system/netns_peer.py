"""A Zenoh transport endpoint for the network-namespace test, run inside a namespace.

Usage: python netns_peer.py send|recv MY_IP PEER_IP COUNT
recv: listens on tcp/MY_IP:7911 as agent 1 (in-neighbour 0), prints one JSON line with the
ticks received and their one-way latencies (wall clock, same host). send: agent 0, connects
to PEER_IP, waits for agent 1, publishes COUNT states at 200 Hz stamped with time.time().
"""

from __future__ import annotations

import json
import sys
import time

import zenoh

from transports.codec import StateMsg
from transports.zenoh_transport import ZenohTransport


def config(my_ip: str, peer_ip: str, listen: bool) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    c.insert_json5("scouting/gossip/enabled", "false")
    if listen:
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/{my_ip}:7911"]))
    else:
        c.insert_json5("listen/endpoints", json.dumps([f"tcp/{my_ip}:7910"]))
        c.insert_json5("connect/endpoints", json.dumps([f"tcp/{peer_ip}:7911"]))
    return c


def main(role: str, my_ip: str, peer_ip: str, count: int) -> int:
    if role == "recv":
        with ZenohTransport("netns", 1, [0], config(my_ip, peer_ip, True)) as t:
            t.publish(StateMsg(1, 0, 0.0, 0.0, 0.0, 0.0))
            got: dict[int, float] = {}
            deadline = time.monotonic() + 30.0
            last = -1
            while time.monotonic() < deadline and last < count - 1:
                msgs = t.wait_for_tick(last + 1, timeout_s=1.0)
                m = msgs.get(0)
                if m is not None and m.tick > last:
                    got[m.tick] = time.time() - m.t_s
                    last = m.tick
                elif m is None and not t.alive():
                    continue
            print(json.dumps({"ticks": sorted(got), "latency_s": [got[k] for k in sorted(got)]}))
        return 0
    with ZenohTransport("netns", 0, [], config(my_ip, peer_ip, False)) as t:
        if t.wait_for_peers([1], timeout_s=20.0) != {1}:
            print("peer missing", flush=True)
            return 2
        for k in range(count):
            t.publish(StateMsg(0, k, time.time(), 0.0, 0.0, 0.0))
            time.sleep(0.005)  # a 200 Hz publisher: the rate is the point, not a synchronisation
        time.sleep(1.0)  # let the last samples drain before the session closes
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])))
